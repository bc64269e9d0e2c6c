"""The fused engine: the whole closed loop of :func:`models.simulator.simulate` as generated C.

``simulate(..., engine="fused")`` flies a :class:`~models.flight_control.FlightControlSystem`
whose controller is a CasADi control law (``controllers.base.CasadiController``, or an
``OpenLoop`` hold) and whose allocator, if any, is generated C
(``allocation.compiled_allocator.CompiledAllocator``) or has a CasADi form
(``casadi_function()``). :func:`codegen.loop.compile_loop` puts the controller step, the
allocator and the plant's RK4 step (``Vehicle.step``), each generated exactly as
:func:`codegen.compile_function` generates it for the stepwise engine, into one library with a
small C driver that runs the N steps; the time-only tables of
:class:`~models.simulator.Tabulated` go to the driver as they are (contiguous numpy arrays,
passed by address), and the driver writes the states, commands and every log straight into the
result's arrays. The result is the stepwise engine's with the compiled allocator and the
compiled controller, bit for bit: the same generated functions on the same inputs, and the
per-step bookkeeping of the simulator, the flight-control system and the allocator base class
(bounds and pinning, hold of an invalid demand, statuses, saturation mask) done by the driver
with the same floating-point operations. The one exception is the logged ``v_allocated``
(``B_eff u``), which numpy computes with BLAS and the driver with a plain loop: equal to
round-off (1e-16 relative), and the status test that reads it can differ only for a demand
error within round-off of the tolerance.

What stays in Python: tabulation, the controller's initial state (``initial_state`` of the
law), the allocator's data per reported-health segment (its own ``set_health``, once per
distinct reported health), and the rare allocation the generated code cannot do (a qrqp
failure of the QP: the allocator base class's redistributed pseudo-inverse fallback), for
which the driver hands the step back and resumes after it. Loss detection (ground, tilt,
envelope, non-finite state) runs in the loop and stops it at the first violation, the one
:func:`models.loss.first_loss` finds on the stepwise trajectory.

A system that is not made of CasADi functions (a QP solved by OSQP or another Python solver,
sequential desaturation, yaw-last, a Python control law, a controller that listens to the
health) raises :class:`NotFusable`; :func:`~models.simulator.simulate` then flies the stepwise
engine and says why in ``metadata["engine_note"]``.
"""

from __future__ import annotations

from collections import OrderedDict
from contextlib import nullcontext
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np
from tqdm import tqdm

from codegen.loop import LoopBuildError, LoopCode, LoopIO, LoopLibrary, address, compile_loop

from .flight_control import ALLOCATION_SIGNALS, FlightControlSystem
from .loss import GROUND_TOLERANCE, LossCriteria
from .statuses import ALLOCATION_STATUSES, AllocationStatus, LossReason

if TYPE_CHECKING:
    from .simulator import Flown, SimulationConfig, Tabulated
    from .vehicle import Vehicle

__all__ = ["FusedFlight", "NotFusable", "fly_fused", "fused_parts"]

#: Steps per driver call when a progress bar is shown.
_CHUNK = 2000
#: Compiled loops kept in this process (least recently used dropped).
_LIBRARIES: OrderedDict[tuple, tuple[Any, LoopLibrary]] = OrderedDict()
_MAX_LIBRARIES = 32

_LOSS_CODES = {LoopCode.TILT: LossReason.TILT, LoopCode.NON_FINITE: LossReason.NON_FINITE,
               LoopCode.GROUND: LossReason.GROUND, LoopCode.ENVELOPE: LossReason.ENVELOPE}


class NotFusable(Exception):
    """The system cannot be flown by the fused engine; the message says why."""


@dataclass
class FusedParts:
    """The CasADi functions of a fusable system and what the driver needs to know of them."""

    controller: Any
    controller_fn: ca.Function
    controller_dt: float
    allocator: Any | None
    allocator_fn: ca.Function | None
    diagnostics: tuple[tuple[str, Any], ...]
    key: tuple
    notes: tuple[str, ...]


