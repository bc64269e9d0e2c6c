"""The fused engine: the whole closed loop of :func:`simulation.simulate` as generated C.

``simulate(..., engine="fused")`` flies a :class:`~simulation.flight_control.FlightControlSystem`
whose parts run inside the generated loop: each says so through its ``fused_form()`` (the
controller: :class:`controllers.base.FusableController`, returning a
:class:`~controllers.base.FusedLaw`; the allocator, if any:
:meth:`allocation.base.Allocator.fused_form`, returning a
:class:`~allocation.base.FusedAllocation`), or raises
:class:`~codegen.loop.NotFusable` with the reason. No class is recognised by its name and no
private attribute is read: a part written outside the package fuses if it implements that
interface.

:func:`codegen.loop.compile_loop` puts the controller step, the allocator and the plant's RK4
step (``Vehicle.step``), each generated exactly as :func:`codegen.compile_function` generates it
for the stepwise engine, into one library with a small C driver that runs the N steps; the
time-only tables of :class:`~simulation.flight.Tabulated` go to the driver as they are
(contiguous numpy arrays, passed by address), and the driver writes the states, commands and
every log straight into the result's arrays. The result is the stepwise engine's with the
compiled allocator and the compiled controller, bit for bit: the same generated functions on the
same inputs, and the per-step bookkeeping of the simulator, the flight-control system and the
allocator base class (bounds and pinning, hold of an invalid demand, statuses, saturation mask;
:class:`~allocation.base.FusedAllocation` states it) done by the driver with the same
floating-point operations. The one exception is the logged ``v_allocated`` (``B_eff u``), which
numpy computes with BLAS and the driver with a plain loop: equal to round-off (1e-16 relative),
and the status test that reads it can differ only for a demand error within round-off of the
tolerance.

What stays in Python: tabulation, the controller's initial state (its ``state`` after reset),
the allocator's data per reported-health segment (its ``segment``, once per distinct reported
health), and the rare allocation the generated code cannot do (a qrqp failure of the QP: the
allocator's ``fallback``), for which the driver hands the step back and resumes after it. Loss
detection (ground, tilt, envelope, non-finite state) runs in the loop and stops it at the first
violation, the one :func:`simulation.loss.first_loss` finds on the stepwise trajectory.

A fault estimator fuses through its ``fused_form()``
(:class:`estimation.base.FusedEstimator`: the RNN bank, the Kalman filter and the sampled
wrapper around either have one): :func:`fdi_function` adds the health combination of
:class:`~simulation.flight_control.FlightControlSystem` (a finite estimate believed, clipped,
combined with the reported health by the minimum), the driver runs it before the law and writes
the health told into the law's state where its :class:`~controllers.base.FusedLaw` says
(``health``) whenever it changes, as ``set_health`` does; a law told the reported health
without an estimator is written the same way at each change. The estimator's state rides in
the driver like the controller's. An estimator beside an allocator does not fuse (the
allocator's data are tabulated per reported-health segment).

An allocator that carries a memory from call to call (the lag-aware allocator: its
lagged-state estimate, last plan and static command) says so in its
:class:`~allocation.base.FusedAllocation` (``memory``, ``advance``, ``restore``): the memory
rides in the driver like the controller's state, ``advance`` runs each period before the
allocation (with "told" at each new reported-health segment, where the stepwise engine calls
``set_health``), the allocation takes it and returns the next, and the allocator is left with
the last one (``restore``). Such a form may judge its status itself (``judges_status``).

A system with a part that is not fusable (a QP solved by OSQP or another Python solver,
yaw-last, sls, mls, dir, l1, the lag-aware allocator with rate rows in its plan, a Python
control law or estimator, an estimator beside an allocator) raises
:class:`~codegen.loop.NotFusable`;
:func:`~simulation.simulate` then flies the stepwise engine and says why in
``metadata["engine_note"]``.
"""

from __future__ import annotations

from collections import OrderedDict
from contextlib import nullcontext
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
from tqdm import tqdm

