"""What every allocator shares: health updates, input guarding, bounds, result assembly.

A concrete allocator implements ``Allocator._solve`` for a finite demand and the bounds of
this call; everything a control loop relies on (never an exception for a bad demand, a finite
command within the limits, the status) is enforced here once.

Two interfaces meet the simulator (:mod:`simulation`): :class:`AllocatorLike`, what the stepwise
engine calls, and :meth:`Allocator.fused_form`, what an allocator with a CasADi form hands to
the fused engine's generated loop (:class:`FusedAllocation`: the function, the bounds, the
tolerance, and per told health a :class:`HealthSegment`).
"""

from __future__ import annotations

import contextlib
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import casadi as ca
import numpy as np

from codegen.loop import NotFusable
from models.validation import require_positive

from .casadi_problem import guard_non_finite
from .kernels import cascading_inverse
from .problem import AllocationProblem, validate_health
from .result import AllocationResult
from .rules import NUMPY, error_weight, pinned_bounds, starting_point, working_motors
from .status import AllocationStatus

#: A demand entry beyond this magnitude is far beyond any command's reach (``B`` and the
#: limits are at most 1e6 in magnitude: :data:`allocation.problem.B_RANGE`, ``LIMIT_RANGE``).
HUGE_DEMAND = 1e15

__all__ = [
    "HUGE_DEMAND",
    "PROGRAMMING_ERRORS",
    "Allocator",
    "AllocatorLike",
    "FusedAllocation",
    "HealthSegment",
    "WeightedObjective",
    "all_finite",
    "iteration_cap",
]

#: Exceptions that mean a bug in a method, not a hard problem: :meth:`Allocator.allocate` lets
#: them propagate out of ``_solve`` instead of turning them into "solver_failed".
PROGRAMMING_ERRORS: tuple[type[Exception], ...] = (TypeError, AttributeError, IndexError,
                                                   NameError)


class AllocatorLike(Protocol):
    """What the simulator's stepwise engine calls (:class:`Allocator` is the usual one)."""

    def allocate(self, v_d: np.ndarray, u_prev: np.ndarray | None = None) -> Any:
        """An object with ``u``, ``v``, ``status``, ``iterations`` and ``saturated``."""
        ...

    def set_health(self, l_c: np.ndarray) -> None:
        """Use fault-updated weights for health ``l_c``."""
        ...

    # Optional: reset(), called at the start of each flight to forget what the method
    # carries from call to call (Allocator.reset).


@dataclass(frozen=True)
class HealthSegment:
    """What an allocator computed for one told health: the loop's data until the next change.

    Attributes
    ----------
    health
        (m,) the health as the allocator checked it.
    effectiveness
        (k, m) ``B diag(l_c)``, for the achieved virtual control and the status.
    lower, upper
        (m,) the limits with each failed motor pinned at its preferred command (the bounds of
        a call without a rate limit).
    working
        (m,) True for the motors that count as working (the saturation mask ignores the
        others).
    """

    health: np.ndarray
    effectiveness: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    working: np.ndarray

    @property
    def any_failed(self) -> bool:
        """Whether a motor counts as failed."""
        return not bool(np.all(self.working))


