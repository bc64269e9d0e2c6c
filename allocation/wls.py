"""Weighted least-squares allocation by a primal active-set method (QCAT ``wls_alloc``).

Solves exactly (up to round-off)
``min ||Wu (u - u_pref)||^2 + gamma ||Wv (B u - v)||^2`` subject to ``lo <= u <= hi``, a bounded
least-squares problem ``min ||A u - b||`` with ``A = [sqrt(gamma) Wv B; Wu]``, on its normal
equations (:func:`allocation.kernels.wls_active_set`) in Python and in Woodbury form in the
CasADi form (:class:`SXActiveSet`). A large ``gamma`` puts the allocation error first and the
effort second. The active set is warm-started from the previous command, so consecutive calls
of a control loop usually finish in one or two iterations.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from .base import Allocator, WeightedObjective
from .casadi_kernels import CholeskyFactor, all_true, any_true, early_exit_loop, first_argmin
from .casadi_problem import (
    OUTPUTS,
    Constants,
    Faulted,
    Tolerances,
    allocation_outputs,
    mx_inputs,
    symbols,
    tolerances,
)
from .kernels import wls_active_set
from .problem import AllocationProblem
from .rules import CASADI, NUMPY, warm_start
from .status import AllocationStatus

__all__ = ["SXActiveSet", "WLSActiveSet"]


class WLSActiveSet(WeightedObjective, Allocator):
    """Weighted least-squares allocation with fault-updated weights (QCAT ``wls_alloc``).

    Parameters
    ----------
    problem
        The allocation problem.
    gamma
        Weight of the allocation error against the effort (1e6 as in QCAT).
    normalize_gamma
        Divide ``gamma`` by the squared smallest singular value of ``Wv B_eff`` (see
        :func:`~allocation.rules.error_weight`), so that the priority of the error does not
        depend on the units of the virtual axes. False solves QCAT's problem literally (the
        one-shot :func:`allocation.allocate` does).
    max_iter
        Active-set iteration cap; on reaching it the last feasible iterate is returned with
        status "solver_failed".
    tol
        See :class:`~allocation.base.Allocator`.
    """

    method: ClassVar[str] = "wls"
    title: ClassVar[str] = "weighted least squares by the primal active set of QCAT wls_alloc"
    exact: ClassVar[bool] = True
    has_casadi_form: ClassVar[bool] = True

    def __init__(self, problem: AllocationProblem, *, gamma: float = 1e6, max_iter: int = 100,
                 normalize_gamma: bool = True, tol: float = 1e-6) -> None:
        self._set_objective(gamma, normalize_gamma, max_iter)
        super().__init__(problem, tol=tol)

    def _configure(self) -> None:
        p = self.problem
        # ||A u - b||^2 with A = [sqrt(gamma) Wv B; Wu], b = [sqrt(gamma) Wv v; Wu u_pref].
        wv_b = p.Wv @ self._B_eff
        gamma = self._error_weight()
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
               u0: np.ndarray | None) -> tuple[np.ndarray, int, AllocationStatus]:
        pinned = lo == hi
        c = self._c_v @ v + self._c_u
        b = np.concatenate([self._sqrt_gamma * (self.problem.Wv @ v), self._b_u])
        if pinned.any():
            free, H, h_fp, a, a_p = self._reduced(pinned)
            if not free.any():
                return lo.copy(), 0, AllocationStatus.OPTIMAL
            # Pinned motors move to the right-hand side.
            c = c[free] - h_fp @ lo[pinned]
            b = b - a_p @ lo[pinned]
            lo_f, hi_f = lo[free], hi[free]
        else:
            free, H, a, lo_f, hi_f = None, self._H, self._A, lo, hi
        start = self._last_u if u0 is None else u0
        if start is None:
            start = 0.5 * (lo_f + hi_f)
        elif free is not None:
            start = start[free]
        # Warm start: the bounds the start sits on form the initial working set.
        start, working = warm_start(start, lo_f, hi_f, NUMPY)
        u_f, _, iterations, converged = wls_active_set(H, c, lo_f, hi_f, start, working,
                                                       self.max_iter, stacked=(a, b))
        if free is None:
            u = u_f
        else:
            u = lo.copy()
            u[free] = u_f
        return u, iterations, (AllocationStatus.OPTIMAL if converged
                               else AllocationStatus.SOLVER_FAILED)

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        return {"gamma": self.gamma, "max_iter": self.max_iter,
                "normalize_gamma": self.normalize_gamma}

    @classmethod
    def code_note(cls, options: Mapping[str, Any]) -> str:
        """How the CasADi form iterates, for generated READMEs."""
        cap = options.get("max_iter", 100)
        return f" (active-set iteration cap {cap}; iterations stop once converged)"

    def _casadi_form(self, *, float32: bool = False, name: str | None = None,
                        early_exit: bool = True) -> ca.Function:
        """The CasADi form: :class:`SXActiveSet` with this allocator's gamma, normalisation
        and iteration cap.

        Parameters
        ----------
        float32, name
            See :meth:`allocation.base.Allocator.casadi_function`.
        early_exit
            Stop iterating once converged: iteration i + 1 sits in the ``else`` branch of a
            CasADi ``Switch`` on "done" after iteration i, so the time grows with the
            iterations taken and is bounded by ``max_iter`` of them. False evaluates all
            ``max_iter`` iterations branch-free (constant time; practical for small caps only).

        Returns
        -------
        casadi.Function
            ``(v, l_c, umin, umax, u_prev) -> (u, v_achieved, iterations, converged)``.

        Notes
        -----
        Single precision resolves the trade-off between error and effort only while
        ``eps gamma_eff`` is small; at gamma = 1e6 (``gamma_eff ~ 3e6`` on the octorotor,
        ``eps gamma_eff ~ 0.2``) an unattainable demand can end on a different active set than
        in double precision, with commands far apart but a cost within ~1e-5 of the optimum (a
        few cases in 1000). Attainable demands are accurate to ~1e-5 of the range.
        """
        name = name or f"alloc_{self.method}"
        stage, call = self._casadi_split(float32=float32, name=name, early_exit=early_exit)
        inputs = [ca.MX.sym(call.name_in(i), call.sparsity_in(i))
                  for i in range(call.n_in() - 1)]
        outputs = call(*inputs, stage(inputs[1]))
        return ca.Function(name, inputs, list(outputs), [call.name_in(i) for i in
                                                         range(call.n_in() - 1)], list(OUTPUTS))

    def _casadi_split(self, *, float32: bool = False, name: str,
                      early_exit: bool = True) -> tuple[ca.Function, ca.Function]:
        """The CasADi form split at the health (:meth:`~allocation.base.Allocator.
        casadi_stages`): ``{name}_health(l_c) -> gamma_eff``, the error weight of
        :func:`~allocation.rules.error_weight` (a Jacobi eigenvalue solve, about 40 % of a
        warm-started call), and ``{name}_solve(v, l_c, umin, umax, u_prev, gamma)``."""
        return (self._casadi_health_stage(float32=float32, name=name),
                self._casadi_solve(float32=float32, name=name, early_exit=early_exit))

    def _casadi_health_stage(self, *, float32: bool = False, name: str) -> ca.Function:
        """``{name}_health(l_c) -> gamma_eff`` of :meth:`_casadi_split`."""
        c = Constants.of(self.problem)
        k, m = c.shape
        x = symbols(k, m)
        f = Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
        # The weight depends on the health alone (a free symbol would fail here).
        return ca.Function(f"{name}_health", [x["l_c"]],
                           [f.error_weight(self.gamma, self.normalize_gamma,
                                           tolerances(float32).eigen)], ["l_c"], ["gamma"])

    def _casadi_solve(self, *, float32: bool = False, name: str,
                      early_exit: bool = True) -> ca.Function:
        """``{name}_solve(v, l_c, umin, umax, u_prev, gamma)`` of :meth:`_casadi_split`
        (for a caller that knows ``gamma_eff`` otherwise, as the lag-aware plan does)."""
        c = Constants.of(self.problem)
        k, m = c.shape
        tol = tolerances(float32)
        active = SXActiveSet(c, tol, self.max_iter, name)
        x = symbols(k, m, ("u_prev",))
        f = Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
        gamma = ca.SX.sym("gamma")
        start, working = warm_start(x["u_prev"], f.lo, f.hi, CASADI)
        pre = ca.Function(f"{name}_start", [*x.values(), gamma],
                          [active.initial(f, start, working), active.parameters(x, f, gamma)])
        post = active.finish_function(x, f, gamma)
        loop = active.loop(early_exit)
        inputs = mx_inputs(x)
        gamma_mx = ca.MX.sym("gamma")
        state0, params = pre(*inputs, gamma_mx)
        outputs = post(*inputs, loop(state0, params), gamma_mx)
        return ca.Function(f"{name}_solve", [*inputs, gamma_mx], list(outputs),
                           [*x, "gamma"], list(OUTPUTS))


@dataclass(frozen=True)
class SXActiveSet:
    """The primal active set of :func:`~allocation.kernels.wls_active_set` in SX.

    The same start and working set, subproblem, ratio test, multiplier test with its
    tolerance, tie-breaking (first index, as numpy's argmin) and final refinement step; the
    subproblems are solved in Woodbury form and the multipliers taken from their exact
    residual, so no normal equations (condition ~1e9 at gamma = 1e6) are formed.

    The state is ``(u[m], w[m], iterations, done, converged, factor)`` with the working set
    ``w`` (-1 lower bound, +1 upper, 0 free; 0 for pinned motors, which are never free) and the
    Cholesky factor of the last iteration's subproblem
    (:class:`~allocation.casadi_kernels.CholeskyFactor`, packed): a converged iteration
    leaves the working set as it found it, so the refinement step solves with the same
    matrix, and takes its factor instead of factoring again (the same numbers). The
    parameters of an iteration are the call's packed health data, ``gamma`` and the multiplier
    tolerance.
    """

    c: Constants
    tol: Tolerances
    max_iter: int
    name: str

    @property
    def n_state(self) -> int:
        """Length of the state."""
        k, m = self.c.shape
        return 2 * m + 3 + CholeskyFactor.size(k)

    def initial(self, f: Faulted, start: ca.SX, working: ca.SX) -> ca.SX:
        """The state for a feasible ``start`` and its working set."""
        done = ca.logic_not(any_true(ca.logic_not(f.fixed)))
        factor = ca.SX.zeros(CholeskyFactor.size(self.c.shape[0]))
        return ca.vertcat(start, ca.if_else(f.fixed, 0, working), 0, done, done, factor)

    def parameters(self, x: dict[str, ca.SX], f: Faulted, gamma: ca.SX) -> ca.SX:
        """Iteration parameters for the inputs ``x``: the call's health-dependent data
        (:meth:`~allocation.casadi_problem.Faulted.packed`, computed once per call rather than
        in every iteration), ``gamma`` and the multiplier tolerance, Python's
        ``tol * max(1, max |c|)`` of the reduced problem (pinned motors moved to the
        right-hand side of ``c = gamma A' Wv v + W u_pref``)."""
        m = self.c.shape[1]
        lo_p = f.fixed * f.lo
        c_red = (gamma * f.apply_t(f.target - f.apply(lo_p))
                 + f.effort(ca.DM(self.c.u_pref) - lo_p))
        scale = ca.SX(1)
        for j in range(m):
            scale = ca.if_else(f.fixed[j], scale, ca.fmax(scale, ca.fabs(c_red[j])))
        return ca.vertcat(f.packed(), gamma, self.tol.multiplier * scale)

    def _template(self) -> Faulted:
        """Faulted data of free symbols: the sparsity the packed parameters follow."""
        k, m = self.c.shape
        x = symbols(k, m)
        return Faulted.build(self.c, x["v"], x["l_c"], x["umin"], x["umax"])

    def iteration(self, guarded: bool = True) -> ca.Function:
        """``state_next = iteration(state, p)``; with ``guarded`` a finished state is returned
        unchanged (the branch-free loop), else the caller does not call it on one (the
        early-exit loop's ``Switch`` on "done")."""
        m = self.c.shape[1]
        c = self.c
        template = self._template()
        n = template.packed_size
        s = ca.SX.sym("state", self.n_state)
        p = ca.SX.sym("p", n + 2)
        f = template.unpacked(p)
        gamma, lam_tol = p[n], p[n + 1]
        u, w, it, done = s[:m], s[m:2 * m], s[2 * m], s[2 * m + 1]
        free = ca.logic_and(ca.logic_not(f.fixed), w == 0)
        u_opt, y, n_y, factor = f.subproblem(u, free, 1 / gamma, False, self.tol.rank)
        step = u_opt - u
        any_out = any_true(free * ca.logic_or(u_opt < f.lo, u_opt > f.hi))
        # No bound crossed: the multipliers at u_opt, from the exact residual of the
        # subproblem, gamma (Wv v - A u_opt) = y + gamma N y (no cancellation).
        error_part = f.apply_t(y + gamma * n_y)
        effort_part = f.effort(ca.DM(c.u_pref) - u_opt)
        g = error_part + effort_part
        lam = w * g
        if self.tol.gradient_scaled:
            size = ca.SX(1)
            for j in range(m):
                size = ca.fmax(size, ca.fabs(error_part[j]) + ca.fabs(effort_part[j]))
            lam_tol = self.tol.multiplier * size
        optimal = all_true(lam >= -lam_tol)
        release = first_argmin(lam, ca.SX.ones(m))
        w_free = ca.if_else(ca.logic_or(optimal, ca.logic_not(release)), w, 0)
        # A bound crossed: step to the first one and add it to the working set.
        down, up = free * (step < 0), free * (step > 0)
        moving = ca.logic_or(down, up)
        safe = ca.if_else(moving, step, 1)
        ratio = (ca.if_else(down, f.lo, f.hi) - u) / safe
        hit = first_argmin(ratio, moving)
        alpha = ca.fmin(ca.fmax(ca.dot(hit, ratio), 0), 1)
        hit_up = ca.dot(hit, step) > 0
        u_hit = ca.if_else(hit, ca.if_else(hit_up, f.hi, f.lo), u + alpha * step)
        w_hit = ca.if_else(hit, 2 * hit_up - 1, w)
        converged = ca.logic_and(ca.logic_not(any_out), optimal)
        it_next = it + 1
        new = ca.vertcat(ca.if_else(any_out, u_hit, u_opt), ca.if_else(any_out, w_hit, w_free),
                         it_next, ca.logic_or(converged, it_next >= self.max_iter), converged,
                         factor.packed())
        return ca.Function(f"{self.name}_iteration", [s, p],
                           [ca.if_else(done, s, new) if guarded else new],
                           ["state", "p"], ["state_next"])

    def finish(self, f: Faulted, state: ca.SX, gamma: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        """``(u, iterations, converged)``: converged with free motors, one refinement step
        (as :func:`~allocation.kernels.wls_active_set`)."""
        k, m = self.c.shape
        u, w, converged = state[:m], state[m:2 * m], state[2 * m + 2]
        free = ca.logic_and(ca.logic_not(f.fixed), w == 0)
        if self.tol.refine:
            factor = CholeskyFactor.unpacked(state[2 * m + 3:], k)
            refined = self._refine(f, u, free, gamma, factor)
            u = ca.if_else(ca.logic_and(converged, any_true(free)), refined, u)
        return u, state[2 * m], converged

    def _refine(self, f: Faulted, u: ca.SX, free: ca.SX, gamma: ca.SX,
                factor: CholeskyFactor) -> ca.SX:
        """One step of iterative refinement of a WLS solution over the free commands.

        ``u + (W_FF + gamma A_F' A_F)^-1 g_F`` with the gradient
        ``g = gamma A' (Wv v - A u) + W (u_pref - u)`` computed from the data (the refinement of
        :func:`~allocation.kernels.wls_active_set`), the inverse in Woodbury form
        ``Hinv - Hinv A' (A Hinv A' + I/gamma)^-1 A Hinv``, ``factor`` that of
        ``A Hinv A' + I/gamma (+ N)`` from the converged iteration.
        """
        h_inv, _, _ = f.free_metric(u, free, False)
        g = (gamma * f.apply_t(f.target - f.apply(u))
             + f.effort(ca.DM(self.c.u_pref) - u))
        h_g = free * f.inv_w2 * g if h_inv is None else ca.mtimes(h_inv, g)
        correction, _, _, _ = f.solve_free(h_inv, free, f.apply(h_g), 1 / gamma,
                                           self.tol.rank, factor)
        return u + h_g - correction

    def finish_function(self, x: dict[str, ca.SX], f: Faulted, gamma: ca.SX) -> ca.Function:
        """``(inputs, final state, gamma) -> (u, v_achieved, iterations, converged)``."""
        final = ca.SX.sym("final", self.n_state)
        u, iterations, converged = self.finish(f, final, gamma)
        return allocation_outputs(f"{self.name}_finish", {**x, "final": final, "gamma": gamma},
                                  u, f, iterations, converged)

    def loop(self, early_exit: bool) -> ca.Function:
        """``state -> state`` after at most ``max_iter`` iterations."""
        iteration = self.iteration(guarded=not early_exit)
        if early_exit:
            return early_exit_loop(iteration, self.max_iter, 2 * self.c.shape[1] + 1,
                                   self.name)
        s = ca.SX.sym("state", self.n_state)
        p = ca.SX.sym("p", iteration.size1_in(1))
        out = s
        for _ in range(self.max_iter):
            out = iteration(out, p)
        return ca.Function(f"{self.name}_loop", [s, p], [out])
