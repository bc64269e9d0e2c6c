"""Sequential least-squares allocation: the allocation error first, then the effort (QCAT
``sls_alloc``).

Solves exactly (up to round-off) the sequential least-squares problem of Härkegård, "Efficient
active set algorithms for solving constrained least squares problems in aircraft control
allocation" (Proc. 41st IEEE CDC, 2002), as QCAT's ``sls_alloc`` states it::

    u = argmin ||Wu (u - u_pref)||   subject to   u in M,
    M = argmin ||Wv (B u - v)||      subject to   lo <= u <= hi,

by a two-stage active set. Stage 1 is a bounded least-squares problem in ``u`` whose minimiser
need not be unique (``Wv B`` is wide): :func:`allocation.kernels.bounded_min_norm`, minimum-norm
steps over the free motors. The virtual control it attains is unique, so ``M`` is the box cut by
``Wv B u = Wv B u_1``. Stage 2 moves the commands in the null space of ``Wv B`` over the motors
that may still move, minimising the effort
(:func:`allocation.kernels.null_space_active_set`). Those motors are the free ones and the
bounds with a zero stage-1 multiplier: a bound with a positive multiplier cannot be left
anywhere in ``M``. Stage 2 starts from stage 1's point and working set. Stage 1 is hot-started
from the previous command and the bounds it sits on, so consecutive calls of a control loop
usually take one iteration per stage.

Unlike :class:`~allocation.wls.WLSActiveSet`, no weight trades error against effort: the error
is minimised first, whatever the units of the axes, and WLS tends to this solution as
``gamma -> inf``. Unlike :class:`~allocation.mls.MinimalLeastSquares`, ``Wu`` may be any
nonsingular matrix, and the effort is minimised over ``M`` also when the demand is unattainable
and ``M`` is more than a point (coplanar motor columns, as the octorotor's coaxial pairs).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from .base import Allocator, iteration_cap
from .kernels import bounded_min_norm, column_tolerance, null_space_active_set, null_space_basis
from .problem import AllocationProblem
from .rules import NUMPY, warm_start
from .status import AllocationStatus

__all__ = ["POSITIVE_MULTIPLIER", "SequentialLeastSquares"]

#: A stage-1 multiplier ``lambda_j`` above this fraction of ``||a_j|| max(1, max |b|)``
#: (:func:`~allocation.kernels.column_tolerance`, ``a_j`` the column of ``Wv B``) counts as
#: positive: its bound holds everywhere in the stage-1 solution set and is kept in stage 2.
#: Round-off multipliers of a met demand are ~1e-15 of that scale; a bound counted as zero by
#: mistake stays movable in stage 2, which is still exact, only degenerate.
POSITIVE_MULTIPLIER = 1e-9
#: Null-space bases kept per health (one per set of movable motors).
_CACHE_LIMIT = 4096


class SequentialLeastSquares(Allocator):
    """Sequential least-squares allocation with fault-updated weights (QCAT ``sls_alloc``).

    The algorithm is the two-stage active set of Härkegård, "Efficient active set algorithms
    for solving constrained least squares problems in aircraft control allocation", Proc. 41st
    IEEE Conference on Decision and Control, 2002, and QCAT's ``sls_alloc`` (Härkegård, QCAT
    1.2.1, 2004); see the module docstring. An exact method (``exact = True``): an unmet demand
    is unattainable ("infeasible_demand").

    Cost per call: stage 1 takes one minimum-norm solve of ``Wv B_F`` per iteration (a k x k
    Cholesky factorisation with the motors free, an SVD when fewer than k are free or their
    columns are coplanar) and a multiplier test. Stage 2 takes one SVD of the working rows of
    the null-space basis (at most m x (m - k)) and a (m - k)-sized solve per iteration. The
    null-space basis of each set of movable motors is cached per health. When stage 1's
    solution is the only point of ``M`` (an unattainable demand, non-coplanar columns) stage 2
    costs that basis (an SVD of ``Wv B_N``, once per set) and no iteration.

    No CasADi form (``has_casadi_form`` False). The iterations could be capped and run without
    heap memory, as WLS's are. But each one needs rank decisions that the SX transcription
    cannot make branch-free with the tools of :mod:`allocation.casadi_kernels`: stage 1's
    minimum-norm step of a free block that turns rank-deficient when fewer than k motors are
    free or coplanar ones are, and stage 2's null space of the working rows, whose dimension
    changes with the working set. WLS avoids both because its Hessian is positive definite
    (one Woodbury solve per iteration). Generated code would need an unrolled Jacobi SVD per
    iteration: not done in this change. The generated WLS at large ``gamma`` approximates this
    solution.

    Parameters
    ----------
    problem
        The allocation problem (any nonsingular ``Wu``).
    max_iter
        Active-set iteration cap of each stage (QCAT's ``imax``, 100); on reaching it the last
        feasible iterate is returned with status "solver_failed".
    tol
        See :class:`~allocation.base.Allocator`.
    """

    method: ClassVar[str] = "sls"
    title: ClassVar[str] = ("sequential least squares (Härkegård 2002, QCAT sls_alloc): error "
                            "first, then effort; two-stage active set")
    exact: ClassVar[bool] = True
    has_casadi_form: ClassVar[bool] = False

    def __init__(self, problem: AllocationProblem, *, max_iter: int = 100,
                 tol: float = 1e-6) -> None:
        self.max_iter = iteration_cap("max_iter", max_iter)
        super().__init__(problem, tol=tol)

    def _configure(self) -> None:
        self._A = self.problem.Wv @ self._B_eff
        self._Q = self._Wu_eff.T @ self._Wu_eff
        self._c_pref = self._Q @ self.problem.u_pref
        self._reduced_cache: dict[bytes, tuple[np.ndarray, ...]] = {}
        self._null_cache: dict[bytes, tuple[np.ndarray, np.ndarray, dict]] = {}
        self._all = self._reduced(np.zeros(self.problem.m, dtype=bool))

    def _reduced(self, pinned: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(free, Wv B_F, its column norms)`` for a set of pinned motors, cached until the
        next health change (failed motors pin the same set at every call)."""
        key = pinned.tobytes()
        if key not in self._reduced_cache:
            free = ~pinned
            a = self._A[:, free]
            self._reduced_cache[key] = (free, a, np.sqrt(np.einsum("ij,ij->j", a, a)))
        return self._reduced_cache[key]

    def _null_space(self, movable: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
        """``(Z, Q_NN, factors)``: null-space basis of ``Wv B_N``, the effort Hessian block of
        the movable motors ``N`` and stage 2's cache of working-set factors for them."""
        key = movable.tobytes()
        cached = self._null_cache.get(key)
        if cached is None:
            cached = (null_space_basis(self._A[:, movable]),
                      self._Q[np.ix_(movable, movable)], {})
            if len(self._null_cache) < _CACHE_LIMIT:
                self._null_cache[key] = cached
        return cached

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, AllocationStatus]:
        pinned = lo == hi
        b = self.problem.Wv @ v
        start = self._last_u if u0 is None else u0
        if pinned.any():
            free, A, norms = self._reduced(pinned)
            if not free.any():
                return lo.copy(), 0, AllocationStatus.OPTIMAL
            b = b - self._A[:, pinned] @ lo[pinned]
            lo_f, hi_f = lo[free], hi[free]
            start = None if start is None else start[free]
        else:
            (free, A, norms), lo_f, hi_f = self._all, lo, hi
        if start is None:
            start = 0.5 * (lo_f + hi_f)
        # Hot start: the bounds the start sits on form the initial working set.
        start, working = warm_start(start, lo_f, hi_f, NUMPY)
        # Stage 1: min ||Wv (B u - v)|| on the box.
        u_f, w_f, iterations, converged = bounded_min_norm(A, b, lo_f, hi_f, start, working,
                                                           self.max_iter, norms)
        if free is self._all[0]:
            u, w = u_f, w_f
        else:
            u, w = lo.copy(), np.zeros(self.problem.m)
            u[free], w[free] = u_f, w_f
        if not converged:
            return u, iterations, AllocationStatus.SOLVER_FAILED
        # Bounds with a positive stage-1 multiplier hold on all of M; the others may move.
        on_bound = w_f != 0
        movable = free
        if on_bound.any():
            lam = w_f * (A.T @ (b - A @ u_f))
            positive = on_bound & (lam > column_tolerance(A, b, POSITIVE_MULTIPLIER, norms))
            if positive.any():
                movable = free.copy()
                movable[free] = ~positive
                if not movable.any():
                    return u, iterations, AllocationStatus.OPTIMAL
        Z, Q, factors = self._null_space(movable)
        if Z.shape[1] == 0:  # stage 1's solution is the only point of M
            return u, iterations, AllocationStatus.OPTIMAL
        # Stage 2: min ||Wu (u - u_pref)|| over M, in the null space of Wv B_N.
        if movable is self._all[0]:
            u, _, iterations_2, converged = null_space_active_set(Z, self._c_pref, lo, hi, u, w,
                                                                  self.max_iter, Q=Q,
                                                                  factors=factors)
        else:
            held = u.copy()
            held[movable] = 0.0
            c = (self._Q @ (self.problem.u_pref - held))[movable]
            y, _, iterations_2, converged = null_space_active_set(
                Z, c, lo[movable], hi[movable], u[movable], w[movable], self.max_iter, Q=Q,
                factors=factors)
            u[movable] = y
        return u, iterations + iterations_2, (AllocationStatus.OPTIMAL if converged
                                              else AllocationStatus.SOLVER_FAILED)

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        return {"max_iter": self.max_iter}