from allocation.base import FusedAllocation, HealthSegment
from allocation.status import AllocationStatus
from codegen.loop import (
    LoopBuildError,
    LoopCode,
    LoopIO,
    LoopLibrary,
    NotFusable,
    address,
    compile_loop,
)
from controllers.base import FusedLaw
from estimation.base import FusedEstimator

from .flight import Flown, SimulationConfig, Tabulated
from .flight_control import ALLOCATION_SIGNALS, ESTIMATE_SIGNAL, FlightControlSystem
from .loss import GROUND_TOLERANCE, LossCriteria, LossReason

if TYPE_CHECKING:
    from models.vehicle import Vehicle

__all__ = ["FusedFlight", "FusedParts", "LoopReady", "NotFusable", "fdi_function", "fly_fused",
           "fused_parts", "prepare_fused"]

#: Steps per driver call when a progress bar is shown.
_CHUNK = 2000
#: Compiled loops kept in this process (least recently used dropped).
_LIBRARIES: OrderedDict[tuple, tuple[Any, LoopLibrary]] = OrderedDict()
_MAX_LIBRARIES = 32

_LOSS_CODES = {LoopCode.TILT: LossReason.TILT, LoopCode.NON_FINITE: LossReason.NON_FINITE,
               LoopCode.GROUND: LossReason.GROUND, LoopCode.ENVELOPE: LossReason.ENVELOPE}


@dataclass
class FusedParts:
    """The fused forms of a system's parts (:func:`fused_parts`)."""

    controller: Any
    law: FusedLaw
    allocator: Any | None
    allocation: FusedAllocation | None
    notes: tuple[str, ...]
    estimator: Any | None = None
    estimation: FusedEstimator | None = None


#: The fault-diagnosis stage of each estimator form, by the id of its step (kept alive here).
_FDI: OrderedDict[int, tuple[ca.Function, ca.Function]] = OrderedDict()


def fdi_function(estimation: FusedEstimator, m: int) -> ca.Function:
    """The estimator's period and the health combination of
    :class:`~simulation.flight_control.FlightControlSystem` as one function.

    ``fdi(t, y, r, u_prev, reported, q) -> (told, q_next, diagnostics)`` with ``q = [e,
    told_prev]``: the estimate is believed if it is finite (else what was told before is
    kept), clipped to [0, 1] and combined with the reported health by the minimum.
    """
    hit = _FDI.get(id(estimation.step))
    if hit is not None and hit[0] is estimation.step:
        return hit[1]
    step = estimation.step
    ne = step.nnz_in(4)
    t, y, r = ca.SX.sym("t"), ca.SX.sym("y", 12), ca.SX.sym("r", step.nnz_in(2))
    u, reported, q = ca.SX.sym("u_prev", m), ca.SX.sym("reported", m), ca.SX.sym("q", ne + m)
    l_hat, e_next, diag = step(t, y, r, u, q[:ne])
    finite = 1.0
    for value in ca.vertsplit(l_hat):
        finite = finite * (ca.fabs(value) <= np.finfo(float).max)
    believed = ca.if_else(finite, l_hat, q[ne:])
    told = ca.fmin(reported, ca.fmin(ca.fmax(believed, 0.0), 1.0))
    fn = ca.Function(f"fdi_{step.name()}", [t, y, r, u, reported, q],
                     [told, ca.vertcat(e_next, told), diag],
                     ["t", "y", "r", "u_prev", "reported", "q"], ["told", "q_next", "diagnostics"])
    _FDI[id(step)] = (step, fn)
    while len(_FDI) > _MAX_LIBRARIES:
        _FDI.popitem(last=False)
    return fn


def _fused_form(part: Any, what: str, interface: str) -> Any:
    form = getattr(part, "fused_form", None)
    if not callable(form):
        raise NotFusable(f"the {what} ({type(part).__name__}) has no fused form (it does not "
                         f"implement {interface})")
    return form()


