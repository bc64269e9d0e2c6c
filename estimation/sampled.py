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

import numpy as np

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
