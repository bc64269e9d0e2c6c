"""External disturbances and parameter changes, Section 2.3 and Sections 4.5 to 4.6.

Disturbance convention
----------------------
A disturbance sample is ``d(t)`` of shape (6,): ``[F_x, F_y, F_z]``, a force in N in the
inertial (navigation, z up) frame, then ``[tau_x, tau_y, tau_z]``, a torque in N m in the body
frame. The force adds to the right-hand side of (2-7) and the torque to that of (2-8), which is
how :func:`models.dynamics.rigid_body_rhs` takes its ``disturbance`` input.

Every disturbance is a frozen dataclass with ``sample(t, inertia) -> (N, 6)``, a function of
time only evaluated over a whole time grid ``t`` of shape (N,), and a JSON-able ``to_dict``.
``inertia`` is the nominal ``(I_xx, I_yy, I_zz)`` in kg m^2, used to convert angular
accelerations into torques.

Parameter changes
-----------------
Mass and inertia are inputs of the dynamics (the ``uncertain`` vector ``(m, I_xx, I_yy, I_zz)``
of :func:`models.dynamics.rigid_body_rhs`). :class:`ParameterSchedule` tabulates them over a
time grid from the nominal values, a :class:`ParametricUncertainty` and :class:`PayloadEvent`
pick-ups and drops.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol, TypeAlias

import numpy as np

from .validation import finite, positive, positive_triple, time_grid, time_window, triple

__all__ = [
    "Disturbance",
    "DisturbanceChannel",
    "DisturbanceSet",
    "ParameterSchedule",
    "ParametricUncertainty",
    "PayloadEvent",
    "StepDisturbance",
    "Wind",
]

DisturbanceChannel: TypeAlias = Literal["x", "y", "z", "roll", "pitch", "yaw"]
StepUnit: TypeAlias = Literal["force", "acceleration", "torque"]

_FORCE_CHANNELS: tuple[str, ...] = ("x", "y", "z")
_TORQUE_CHANNELS: tuple[str, ...] = ("roll", "pitch", "yaw")
_CHANNELS: tuple[str, ...] = _FORCE_CHANNELS + _TORQUE_CHANNELS


class Disturbance(Protocol):
    """Anything that yields a (N, 6) disturbance table over a time grid."""

    def sample(self, t: np.ndarray, inertia: np.ndarray) -> np.ndarray:
        """Disturbance ``[F (N, inertial), tau (N m, body)]`` of shape (N, 6)."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description."""
        ...


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------


def _inertia_vector(inertia: Any) -> np.ndarray:
    vector = np.asarray(inertia, dtype=float)
    if vector.shape != (3,):
        raise ValueError(f"inertia must have shape (3,), got {vector.shape}")
    if not np.all(np.isfinite(vector) & (vector > 0.0)):
        raise ValueError(f"inertia must be positive and finite, got {vector.tolist()}")
    return vector


