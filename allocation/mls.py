"""Minimal least-squares allocation: the sequential problem of :mod:`allocation.sls` by QCAT's
single active set (``mls_alloc``).

With a diagonal ``Wu`` the substitution ``x = Wu (u - u_pref)`` keeps the limits a box and turns
the sequential least-squares problem into a *minimal* least-squares problem (Härkegård,
"Efficient active set algorithms for solving constrained least squares problems in aircraft
control allocation", Proc. 41st IEEE CDC, 2002; QCAT's ``mls_alloc``)::

    x = the minimum-norm minimiser of ||A x - b||  subject to  x_min <= x <= x_max,
    A = Wv B Wu^-1,  b = Wv (v - B u_pref),

solved by one active set with one iteration budget. Its subproblem changes once the residual
can shrink no further: phase 1 takes minimum-norm steps (as stage 1 of ``sls``). When the
attained point solves the least-squares problem without the limits (``A' r = 0``, the demand
met), phase 2 moves ``x`` towards the origin in the null space of ``A``, whose basis depends
on health and pinning only and is cached. An unmet demand ends after phase 1: the formulation
takes the residual's minimiser to be unique, which needs the columns of ``A`` over the motors
free at the optimum to be independent (QCAT: "does not handle the case of coplanar controls").
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from .base import Allocator, iteration_cap
from .kernels import (
    bounded_min_norm,
    column_tolerance,
    diagonal_of,
    null_space_active_set,
    null_space_basis,
)
from .problem import AllocationProblem
from .rules import NUMPY, warm_start
from .status import AllocationStatus

__all__ = ["ATTAINED", "MinimalLeastSquares"]

#: Phase 2 starts when ``|a_j' r| <= ATTAINED ||a_j|| max(1, max |b|)`` for every column at the
#: end of phase 1 (:func:`~allocation.kernels.column_tolerance`): the residual is that of the
#: unconstrained least-squares problem (zero for a met demand).
ATTAINED = 1e-9


class MinimalLeastSquares(Allocator):
    """Minimal least-squares allocation with fault-updated weights (QCAT ``mls_alloc``).

    The algorithm is the single-stage active set of QCAT's ``mls_alloc`` (Härkegård, QCAT
    1.2.1, 2004) for the minimal least-squares reformulation of the sequential problem in
    Härkegård, "Efficient active set algorithms for solving constrained least squares problems
    in aircraft control allocation", Proc. 41st IEEE Conference on Decision and Control, 2002;
    see the module docstring. An exact method (``exact = True``).

    It returns the solution of :class:`~allocation.sls.SequentialLeastSquares` whenever that
    solution is what the formulation determines: for every attainable demand, and for an
    unattainable one whose residual has a unique minimiser on the limits. When the minimisers
    form a segment, which needs coplanar motor columns (the octorotor's coaxial pairs), the
    result is one of them with the least residual. It is not the one of least effort.

    Conditioning: under the fault-updated weights the columns of ``Wv B Wu_eff^-1`` spread as
    ``(l_min / l_max)^(3/2)``, against ``l_min / l_max`` for the ``Wv B_eff`` of ``sls``. With a
    working motor weaker than about 1e-3, mls loses digits and can return a point of ``M``
    with more effort than sls's. Agreement with sls to 1e-9 is tested down to 1e-3 health. On
    random octorotor fault cases with some motors at 1e-4 (1e-5, 1e-6) health, about 1 %
    (13 %, 50 %) of attainable demands differ. Near the failure threshold it can also reach its
    iteration cap (about 1 call in 1000). ``sls`` had none of these in the same runs.

    Cost per call: phase 1 as stage 1 of ``sls``, in the scaled coordinates ``x``. Phase 2
    takes one SVD of the working rows of the cached null-space basis and no linear solve per
    iteration (the Hessian is the identity in ``x``). An unmet demand skips phase 2 entirely.
    ``sls`` instead computes the stage-1 multipliers and a null-space basis for the movable
    motors, cached per set. It also needs a solve with the projected effort Hessian in each
    stage-2 iteration.

    No CasADi form (``has_casadi_form`` False). The reasons are those of ``sls``: the phase-1
    minimum-norm steps and the phase-2 null space of the working rows need rank decisions that
    the SX transcription cannot make branch-free. The null-space basis also depends on health,
    an input of the generated function, so it cannot be a constant.

    Parameters
    ----------
    problem
        The allocation problem; ``Wu`` must be diagonal (the substitution must keep the limits a
        box; the fault-updated ``Wu_eff`` then is too).
    max_iter
        Active-set iteration cap of both phases together (QCAT's ``imax``, 100); on reaching it
        the last feasible iterate is returned with status "solver_failed".
    tol
        See :class:`~allocation.base.Allocator`.

    Raises
    ------
    ValueError
        If ``problem.Wu`` is not diagonal, or ``max_iter < 1``.
    """

    method: ClassVar[str] = "mls"
    title: ClassVar[str] = ("minimal least squares (Härkegård 2002, QCAT mls_alloc): the "
                            "sequential problem by one active set, diagonal Wu")
    exact: ClassVar[bool] = True
    has_casadi_form: ClassVar[bool] = False

    def __init__(self, problem: AllocationProblem, *, max_iter: int = 100,
                 tol: float = 1e-6) -> None:
        if diagonal_of(problem.Wu) is None:
            raise ValueError("mls needs a diagonal Wu (QCAT mls_alloc); use sls for a coupled "
                             "actuator weighting")
        self.max_iter = iteration_cap("max_iter", max_iter)
        super().__init__(problem, tol=tol)

    def _configure(self) -> None:
        p = self.problem
        # |diag|: a negative weight gives the same norm and keeps x_min <= x_max.
        self._wu = np.abs(np.diag(self._Wu_eff))
        self._WvB = p.Wv @ self._B_eff
        self._reduced_cache: dict[bytes, tuple[np.ndarray, ...]] = {}
        self._all = self._reduced(np.zeros(p.m, dtype=bool))
        lo, hi = self._static_bounds
        self._b_pref = self._WvB @ p.u_pref
        self._x_static = (self._wu * (lo - p.u_pref), self._wu * (hi - p.u_pref))

    def _reduced(self, pinned: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(free, A, its column norms, null-space basis of A, wu, phase 2's cache of
        working-set factors)`` over the motors not pinned, cached until the next health change
        (failed motors pin the same set at every call)."""
        key = pinned.tobytes()
        if key not in self._reduced_cache:
            free = ~pinned
            wu = self._wu[free]
            A = self._WvB[:, free] / wu
            self._reduced_cache[key] = (free, A, np.sqrt(np.einsum("ij,ij->j", A, A)),
                                        null_space_basis(A), wu, {})
        return self._reduced_cache[key]

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, AllocationStatus]:
        p = self.problem
        start = self._last_u if u0 is None else u0
        pinned = lo == hi
        if pinned.any():
            free, A, norms, U, wu, factors = self._reduced(pinned)
            if not free.any():
                return lo.copy(), 0, AllocationStatus.OPTIMAL
            # Pinned motors sit at lo, the others are measured from u_pref.
            b = p.Wv @ v - self._WvB @ np.where(pinned, lo, p.u_pref)
            ud, lo_f, hi_f = p.u_pref[free], lo[free], hi[free]
            x_min, x_max = wu * (lo_f - ud), wu * (hi_f - ud)
            start = None if start is None else start[free]
        else:
            free, A, norms, U, wu, factors = self._all
            b = p.Wv @ v - self._b_pref
            ud, lo_f, hi_f = p.u_pref, lo, hi
            if lo is self._static_bounds[0]:
                x_min, x_max = self._x_static
            else:
                x_min, x_max = wu * (lo - ud), wu * (hi - ud)
        if start is None:
            start = 0.5 * (lo_f + hi_f)
        # Hot start: the bounds the start sits on form the initial working set.
        x, working = warm_start(wu * (start - ud), x_min, x_max, NUMPY)
        x, working, iterations, converged = bounded_min_norm(A, b, x_min, x_max, x, working,
                                                             self.max_iter, norms)
        if converged and U.shape[1] > 0:
            gradient = A.T @ (b - A @ x)
            if np.all(np.abs(gradient) <= column_tolerance(A, b, ATTAINED, norms)):
                # Phase 2: the least-norm x with this residual, in the null space of A.
                budget = self.max_iter - iterations
                if budget < 1:
                    converged = False
                else:
                    x, working, more, converged = null_space_active_set(
                        U, np.zeros(x.shape[0]), x_min, x_max, x, working, budget,
                        factors=factors)
                    iterations += more
        u_f = ud + x / wu
        # Motors in the working set sit exactly on their limits.
        u_f = np.where(working < 0, lo_f, np.where(working > 0, hi_f, u_f))
        if free is self._all[0]:
            return u_f, iterations, (AllocationStatus.OPTIMAL if converged
                                     else AllocationStatus.SOLVER_FAILED)
        u = lo.copy()
        u[free] = u_f
        return u, iterations, (AllocationStatus.OPTIMAL if converged
                               else AllocationStatus.SOLVER_FAILED)

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        return {"max_iter": self.max_iter}
