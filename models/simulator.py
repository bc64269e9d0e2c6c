"""Closed-loop simulation: a discrete controller with zero-order hold on the nonlinear plant.

Everything that depends on time only (reference, faults, the health the control system is told,
disturbances, payload and parameter changes, sensor noise) is tabulated on the controller's time
grid before the loop starts, so the loop itself does only one step of the control system
(:class:`~models.flight_control.ControlSystem`: controller, allocator, estimator, composed in a
:class:`~models.flight_control.FlightControlSystem`) and one call of the plant's compiled RK4
step.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
from tqdm import tqdm

from codegen import VirtualMachineFunction, compile_function

from .disturbances import DisturbanceSet, ParameterSchedule
from .fault_information import HealthInformation, PerfectInformation
from .faults import FaultSchedule
from .flight_control import Controller, ControlSystem, as_control_system
from .loss import LossCriteria, first_loss
from .references import CHANNELS, Reference
from .results import SimulationResult, package_versions
from .sensors import MeasurementNoise
from .statuses import LossReason
from .trim import hover_trim
from .vehicle import Vehicle

__all__ = [
    "ENGINES",
    "Engine",
    "Flown",
    "OpenLoop",
    "PreparedFlight",
    "SimulationConfig",
    "Tabulated",
    "prepare_flight",
    "simulate",
]

#: The simulation engines: the Python loop, and the loop generated as C (models.fused).
ENGINES: tuple[str, ...] = ("stepwise", "fused")
Engine = Literal["stepwise", "fused"]



@dataclass
class OpenLoop:
    """A controller that holds fixed motor commands (no feedback, no compensation)."""

    command: np.ndarray
    output: Literal["motor", "virtual"] = "motor"

    def reset(self, t0: float, measurement: np.ndarray, reference: np.ndarray) -> None:
        """Nothing to reset."""

    def step(
        self, t: float, measurement: np.ndarray, reference: np.ndarray
    ) -> tuple[np.ndarray, Mapping[str, Any]]:
        """The fixed command."""
        return np.asarray(self.command, dtype=float), {}

    def describe(self) -> dict:
        """JSON-able description."""
        return {"type": "open_loop", "command": np.asarray(self.command).tolist()}


@dataclass(frozen=True)
class SimulationConfig:
    """Time base of a run.

    Parameters
    ----------
    duration
        Simulated time, s.
    control_rate
        Controller rate, Hz (1 kHz by default). The plant integrates with RK4 over each
        control period, in ``substeps`` sub-steps, with the command held.
    substeps
        RK4 sub-steps per control period.
    compiled
        Run the plant step as compiled generated C (the default); False uses CasADi's virtual
        machine, for checking.
    progress
        Show a progress bar.
    """

    duration: float
    control_rate: float = 1000.0
    substeps: int = 1
    compiled: bool = True
    progress: bool = False

    def __post_init__(self) -> None:
        if not math.isfinite(self.duration) or self.duration <= 0:
            raise ValueError(f"duration must be positive and finite, got {self.duration}")
        if not math.isfinite(self.control_rate) or self.control_rate <= 0:
            raise ValueError(f"control_rate must be positive, got {self.control_rate}")
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {self.substeps}")

    @property
    def dt(self) -> float:
        """Control period, s."""
        return 1.0 / self.control_rate

    @property
    def n_steps(self) -> int:
        """Number of control periods."""
        return round(self.duration * self.control_rate)

    def time_grid(self) -> np.ndarray:
        """Sample times t_k = k dt."""
        return np.arange(self.n_steps) * self.dt


def _plant_step(vehicle: Vehicle, config: SimulationConfig):
    key = ("plant_step", config.substeps, config.compiled)
    cache = vehicle._cache
    if key not in cache:
        fn = vehicle.step(config.substeps)
        cache[key] = compile_function(fn) if config.compiled else VirtualMachineFunction(fn)
    return cache[key]


def _describe(obj: Any) -> Any:
    if obj is None:
        return None
    for method in ("describe", "to_dict"):
        if hasattr(obj, method):
            return getattr(obj, method)()
    return {"type": type(obj).__name__}


def simulate(
    vehicle: Vehicle,
    system: ControlSystem | Controller,
    config: SimulationConfig,
    *,
    reference: Reference | None = None,
    faults: FaultSchedule | None = None,
    information: HealthInformation | None = None,
    disturbances: DisturbanceSet | None = None,
    parameters: ParameterSchedule | None = None,
    noise: MeasurementNoise | None = None,
    initial_state: np.ndarray | None = None,
    loss: LossCriteria | None = None,
    metadata: Mapping[str, Any] | None = None,
    engine: Engine = "stepwise",
) -> SimulationResult:
    """Run one closed loop and record every signal a study needs.

    Parameters
    ----------
    vehicle
        The plant.
    system
        What maps measurements to motor commands: a
        :class:`~models.flight_control.FlightControlSystem` (controller and allocator), any
        :class:`~models.flight_control.ControlSystem`, or a controller that outputs motor
        commands (wrapped in a ``FlightControlSystem``).
    config
        Duration, rate and integration settings.
    reference
        Reference generator (all channels zero if None).
    faults
        Actuator fault schedule (healthy if None).
    information
        What the control system is told about health;
        :class:`~models.fault_information.PerfectInformation` by default.
    disturbances
        External forces and torques.
    parameters
        True mass and inertia over time (payload events, uncertainty); nominal if None.
    noise
        Measurement noise on the 12 rigid-body states.
    initial_state
        Full initial state; if None, hover trim at the reference's initial position for the
        health at t0 (or for the healthy vehicle if that cannot hover).
    loss
        When the flight counts as lost (:class:`~models.loss.LossCriteria`: ground plane at
        z = 0, tilt beyond 89 degrees, height error beyond 5 m, roll or pitch error beyond
        60 degrees, x and y free, by default).

    metadata
        Extra JSON-able entries for the result's metadata (scenario names, seeds).
    engine
        ``"stepwise"``: this module's loop, one Python iteration per control period.
        ``"fused"``: the whole loop as generated C (:mod:`models.fused`): controller,
        allocator and plant step are the same generated functions, so the result is the
        stepwise one with the compiled allocator (``CompiledAllocator``), bit for bit (the
        logged ``B_eff u``, ``v_allocated``, to round-off: numpy's BLAS sums otherwise). A
        system that is not made of CasADi functions (an OSQP or sequential-desaturation
        allocator, a Python controller) is flown stepwise, with a ``RuntimeWarning``;
        ``metadata["engine"]`` says which engine flew and ``metadata["engine_note"]`` why
        (or what the fused engine changed).

    Returns
    -------
    SimulationResult
        Truncated at loss of control, with ``metadata["completed"]`` False,
        ``metadata["lost_control_at"]`` the time and ``metadata["lost_control_reason"]`` one
        of :class:`~models.statuses.LossReason` (``ground``, ``tilt``, ``envelope``,
        ``non_finite``).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    system = as_control_system(system)
    flight = prepare_flight(vehicle, config, reference=reference, faults=faults,
                            information=information, disturbances=disturbances,
                            parameters=parameters, noise=noise, initial_state=initial_state,
                            loss=loss, metadata=metadata)
    flown: Flown | None = None
    engine_meta: dict[str, Any] = {"engine": "stepwise"}
    if engine == "fused":
        from .fused import NotFusable, fly_fused

        try:
            flown = fly_fused(vehicle, system, config, flight.run, flight.loss)
        except NotFusable as exc:
            warnings.warn(f"engine='fused' is not possible: {exc}; flying the stepwise engine",
                          RuntimeWarning, stacklevel=2)
            engine_meta["engine_note"] = f"fused engine not possible: {exc}"
        else:
            engine_meta = {"engine": "fused", **flown.notes}
    if flown is None:
        flown = _fly_stepwise(vehicle, system, config, flight.run, flight.loss)
    return flight.result(vehicle, system, config, flown, engine_meta)


@dataclass
class PreparedFlight:
    """One flight's conditions, checked and tabulated (:func:`prepare_flight`): what either
    engine flies from, and what the result's metadata says of it."""

    run: Tabulated
    faults: FaultSchedule
    information: HealthInformation
    loss: LossCriteria
    described: dict[str, Any]
    metadata: dict[str, Any]

    def result(self, vehicle: Vehicle, system: ControlSystem, config: SimulationConfig,
               flown: Flown, engine_meta: Mapping[str, Any]) -> SimulationResult:
        """The :class:`~models.results.SimulationResult` of ``flown`` (an engine's output)."""
        run = self.run
        end, health, states = flown.end, run.health, flown.states
        signals = flown.signals
        # Virtual control the motors really produced: true effectiveness and health, lagged
        # state.
        b = vehicle.effectiveness
        signals["nu_achieved"] = np.einsum("ij,nj->ni", b, health[:end] * states[:end, 12:])

        described = system.describe()
        meta: dict[str, Any] = {
            "vehicle": vehicle.describe(),
            "config": asdict(config),
            **({"controller": described.get("controller"),
                "allocator": described.get("allocator"),
                "allocation_statuses": described.get("allocation_statuses"),
                **({"estimator": described["estimator"]} if "estimator" in described else {})}
               if isinstance(described, dict) and "controller" in described
               else {"system": described}),
            **self.described,
            "completed": flown.completed,
            "lost_control_at": flown.lost_at,
            "lost_control_reason": None if flown.reason is None else flown.reason.value,
            **engine_meta,
            "versions": package_versions(),
        }
        meta.update(self.metadata)
        return SimulationResult(
            t=run.t[:end], state=states[:end], command=flown.commands[:end],
            applied=flown.applied[:end], health=health[:end],
            reported_health=run.reported[:end], reference=run.ref[:end],
            disturbance=run.dist[:end], uncertain=run.theta[:end],
            invalid_command=flown.invalid[:end], signals=signals, metadata=meta,
        )


def prepare_flight(
    vehicle: Vehicle,
    config: SimulationConfig,
    *,
    reference: Reference | None = None,
    faults: FaultSchedule | None = None,
    information: HealthInformation | None = None,
    disturbances: DisturbanceSet | None = None,
    parameters: ParameterSchedule | None = None,
    noise: MeasurementNoise | None = None,
    initial_state: np.ndarray | None = None,
    loss: LossCriteria | None = None,
    metadata: Mapping[str, Any] | None = None,
    samples: dict[int, tuple[Any, np.ndarray]] | None = None,
) -> PreparedFlight:
    """Check and tabulate the conditions of one flight (the keywords of :func:`simulate`).

    ``samples`` (a dict the caller keeps across the flights of a batch) memoises the sampled
    reference per reference object, so flights that share a reference sample it once.

    Raises
    ------
    ValueError
        For a fault schedule of another motor count or an initial state of another size.
    """
    loss = loss if loss is not None else LossCriteria()
    m = vehicle.n_motors
    faults = faults if faults is not None else FaultSchedule([], m)
    if faults.n_motors != m:
        raise ValueError(f"fault schedule is for {faults.n_motors} motors, vehicle has {m}")
    information = information if information is not None else PerfectInformation()
    reference = reference if reference is not None else Reference()
    table = None
    if samples is not None:
        hit = samples.get(id(reference))
        if hit is not None and hit[0] is reference and hit[1].shape[0] == config.n_steps:
            table = hit[1]
    run = _tabulate(vehicle, config, reference=reference, faults=faults,
                    information=information, disturbances=disturbances, parameters=parameters,
                    noise=noise, initial_state=initial_state, reference_table=table)
    if samples is not None and table is None:
        samples[id(reference)] = (reference, run.ref)
    described = {
        "faults": faults.to_dict(),
        "information": information.to_dict(),
        "disturbances": _describe(disturbances),
        "parameters": _describe(parameters),
        "noise": _describe(noise),
        "reference": _describe(reference),
        "loss_criteria": loss.to_dict(),
    }
    return PreparedFlight(run=run, faults=faults, information=information, loss=loss,
                          described=described, metadata=dict(metadata or {}))


@dataclass
class Tabulated:
    """What a run depends on in time only, on the controller's grid (n rows each), and the
    initial state: what either engine flies from."""

    t: np.ndarray
    dt: float
    ref: np.ndarray
    health: np.ndarray
    stuck_mask: np.ndarray
    stuck_value: np.ndarray
    any_stuck: np.ndarray
    reported: np.ndarray
    report_changes: np.ndarray
    theta: np.ndarray
    dist: np.ndarray
    meas_noise: np.ndarray
    noisy: bool
    x0: np.ndarray

    @property
    def n(self) -> int:
        """Number of control periods."""
        return self.t.size


@dataclass
class Flown:
    """What an engine's loop produced: the stored tables (valid up to ``end``), the control
    system's signals (already cut to ``end``), how the run ended, and engine notes."""

    states: np.ndarray
    commands: np.ndarray
    applied: np.ndarray
    invalid: np.ndarray
    end: int
    completed: bool
    lost_at: float | None
    reason: LossReason | None
    signals: dict[str, np.ndarray]
    notes: dict[str, Any] = field(default_factory=dict)


def _tabulate(vehicle: Vehicle, config: SimulationConfig, *, reference: Reference,
              faults: FaultSchedule, information: HealthInformation,
              disturbances: DisturbanceSet | None, parameters: ParameterSchedule | None,
              noise: MeasurementNoise | None, initial_state: np.ndarray | None,
              reference_table: np.ndarray | None = None) -> Tabulated:
    """Everything that depends on time only, tabulated once, and the initial state
    (``reference_table``: the reference already sampled on this grid)."""
    t = config.time_grid()
    n = t.size
    ref = reference.sample(t) if reference_table is None else reference_table
    health = faults.health(t)
    stuck_mask, stuck_value = faults.stuck(t)
    any_stuck = stuck_mask.any(axis=1)
    reported = information.report(t, health)
    report_changes = np.concatenate([[True], np.any(np.diff(reported, axis=0) != 0, axis=1)])
    theta = (parameters.sample(t) if parameters is not None
             else np.broadcast_to(vehicle.nominal_uncertain, (n, 4)).copy())
    dist = (disturbances.sample(t, theta[0, 1:4]) if disturbances is not None
            else np.zeros((n, 6)))
    meas_noise = noise.sample(n) if noise is not None else np.zeros((n, 12))

    if initial_state is None:
        start = tuple(ref[0, CHANNELS.index(c), 0] for c in ("x", "y", "z"))
        yaw = ref[0, CHANNELS.index("psi"), 0]
        # Trim for the health at t0 (a fault already active), else for the healthy vehicle.
        try:
            x = hover_trim(vehicle, position=start, yaw=yaw, health=health[0],
                           uncertain=theta[0]).state
        except ValueError:
            x = hover_trim(vehicle, position=start, yaw=yaw, uncertain=theta[0]).state
    else:
        x = np.asarray(initial_state, dtype=float).copy()
        if x.shape != (vehicle.n_states,):
            raise ValueError(f"initial_state needs {vehicle.n_states} values, got {x.size}")
    return Tabulated(t=t, dt=config.dt, ref=ref, health=health, stuck_mask=stuck_mask,
                     stuck_value=stuck_value, any_stuck=any_stuck, reported=reported,
                     report_changes=report_changes, theta=theta, dist=dist,
                     meas_noise=meas_noise, noisy=noise is not None, x0=x)


def _fly_stepwise(vehicle: Vehicle, system: ControlSystem, config: SimulationConfig,
                  run: Tabulated, loss: LossCriteria) -> Flown:
    """The stepwise engine: one Python iteration per control period."""
    t, n, dt, m = run.t, run.n, run.dt, vehicle.n_motors
    ref, reported, report_changes = run.ref, run.reported, run.report_changes
    stuck_mask, stuck_value, any_stuck = run.stuck_mask, run.stuck_value, run.any_stuck
    meas_noise, noisy = run.meas_noise, run.noisy
    max_tilt = loss.max_tilt
    x = run.x0.copy()
    u_prev = x[12:].copy()

    states = np.empty((n, vehicle.n_states))
    commands = np.empty((n, m))
    applied = np.empty((n, m))
    invalid = np.zeros(n, dtype=bool)

    # The plant step's flat input is [x, u, l_c, d, theta, dt]; the time-only part is tabulated.
    plant = _plant_step(vehicle, config)
    nx = vehicle.n_states
    held = np.column_stack([run.health, run.dist, run.theta, np.full(n, dt)])
    flat_in = np.empty(nx + m + held.shape[1])
    # Finite checks as dot products with ones: a NaN or inf anywhere makes them non-finite, at
    # a fraction of the cost of ndarray.sum() for these short vectors.
    ones_m, ones_x = np.ones(m), np.ones(nx)
    system.start(n, float(t[0]), x[:12] + meas_noise[0], ref[0], m)
    step, tell = system.step, system.set_health
    completed, lost_at, reason = True, None, None
    bar = tqdm(total=n, disable=not config.progress, desc="simulate", unit="step",
               mininterval=0.5)
    k = 0
    for k in range(n):
        states[k] = x
        if report_changes[k]:
            tell(reported[k])
        measurement = x[:12] + meas_noise[k] if noisy else x[:12]
        command, valid = step(k, float(t[k]), measurement, ref[k], u_prev)
        command = np.asarray(command, dtype=float)
        if command.shape != (m,) or not math.isfinite(command.dot(ones_m)):
            # Inside the loop a bad command is flagged and the previous one held.
            valid = False
            command = u_prev
        invalid[k] = not valid
        commands[k] = command
        u_apply = np.where(stuck_mask[k], stuck_value[k], command) if any_stuck[k] else command
        applied[k] = u_apply
        flat_in[:nx] = x
        flat_in[nx:nx + m] = u_apply
        flat_in[nx + m:] = held[k]
        x = plant.call_flat(flat_in).copy()
        u_prev = command
        if not (math.isfinite(x.dot(ones_x)) and abs(x[6]) < max_tilt and abs(x[7]) < max_tilt):
            completed, lost_at = False, float(t[k] + dt)
            reason = LossReason.TILT if math.isfinite(x.dot(ones_x)) else LossReason.NON_FINITE
            break
        if k % 1000 == 999:
            bar.update(1000)
    bar.update(n - bar.n)
    bar.close()
    end = n if completed else k + 1
    # Ground and envelope on the stored trajectory: its first violation is the one the loop
    # would have stopped at (what comes later does not change what came before).
    found = first_loss(loss, states[:end], ref[:end])
    if found is not None and found[0] < end:
        end = max(found[0], 1)
        completed, lost_at, reason = False, float(t[found[0]]), found[1]
    return Flown(states=states, commands=commands, applied=applied, invalid=invalid, end=end,
                 completed=completed, lost_at=lost_at, reason=reason,
                 signals=system.log(end))