@dataclass(frozen=True)
class FusedAllocation:
    """What an allocator hands to the fused engine's generated loop (:mod:`simulation.fused`).

    Per control period the loop does what :meth:`Allocator.allocate` does. A non-finite demand
    holds ``u_prev`` clipped to ``[umin, umax]`` ("invalid_input"). Otherwise the bounds are the
    segment's ``lower``/``upper``, or, with ``rate_step``, ``u_prev +- rate_step`` clipped to the
    limits with failed motors pinned at ``u_pref``; ``function`` is called with the demand, the
    segment's health, the bounds (and ``u_prev`` clipped to them if it takes a fifth input); a
    solve that returns an error or a non-finite result is handed to ``fallback``. The command is
    clipped to the bounds, the status is "optimal" if ``converged`` else "solver_failed", and an
    "optimal" one that misses the demand by more than ``tol * max(1, max |v|)`` becomes
    "infeasible_demand" (``exact``) or "saturated". A working motor within ``at_limit`` of a
    bound counts as saturated.

    Attributes
    ----------
    function
        ``alloc(v[k], l_c[m], umin[m], umax[m][, u_prev[m]][, p]) -> (u[m], v_achieved[k],
        iterations, converged)``, the allocator's CasADi form (double precision). The loop's
        library is cached by this object's identity: hand out the same function each time.
    health_stage
        ``stage(l_c[m]) -> p`` or None: what the form computes from the health alone (WLS:
        the normalised gamma), run by the loop once per reported-health segment; ``p`` is then
        ``function``'s last input (see :meth:`Allocator.casadi_stages`).
    umin, umax, u_pref
        (m,) command limits and preferred command.
    at_limit
        (m,) distance to a bound within which a command counts as saturated.
    rate_step
        (m,) largest command change per control period, or None.
    tol
        Tolerance of the demand (see above).
    exact
        Whether an unmet demand proves it unattainable.
    segment
        ``segment(l_c) -> HealthSegment``: the loop's data of a health, checked as
        ``set_health`` checks it (called once per distinct reported health before the loop
        runs; it need not reconfigure the allocator, whose Python solve the loop does not use).
    fallback
        ``fallback(v, lower, upper, u_prev) -> u`` when the generated solve fails, called after
        ``resume(l_c, u_prev)`` of that step's health.
    resume
        ``resume(l_c, u_last)``: leave the allocator as the stepwise engine would (its last
        health and command).
    notes
        What the fused run changes against the stepwise run of this allocator.
    memory
        ``memory() -> (n_a,)``: the state the method carries from call to call (the lag-aware
        allocator's lagged-state estimate and plan) as it stands now, asked at the start of
        each run (after the control system's ``start``), or None for a method without one.
        With it, ``function`` takes the memory as its last input and
        returns the next as a fifth output, ``memory_next``, and ``advance`` runs every
        period before the allocation (an invalid demand too, as ``allocate`` does).
    advance
        ``advance(memory, u_prev, told) -> memory_next``: what a period does to the memory
        before the solve (``u_prev`` the command applied over the period that ended, ``told``
        1 where the health was told at this period, as ``set_health`` does), or None.
    restore
        ``restore(memory)``: leave the Python method's carried state as the loop left it
        (called after ``resume`` at the end of a run), or None.
    judges_status
        The form judges the status itself (``allocate`` does not test the demand error): its
        ``converged`` output is 1 for "optimal", 2 for "saturated", anything else hands the
        call to ``fallback`` ("solver_failed").
    """

    function: ca.Function
    umin: np.ndarray
    umax: np.ndarray
    u_pref: np.ndarray
    at_limit: np.ndarray
    rate_step: np.ndarray | None
    tol: float
    exact: bool
    segment: Callable[[np.ndarray], HealthSegment]
    fallback: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None], np.ndarray]
    resume: Callable[[np.ndarray, np.ndarray], None]
    notes: tuple[str, ...] = ()
    health_stage: ca.Function | None = None
    memory: Callable[[], np.ndarray] | None = None
    advance: ca.Function | None = None
    restore: Callable[[np.ndarray], None] | None = None
    judges_status: bool = False


def iteration_cap(name: str, value: int) -> int:
    """``value`` as an iteration cap, an int >= 1 (ValueError naming ``name`` otherwise)."""
    if value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")
    return int(value)


class WeightedObjective:
    """The options of the methods that solve the WLS objective (wls, ip, fxp): the error weight
    ``gamma`` (> 0), whether it is normalised (:func:`allocation.rules.error_weight`) and the
    iteration cap, checked once here."""

    gamma: float
    normalize_gamma: bool
    max_iter: int
    # Provided by the Allocator this is mixed into.
    problem: AllocationProblem
    _B_eff: np.ndarray
    _Wu_eff: np.ndarray
    _healthy: np.ndarray

    def _set_objective(self, gamma: float, normalize_gamma: bool, max_iter: int) -> None:
        require_positive("gamma", gamma)
        self.gamma = float(gamma)
        self.normalize_gamma = bool(normalize_gamma)
        self.max_iter = iteration_cap("max_iter", max_iter)

    def _error_weight(self) -> float:
        """The error weight for the current health (:func:`allocation.rules.error_weight`)."""
        wv_b = self.problem.Wv @ self._B_eff
        return error_weight(self.gamma, wv_b, self._healthy, self.normalize_gamma)

    def _effort_hessian(self) -> np.ndarray:
        """``W = Wu_eff' Wu_eff`` for the current health."""
        return self._Wu_eff.T @ self._Wu_eff


