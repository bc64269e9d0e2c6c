"""Redistributed pseudo-inverse allocation: the cascading generalised inverse of QCAT ``cgi_alloc``.

Starts from the weighted pseudo-inverse (6-13) of :mod:`allocation.wpi`, fixes the motors that
violate a limit at that limit and solves again over the remaining free ones, until nothing
violates or nothing is free (:func:`allocation.kernels.cascading_inverse`). A heuristic: an
unmet demand is "saturated", since a better allocation may exist.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from .base import iteration_cap
from .casadi_kernels import any_true, clip, early_exit_loop
from .casadi_problem import (
    OUTPUTS,
    Constants,
    Faulted,
    allocation_outputs,
    mx_inputs,
    symbols,
    tolerances,
)
from .kernels import cascading_inverse
from .problem import AllocationProblem
from .rules import CASADI, NUMPY, starting_point
from .status import AllocationStatus
from .wpi import PseudoInverseBase

__all__ = ["RedistributedPseudoInverse"]


class RedistributedPseudoInverse(PseudoInverseBase):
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

    method: ClassVar[str] = "rpi"
    title: ClassVar[str] = ("redistributed pseudo-inverse (cascading generalised inverse, QCAT "
                            "cgi_alloc), m passes unrolled")
    has_casadi_form: ClassVar[bool] = True

    def __init__(self, problem: AllocationProblem, *, max_iter: int = 100,
                 tol: float = 1e-6) -> None:
        self.max_iter = iteration_cap("max_iter", max_iter)
        super().__init__(problem, tol=tol)

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, AllocationStatus]:
        p = self.problem
        if lo is self._static_bounds[0]:
            fixed, first = self._static_fixed, self._offset + self._gain @ v
            if ((first >= lo) & (first <= hi)).all():
                return first, 1, AllocationStatus.OPTIMAL
        else:
            # A rate limit that closes a window pins more motors than the precomputed first
            # solution assumes; then the general step is used.
            fixed = lo == hi
            first = self._offset + self._gain @ v if np.array_equal(~fixed, self._free0) \
                else None
        start = None if first is not None else starting_point(lo, p.u_pref, NUMPY, fixed=fixed)
        u, iterations = cascading_inverse(self._B_eff, v, lo, hi, p.Wv, self._Wu_eff, p.u_pref,
                                          fixed=fixed, start=start, max_iter=self.max_iter,
                                          first=first, wu_diag=self._wu_diag)
        return u, iterations, AllocationStatus.OPTIMAL

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        return {"max_iter": self.max_iter}

    @classmethod
    def code_note(cls, options: Mapping[str, Any]) -> str:
        """How the CasADi form iterates, for generated READMEs."""
        return (" (each after the first skipped once done)" if options.get("early_exit")
                else " (branch-free: every call takes the same path)")

    def _casadi_form(self, *, float32: bool = False, name: str | None = None,
                        early_exit: bool = False) -> ca.Function:
        """The CasADi form: the cascade unrolled into ``min(max_iter, m)`` passes.

        Each pass after the first is taken only while a free motor violated its limits,
        selected by 0/1 masks and ``if_else``: the generated code is branch-free and takes the
        same time for every demand. The motors fixed from the start are those with
        ``lo == hi`` after pinning the failed ones, the rule of ``cascading_inverse`` (and of
        :meth:`_solve` under a rate limit); without one, :meth:`_solve` takes its first pass
        with the working motors free, which differs only for a working motor with
        ``umin == umax``.

        Parameters
        ----------
        float32, name
            See :meth:`allocation.base.Allocator.casadi_function`.
        early_exit
            Skip the passes that are not needed: each pass after the first sits in the ``else``
            branch of a CasADi ``Switch`` (an ``if`` in C) on "done", so the time grows with
            the passes taken instead of always being that of all of them.

        Returns
        -------
        casadi.Function
            ``(v, l_c, umin, umax) -> (u, v_achieved, iterations, converged)``; iterations is
            the number of pseudo-inverse solutions (0 if no motor is free), converged is 1.
        """
        name = name or f"alloc_{self.method}"
        c = Constants.of(self.problem)
        k, m = c.shape
        passes = min(self.max_iter, m)
        tol = tolerances(float32).rank
        x = symbols(k, m)
        f = Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
        free = ca.logic_not(f.fixed)
        any_free = any_true(free)
        start = starting_point(f.lo, ca.DM(c.u_pref), CASADI, fixed=f.fixed)
        u, _, _, _ = f.subproblem(start, free, 0.0, True, tol)
        u = ca.if_else(any_free, u, f.lo)
        state0 = ca.vertcat(u, free, any_free, ca.logic_not(any_free))
        if not early_exit:
            final = state0
            for _ in range(passes - 1):
                final = _cascade_step(f, final, tol)
            return allocation_outputs(name, x, final[:m], f, final[2 * m], ca.SX(1))
        s = ca.SX.sym("state", 2 * m + 2)
        p = ca.SX.sym("p", k + 3 * m)
        step = ca.Function(f"{name}_pass", [s, p],
                           [_cascade_step(Faulted.from_parameters(c, p), s, tol)],
                           ["state", "p"], ["state_next"])
        pre = ca.Function(f"{name}_first", list(x.values()), [state0, ca.vertcat(*x.values())])
        end = ca.SX.sym("final", 2 * m + 2)
        post = allocation_outputs(f"{name}_finish", {**x, "final": end}, end[:m], f,
                                  end[2 * m], ca.SX(1))
        inputs = mx_inputs(x)
        loop = early_exit_loop(step, passes - 1, 2 * m + 1, name) if passes > 1 else None
        first, p_mx = pre(*inputs)
        last = loop(first, p_mx) if loop is not None else first
        return ca.Function(name, inputs, list(post(*inputs, last)), list(x), list(OUTPUTS))


def _cascade_step(f: Faulted, state: ca.SX, tol: float) -> ca.SX:
    """One step of the cascade on ``state = (u, free, iterations, done)``: fix the violating
    free motors at their limits and, unless nothing violated or nothing is free, solve again
    over the remaining free motors (the loop body of :func:`~allocation.kernels.cascading_inverse`).

    A finished state comes back unchanged without a test on "done": its commands are within
    the limits, so nothing violates and the step stops again.
    """
    m = f.c.shape[1]
    u, free, iterations = state[:m], state[m:2 * m], state[2 * m]
    violated = free * ca.logic_or(u < f.lo, u > f.hi)
    u = clip(u, f.lo, f.hi)
    free = free * ca.logic_not(violated)
    stop = ca.logic_or(ca.logic_not(any_true(violated)), ca.logic_not(any_true(free)))
    u_next, _, _, _ = f.subproblem(u, free, 0.0, True, tol)
    return ca.vertcat(ca.if_else(stop, u, u_next), free, iterations + 1 - stop, stop)