# --------------------------------------------------------------------------------------------
# disturbances
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Wind:
    """Static plus sinusoidal wind, (2-24) and (2-25), acting through translational drag.

    The wind velocity in the inertial frame is ``W(t) = W0 + dW(t)`` (2-24) with
    ``dW_i(t) = a_i sin(omega_i t + phi_i)`` (2-25).

    The force follows from the drag law of (2-7) written with the air-relative velocity,
    ``D = -K (Xdot - W) = -K Xdot + K W`` with ``K = diag(K1, K2, K3)``. The ``-K Xdot`` part
    is already in the vehicle model, so the wind adds the inertial-frame force ``F = K W(t)``
    and no torque (the rotational drag of (2-8) is taken as unaffected by wind).

    Parameters
    ----------
    w0
        Static wind ``W0`` in m/s.
    amplitude
        ``(a_x, a_y, a_z)`` in m/s.
    frequency
        ``(omega_x, omega_y, omega_z)`` in rad/s.
    phase
        ``(phi_x, phi_y, phi_z)`` in rad.
    drag
        ``(K1, K2, K3)`` in N s/m, >= 0; required because the thesis gives no values (use the
        vehicle's ``RigidBodyParams.translational_drag``).
    """

    w0: tuple[float, float, float] = (0.0, 0.0, 0.0)
    amplitude: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frequency: tuple[float, float, float] = (0.0, 0.0, 0.0)
    phase: tuple[float, float, float] = (0.0, 0.0, 0.0)
    drag: tuple[float, float, float]

    def __post_init__(self) -> None:
        for name in ("w0", "amplitude", "frequency", "phase", "drag"):
            object.__setattr__(self, name, triple(name, getattr(self, name)))
        if min(self.drag) < 0.0:
            raise ValueError(f"drag must be non-negative, got {self.drag}")

    def velocity(self, t: np.ndarray) -> np.ndarray:
        """Wind velocity ``W(t)`` of (2-24) in m/s, shape (N, 3)."""
        grid = time_grid(t)[:, None]
        gust = np.asarray(self.amplitude) * np.sin(
            np.asarray(self.frequency) * grid + np.asarray(self.phase)
        )
        return np.asarray(self.w0) + gust

    def sample(self, t: np.ndarray, inertia: np.ndarray) -> np.ndarray:
        """Disturbance table, shape (N, 6): force ``K W(t)`` and zero torque."""
        force = np.asarray(self.drag) * self.velocity(t)
        return np.hstack([force, np.zeros_like(force)])

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description with a ``"type"`` key."""
        return {
            "type": "wind",
            "w0": list(self.w0),
            "amplitude": list(self.amplitude),
            "frequency": list(self.frequency),
            "phase": list(self.phase),
            "drag": list(self.drag),
        }


@dataclass(frozen=True)
class StepDisturbance:
    """Constant disturbance on one channel in ``[start, end)``, e.g. the d = 0.5 of Section 4.5.

    Parameters
    ----------
    channel
        ``"x"``, ``"y"``, ``"z"`` (inertial force) or ``"roll"``, ``"pitch"``, ``"yaw"``
        (body torque).
    magnitude
        Size of the step, in the unit given by ``unit``.
    start
        Onset time in s.
    end
        Removal time in s (> ``start``) or ``None`` for a permanent step.
    unit
        ``"force"`` (N) is the only unit of the force channels and their default. The torque
        channels take ``"acceleration"`` (rad/s^2, default) or ``"torque"`` (N m). An
        acceleration is the ``d`` of (4-12), which enters the angular acceleration additively,
        so the applied torque is ``inertia[axis] * magnitude``: the Section 4.5 step is
        ``StepDisturbance("pitch", 0.5, 10.0)``, a torque of ``I_yy * 0.5`` from 10 s.
    """

    channel: DisturbanceChannel
    magnitude: float
    start: float
    end: float | None = None
    unit: StepUnit | None = None

    def __post_init__(self) -> None:
        if self.channel not in _CHANNELS:
            raise ValueError(f"channel {self.channel!r} unknown (valid: {', '.join(_CHANNELS)})")
        object.__setattr__(self, "magnitude", finite("magnitude", self.magnitude))
        start, end = time_window(self.start, self.end)
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)
        is_force = self.channel in _FORCE_CHANNELS
        unit = self.unit if self.unit is not None else ("force" if is_force else "acceleration")
        valid: tuple[str, ...] = ("force",) if is_force else ("acceleration", "torque")
        if unit not in valid:
            raise ValueError(
                f"unit {unit!r} not valid for channel {self.channel!r} (valid: {', '.join(valid)})"
            )
        object.__setattr__(self, "unit", unit)

    @property
    def index(self) -> int:
        """0-based column of the disturbance vector this step acts on."""
        return _CHANNELS.index(self.channel)

    def sample(self, t: np.ndarray, inertia: np.ndarray) -> np.ndarray:
        """Disturbance table, shape (N, 6), nonzero only in column :attr:`index`."""
        grid = time_grid(t)
        active = grid >= self.start
        if self.end is not None:
            active &= grid < self.end
        size = self.magnitude
        if self.unit == "acceleration":
            size *= float(_inertia_vector(inertia)[self.index - 3])
        table = np.zeros((grid.size, 6))
        table[:, self.index] = np.where(active, size, 0.0)
        return table

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description with a ``"type"`` key."""
        return {
            "type": "step",
            "channel": self.channel,
            "magnitude": self.magnitude,
            "start": self.start,
            "end": self.end,
            "unit": self.unit,
        }


@dataclass(frozen=True)
class DisturbanceSet:
    """Sum of several disturbances; an empty set is disturbance-free."""

    items: Sequence[Disturbance] = ()

    def __post_init__(self) -> None:
        items = tuple(self.items)
        for item in items:
            if not (callable(getattr(item, "sample", None)) and hasattr(item, "to_dict")):
                raise ValueError(f"{item!r} is not a disturbance (needs sample and to_dict)")
        object.__setattr__(self, "items", items)

    def sample(self, t: np.ndarray, inertia: np.ndarray) -> np.ndarray:
        """Sum of the items' tables, shape (N, 6)."""
        total = np.zeros((time_grid(t).size, 6))
        for item in self.items:
            total += item.sample(t, inertia)
        return total

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description with a ``"type"`` key."""
        return {"type": "set", "items": [item.to_dict() for item in self.items]}


# --------------------------------------------------------------------------------------------
# parameter changes
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PayloadEvent:
    """A payload picked up (``mass > 0``) or dropped (``mass < 0``) at ``time``.

    The payload is a point mass at the centre of mass, so it changes the total mass only and
    leaves the inertia unchanged (Section 4.5: +0.6 kg picked up at 0.8 m, dropped at the end).

    Parameters
    ----------
    time
        Event time in s; the new mass holds from ``time`` inclusive.
    mass
        Mass change in kg (+0.6 for a pick-up, -0.6 for a drop).
    """

    time: float
    mass: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", finite("time", self.time))
        object.__setattr__(self, "mass", finite("mass", self.mass))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description with a ``"type"`` key."""
        return {"type": "payload", "time": self.time, "mass": self.mass}


