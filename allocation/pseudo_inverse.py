"""Weighted and redistributed pseudo-inverse allocation, (6-12), (6-13).

Both solve, without limits, the sequential least-squares problem

    min ||Wu (u - u_pref)||   over the minimisers of   ||Wv (B u - v)||

whose solution for a full-row-rank ``B`` is the weighted pseudo-inverse (6-13),
``u = u_pref + W^-1 B' (B W^-1 B')^-1 (v - B u_pref)`` with ``W = Wu' Wu`` (the thesis prints
W where W^-1 is meant). The weighted pseudo-inverse then clips to the limits; the redistributed
one (the cascading generalised inverse of Härkegård's QCAT ``cgi_alloc``) fixes the violating
motors at their limits and solves again over the remaining free ones until nothing violates or
nothing is free.
"""

from __future__ import annotations

import numpy as np

from .base import Allocator, min_norm_solution
from .problem import AllocationProblem
from .result import Status

__all__ = ["RedistributedPseudoInverse", "WeightedPseudoInverse", "cascading_inverse",
           "redistribution_step"]


def redistribution_step(
    B: np.ndarray, v: np.ndarray, u: np.ndarray, free: np.ndarray, Wv: np.ndarray,
    Wu: np.ndarray, ud: np.ndarray, wu_diag: np.ndarray | None = None,
) -> np.ndarray:
    """Optimal move of the free commands, the others held at ``u`` (the step of ``cgi_alloc``).

    With ``F`` the free motors, ``Wu_F`` the rows of ``Wu`` belonging to them,
    ``A = Wv B_F Wu_FF^-1`` and ``b = Wv (v - B u - B_F Wu_FF^-1 Wu_F (ud - u))``, the move is
    ``p = Wu_FF^-1 (pinv(A) b + Wu_F (ud - u))``.

    Parameters
    ----------
    wu_diag
        The diagonal of ``Wu`` when ``Wu`` is diagonal (the usual case), which turns the
        solves with ``Wu_FF`` into divisions.

    Returns
    -------
    numpy.ndarray
        A copy of ``u`` with the free entries moved.
    """
    b_f = B[:, free]
    out = u.copy()
    if wu_diag is not None:
        w = wu_diag[free]
        coupling = (ud - u)[free]
        a = Wv @ (b_f / w)
        step = min_norm_solution(a, Wv @ (v - B @ u - b_f @ coupling)) / w
    else:
        wu_f = Wu[free]
        wu_ff = wu_f[:, free]
        coupling = np.linalg.solve(wu_ff, wu_f @ (ud - u))
        a = Wv @ np.linalg.solve(wu_ff.T, b_f.T).T
        step = np.linalg.solve(wu_ff, min_norm_solution(a, Wv @ (v - B @ u - b_f @ coupling)))
    out[free] += step + coupling
    return out


def diagonal_of(W: np.ndarray) -> np.ndarray | None:
    """The diagonal of ``W`` if ``W`` is diagonal, else None."""
    d = np.diag(W)
    return d.copy() if np.array_equal(W, np.diag(d)) else None


