"""Scenarios as data: which plant flies which reference, with which faults, told what of them.

A :class:`Scenario` holds only values: a :class:`Plant` (vehicle kind and actuator settings), a
reference named in :data:`studies.timelines.REFERENCES` (or a reference factory), faults as
``models.faults.parse_fault`` strings, the fault information, external disturbances, payload
events and parametric uncertainty (:mod:`models.disturbances`), durations, and what the metrics
and figures look at. :meth:`Scenario.variant` derives a sibling scenario, so a sweep is a
comprehension over one base scenario.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

from models.disturbances import (
    DisturbanceSet,
    ParameterSchedule,
    ParametricUncertainty,
    PayloadEvent,
    StepDisturbance,
    Wind,
)
from models.fault_information import HealthInformation, PerfectInformation
from models.faults import FaultSchedule, parse_fault
from models.parameters import ActuatorParams, qball_x4_max_thrust
from models.references import CHANNELS, Reference
from models.validation import positive
from models.vehicle import Vehicle, coaxial_octorotor_vehicle, qball_x4
from models.vehicle_file import read_vehicle_file
from simulation.loss import LossCriteria

from .timelines import REFERENCES, reference_named

__all__ = ["VEHICLES", "Plant", "Scenario"]

#: Vehicle kinds a :class:`Plant` can name, and their builders.
VEHICLES: Mapping[str, Callable[..., Vehicle]] = MappingProxyType({
    "qball_x4": qball_x4,
    "octorotor": coaxial_octorotor_vehicle,
})


@dataclass(frozen=True)
class Plant:
    """A vehicle kind with the actuator settings a scenario changes.

    Parameters
    ----------
    kind
        A key of :data:`VEHICLES`, or the path of a vehicle file (``.toml``,
        :mod:`models.vehicle_file`), whose motors the settings below then change.
    bandwidth
        Motor bandwidth, rad/s; ``None`` keeps :class:`models.parameters.ActuatorParams`'s.
    u_max
        Upper command limit; ``None`` keeps the default (1).
    max_thrust
        Per-motor thrust limit, N (:meth:`models.parameters.ActuatorParams.from_max_thrust`);
        ``None`` keeps the default span (6 N).
    calibration
        A named limit of :data:`models.parameters.QBALL_X4_CALIBRATIONS` (``"table-4.4"``:
        8 N, ``"pwm-span"``: 6 N) instead of ``max_thrust``.
    """

    kind: str
    bandwidth: float | None = None
    u_max: float | None = None
    max_thrust: float | None = None
    calibration: str | None = None

    def __post_init__(self) -> None:
        if self.is_file:
            read_vehicle_file(self.kind)  # a bad file fails at declaration, in one line
        elif self.kind not in VEHICLES:
            raise ValueError(f"unknown vehicle {self.kind!r}; known: {', '.join(VEHICLES)} "
                             "or a vehicle file (.toml)")
        if self.max_thrust is not None and self.calibration is not None:
            raise ValueError("give a plant max_thrust or a calibration, not both")
        if self.calibration is not None:
            qball_x4_max_thrust(self.calibration)  # unknown names fail at declaration
        if self.max_thrust is not None:
            positive("max_thrust", self.max_thrust)

    @property
    def thrust_limit(self) -> float | None:
        """The per-motor thrust limit asked for, N (None: the actuators' default)."""
        if self.calibration is not None:
            return qball_x4_max_thrust(self.calibration)
        return self.max_thrust

    @property
    def is_file(self) -> bool:
        """Whether ``kind`` is a vehicle file."""
        return self.kind.endswith(".toml")

    def file_digest(self) -> str | None:
        """SHA-256 of the vehicle file (None for a built-in kind): what a stored run was
        flown with, beyond the file's name."""
        if not self.is_file:
            return None
        return hashlib.sha256(Path(self.kind).read_bytes()).hexdigest()

    def build(self) -> Vehicle:
        """The vehicle, with the given actuator settings over the defaults (a vehicle
        file's motors for a file)."""
        settings = {key: value for key, value in
                    (("bandwidth", self.bandwidth), ("u_max", self.u_max)) if value is not None}
        limit = self.thrust_limit
        if self.is_file:
            vehicle = read_vehicle_file(self.kind).build()
            actuators = replace(vehicle.actuators, **settings)
            if limit is not None:  # the same PWM gains, a span giving this thrust
                actuators = replace(actuators, pwm_span=limit / actuators.thrust_gain)
            return replace(vehicle, actuators=actuators)
        actuators = ActuatorParams(**settings) if limit is None \
            else ActuatorParams.from_max_thrust(limit, **settings)
        return VEHICLES[self.kind](actuators=actuators)


@dataclass(frozen=True)
class Scenario:
    """One flight: plant, reference, faults, fault information, and what is measured.

    Parameters
    ----------
    name
        Identifier within a study (folder name, ``scenario`` column).
    vehicle
        The plant.
    reference
        A name of :data:`studies.timelines.REFERENCES` or a ``() -> Reference`` factory.
    faults
        Fault specifications in the text form of :func:`models.faults.parse_fault`, e.g.
        ``"loe:motor=1,loss=0.5,start=14"``; empty for a fault-free flight.
    information
        What the control system is told of the health.
    duration, quick_duration
        Full and shortened (tests) lengths, s.
    fault_time
        Onset used by the recovery time and the after-fault metrics (``None``: none). Given
        explicitly, since a fault-free baseline of a sweep still measures from the sweep's
        onset.
    recovery_channel, recovery_band
        Channel and error band of the recovery time.
    channels
        Channels of the tracking figure.
    motors
        Motors (1-based) of the selected-motors figure.
    description
        One line for figure titles.
    loss
        When the flight counts as lost (ground plane, tilt, error envelope); see
        :class:`simulation.loss.LossCriteria`. The thesis' attitude-only scenarios leave x and y
        free.
    disturbances
        External disturbances (:class:`models.disturbances.StepDisturbance`,
        :class:`~models.disturbances.Wind`), summed; empty for none.
    payload
        Payload pick-ups and drops (:class:`models.disturbances.PayloadEvent`).
    uncertainty
        True mass and inertia over the nominal ones the laws are designed with
        (:class:`models.disturbances.ParametricUncertainty`); None for none.
    """

    name: str
    vehicle: Plant
    reference: str | Callable[[], Reference]
    faults: tuple[str, ...] = ()
    information: HealthInformation = field(default_factory=PerfectInformation)
    duration: float = 30.0
    quick_duration: float = 18.0
    fault_time: float | None = None
    recovery_channel: str = "theta"
    recovery_band: float = 0.0175
    channels: tuple[str, ...] = ("z", "theta")
    motors: tuple[int, ...] = (1,)
    description: str = ""
    loss: LossCriteria = field(default_factory=LossCriteria)
    disturbances: tuple[StepDisturbance | Wind, ...] = ()
    payload: tuple[PayloadEvent, ...] = ()
    uncertainty: ParametricUncertainty | None = None

    def __post_init__(self) -> None:
        if isinstance(self.faults, str):
            raise ValueError(f"scenario {self.name}: faults must be a tuple of fault strings, "
                             f"got the single string {self.faults!r}")
        object.__setattr__(self, "faults", tuple(self.faults))
        object.__setattr__(self, "disturbances", tuple(self.disturbances))
        object.__setattr__(self, "payload", tuple(self.payload))
        DisturbanceSet(self.disturbances)  # each item must be a disturbance
        bad = [e for e in self.payload if not isinstance(e, PayloadEvent)]
        if bad:
            raise ValueError(f"scenario {self.name}: payload entries must be PayloadEvent, "
                             f"got {bad!r}")
        if self.uncertainty is not None and not isinstance(self.uncertainty,
                                                           ParametricUncertainty):
            raise ValueError(f"scenario {self.name}: uncertainty must be a "
                             f"ParametricUncertainty, got {self.uncertainty!r}")
        object.__setattr__(self, "channels", tuple(self.channels))
        object.__setattr__(self, "motors", tuple(self.motors))
        for text in self.faults:
            parse_fault(text)  # fail at declaration, not after the other runs
        if isinstance(self.reference, str) and self.reference not in REFERENCES:
            raise ValueError(f"scenario {self.name}: unknown reference {self.reference!r}; "
                             f"known: {', '.join(REFERENCES)}")
        unknown = [c for c in (*self.channels, self.recovery_channel) if c not in CHANNELS]
        if unknown:
            raise ValueError(f"scenario {self.name}: unknown channel(s) {unknown}")

    def variant(self, name: str, **changes: Any) -> Scenario:
        """A copy called ``name`` with ``changes`` (any of the fields)."""
        return replace(self, name=name, **changes)

    def build_reference(self) -> Reference:
        """The reference to fly."""
        return reference_named(self.reference) if isinstance(self.reference, str) \
            else self.reference()

    def fault_schedule(self, n_motors: int) -> FaultSchedule:
        """The faults as a schedule for an ``n_motors`` vehicle."""
        return FaultSchedule.from_text(self.faults, n_motors)

    def disturbance_set(self) -> DisturbanceSet | None:
        """The disturbances as one set for the simulator (None without any)."""
        return DisturbanceSet(self.disturbances) if self.disturbances else None

    def parameter_schedule(self, vehicle: Vehicle) -> ParameterSchedule | None:
        """True mass and inertia of ``vehicle`` over time: the payload events and the
        uncertainty over its nominal body (None without either: the nominal values)."""
        if not self.payload and self.uncertainty is None:
            return None
        return ParameterSchedule(vehicle.body.mass, vehicle.body.inertia, self.payload,
                                 self.uncertainty)

    def duration_for(self, quick: bool) -> float:
        """The shortened length if ``quick``, else the full one, s."""
        return self.quick_duration if quick else self.duration

    def describe(self) -> dict[str, Any]:
        """JSON-able summary, for run metadata."""
        reference = self.reference if isinstance(self.reference, str) \
            else getattr(self.reference, "__name__", repr(self.reference))
        vehicle = {"kind": self.vehicle.kind, "bandwidth": self.vehicle.bandwidth,
                   "u_max": self.vehicle.u_max}
        if self.vehicle.is_file:
            vehicle["file_sha256"] = self.vehicle.file_digest()
        return {"name": self.name, "vehicle": vehicle,
                "reference": reference, "faults": list(self.faults),
                "information": _describe_information(self.information),
                "fault_time": self.fault_time, "description": self.description,
                **({"disturbances": [d.to_dict() for d in self.disturbances]}
                   if self.disturbances else {}),
                **({"payload": [e.to_dict() for e in self.payload]} if self.payload else {}),
                **({"uncertainty": self.uncertainty.to_dict()}
                   if self.uncertainty is not None else {})}


def _describe_information(information: HealthInformation) -> Any:
    to_dict = getattr(information, "to_dict", None)
    return to_dict() if to_dict is not None else type(information).__name__