class Allocator(ABC):
    """Base of the allocators.

    Parameters
    ----------
    problem
        The allocation problem; its health is the initial health.
    tol
        The demand counts as met when ``max |v_d - v| <= tol * max(1, max |v_d|)``.
    """

    #: Short name used in tables, labels and by :func:`allocation.allocate` (the registry,
    #: :mod:`allocation.registry`, lists the classes under these names).
    method: ClassVar[str] = ""
    #: One line on the method, for tables and generated READMEs.
    title: ClassVar[str] = ""
    #: True if the method finds the optimum of its problem, so that an unmet demand proves the
    #: demand unattainable ("infeasible_demand"); False for heuristics ("saturated").
    exact: ClassVar[bool] = False
    #: True if the method has a CasADi form
    #: (:meth:`~allocation.base.Allocator.casadi_function`), hence generated C.
    has_casadi_form: ClassVar[bool] = False
    #: The constructor option a label variant sets (``qp-osqp``: ``solver="osqp"``), if any.
    variant_option: ClassVar[str | None] = None
    #: True if the method carries a state from call to call that :meth:`allocate` advances
    #: (the lag-aware allocator's estimate): a wrapper that calls only its solve cannot use it.
    stateful: ClassVar[bool] = False

    def __init__(self, problem: AllocationProblem, *, tol: float = 1e-6) -> None:
        require_positive("tol", tol)
        self.problem = problem
        self.tol = float(tol)
        self._ones_m = np.ones(problem.m)
        self._last_u: np.ndarray | None = None
        self._fused_function: tuple[ca.Function | None, ca.Function] | None = None
        self.set_health(problem.health)

    @property
    def health(self) -> np.ndarray:
        """The health the allocator currently assumes."""
        return self._health.copy()

    @property
    def effective_B(self) -> np.ndarray:
        """``B diag(l_c)`` for the current health."""
        return self._B_eff

    def set_health(self, l_c: np.ndarray) -> None:
        """Apply fault-updated weights (6-12), (6-13) and effectiveness for health ``l_c``.

        Raises
        ------
        ValueError
            If ``l_c`` has the wrong size or a value outside [0, 1] (estimators clip first).
        """
        p = self.problem
        told = self._told(l_c)
        self._health, self._B_eff = told.health, told.effectiveness
        self._healthy = told.working
        self._failed = ~told.working
        self._Wu_eff = p.effective_Wu(self._health)
        self._at_limit = 1e-9 * np.maximum(1.0, p.umax - p.umin)
        self._any_failed = told.any_failed
        self._static_bounds = (told.lower, told.upper)
        self._static_near = (self._static_bounds[0] + self._at_limit,
                             self._static_bounds[1] - self._at_limit)
        self._static_fixed = self._static_bounds[0] == self._static_bounds[1]
        self._configure()

    def _told(self, l_c: np.ndarray) -> HealthSegment:
        """What a health means before any method's own work: checked, ``B diag(l_c)``, the
        working motors and the limits with the failed ones pinned (the one place of these
        rules for :meth:`set_health` and the fused loop's segments)."""
        p = self.problem
        health = validate_health(l_c, p.m)
        working, failed = working_motors(health, NUMPY)
        lo, hi = p.umin, p.umax
        if not working.all():
            lo, hi = pinned_bounds(working, failed, lo, hi, p.u_pref, NUMPY)
        return HealthSegment(health=health, effectiveness=p.effective_B(health), lower=lo,
                             upper=hi, working=working)

    def reset(self) -> None:
        """Forget what the method carries from call to call (a new run): the last command
        (the hold of an invalid demand without ``u_prev``), and a method's own state (the
        lag-aware allocator's estimate and plan). The flight-control system calls it at the
        start of each flight, so that flights with one allocator are independent."""
        self._last_u = None

    def _configure(self) -> None:  # noqa: B027 - optional hook
        """Precompute what depends on health only (called by :meth:`set_health`)."""

    @abstractmethod
    def _solve(
        self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray, u0: np.ndarray | None
    ) -> tuple[np.ndarray, int, AllocationStatus]:
        """Commands for a finite demand ``v`` within ``[lo, hi]``.

        Failed motors arrive pinned (``lo == hi``). ``u0`` is a feasible starting point (the
        previous command clipped to the bounds) or None. Returns ``(u, iterations, status)``;
        the status is "optimal" unless the method knows better, and the base class turns an
        unmet demand into "saturated" or "infeasible_demand".
        """

    def _pin_failed(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds with each failed motor pinned at its preferred command."""
        if not self._any_failed:
            return lo, hi
        return pinned_bounds(self._healthy, self._failed, lo, hi, self.problem.u_pref, NUMPY)

    def _pinned_bounds(self, u_prev: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if self.problem.rate_limit is None or u_prev is None:
            return self._static_bounds
        return self._pin_failed(*self.problem.bounds(u_prev))

    def allocate(self, v_d: np.ndarray, u_prev: np.ndarray | None = None) -> AllocationResult:
        """Distribute the demanded virtual control ``v_d`` over the motors.

        Never raises for a bad value: a non-finite ``v_d`` gives status "invalid_input" and the
        safe hold command (``u_prev``, else this allocator's last output, else the midpoint of
        the limits or ``u_pref``); a non-finite ``u_prev`` is not used.

        Raises
        ------
        ValueError
            If ``v_d`` or ``u_prev`` has the wrong shape or is complex (a programming error,
            not a flight-time value: an imaginary part would be dropped silently). Column
            vectors, ``(k, 1)`` as ``numpy.array(casadi.DM)`` gives, are accepted.
        TypeError, AttributeError, IndexError, NameError
            From a bug in the method's ``_solve`` (:data:`PROGRAMMING_ERRORS`), which is not a
            solver failure and so is not hidden behind the fallback.
        """
        start = time.perf_counter()
        p = self.problem
        v = _real("v_d", v_d)
        if v.shape != (p.k,):
            v = _vector_of("v_d", v, p.k)
        if u_prev is None:
            prev = None
        else:
            prev = _real("u_prev", u_prev)
            if prev.shape != (p.m,):
                prev = _vector_of("u_prev", prev, p.m)
            prev = _usable(prev, self._ones_m)
        values = v.tolist()
        if not all_finite(values):
            hold = p.safe_command(prev if prev is not None else self._last_u)
            return self._result(hold, None, 0, AllocationStatus.INVALID_INPUT, start,
                                *p.bounds(prev))
        lo, hi = self._pinned_bounds(prev)
        u0 = None if prev is None else np.minimum(np.maximum(prev, lo), hi)
        # Inside a control loop a failing solver must not escape: it becomes a flagged
        # fallback command. A bug in the method (PROGRAMMING_ERRORS) is not a failing solver.
        # A demand far beyond any command's reach is solved as given; its squares may
        # overflow on the way (numpy's warnings silenced), and a result that does is replaced
        # by the flagged fallback.
        huge = max(values) > HUGE_DEMAND or min(values) < -HUGE_DEMAND
        with np.errstate(over="ignore", invalid="ignore") if huge else contextlib.nullcontext():
            try:
                u, iterations, status = self._solve(v, lo, hi, u0)
            except PROGRAMMING_ERRORS:
                raise
            except Exception:
                u, iterations, status = None, 0, AllocationStatus.SOLVER_FAILED
            if u is None or u.shape != (p.m,) or not all_finite(u.tolist()):
                u, status = self._fallback(v, lo, hi, prev), AllocationStatus.SOLVER_FAILED
        u = np.minimum(np.maximum(u, lo), hi)
        return self._result(u, v, iterations, status, start, lo, hi)

    def _fallback(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  prev: np.ndarray | None) -> np.ndarray:
        """Command used when the solver fails: the redistributed pseudo-inverse, or the safe
        hold command if that fails too."""
        p = self.problem
        try:
            fixed = lo == hi
            u, _ = cascading_inverse(self._B_eff, v, lo, hi, p.Wv, self._Wu_eff, p.u_pref,
                                     fixed=fixed,
                                     start=starting_point(lo, p.u_pref, NUMPY, fixed=fixed))
        except Exception:
            u = None
        if u is None or not all_finite(u.tolist()):
            u = self.problem.safe_command(prev if prev is not None else self._last_u)
        return u

    def _result(self, u: np.ndarray, v_d: np.ndarray | None, iterations: int,
                status: AllocationStatus, start: float, lo: np.ndarray,
                hi: np.ndarray) -> AllocationResult:
        v = self._B_eff @ u
        if v_d is None:
            error = np.zeros_like(v)
        else:
            error = v_d - v
            worst = abs(error).max()
            # The second reduction is needed only when the error exceeds the absolute floor.
            if (status == AllocationStatus.OPTIMAL and worst > self.tol
                    and worst > self.tol * abs(v_d).max()):
                status = (AllocationStatus.INFEASIBLE_DEMAND if self.exact
                          else AllocationStatus.SATURATED)
        if lo is self._static_bounds[0]:
            saturated = (u <= self._static_near[0]) | (u >= self._static_near[1])
        else:
            saturated = (u <= lo + self._at_limit) | (u >= hi - self._at_limit)
        if self._any_failed:
            saturated &= self._healthy
        self._last_u = u
        return AllocationResult(u=u, v=v, v_error=error, saturated=saturated,
                                iterations=int(iterations), status=status,
                                solve_time_s=time.perf_counter() - start)

    @classmethod
    def code_note(cls, options: Mapping[str, Any]) -> str:
        """How the CasADi form iterates, for generated READMEs (``""`` when it does not)."""
        return ""

    def settings(self) -> dict[str, Any]:
        """The method's options (constructor arguments beyond problem and tol), JSON-able."""
        return {}

    def describe(self) -> dict[str, Any]:
        """JSON-able description for run metadata."""
        return {"method": self.method, "class": type(self).__name__,
                "health": self._health.tolist(), "tol": self.tol, **self.settings()}

    def casadi_function(self, *, float32: bool = False, name: str | None = None,
                        **form_options: Any) -> ca.Function:
        """The method as a CasADi function for code generation, with this allocator's options.

        ``alloc(v[k], l_c[m], umin[m], umax[m]) -> (u[m], v_achieved[k], iterations,
        converged)`` (WLS has a fifth input ``u_prev[m]``): health and limits are inputs, the
        problem's ``B``, ``Wv``, ``Wu`` and ``u_pref`` constants (see
        :mod:`allocation.casadi_problem`). A non-finite input gives the hold command of
        :func:`~allocation.casadi_problem.guard_non_finite` (finite, within the finite
        limits), ``iterations = -1`` and ``converged = 0``, never NaN.

        Parameters
        ----------
        float32
            Tolerances for single-precision generated code.
        name
            Function (and C symbol) name, default ``alloc_<method>``.
        **form_options
            Options of the method's form (e.g. ``early_exit``), see its ``_casadi_form``.

        Raises
        ------
        NotImplementedError
            For a method without a CasADi form (``has_casadi_form`` False).
        """
        if not self.has_casadi_form:
            raise NotImplementedError(f"allocation method {self.method!r} has no CasADi form")
        name = name or f"alloc_{self.method}"
        core = self._casadi_form(float32=float32, name=f"{name}_core", **form_options)
        return guard_non_finite(core, self.problem, name)

    def fused_form(self) -> FusedAllocation:
        """This allocator for the fused loop: its CasADi form (built once) and its data.

        The generated form equals the Python method to round-off, not bit for bit (a note
        says so); :class:`~allocation.compiled_allocator.CompiledAllocator` is the same
        function both ways.

        Raises
        ------
        codegen.loop.NotFusable
            For a method without a CasADi form, one set to solve with an external solver,
            or whose form cannot be built for these options.
        """
        method = self.method or type(self).__name__
        if not self.has_casadi_form:
            raise NotFusable(f"allocator {method} ({type(self).__name__}) is not a CasADi "
                             "function (it has no CasADi form)")
        solver = self.settings().get("solver")
        if solver is not None:
            raise NotFusable(f"allocator {method} solves with {solver}, which is not a CasADi "
                             f"function (compiled-{method} is)")
        if self._fused_function is None:
            try:
                # A form split at the health runs its health stage once per segment.
                self._fused_function = self.casadi_stages() or (None, self.casadi_function())
            except (NotImplementedError, ValueError) as exc:
                raise NotFusable(f"allocator {method} has no usable CasADi form: {exc}") from exc
        stage, fn = self._fused_function
        note = (f"allocator {method} ran as its generated CasADi form, i.e. as compiled-{method} "
                f"(equal to the Python {method} to round-off, not bit for bit)")
        return self._fused_allocation(fn, (note,), stage)

    def casadi_stages(self, *, float32: bool = False, name: str | None = None,
                      **form_options: Any) -> tuple[ca.Function, ca.Function] | None:
        """The CasADi form split at the health, for callers that see the health change
        rarely (the fused loop runs the stage once per reported-health segment), or None for
        a method whose form does not split (the default).

        Returns
        -------
        tuple of casadi.Function or None
            ``(stage, call)``: ``stage(l_c[m]) -> p`` computes what depends on the health
            only (WLS: the normalised gamma, a Jacobi eigenvalue solve) and
            ``call(v, l_c, umin, umax[, u_prev], p)`` the rest, guarded as
            :meth:`casadi_function` is; on finite inputs
            ``call(v, l_c, umin, umax[, u_prev], stage(l_c))`` equals
            :meth:`casadi_function`, bit for bit (the same two generated functions).
        """
        if not self.has_casadi_form:
            raise NotImplementedError(f"allocation method {self.method!r} has no CasADi form")
        name = name or f"alloc_{self.method}"
        split = self._casadi_split(float32=float32, name=name, **form_options)
        if split is None:
            return None
        stage, core = split
        return stage, guard_non_finite(core, self.problem, f"{name}_call")

    def _casadi_split(self, *, float32: bool = False, name: str,
                      **form_options: Any) -> tuple[ca.Function, ca.Function] | None:
        """``(stage, core)`` of :meth:`casadi_stages` before the guard, or None."""
        return None

    def _fused_allocation(self, fn: ca.Function, notes: tuple[str, ...],
                          stage: ca.Function | None = None, **carried: Any) -> FusedAllocation:
        """The :class:`FusedAllocation` of ``fn`` with this allocator's data and callbacks
        (``carried``: its ``memory``, ``advance``, ``restore`` and ``judges_status``)."""
        p = self.problem
        return FusedAllocation(
            function=fn, umin=np.array(p.umin, dtype=float), umax=np.array(p.umax, dtype=float),
            u_pref=np.array(p.u_pref, dtype=float),
            at_limit=np.array(self._at_limit, dtype=float),
            rate_step=None if p.rate_limit is None else np.asarray(p.rate_limit * p.dt,
                                                                   dtype=float),
            tol=self.tol, exact=bool(self.exact), segment=self._health_segment,
            fallback=self._fallback, resume=self._resume, notes=notes, health_stage=stage,
            **carried)

    def _health_segment(self, l_c: np.ndarray) -> HealthSegment:
        # The method's own per-health work (_configure: factorisations, caches) serves its
        # Python solve only; the loop needs the data, and a ramp fault tells thousands of
        # healths (20 s of the demo went to configuring fused allocators for nothing).
        # _told's health, matrix and mask are fresh arrays; its limits may be the problem's.
        told = self._told(l_c)
        return HealthSegment(health=told.health, effectiveness=told.effectiveness,
                             lower=told.lower.copy(), upper=told.upper.copy(),
                             working=told.working)

    def _resume(self, l_c: np.ndarray, u_last: np.ndarray) -> None:
        self.set_health(l_c)
        self._last_u = np.array(u_last, dtype=float)

    def _casadi_form(self, *, float32: bool = False, name: str | None = None) -> ca.Function:
        """The method's CasADi form for finite inputs (methods with ``has_casadi_form``)."""
        raise NotImplementedError(f"allocation method {self.method!r} has no CasADi form")


def _real(name: str, value: Any) -> np.ndarray:
    """``value`` as a float array; ValueError for complex input (numpy would drop the
    imaginary part with only a warning)."""
    array = np.asarray(value)
    if array.dtype.kind == "c":
        raise ValueError(f"{name} must be real, got complex values")
    return array if array.dtype == np.float64 else array.astype(float)


def _vector_of(name: str, value: np.ndarray, n: int) -> np.ndarray:
    """``value`` as an ``(n,)`` vector if it is one as a row or column; ValueError otherwise."""
    if value.shape in ((n, 1), (1, n)):
        return value.reshape(n)
    raise ValueError(f"{name} must have {n} entries, shape ({n},) or ({n}, 1); got shape "
                     f"{value.shape}")


def all_finite(values: list[float]) -> bool:
    """Whether every value is finite: their sum first (a NaN or inf anywhere makes it
    non-finite, and Python floats neither warn nor raise on the way), each value only when
    the sum overflowed."""
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def _usable(u_prev: np.ndarray, ones: np.ndarray) -> np.ndarray | None:
    """``u_prev`` as a finite array shaped like ``ones``, or None if it is unusable."""
    u = np.asarray(u_prev, dtype=float)
    if u.shape != ones.shape or not all_finite(u.tolist()):
        return None
    return u