def _class_is(obj: Any, module: str, name: str) -> bool:
    """``obj`` is exactly the class ``module.name`` (no subclass: it could add Python logic)."""
    cls = type(obj)
    return cls.__module__ == module and cls.__qualname__ == name


def _controller_function(controller: Any) -> tuple[ca.Function, float, tuple, Any, list[str]]:
    from .simulator import OpenLoop  # the simulator imports this module lazily

    notes: list[str] = []
    if type(controller) is OpenLoop:
        command = np.asarray(controller.command, dtype=float).reshape(-1)
        t, y, r = ca.SX.sym("t"), ca.SX.sym("y", 12), ca.SX.sym("r", 18)
        s, dt = ca.SX.sym("s", 0, 1), ca.SX.sym("dt")
        fn = ca.Function("open_loop_step", [t, y, r, s, dt],
                         [ca.DM(command), ca.SX(0, 1), ca.SX(0, 1)],
                         ["t", "y", "r", "s", "dt"], ["command", "s_next", "diagnostics"])
        return fn, 1.0, ("open_loop", command.tobytes()), (), notes
    if not _class_is(controller, "controllers.base", "CasadiController"):
        raise NotFusable(f"the controller ({type(controller).__name__}) is not a CasADi control "
                         "law (controllers.base.CasadiController)")
    law = controller.law
    fn = law.step
    if not isinstance(fn, ca.Function):
        raise NotFusable(f"controller law {law.name} has no CasADi step function")
    if getattr(controller._fn, "library_path", None) is None:
        notes.append(f"controller {law.name} ran in CasADi's virtual machine when stepwise; the "
                     "fused engine runs its generated C")
    return fn, float(controller.dt), ("law", id(controller)), tuple(law.diagnostics.items()), \
        notes


def _allocation_function(allocator: Any) -> tuple[ca.Function, tuple, list[str]]:
    cls = type(allocator)
    method = getattr(allocator, "method", cls.__name__)
    for name in ("problem", "tol", "exact", "_B_eff", "_healthy", "_any_failed",
                 "_static_bounds", "_at_limit", "_health", "_fallback", "set_health"):
        if not hasattr(allocator, name):
            raise NotFusable(f"the allocator ({cls.__name__}) is not an allocation.Allocator "
                             f"(no {name})")
    if _class_is(allocator, "allocation.compiled_allocator", "CompiledAllocator"):
        if allocator.float32:
            raise NotFusable("the generated allocator is single precision; the fused loop is "
                             "double precision")
        return allocator.function, ("compiled", id(allocator)), []
    if not getattr(cls, "has_casadi_form", False):
        raise NotFusable(f"allocator {method} ({cls.__name__}) is not a CasADi function (it has "
                         "no CasADi form)")
    settings = allocator.settings() if hasattr(allocator, "settings") else {}
    solver = settings.get("solver")
    if solver is not None:
        raise NotFusable(f"allocator {method} solves with {solver}, which is not a CasADi "
                         f"function (compiled-{method} is)")
    try:
        fn = allocator.casadi_function()
    except (NotImplementedError, ValueError) as exc:
        raise NotFusable(f"allocator {method} has no usable CasADi form: {exc}") from exc
    note = (f"allocator {method} ran as its generated CasADi form, i.e. as compiled-{method} "
            f"(equal to the Python {method} to round-off, not bit for bit)")
    return fn, ("form", id(allocator)), [note]