def fused_parts(system: Any) -> FusedParts:
    """The fused forms of the parts of ``system``, through their public ``fused_form()``.

    Raises
    ------
    NotFusable
        With the reason, if a part is not fusable.
    """
    if type(system) is not FlightControlSystem:
        # A subclass could add Python logic to the step that the loop would skip.
        raise NotFusable(f"the control system ({type(system).__name__}) is not a "
                         "simulation.flight_control.FlightControlSystem")
    controller, allocator, estimator = system.controller, system.allocator, system.estimator
    law = _fused_form(controller, "controller", "controllers.base.FusableController")
    if not isinstance(law, FusedLaw):
        raise NotFusable(f"the controller's fused form is a {type(law).__name__}, not a "
                         "controllers.base.FusedLaw")
    if callable(getattr(controller, "set_health", None)) and law.health is None:
        raise NotFusable(f"the controller ({type(controller).__name__}) is told the health "
                         "(set_health) but its fused form does not say where it holds it")
    estimation = None
    if estimator is not None:
        if allocator is not None:
            raise NotFusable("the system has a fault estimator and an allocator: the fused "
                             "loop tells an allocator tabulated health only")
        estimation = _fused_form(estimator, "fault estimator",
                                 "estimation.base.FusableEstimator")
        if not isinstance(estimation, FusedEstimator) or not callable(
                getattr(estimator, "fused_state", None)):
            raise NotFusable(f"the estimator's fused form is a {type(estimation).__name__}, "
                             "not an estimation.base.FusedEstimator (with fused_state)")
    allocation = None
    if allocator is not None:
        allocation = _fused_form(allocator, "allocator", "allocation.base.Allocator.fused_form")
        if not isinstance(allocation, FusedAllocation):
            raise NotFusable(f"the allocator's fused form is a {type(allocation).__name__}, "
                             "not an allocation.base.FusedAllocation")
        if (allocation.memory is None) != (allocation.advance is None):
            raise NotFusable("the allocator's fused form gives a memory without its advance "
                             "or an advance without its memory (FusedAllocation: both or "
                             "neither)")
    notes = law.notes + (allocation.notes if allocation is not None else ()) \
        + (estimation.notes if estimation is not None else ())
    return FusedParts(controller=controller, law=law, allocator=allocator,
                      allocation=allocation, notes=tuple(notes), estimator=estimator,
                      estimation=estimation)


def _library(parts: FusedParts, plant: ca.Function) -> tuple[LoopLibrary, float]:
    """The compiled loop of ``parts`` (built once per process and set of functions) and the
    seconds this call spent building it (0.0 when it was built or cached before)."""
    fdi = (fdi_function(parts.estimation, plant.nnz_in(1)) if parts.estimation is not None
           else None)
    health_at = parts.law.health.start if parts.law.health is not None else -1
    allocation = parts.allocation
    functions = (parts.law.step, None if allocation is None else allocation.function,
                 plant, fdi, None if allocation is None else allocation.health_stage,
                 None if allocation is None else allocation.advance)
    judged = allocation is not None and allocation.judges_status
    key = (*(id(fn) for fn in functions), health_at, judged)
    hit = _LIBRARIES.get(key)
    if hit is not None:
        _LIBRARIES.move_to_end(key)
        return hit[1], 0.0
    try:
        lib = compile_loop(parts.law.step, plant, functions[1], fdi=fdi, health_at=health_at,
                           alloc_stage=functions[4], alloc_advance=functions[5], judged=judged)
    except LoopBuildError as exc:
        raise NotFusable(str(exc)) from exc
    # The entry keeps the functions alive, so that their ids stay theirs.
    _LIBRARIES[key] = (functions, lib)
    while len(_LIBRARIES) > _MAX_LIBRARIES:
        _LIBRARIES.popitem(last=False)
    return lib, lib.build_seconds


@dataclass(frozen=True)
class LoopReady:
    """What :func:`prepare_fused` did: the loop is compiled (``fusable``) and how long its
    build took (0.0 from the cache), or why the system cannot fly fused."""

    fusable: bool
    build_seconds: float = 0.0
    reason: str = ""


