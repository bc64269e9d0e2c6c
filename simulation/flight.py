"""One flight's conditions, checked and tabulated: what either engine flies from.

Everything that depends on time only (reference, faults, the health the control system is told,
disturbances, payload and parameter changes, sensor noise, actuator noise) is tabulated on the
controller's time grid before the loop starts (:func:`prepare_flight`, :class:`Tabulated`), so
an engine's loop (:mod:`simulation.stepwise`, :mod:`simulation.fused`) does only one step of
the control system and one step of the plant per control period, and returns a :class:`Flown`;
:meth:`PreparedFlight.result` turns that into the
:class:`~simulation.results.SimulationResult`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from codegen import package_versions
from models.disturbances import DisturbanceSet, ParameterSchedule
from models.fault_information import HealthInformation, PerfectInformation
from models.faults import FaultSchedule
from models.references import CHANNELS, Reference
from models.sensors import ActuatorNoise, MeasurementNoise
from models.trim import hover_trim
from models.vehicle import Vehicle

from .flight_control import ControlSystem
from .loss import LossCriteria, LossReason
from .results import SimulationResult

__all__ = ["Flown", "PreparedFlight", "SimulationConfig", "Tabulated", "prepare_flight"]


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
        if round(self.duration * self.control_rate) < 1:
            raise ValueError(f"duration {self.duration:g} s is shorter than one control period "
                             f"({1.0 / self.control_rate:g} s at {self.control_rate:g} Hz)")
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


def _describe(obj: Any) -> Any:
    if obj is None:
        return None
    for method in ("describe", "to_dict"):
        if hasattr(obj, method):
            return getattr(obj, method)()
    return {"type": type(obj).__name__}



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
        """The :class:`~simulation.results.SimulationResult` of ``flown`` (an engine's output)."""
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
    actuator_noise: ActuatorNoise | None = None,
) -> PreparedFlight:
    """Check and tabulate the conditions of one flight (the keywords of
    :func:`~simulation.simulator.simulate`).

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
                    noise=noise, initial_state=initial_state, reference_table=table,
                    actuator_noise=actuator_noise)
    if samples is not None and table is None:
        samples[id(reference)] = (reference, run.ref)
    described = {
        "faults": faults.to_dict(),
        "information": information.to_dict(),
        "disturbances": _describe(disturbances),
        "parameters": _describe(parameters),
        "noise": _describe(noise),
        "actuator_noise": _describe(actuator_noise),
        "reference": _describe(reference),
        "loss_criteria": loss.to_dict(),
    }
    return PreparedFlight(run=run, faults=faults, information=information, loss=loss,
                          described=described, metadata=dict(metadata or {}))


@dataclass
class Tabulated:
    """What a run depends on in time only, on the controller's grid (n rows each), and the
    initial state: what either engine flies from.

    ``act_noise`` is the actuator noise added to each applied command (zero where a motor is
    stuck, so that either engine adds it to the stuck value or the command alike), and
    ``act_noisy`` whether there is any.
    """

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
    act_noise: np.ndarray | None = None
    act_noisy: bool = False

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
              reference_table: np.ndarray | None = None,
              actuator_noise: ActuatorNoise | None = None) -> Tabulated:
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
    act_noise = (actuator_noise.sample(n, vehicle.n_motors) if actuator_noise is not None
                 else np.zeros((n, vehicle.n_motors)))
    act_noise[stuck_mask] = 0.0  # a stuck motor stays at its frozen value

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
                     meas_noise=meas_noise, noisy=noise is not None, x0=x,
                     act_noise=act_noise, act_noisy=actuator_noise is not None)