def fused_parts(system: Any) -> FusedParts:
    """The CasADi functions of ``system`` for the fused loop.

    Raises
    ------
    NotFusable
        With the reason, if a part is not a CasADi function (or not one the driver knows).
    """
    if type(system) is not FlightControlSystem:
        raise NotFusable(f"the control system ({type(system).__name__}) is not a "
                         "models.flight_control.FlightControlSystem")
    controller, allocator = system.controller, system.allocator
    if getattr(system, "estimator", None) is not None:
        raise NotFusable("the system has a fault estimator, which the fused loop does not run")
    if hasattr(controller, "set_health"):
        raise NotFusable("the controller is told the health through Python (set_health)")
    ctrl_fn, ctrl_dt, ctrl_key, diagnostics, notes = _controller_function(controller)
    alloc_fn, alloc_key = None, None
    if allocator is not None:
        alloc_fn, alloc_key, more = _allocation_function(allocator)
        notes += more
    return FusedParts(controller=controller, controller_fn=ctrl_fn, controller_dt=ctrl_dt,
                      allocator=allocator, allocator_fn=alloc_fn, diagnostics=diagnostics,
                      key=(ctrl_key, alloc_key), notes=tuple(notes))


def _library(parts: FusedParts, plant: ca.Function, substeps: int) -> LoopLibrary:
    """The compiled loop of ``parts`` (built once per process and controller/allocator)."""
    key = (*parts.key, id(plant), substeps)
    hit = _LIBRARIES.get(key)
    if hit is not None:
        _LIBRARIES.move_to_end(key)
        return hit[1]
    try:
        lib = compile_loop(parts.controller_fn, plant, parts.allocator_fn)
    except LoopBuildError as exc:
        raise NotFusable(str(exc)) from exc
    # The entry keeps the objects alive, so that their ids stay theirs.
    _LIBRARIES[key] = ((parts.controller, parts.allocator, parts.controller_fn, plant), lib)
    while len(_LIBRARIES) > _MAX_LIBRARIES:
        _LIBRARIES.popitem(last=False)
    return lib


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