def prepare_fused(vehicle: Vehicle, system: Any, config: SimulationConfig) -> LoopReady:
    """Compile (or find in the cache) the loop that ``simulate(vehicle, system, config,
    engine="fused")`` will run, without flying.

    The library is kept in this process for the flight of the same ``system``, and in the
    compile cache for any process: a study compiles each design's loop once, before its runs
    (:func:`studies.runner.run_comparison`), so that workers flying the same design do not
    build it side by side.

    Returns
    -------
    LoopReady
        ``fusable=False`` with the :class:`~codegen.loop.NotFusable` reason when the system,
        the configuration or the loop cannot be fused (the flight will then be stepwise).
    """
    if not config.compiled:
        return LoopReady(False, reason="config.compiled is False (CasADi's virtual machine "
                                       "was asked for)")
    try:
        _, seconds = _library(fused_parts(system), vehicle.step(config.substeps))
    except NotFusable as exc:
        return LoopReady(False, reason=str(exc))
    return LoopReady(True, build_seconds=seconds)


@dataclass
class _Segments:
    """The allocator's data per reported-health segment (one segment per change)."""

    segment: np.ndarray  # (n,) int32: segment of each step
    rows: list[np.ndarray]  # the reported health of each segment
    health: np.ndarray
    B: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    working: np.ndarray
    any_failed: np.ndarray


def _segments(allocation: FusedAllocation, run: Tabulated) -> _Segments:
    """The allocator's loop data of each reported health (its ``segment``: validation,
    effective matrix, pinned bounds), once per distinct value; the allocator itself is not
    reconfigured (its Python solve is not used)."""
    changes = np.flatnonzero(run.report_changes)
    segment = (np.cumsum(run.report_changes) - 1).astype(np.int32)
    seen: dict[bytes, HealthSegment] = {}
    data = []
    for j in changes:
        row = run.reported[j]
        key = row.tobytes()
        if key not in seen:
            seen[key] = allocation.segment(row)
        data.append(seen[key])
    health = [d.health for d in data]
    b, lo, hi = [d.effectiveness for d in data], [d.lower for d in data], [d.upper for d in data]
    working, failed = [d.working for d in data], [d.any_failed for d in data]
    return _Segments(segment=np.ascontiguousarray(segment),
                     rows=[run.reported[j] for j in changes],
                     health=np.ascontiguousarray(health, dtype=float),
                     B=np.ascontiguousarray(b, dtype=float),
                     lo=np.ascontiguousarray(lo, dtype=float),
                     hi=np.ascontiguousarray(hi, dtype=float),
                     working=np.ascontiguousarray(working, dtype=np.uint8),
                     any_failed=np.ascontiguousarray(failed, dtype=np.uint8))


def _f64(array: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=float)


