"""Weighted least-squares allocation by a primal active-set method (QCAT ``wls_alloc``).

Solves exactly (up to round-off)

    min ||Wu (u - u_pref)||^2 + gamma ||Wv (B u - v)||^2   subject to   lo <= u <= hi,

a bounded least-squares problem ``min ||A u - b||`` with ``A = [sqrt(gamma) Wv B; Wu]``,
solved on its normal equations. A
large ``gamma`` puts the allocation error first and the effort second. The active set is
warm-started from the previous command, so consecutive calls of a control loop usually finish in
one or two iterations.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

from .base import Allocator
from .problem import AllocationProblem, error_weight
from .result import Status

__all__ = ["WLSActiveSet", "wls_active_set"]

_dposv = lapack.dposv


def _spd_solve(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Solve ``H x = g`` for a symmetric positive definite ``H`` (LAPACK ``dposv``)."""
    _, x, info = _dposv(H, g)
    if info != 0:
        raise np.linalg.LinAlgError(f"normal equations not positive definite (info {info})")
    return x


def wls_active_set(
    H: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray, u0: np.ndarray,
    working: np.ndarray | None = None, max_iter: int = 100,
    stacked: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """Bounded least squares ``min ||A u - b||, lo <= u <= hi`` by a primal active set.

    The problem enters through its normal equations, ``H = A' A`` and ``c = A' b``, so that
    each iteration solves a small symmetric system instead of a least-squares problem.

    Parameters
    ----------
    H, c
        Normal-equation matrix (positive definite) and right-hand side.
    lo, hi
        Bounds (lo < hi elementwise; pinned variables are removed by the caller).
    u0
        Feasible starting point.
    working
        Initial working set: -1 at the lower bound, +1 at the upper bound, 0 free. Entries must
        agree with ``u0``.
    max_iter
        Iteration cap.
    stacked
        ``(A, b)`` themselves, for one step of iterative refinement of the final solution with
        the residual ``A' (b - A u)`` computed from ``A`` rather than from ``H`` (the
        semi-normal equations, as accurate as a QR solution while ``c - H u`` would lose
        digits to cancellation when gamma is large).

    Returns
    -------
    tuple
        ``(u, working, iterations, converged)``.
    """
    n = H.shape[0]
    u = u0.copy()
    w = np.zeros(n) if working is None else working.astype(float).copy()
    free = w == 0
    for iteration in range(1, max_iter + 1):
        g = c - H @ u  # minus the gradient of ||A u - b||^2 / 2
        if free.all():
            p = _spd_solve(H, g)
        else:
            p = np.zeros(n)
            if free.any():
                p[free] = _spd_solve(H[np.ix_(free, free)], g[free])
        u_opt = u + p
        outside = free & ((u_opt < lo) | (u_opt > hi))
        if not outside.any():
            u = u_opt
            g = c - H @ u
            # Lagrange multipliers of the bounds in the working set; all >= 0 at the optimum.
            lam = w * g
            if np.all(lam >= -1e-12 * max(1.0, float(np.abs(c).max()))):
                if stacked is not None and free.any():
                    a, b = stacked
                    g = a.T @ (b - a @ u)
                    if free.all():
                        u += _spd_solve(H, g)
                    else:
                        u[free] += _spd_solve(H[np.ix_(free, free)], g[free])
                    u = np.minimum(np.maximum(u, lo), hi)
                return u, w, iteration, True
            release = int(np.argmin(lam))
            w[release] = 0.0
            free[release] = True
        else:
            # Step as far as the first bound along p and add that bound to the working set.
            ratio = np.full(n, np.inf)
            down, up = free & (p < 0), free & (p > 0)
            ratio[down] = (lo[down] - u[down]) / p[down]
            ratio[up] = (hi[up] - u[up]) / p[up]
            hit = int(np.argmin(ratio))
            alpha = min(max(ratio[hit], 0.0), 1.0)
            u = u + alpha * p
            w[hit] = 1.0 if p[hit] > 0 else -1.0
            u[hit] = hi[hit] if p[hit] > 0 else lo[hit]
            free[hit] = False
    return u, w, max_iter, False


class WLSActiveSet(Allocator):
    """Weighted least-squares allocation with fault-updated weights (QCAT ``wls_alloc``).

    Parameters
    ----------
    problem
        The allocation problem.
    gamma
        Weight of the allocation error against the effort (1e6 as in QCAT).
    normalize_gamma
        Divide ``gamma`` by the squared smallest singular value of ``Wv B_eff`` (see
        :func:`~allocation.problem.error_weight`), so that the priority of the error does not
        depend on the units of the virtual axes. False solves QCAT's problem literally (the
        one-shot :func:`allocation.allocate` does).
    max_iter
        Active-set iteration cap; on reaching it the last feasible iterate is returned with
        status "solver_failed".
    tol
        See :class:`~allocation.base.Allocator`.
    """

    method = "wls"
    exact = True

    def __init__(self, problem: AllocationProblem, *, gamma: float = 1e6, max_iter: int = 100,
                 normalize_gamma: bool = True, tol: float = 1e-6) -> None:
        if not (math.isfinite(gamma) and gamma > 0):
            raise ValueError(f"gamma must be positive and finite, got {gamma}")
        if max_iter < 1:
            raise ValueError(f"max_iter must be >= 1, got {max_iter}")
        self.gamma = float(gamma)
        self.normalize_gamma = bool(normalize_gamma)
        self.max_iter = int(max_iter)
        super().__init__(problem, tol=tol)

    def _configure(self) -> None:
        p = self.problem
        # ||A u - b||^2 with A = [sqrt(gamma) Wv B; Wu], b = [sqrt(gamma) Wv v; Wu u_pref].
        wv_b = p.Wv @ self._B_eff
        gamma = error_weight(self.gamma, wv_b, self._healthy, self.normalize_gamma)
        self._sqrt_gamma = math.sqrt(gamma)
        self._H = gamma * wv_b.T @ wv_b + self._Wu_eff.T @ self._Wu_eff
        self._c_v = gamma * wv_b.T @ p.Wv  # c = c_v v + c_u
        self._c_u = self._Wu_eff.T @ self._Wu_eff @ p.u_pref
        self._A = np.vstack([self._sqrt_gamma * wv_b, self._Wu_eff])
        self._b_u = self._Wu_eff @ p.u_pref
        self._reduced_cache: dict[bytes, tuple[np.ndarray, ...]] = {}

    def _reduced(self, pinned: np.ndarray) -> tuple[np.ndarray, ...]:
        """Blocks of H and A for a set of pinned motors; failed motors pin the same set at
        every call, so the blocks are cached until the next health change."""
        key = pinned.tobytes()
        if key not in self._reduced_cache:
            free = ~pinned
            self._reduced_cache[key] = (free, self._H[np.ix_(free, free)],
                                        self._H[np.ix_(free, pinned)], self._A[:, free],
                                        self._A[:, pinned])
        return self._reduced_cache[key]

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, Status]:
        pinned = lo == hi
        c = self._c_v @ v + self._c_u
        b = np.concatenate([self._sqrt_gamma * (self.problem.Wv @ v), self._b_u])
        if pinned.any():
            free, H, h_fp, a, a_p = self._reduced(pinned)
            if not free.any():
                return lo.copy(), 0, "optimal"
            # Pinned motors move to the right-hand side.
            c = c[free] - h_fp @ lo[pinned]
            b = b - a_p @ lo[pinned]
            lo_f, hi_f = lo[free], hi[free]
        else:
            free, H, a, lo_f, hi_f = None, self._H, self._A, lo, hi
        start = self._last_u if u0 is None else u0
        if start is None:
            start = 0.5 * (lo_f + hi_f)
        else:
            start = start if free is None else start[free]
            start = np.minimum(np.maximum(start, lo_f), hi_f)
        # Warm start: the bounds the start sits on form the initial working set.
        working = np.where(start <= lo_f, -1.0, np.where(start >= hi_f, 1.0, 0.0))
        u_f, _, iterations, converged = wls_active_set(H, c, lo_f, hi_f, start, working,
                                                       self.max_iter, stacked=(a, b))
        if free is None:
            u = u_f
        else:
            u = lo.copy()
            u[free] = u_f
        return u, iterations, "optimal" if converged else "solver_failed"

    def describe(self) -> dict:
        """JSON-able description for run metadata."""
        return {**super().describe(), "gamma": self.gamma, "max_iter": self.max_iter,
                "normalize_gamma": self.normalize_gamma}