@dataclass(frozen=True)
class ParametricUncertainty:
    """Constant scaling of the true mass and inertia against the nominal ones.

    Section 4.6 sets the inertia uncertainty to 10 %, i.e. ``inertia_scale=(1.1, 1.1, 1.1)``.

    Parameters
    ----------
    mass_scale
        True airframe mass over nominal, > 0.
    inertia_scale
        True ``(I_xx, I_yy, I_zz)`` over nominal, each > 0.
    """

    mass_scale: float = 1.0
    inertia_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mass_scale", positive("mass_scale", self.mass_scale))
        object.__setattr__(
            self, "inertia_scale", positive_triple("inertia_scale", self.inertia_scale)
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description with a ``"type"`` key."""
        return {
            "type": "uncertainty",
            "mass_scale": self.mass_scale,
            "inertia_scale": list(self.inertia_scale),
        }


@dataclass(frozen=True)
class ParameterSchedule:
    """True mass and inertia over time: ``m(t) = s_m m0 + sum_k dm_k [t >= t_k]``.

    The airframe's true mass and inertia are the nominal ones scaled by ``uncertainty``;
    payload events then add or remove point masses at the centre of mass, which change the
    mass only: ``I(t) = s_I * I0`` at all times.

    Parameters
    ----------
    nominal_mass
        Nominal airframe mass m0 in kg, > 0 (1.4 kg for the Qball-X4, Table 3.1).
    nominal_inertia
        Nominal ``(I_xx, I_yy, I_zz)`` in kg m^2, each > 0.
    events
        Payload pick-ups and drops.
    uncertainty
        Scaling of the airframe parameters, or ``None`` for none.

    Raises
    ------
    ValueError
        If the mass would reach zero or less at some time (naming that time), or any value is
        invalid.
    """

    nominal_mass: float
    nominal_inertia: tuple[float, float, float]
    events: Sequence[PayloadEvent] = ()
    uncertainty: ParametricUncertainty | None = None

    def __post_init__(self) -> None:
        mass = positive("nominal_mass", self.nominal_mass)
        inertia = positive_triple("nominal_inertia", self.nominal_inertia)
        events = tuple(self.events)
        for event in events:
            if not isinstance(event, PayloadEvent):
                raise ValueError(f"{event!r} is not a PayloadEvent")
        if self.uncertainty is not None and not isinstance(self.uncertainty, ParametricUncertainty):
            raise ValueError(f"{self.uncertainty!r} is not a ParametricUncertainty")
        object.__setattr__(self, "nominal_mass", mass)
        object.__setattr__(self, "nominal_inertia", inertia)
        object.__setattr__(self, "events", events)
        current = self._base_mass
        for time in sorted({event.time for event in events}):
            current += sum(event.mass for event in events if event.time == time)
            if current <= 0.0:
                raise ValueError(f"mass drops to {current:g} kg at t = {time:g} s")

    @property
    def _base_mass(self) -> float:
        scale = 1.0 if self.uncertainty is None else self.uncertainty.mass_scale
        return scale * self.nominal_mass

    @property
    def _inertia(self) -> np.ndarray:
        scale = (1.0, 1.0, 1.0) if self.uncertainty is None else self.uncertainty.inertia_scale
        return np.asarray(scale) * np.asarray(self.nominal_inertia)

    def mass(self, t: np.ndarray) -> np.ndarray:
        """True mass in kg over a time grid, shape (N,)."""
        grid = time_grid(t)
        mass = np.full(grid.size, self._base_mass)
        for event in self.events:
            mass += np.where(grid >= event.time, event.mass, 0.0)
        return mass

    def sample(self, t: np.ndarray) -> np.ndarray:
        """True ``[m, I_xx, I_yy, I_zz]`` over a time grid, shape (N, 4)."""
        mass = self.mass(t)
        inertia = np.broadcast_to(self._inertia, (mass.size, 3))
        return np.column_stack([mass, inertia])

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description with a ``"type"`` key."""
        return {
            "type": "parameters",
            "nominal_mass": self.nominal_mass,
            "nominal_inertia": list(self.nominal_inertia),
            "events": [event.to_dict() for event in self.events],
            "uncertainty": None if self.uncertainty is None else self.uncertainty.to_dict(),
        }