class FusedFlight:
    """One flight of the fused loop in three phases, so that a batch can run the C loops of
    several flights at once (:func:`simulation.batch.simulate_batch`):

    - construction (Python, touches the control system: ``start``; the allocator's
      ``segment`` data per reported health) fills the driver's record and the result buffers;
    - :meth:`advance` runs the compiled loop (ctypes releases the GIL, so flights on
      independent records run in parallel threads); only the rare allocator fallback comes
      back to Python, under ``lock``;
    - :meth:`finish` (Python) packs the run into a :class:`~simulation.flight.Flown`.

    ``parts`` (:func:`fused_parts` of ``system``, computed once for the flights of a batch)
    saves asking the parts for their fused forms again.

    Raises
    ------
    NotFusable
        If the system, the configuration or the initial state cannot be flown fused.
    """

    def __init__(self, vehicle: Vehicle, system: Any, config: SimulationConfig,
                 run: Tabulated, loss: LossCriteria, *, parts: FusedParts | None = None
                 ) -> None:
        if run.n == 0:
            raise NotFusable("the run has no control period")
        if not config.compiled:
            raise NotFusable("config.compiled is False (CasADi's virtual machine was asked for)")
        if not np.all(np.isfinite(run.x0)):
            raise NotFusable("the initial state is not finite")
        if parts is None:
            parts = fused_parts(system)
        elif parts.controller is not getattr(system, "controller", None) or \
                parts.allocator is not getattr(system, "allocator", None):
            raise ValueError("parts are not those of this system")
        plant_fn = vehicle.step(config.substeps)
        lib, _ = _library(parts, plant_fn)
        layout = lib.layout
        n, m, nx = run.n, vehicle.n_motors, vehicle.n_states
        if (layout.nx, layout.m, layout.nr) != (nx, m, run.ref[0].size):
            raise NotFusable(f"the loop's sizes ({layout}) do not fit the vehicle and reference")

        t0 = float(run.t[0])
        system.start(n, t0, run.x0[:12] + run.meas_noise[0], run.ref[0], m)
        controller, allocation = parts.controller, parts.allocation
        s0 = (np.asarray(controller.state, dtype=float).reshape(-1) if layout.ns
              else np.zeros(0))
        if s0.shape != (layout.ns,):
            raise NotFusable(f"the controller state has {s0.size} values, its law {layout.ns}")

        keep: list[np.ndarray] = []  # buffers the record points into

        def ptr(array: np.ndarray | None, dtype: type = np.float64) -> int | None:
            if array is None:
                return None
            keep.append(array)
            return address(array, dtype)

        io = LoopIO()
        x = run.x0.copy()
        s = np.ascontiguousarray(s0, dtype=float).copy() if layout.ns else np.zeros(1)
        u_prev = run.x0[12:].copy()
        io.x, io.s, io.u_prev = ptr(x), ptr(s), ptr(u_prev)
        io.t, io.ref = ptr(_f64(run.t)), ptr(_f64(run.ref))
        io.noise = ptr(_f64(run.meas_noise)) if run.noisy else None
        io.health, io.dist, io.theta = ptr(_f64(run.health)), ptr(_f64(run.dist)), \
            ptr(_f64(run.theta))
        io.stuck_mask = ptr(np.ascontiguousarray(run.stuck_mask, dtype=bool).view(np.uint8),
                            np.uint8)
        io.stuck_value = ptr(_f64(run.stuck_value))
        io.act_noise = (ptr(_f64(run.act_noise)) if run.act_noisy and run.act_noise is not None
                        else None)
        io.ctrl_dt, io.plant_dt = parts.law.dt, run.dt
        io.has_ground = int(loss.ground is not None)
        io.ground_level = loss.ground - GROUND_TOLERANCE if loss.ground is not None else 0.0
        io.max_tilt = loss.max_tilt
        io.max_pos = ptr(_f64(loss.max_position_error))
        io.max_att = ptr(_f64(loss.max_attitude_error))

        self.states = np.empty((n, nx))
        self.commands = np.empty((n, m))
        self.applied = np.empty((n, m))
        self.invalid = np.zeros(n, dtype=bool)
        self.diag = np.empty((n, max(layout.nd, 1)))
        io.states, io.commands = ptr(self.states), ptr(self.commands)
        io.applied = ptr(self.applied)
        io.invalid = ptr(self.invalid.view(np.uint8), np.uint8)
        io.diag = ptr(self.diag)

        segments = None
        log: dict[str, np.ndarray] = {}
        self.override_u = np.zeros(m)
        self.fb_v, self.fb_lo, self.fb_hi = np.zeros(max(layout.k, 1)), np.zeros(m), np.zeros(m)
        io.override_k, io.override_u = -1, ptr(self.override_u)
        io.fb_v, io.fb_lo, io.fb_hi = ptr(self.fb_v), ptr(self.fb_lo), ptr(self.fb_hi)
        if allocation is not None:
            segments = _segments(allocation, run)
            io.segment = ptr(segments.segment, np.int32)
            io.seg_health, io.seg_B = ptr(segments.health), ptr(segments.B)
            io.seg_lo, io.seg_hi = ptr(segments.lo), ptr(segments.hi)
            io.seg_working = ptr(segments.working, np.uint8)
            io.seg_any_failed = ptr(segments.any_failed, np.uint8)
            io.umin, io.umax = ptr(_f64(allocation.umin)), ptr(_f64(allocation.umax))
            io.u_pref, io.at_limit = ptr(_f64(allocation.u_pref)), ptr(_f64(allocation.at_limit))
            io.rate_step = (ptr(_f64(allocation.rate_step))
                            if allocation.rate_step is not None else None)
            io.tol, io.exact = float(allocation.tol), int(bool(allocation.exact))
            io.st_optimal = AllocationStatus.OPTIMAL.index
            io.st_saturated = AllocationStatus.SATURATED.index
            io.st_infeasible = AllocationStatus.INFEASIBLE_DEMAND.index
            io.st_failed = AllocationStatus.SOLVER_FAILED.index
            io.st_invalid = AllocationStatus.INVALID_INPUT.index
            k = layout.k
            log = {"v_demand": np.zeros((n, k)), "v_allocated": np.zeros((n, k)),
                   "alloc_status": np.zeros(n, dtype=np.int8),
                   "alloc_iterations": np.zeros(n, dtype=np.int32),
                   "alloc_saturated": np.zeros((n, m), dtype=bool)}
            io.v_demand, io.v_alloc = ptr(log["v_demand"]), ptr(log["v_allocated"])
            io.status = ptr(log["alloc_status"], np.int8)
            io.iterations = ptr(log["alloc_iterations"], np.int32)
            io.saturated = ptr(log["alloc_saturated"].view(np.uint8), np.uint8)
            if allocation.memory is not None:
                # What the allocator carries, as it stands after start() (its reset).
                self._am = np.ascontiguousarray(allocation.memory(), dtype=float).copy()
                if self._am.shape != (layout.na,):
                    raise NotFusable(f"the allocator's memory has {self._am.size} values, its "
                                     f"fused form {layout.na}")
                self._fb_am = np.zeros(layout.na)
                io.am, io.fb_am = ptr(self._am), ptr(self._fb_am)

        self._q = np.zeros(1)
        self.told_log = self.fdi_diag = None
        if layout.health_at >= 0 or parts.estimation is not None:
            io.reported = ptr(_f64(run.reported))
            io.report_change = ptr(np.ascontiguousarray(run.report_changes, dtype=bool)
                                   .view(np.uint8), np.uint8)
        if parts.estimation is not None:
            # The estimator's state after start() (its reset), then the health last told.
            e0 = np.asarray(parts.estimator.fused_state(), dtype=float).reshape(-1)
            if e0.size + m != layout.nq:
                raise NotFusable(f"the estimator state has {e0.size} values, its fused form "
                                 f"{layout.nq - m}")
            self._q = np.concatenate([e0, np.ones(m)])
            io.q, io.told = ptr(self._q), ptr(np.ones(m))
            self.told_log = np.empty((n, m))
            self.fdi_diag = np.empty((n, max(layout.nqd, 1)))
            io.told_log, io.fdi_diag = ptr(self.told_log), ptr(self.fdi_diag)

        self._keep = keep
        self._io, self._lib, self._parts, self._plant_fn = io, lib, parts, plant_fn
        self._run, self._segments, self._log = run, segments, log
        self._s, self._u_prev = s, u_prev
        self._code = LoopCode.RANGE_DONE
        self.fallbacks = 0

    @property
    def n(self) -> int:
        """Control periods of the flight."""
        return self._run.n

    @property
    def reentrant(self) -> bool:
        """Whether this flight's compiled loop may run beside others in threads."""
        return self._lib.reentrant

    def advance(self, *, chunk: int | None = None, progress: Any = None,
                lock: Any = None) -> None:
        """Run the compiled loop to the end of the flight or its loss.

        Parameters
        ----------
        chunk
            Steps per driver call (None: all at once).
        progress
            A tqdm bar updated with the steps done, or None.
        lock
            Held while the allocator's Python fallback runs (the allocator is shared by the
            flights of a batch); None: no lock.

        Raises
        ------
        RuntimeError
            If a generated function fails to evaluate or the driver returns an unknown code.
        """
        io, lib, n = self._io, self._lib, self._run.n
        layout = lib.layout
        allocation, segments = self._parts.allocation, self._segments
        chunk = n if chunk is None else chunk
        done = 0
        k0, code = 0, LoopCode.RANGE_DONE
        while k0 < n:
            io.k0, io.k1 = k0, min(n, k0 + chunk)
            code = lib.run(io)
            io.override_k = -1
            if progress is not None:
                progress.update(io.end - done)
                done = io.end
            if code == LoopCode.RANGE_DONE:
                k0 = io.end
                continue
            if code == LoopCode.FALLBACK:
                # The allocator's own fallback for a failed solve, at the segment's health.
                step = int(io.stop_k)
                with lock if lock is not None else nullcontext():
                    allocation.resume(segments.rows[segments.segment[step]],
                                      self._u_prev.copy())
                    self.override_u[:] = allocation.fallback(
                        self.fb_v[:layout.k].copy(), self.fb_lo.copy(), self.fb_hi.copy(),
                        self._u_prev.copy())
                io.override_k, io.override_iter = step, io.fb_iter
                self.fallbacks += 1
                k0 = step
                continue
            if code == LoopCode.EVAL_ERROR:
                what = {1: self._parts.law.step.name(), 3: self._plant_fn.name(),
                        4: "the fault estimator",
                        5: "the allocator's memory advance"}.get(io.fb_iter, "?")
                raise RuntimeError(f"evaluation of {what} failed at step {io.stop_k}")
            if code not in _LOSS_CODES:
                raise RuntimeError(f"the fused loop stopped with code {code}")
            break
        self._code = code

    def finish(self, *, leave_state: bool = True) -> Flown:
        """The flight as the simulator's :class:`~simulation.flight.Flown`.

        ``leave_state``: leave the allocator and the controller as the stepwise engine leaves
        them (the last health told, the last command, the controller's last state).
        """
        io, run, code = self._io, self._run, self._code
        parts, segments = self._parts, self._segments
        controller, allocation = parts.controller, parts.allocation
        end = int(io.end)
        completed, lost_at, reason = True, None, None
        if code in _LOSS_CODES:
            completed, reason = False, _LOSS_CODES[code]
            stop = int(io.stop_k)
            if code in (LoopCode.TILT, LoopCode.NON_FINITE):
                lost_at = float(run.t[stop] + run.dt)
            else:
                lost_at = float(run.t[stop])

        if leave_state:
            if allocation is not None and end > 0:
                allocation.resume(segments.rows[segments.segment[end - 1]],
                                  self.commands[end - 1].copy())
                if allocation.restore is not None:
                    allocation.restore(self._am.copy())
            if self._lib.layout.ns:
                controller.load_state(self._s.copy())
            if parts.estimation is not None:
                parts.estimator.load_fused_state(self._q[:self._lib.layout.nq
                                                         - self.commands.shape[1]].copy())

        signals = {key: value[:end] for key, value in self._log.items()}
        owned = frozenset(ALLOCATION_SIGNALS if allocation is not None else ())
        if parts.estimation is not None:
            signals[ESTIMATE_SIGNAL] = self.told_log[:end]
            for key, columns in parts.estimation.diagnostics.items():
                signals[key] = np.ascontiguousarray(self.fdi_diag[:end, columns])
            owned = owned | {ESTIMATE_SIGNAL}
        for key, sl in parts.law.diagnostics.items():
            if key not in owned:
                signals[key] = np.ascontiguousarray(self.diag[:end, sl])
        notes: dict[str, Any] = {"engine_library": str(self._lib.library_path)}
        text = list(parts.notes)
        if self.fallbacks:
            text.append(f"{self.fallbacks} allocation(s) fell back to the allocator's Python "
                        "fallback (the generated solver failed)")
        if text:
            notes["engine_note"] = "; ".join(text)
        return Flown(states=self.states, commands=self.commands, applied=self.applied,
                     invalid=self.invalid, end=end, completed=completed, lost_at=lost_at,
                     reason=reason, signals=signals, notes=notes)


def fly_fused(vehicle: Vehicle, system: Any, config: SimulationConfig, run: Tabulated,
              loss: LossCriteria) -> Flown:
    """Fly ``run`` with the fused loop (the fused engine of :func:`~simulation.simulate`).

    Raises
    ------
    NotFusable
        If the system, the configuration or the initial state cannot be flown fused.
    """
    flight = FusedFlight(vehicle, system, config, run, loss)
    bar = tqdm(total=flight.n, disable=not config.progress, desc="simulate (fused)",
               unit="step", mininterval=0.5)
    try:
        flight.advance(chunk=_CHUNK if config.progress else None,
                       progress=bar if config.progress else None)
    finally:
        bar.close()
    return flight.finish()