def affine_first_step(
    B: np.ndarray, u_start: np.ndarray, free: np.ndarray, Wv: np.ndarray, Wu: np.ndarray,
    ud: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``(offset, gain)`` with ``redistribution_step(B, v, u_start, free, ...) = offset + gain v``.

    The first pseudo-inverse solution depends on health and weights only, so allocators
    precompute it once per health change and a call costs one matrix-vector product.
    """
    k = B.shape[0]
    offset = redistribution_step(B, np.zeros(k), u_start, free, Wv, Wu, ud)
    gain = np.column_stack([
        redistribution_step(B, e, u_start, free, Wv, Wu, ud) - offset for e in np.eye(k)
    ])
    return offset, gain


def cascading_inverse(
    B: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray, Wv: np.ndarray,
    Wu: np.ndarray, ud: np.ndarray, *, fixed: np.ndarray | None = None, max_iter: int = 100,
    first: np.ndarray | None = None, wu_diag: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Cascading generalised inverse (redistributed pseudo-inverse), QCAT ``cgi_alloc``.

    Parameters
    ----------
    B, v, lo, hi, Wv, Wu, ud
        Effectiveness, demand, limits, weights and preferred command.
    fixed
        Motors held at ``lo`` (= ``hi``) throughout, e.g. failed ones.
    max_iter
        Largest number of pseudo-inverse solutions.
    first
        The first pseudo-inverse solution if already known (see :func:`affine_first_step`).
    wu_diag
        Diagonal of ``Wu`` if it is diagonal (see :func:`redistribution_step`).

    Returns
    -------
    tuple
        ``(u, iterations)``, u within the limits.
    """
    m = B.shape[1]
    fixed = np.zeros(m, dtype=bool) if fixed is None else fixed
    free = ~fixed
    if not free.any():
        return lo.copy(), 0
    u = first if first is not None else redistribution_step(
        B, v, np.where(fixed, lo, ud), free, Wv, Wu, ud, wu_diag)
    iterations = 1
    while True:
        violated = free & ((u < lo) | (u > hi))
        u = np.minimum(np.maximum(u, lo), hi)
        free = free & ~violated
        if not violated.any() or not free.any() or iterations >= max_iter:
            return u, iterations
        u = redistribution_step(B, v, u, free, Wv, Wu, ud, wu_diag)
        iterations += 1


class _PseudoInverseBase(Allocator):
    """Shared precomputation: the first pseudo-inverse solution as an affine map of v."""

    def _configure(self) -> None:
        p = self.problem
        self._free0 = self._healthy
        self._wu_diag = diagonal_of(self._Wu_eff)
        start = np.where(self._free0, p.u_pref, np.clip(p.u_pref, p.umin, p.umax))
        if self._free0.any():
            self._offset, self._gain = affine_first_step(self._B_eff, start, self._free0, p.Wv,
                                                         self._Wu_eff, p.u_pref)
        else:
            self._offset, self._gain = start, np.zeros((p.m, p.k))


class WeightedPseudoInverse(_PseudoInverseBase):
    """Weighted pseudo-inverse (6-13) with fault-updated weights, clipped to the limits."""

    method = "wpi"

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, Status]:
        # The base class clips to the limits.
        return self._offset + self._gain @ v, 1, "optimal"


class RedistributedPseudoInverse(_PseudoInverseBase):
    """Redistributed pseudo-inverse (cascading generalised inverse) with fault-updated weights.

    Parameters
    ----------
    problem
        The allocation problem.
    max_iter
        Largest number of pseudo-inverse solutions per call (each pass fixes at least one motor,
        so m passes always suffice).
    tol
        See :class:`~allocation.base.Allocator`.
    """

    method = "rpi"

    def __init__(self, problem: AllocationProblem, *, max_iter: int = 100,
                 tol: float = 1e-6) -> None:
        if max_iter < 1:
            raise ValueError(f"max_iter must be >= 1, got {max_iter}")
        self.max_iter = int(max_iter)
        super().__init__(problem, tol=tol)

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, Status]:
        p = self.problem
        if lo is self._static_bounds[0]:
            fixed, first = self._static_fixed, self._offset + self._gain @ v
            if ((first >= lo) & (first <= hi)).all():
                return first, 1, "optimal"
        else:
            # A rate limit that closes a window pins more motors than the precomputed first
            # solution assumes; then the general step is used.
            fixed = lo == hi
            first = self._offset + self._gain @ v if np.array_equal(~fixed, self._free0) \
                else None
        u, iterations = cascading_inverse(self._B_eff, v, lo, hi, p.Wv, self._Wu_eff, p.u_pref,
                                          fixed=fixed, max_iter=self.max_iter, first=first,
                                          wu_diag=self._wu_diag)
        return u, iterations, "optimal"
