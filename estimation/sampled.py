"""An estimator run at a sampling period of its own, on the period means of its inputs.

The bank of RNNs of Section 5.3.2 is trained on data sampled slower than the 1 kHz control
rate (``studies.fdd_data``); :class:`SampledEstimator` runs any estimator
(:class:`estimation.base.Estimator`) at that period inside the control loop, and
:func:`period_means` applies the same anti-alias filter to the training data.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from codegen.loop import NotFusable

from .base import FusedEstimator

__all__ = ["SampledEstimator", "period_means"]

class SampledEstimator:
    """An estimator run every ``every`` control periods on the period means of its inputs.

    The bank of RNNs of Section 5.3.2 is trained on 8000 data points per network (Section
    5.4.3); at the 1 kHz control rate that would be 8 s of flight. The data of the Chapter 5
    studies are therefore sampled at a period of its own (``studies.fdd_data``: 20 ms, 8000
    points are 160 s of flight), and in the loop the estimator is run at that period too. Its
    inputs are the means over the period of what it would have seen every control period
    (the measurement, the reference and the previous command): a box-car anti-alias filter,
    the same one :func:`period_means` applies to the training data, so the two agree. The
    estimate is held between samples.

    Parameters
    ----------
    inner
        The estimator (``estimation.base.Estimator``), e.g.
        ``estimation.rnn_estimator.RNNEstimator``.
    every
        Control periods per estimator sample (>= 1; 1 passes every period through unchanged).
    warmup
        Samples after a reset whose estimates are not believed: ``inner`` steps, but the
        estimate stays healthy (1). A recurrent network starts from a zero context, and its
        first outputs are off (Algorithm 1 likewise runs the network twice before it
        trains); 0 by default.
    smoothing
        Time constant, s, of a first-order filter on the reported estimate (0: none). Inside
        the active FTC the bank's input ``u_j`` carries the controller's own reaction to the
        estimate; a reported estimate slower than the attitude loop lets the loop restore the
        balance ``l_j u_j = u_hover`` that the bank reads before the estimate moves on
        (``docs/theory.md``).

    Notes
    -----
    A non-finite input of one control period is left out of the mean (the period counts; a
    sample whose periods were all bad is given to ``inner`` as NaN, which the RNN estimator
    holds over). Diagnostics: ``inner``'s, held between samples, and ``estimator_sampled`` (1
    in the periods where ``inner`` stepped).
    """

    def __init__(self, inner: Any, every: int, *, warmup: int = 0,
                 smoothing: float = 0.0) -> None:
        if isinstance(every, bool) or not isinstance(every, int | np.integer) or every < 1:
            raise ValueError(f"every must be a positive integer, got {every!r}")
        if isinstance(warmup, bool) or not isinstance(warmup, int | np.integer) or warmup < 0:
            raise ValueError(f"warmup must be a non-negative integer, got {warmup!r}")
        for name in ("reset", "step"):
            if not callable(getattr(inner, name, None)):
                raise ValueError(f"the estimator needs {name}() (estimation.base."
                                 "Estimator)")
        self.inner = inner
        if not (math.isfinite(smoothing) and smoothing >= 0.0):
            raise ValueError(f"smoothing must be a non-negative time constant, got {smoothing!r}")
        self.every = int(every)
        self.warmup = int(warmup)
        self.smoothing = float(smoothing)
        self._t_sample: float | None = None
        self._samples = 0
        self._m = 0
        self._reset_sums()
        self._l_hat = np.ones(0)
        self._diag: dict[str, Any] = {}
        self._fused: FusedEstimator | None = None

    def _reset_sums(self) -> None:
        self._count = 0
        self._good = 0
        self._sum_y = np.zeros(12)
        self._sum_r = np.zeros((6, 3))
        self._sum_u = np.zeros(self._m)

    def reset(self, t0: float, measurement: np.ndarray, reference: np.ndarray,
              n_motors: int) -> None:
        """Reset ``inner`` and the period's sums; the estimate is healthy until the first
        sample."""
        self.inner.reset(t0, measurement, reference, n_motors)
        self._m = int(n_motors)
        self._reset_sums()
        self._l_hat = np.ones(self._m)
        self._diag = {}
        self._samples = 0
        self._t_sample = None

    def step(self, t: float, measurement: np.ndarray, reference: np.ndarray,
             u_prev: np.ndarray) -> tuple[np.ndarray, Mapping[str, Any]]:
        """Add this period to the means; every ``every`` periods, step ``inner`` on them."""
        y = np.asarray(measurement, dtype=float).reshape(-1)[:12]
        r = np.asarray(reference, dtype=float).reshape(6, 3)
        u = np.asarray(u_prev, dtype=float).reshape(-1)
        self._count += 1
        if (u.shape == (self._m,) and np.isfinite(y.sum()) and np.isfinite(r.sum())
                and np.isfinite(u.sum())):
            self._sum_y += y
            self._sum_r += r
            self._sum_u += u
            self._good += 1
        sampled = self._count >= self.every
        if sampled:
            n = self._good if self._good else math.nan
            l_hat, diag = self.inner.step(t, self._sum_y / n, self._sum_r / n, self._sum_u / n)
            self._samples += 1
            if self._samples > self.warmup:
                l_new = np.asarray(l_hat, dtype=float)
                if self.smoothing > 0.0 and self._t_sample is not None \
                        and l_new.shape == self._l_hat.shape and np.all(np.isfinite(l_new)):
                    gain = -math.expm1(-(float(t) - self._t_sample) / self.smoothing)
                    l_new = self._l_hat + gain * (l_new - self._l_hat)
                self._l_hat = l_new.copy()
                self._t_sample = float(t)
            self._diag = dict(diag)
            self._reset_sums()
        return self._l_hat.copy(), {**self._diag, "estimator_sampled": float(sampled)}

    def _inner_form(self) -> FusedEstimator:
        form = getattr(self.inner, "fused_form", None)
        if not callable(form) or not callable(getattr(self.inner, "fused_state", None)):
            raise NotFusable(f"the sampled estimator's inner one ({type(self.inner).__name__}) "
                             "has no fused form (estimation.base.FusableEstimator)")
        return form()

    def _layout(self, inner: FusedEstimator) -> dict[str, slice]:
        """The fused state: ``[count, good, sum_y (12), sum_r (18), sum_u (m), samples,
        has_t, t_sample, l_hat (m), inner diagnostics held (nd), inner state]``."""
        m, nd = inner.step.nnz_in(3), inner.step.nnz_out(2)
        sizes = {"count": 1, "good": 1, "sum_y": 12, "sum_r": 18, "sum_u": m, "samples": 1,
                 "has_t": 1, "t_sample": 1, "l_hat": m, "diag": nd,
                 "inner": inner.step.nnz_in(4)}
        layout, start = {}, 0
        for key, size in sizes.items():
            layout[key] = slice(start, start + size)
            start += size
        return layout

    def fused_form(self) -> FusedEstimator:
        """This estimator as the fused loop runs it (:class:`estimation.base.FusedEstimator`):
        the period means, the sampling, the warm-up and the smoothing of :meth:`step` with the
        same floating-point operations, around the inner estimator's fused form. Built for the
        motors of the last :meth:`reset`.

        Raises
        ------
        codegen.loop.NotFusable
            If the inner estimator has no fused form.
        """
        if self._fused is not None:
            return self._fused
        inner = self._inner_form()
        m, lay = inner.step.nnz_in(3), self._layout(inner)
        t, y, r = ca.SX.sym("t"), ca.SX.sym("y", 12), ca.SX.sym("r", 18)
        u, e = ca.SX.sym("u_prev", m), ca.SX.sym("e", lay["inner"].stop)
        part = {key: e[sl] for key, sl in lay.items()}
        big = np.finfo(float).max

        def finite(v: ca.SX) -> ca.SX:
            return ca.fabs(ca.sum1(v)) <= big

        good_in = finite(y) * finite(r) * finite(u)
        count = part["count"] + 1
        good = part["good"] + good_in
        sums = {key: ca.if_else(good_in, part[key] + value, part[key])
                for key, value in (("sum_y", y), ("sum_r", r), ("sum_u", u))}
        sampled = count >= self.every
        n = ca.if_else(good > 0, good, np.nan)
        # The reference row is channel-major, as the (6, 3) reference is laid out in memory.
        l_in, inner_next, diag_in = inner.step(t, sums["sum_y"] / n, sums["sum_r"] / n,
                                               sums["sum_u"] / n, part["inner"])
        samples = part["samples"] + 1
        believed = samples > self.warmup
        l_new = l_in
        if self.smoothing > 0.0:
            smooth = part["has_t"] * finite(l_in)
            gain = -ca.expm1(-(t - part["t_sample"]) / self.smoothing)
            l_new = ca.if_else(smooth, part["l_hat"] + gain * (l_new - part["l_hat"]), l_new)
        l_hat = ca.if_else(believed, l_new, part["l_hat"])
        after = ca.vertcat(ca.DM.zeros(2 + 12 + 18 + m), samples,
                           ca.if_else(believed, 1.0, part["has_t"]),
                           ca.if_else(believed, t, part["t_sample"]), l_hat, diag_in,
                           inner_next)
        between = ca.vertcat(count, good, sums["sum_y"], sums["sum_r"], sums["sum_u"],
                             part["samples"], part["has_t"], part["t_sample"], part["l_hat"],
                             part["diag"], part["inner"])
        e_next = ca.if_else(sampled, after, between)
        l_out = e_next[lay["l_hat"]]
        fn = ca.Function(f"sampled_{inner.step.name()}", [t, y, r, u, e],
                         [l_out, e_next, ca.vertcat(e_next[lay["diag"]], sampled)],
                         ["t", "y", "r", "u_prev", "e"], ["l_hat", "e_next", "diagnostics"])
        nd = lay["diag"].stop - lay["diag"].start
        diagnostics = {**inner.diagnostics, "estimator_sampled": nd}
        self._fused = FusedEstimator(fn, diagnostics, inner.notes)
        return self._fused

    def fused_state(self) -> np.ndarray:
        """The state of :meth:`fused_form` now (the inner diagnostics NaN before the first
        sample, as the stepwise log has them)."""
        inner = self._inner_form()
        lay = self._layout(inner)
        state = np.zeros(lay["inner"].stop)
        state[lay["count"]], state[lay["good"]] = self._count, self._good
        state[lay["sum_y"]], state[lay["sum_r"]] = self._sum_y, self._sum_r.reshape(-1)
        state[lay["sum_u"]], state[lay["samples"]] = self._sum_u, self._samples
        state[lay["has_t"]] = float(self._t_sample is not None)
        state[lay["t_sample"]] = self._t_sample if self._t_sample is not None else 0.0
        state[lay["l_hat"]] = self._l_hat
        diag = np.full(lay["diag"].stop - lay["diag"].start, np.nan)
        for key, columns in inner.diagnostics.items():
            if key in self._diag:
                diag[columns] = self._diag[key]
        state[lay["diag"]] = diag
        state[lay["inner"]] = self.inner.fused_state()
        return state

    def load_fused_state(self, state: np.ndarray) -> None:
        """Continue from a state of :meth:`fused_form`."""
        inner = self._inner_form()
        lay = self._layout(inner)
        state = np.asarray(state, dtype=float)
        self._count, self._good = int(state[lay["count"]][0]), int(state[lay["good"]][0])
        self._sum_y = state[lay["sum_y"]].copy()
        self._sum_r = state[lay["sum_r"]].reshape(6, 3).copy()
        self._sum_u = state[lay["sum_u"]].copy()
        self._samples = int(state[lay["samples"]][0])
        self._t_sample = float(state[lay["t_sample"]][0]) if state[lay["has_t"]][0] else None
        self._l_hat = state[lay["l_hat"]].copy()
        diag = state[lay["diag"]]
        if self._samples:
            self._diag = {key: (float(diag[columns]) if isinstance(columns, int)
                                else diag[columns].copy())
                          for key, columns in inner.diagnostics.items()}
        self.inner.load_fused_state(state[lay["inner"]])

    def describe(self) -> dict[str, Any]:
        """JSON-able description for run metadata."""
        describe = getattr(self.inner, "describe", None)
        inner = describe() if describe is not None else {"type": type(self.inner).__name__}
        return {"type": "sampled", "every": self.every, "warmup": self.warmup,
                "smoothing": self.smoothing, "inner": inner}


def period_means(values: np.ndarray, every: int) -> np.ndarray:
    """Means of ``values`` (N, ...) over consecutive windows of ``every`` rows (complete windows
    only): what :class:`SampledEstimator` gives its estimator, for the training data."""
    values = np.asarray(values, dtype=float)
    n = (values.shape[0] // every) * every
    return values[:n].reshape(n // every, every, *values.shape[1:]).mean(axis=1)
