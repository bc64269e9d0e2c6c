"""Closed-loop simulation: a discrete control system with zero-order hold on the nonlinear plant.

:func:`simulate` tabulates one flight (:func:`~simulation.flight.prepare_flight`) and flies it
with one of two engines: the stepwise engine (:mod:`simulation.stepwise`, the reference, one
Python iteration per control period) or the fused engine (:mod:`simulation.fused`, the whole
loop as generated C; the same result). The control system is a
:class:`~simulation.flight_control.FlightControlSystem` (controller, allocator, estimator) or
any :class:`~simulation.flight_control.ControlSystem`.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from models.disturbances import DisturbanceSet, ParameterSchedule
from models.fault_information import HealthInformation
from models.faults import FaultSchedule
from models.references import Reference
from models.sensors import ActuatorNoise, MeasurementNoise
from models.vehicle import Vehicle

from .flight import Flown, SimulationConfig, prepare_flight
from .flight_control import Controller, ControlSystem, as_control_system
from .fused import NotFusable, fly_fused
from .loss import LossCriteria
from .results import SimulationResult
from .stepwise import fly_stepwise

__all__ = ["ENGINES", "Engine", "simulate"]

#: The simulation engines: the Python loop, and the loop generated as C (simulation.fused).
ENGINES: tuple[str, ...] = ("stepwise", "fused")
Engine = Literal["stepwise", "fused"]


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
    actuator_noise: ActuatorNoise | None = None,
) -> SimulationResult:
    """Run one closed loop and record every signal a study needs.

    Parameters
    ----------
    vehicle
        The plant.
    system
        What maps measurements to motor commands: a
        :class:`~simulation.flight_control.FlightControlSystem` (controller and allocator), any
        :class:`~simulation.flight_control.ControlSystem`, or a controller that outputs motor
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
    actuator_noise
        Noise on the commands the motors are applied (:class:`~models.sensors.ActuatorNoise`,
        Section 5.4.1): the control system is not told it; the result's ``applied`` holds the
        noisy command, ``command`` what the control system sent.
    initial_state
        Full initial state; if None, hover trim at the reference's initial position for the
        health at t0 (or for the healthy vehicle if that cannot hover).
    loss
        When the flight counts as lost (:class:`~simulation.loss.LossCriteria`: ground plane at
        z = 0, tilt beyond 89 degrees, height error beyond 5 m, roll or pitch error beyond
        60 degrees, x and y free, by default).

    metadata
        Extra JSON-able entries for the result's metadata (scenario names, seeds).
    engine
        ``"stepwise"``: this module's loop, one Python iteration per control period.
        ``"fused"``: the whole loop as generated C (:mod:`simulation.fused`): controller,
        allocator and plant step are the same generated functions, so the result is the
        stepwise one with the compiled allocator (``CompiledAllocator``), bit for bit (the
        logged ``B_eff u``, ``v_allocated``, to round-off: numpy's BLAS sums otherwise). A
        system that is not made of CasADi functions (an OSQP or sequential-least-squares
        allocator, a Python controller) is flown stepwise, with a ``RuntimeWarning``;
        ``metadata["engine"]`` says which engine flew and ``metadata["engine_note"]`` why
        (or what the fused engine changed).

    Returns
    -------
    SimulationResult
        Truncated at loss of control, with ``metadata["completed"]`` False,
        ``metadata["lost_control_at"]`` the time and ``metadata["lost_control_reason"]`` one
        of :class:`~simulation.loss.LossReason` (``ground``, ``tilt``, ``envelope``,
        ``non_finite``).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    system = as_control_system(system)
    flight = prepare_flight(vehicle, config, reference=reference, faults=faults,
                            information=information, disturbances=disturbances,
                            parameters=parameters, noise=noise, initial_state=initial_state,
                            loss=loss, metadata=metadata, actuator_noise=actuator_noise)
    flown: Flown | None = None
    engine_meta: dict[str, Any] = {"engine": "stepwise"}
    if engine == "fused":
        try:
            flown = fly_fused(vehicle, system, config, flight.run, flight.loss)
        except NotFusable as exc:
            warnings.warn(f"engine='fused' is not possible: {exc}; flying the stepwise engine",
                          RuntimeWarning, stacklevel=2)
            engine_meta["engine_note"] = f"fused engine not possible: {exc}"
        else:
            engine_meta = {"engine": "fused", **flown.notes}
    if flown is None:
        flown = fly_stepwise(vehicle, system, config, flight.run, flight.loss)
    return flight.result(vehicle, system, config, flown, engine_meta)