def _segments(allocator: Any, run: Tabulated) -> _Segments:
    """Tell the allocator each reported health (its own ``set_health``: validation, effective
    matrix, pinned bounds), once per distinct value, and keep what it computed."""
    changes = np.flatnonzero(run.report_changes)
    segment = (np.cumsum(run.report_changes) - 1).astype(np.int32)
    seen: dict[bytes, tuple] = {}
    data = []
    for j in changes:
        row = run.reported[j]
        key = row.tobytes()
        if key not in seen:
            allocator.set_health(row)
            seen[key] = (allocator._health.copy(), np.array(allocator._B_eff, dtype=float),
                         np.array(allocator._static_bounds[0], dtype=float),
                         np.array(allocator._static_bounds[1], dtype=float),
                         np.asarray(allocator._healthy, dtype=bool).copy(),
                         bool(allocator._any_failed))
        data.append(seen[key])
    health, b, lo, hi, working, failed = zip(*data, strict=True)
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
    several flights at once (:func:`models.batch.simulate_batch`):

    - construction (Python, touches the control system: ``start``, the allocator's
      ``set_health`` per reported-health segment) fills the driver's record and the result
      buffers;
    - :meth:`advance` runs the compiled loop (ctypes releases the GIL, so flights on
      independent records run in parallel threads); only the rare allocator fallback comes
      back to Python, under ``lock``;
    - :meth:`finish` (Python) packs the run into a :class:`~models.simulator.Flown`.

    ``parts`` (:func:`fused_parts` of ``system``, computed once for the flights of a batch)
    saves building the allocator's CasADi form again.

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
        lib = _library(parts, plant_fn, config.substeps)
        layout = lib.layout
        n, m, nx = run.n, vehicle.n_motors, vehicle.n_states
        if (layout.nx, layout.m, layout.nr) != (nx, m, run.ref[0].size):
            raise NotFusable(f"the loop's sizes ({layout}) do not fit the vehicle and reference")

        t0 = float(run.t[0])
        system.start(n, t0, run.x0[:12] + run.meas_noise[0], run.ref[0], m)
        controller, allocator = parts.controller, parts.allocator
        s0 = (np.asarray(controller.state, dtype=float) if layout.ns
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
        io.ctrl_dt, io.plant_dt = parts.controller_dt, run.dt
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
        if allocator is not None:
            problem = allocator.problem
            segments = _segments(allocator, run)
            io.segment = ptr(segments.segment, np.int32)
            io.seg_health, io.seg_B = ptr(segments.health), ptr(segments.B)
            io.seg_lo, io.seg_hi = ptr(segments.lo), ptr(segments.hi)
            io.seg_working = ptr(segments.working, np.uint8)
            io.seg_any_failed = ptr(segments.any_failed, np.uint8)
            io.umin, io.umax = ptr(_f64(problem.umin)), ptr(_f64(problem.umax))
            io.u_pref, io.at_limit = ptr(_f64(problem.u_pref)), ptr(_f64(allocator._at_limit))
            io.rate_step = (ptr(_f64(problem.rate_limit * problem.dt))
                            if problem.rate_limit is not None else None)
            io.tol, io.exact = float(allocator.tol), int(bool(allocator.exact))
            index = {status: i for i, status in enumerate(ALLOCATION_STATUSES)}
            io.st_optimal = index[AllocationStatus.OPTIMAL]
            io.st_saturated = index[AllocationStatus.SATURATED]
            io.st_infeasible = index[AllocationStatus.INFEASIBLE_DEMAND]
            io.st_failed = index[AllocationStatus.SOLVER_FAILED]
            io.st_invalid = index[AllocationStatus.INVALID_INPUT]
            k = layout.k
            log = {"v_demand": np.zeros((n, k)), "v_allocated": np.zeros((n, k)),
                   "alloc_status": np.zeros(n, dtype=np.int8),
                   "alloc_iterations": np.zeros(n, dtype=np.int32),
                   "alloc_saturated": np.zeros((n, m), dtype=bool)}
            io.v_demand, io.v_alloc = ptr(log["v_demand"]), ptr(log["v_allocated"])
            io.status = ptr(log["alloc_status"], np.int8)
            io.iterations = ptr(log["alloc_iterations"], np.int32)
            io.saturated = ptr(log["alloc_saturated"].view(np.uint8), np.uint8)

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
        allocator, segments = self._parts.allocator, self._segments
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
                # The allocator base class's fallback for a failed solve, at the segment's
                # health.
                step = int(io.stop_k)
                with lock if lock is not None else nullcontext():
                    allocator.set_health(segments.rows[segments.segment[step]])
                    self.override_u[:] = allocator._fallback(
                        self.fb_v[:layout.k].copy(), self.fb_lo.copy(), self.fb_hi.copy(),
                        self._u_prev.copy())
                io.override_k, io.override_iter = step, io.fb_iter
                self.fallbacks += 1
                k0 = step
                continue
            if code == LoopCode.EVAL_ERROR:
                what = {1: self._parts.controller_fn.name(),
                        3: self._plant_fn.name()}.get(io.fb_iter, "?")
                raise RuntimeError(f"evaluation of {what} failed at step {io.stop_k}")
            if code not in _LOSS_CODES:
                raise RuntimeError(f"the fused loop stopped with code {code}")
            break
        self._code = code

    def finish(self, *, leave_state: bool = True) -> Flown:
        """The flight as the simulator's :class:`~models.simulator.Flown`.

        ``leave_state``: leave the allocator and the controller as the stepwise engine leaves
        them (the last health told, the last command, the controller's last state).
        """
        from .simulator import Flown

        io, run, code = self._io, self._run, self._code
        parts, segments = self._parts, self._segments
        controller, allocator = parts.controller, parts.allocator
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
            if allocator is not None and end > 0:
                allocator.set_health(segments.rows[segments.segment[end - 1]])
                allocator._last_u = self.commands[end - 1].copy()
            if self._lib.layout.ns and hasattr(controller, "_state"):
                controller._state = self._s.copy()

        signals = {key: value[:end] for key, value in self._log.items()}
        owned = frozenset(ALLOCATION_SIGNALS if allocator is not None else ())
        for key, sl in parts.diagnostics:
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
    """Fly ``run`` with the fused loop (the fused engine of :func:`~models.simulator.simulate`).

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
