"""Physical and actuator parameters of the studied vehicles.

The Qball-X4 defaults are those of Table 3.1 of the thesis. Values the thesis does not give
(drag coefficients K1..K6, rotor inertia I_r, maximum rotor speed, the octorotor's mass and
inertia) are assumptions, each documented at its field and in ``docs/theory.md``.

The per-motor thrust limit is a vehicle parameter of its own
(:meth:`ActuatorParams.from_max_thrust`): the thesis' K_u = 120 N on the ESCs' 0.05 duty-cycle
span gives 6 N, while
its Table 4.4 needs at least 7.66 N. Both readings are named in :data:`QBALL_X4_CALIBRATIONS`
(``docs/theory.md``, "Thrust margin").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np

from .validation import positive, require_non_negative, require_positive

__all__ = [
    "QBALL_X4_CALIBRATIONS",
    "ActuatorParams",
    "RigidBodyParams",
    "octorotor_rigid_body",
    "qball_x4_actuators",
    "qball_x4_max_thrust",
    "qball_x4_rigid_body",
]

#: Named per-motor thrust limits of the Qball-X4, N (``docs/theory.md``, "Thrust margin").
#: ``"pwm-span"``: K_u = 120 N on the ESCs' duty-cycle span 0.05, the literal reading of
#: Table 3.1 (6 N; the default of :class:`ActuatorParams`). ``"table-4.4"``: the smallest round
#: limit consistent with the thesis' flight results, whose 50 % loss on motor 1 flown at a peak
#: command of 0.8959 needs at least 3.43 N / (0.5 * 0.8959) = 7.66 N per motor (8 N).
QBALL_X4_CALIBRATIONS: Mapping[str, float] = MappingProxyType({
    "pwm-span": 6.0,
    "table-4.4": 8.0,
})


@dataclass(frozen=True)
class RigidBodyParams:
    """Mass, inertia and drag of a multirotor airframe, (2-5) to (2-10).

    Parameters
    ----------
    mass
        Total mass m in kg (Table 3.1: 1.4 kg for the Qball-X4).
    inertia
        Principal moments (I_xx, I_yy, I_zz) in kg m^2 (Table 3.1: 0.03, 0.03, 0.04).
    arm_length
        L_d in m, distance of each motor from the centre of mass (Table 3.1: 0.2 m). It scales
        the rotational drag of roll and pitch in (2-9).
    translational_drag
        (K1, K2, K3) in N s/m of (2-7). Not given by the thesis; 0.01 N s/m is assumed, the
        order of magnitude identified for small quadrotors (e.g. Bouabdallah 2007).
    rotational_drag
        (K4, K5, K6) of (2-9): roll and pitch drag are K4 L_d and K5 L_d (N m s), yaw drag K6
        (N m s). Not given by the thesis; 0.012 is assumed for each.
    rotor_inertia
        I_r in kg m^2, moment of inertia of one propeller about its axis (2-9). Not given by
        the thesis; 3.0e-5 kg m^2 is assumed for a 10-inch propeller with its rotor bell.
    gravity
        g in m/s^2 (Table 3.1: 9.8).
    products_of_inertia
        Off-diagonal entries (J_xy, J_xz, J_yz) of the inertia tensor in the body frame,
        kg m^2; the thesis' vehicles have principal axes (zeros). ``inertia`` then holds the
        diagonal, and the whole tensor must be positive definite.
    """

    mass: float = 1.4
    inertia: tuple[float, float, float] = (0.03, 0.03, 0.04)
    arm_length: float = 0.2
    translational_drag: tuple[float, float, float] = (0.01, 0.01, 0.01)
    rotational_drag: tuple[float, float, float] = (0.012, 0.012, 0.012)
    rotor_inertia: float = 3.0e-5
    gravity: float = 9.8
    products_of_inertia: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        require_positive("mass", self.mass)
        require_positive("arm_length", self.arm_length)
        require_positive("gravity", self.gravity)
        require_non_negative("rotor_inertia", self.rotor_inertia)
        for name, values in (
            ("inertia", self.inertia),
            ("translational_drag", self.translational_drag),
            ("rotational_drag", self.rotational_drag),
        ):
            if len(values) != 3:
                raise ValueError(f"{name} needs 3 values, got {len(values)}")
            check = require_positive if name == "inertia" else require_non_negative
            for axis, value in zip("xyz", values, strict=True):
                check(f"{name}[{axis}]", float(value))
        if len(self.products_of_inertia) != 3:
            raise ValueError("products_of_inertia needs 3 values (J_xy, J_xz, J_yz)")
        if any(p != 0.0 for p in self.products_of_inertia):
            if not all(math.isfinite(float(p)) for p in self.products_of_inertia):
                raise ValueError("products_of_inertia must be finite")
            if np.linalg.eigvalsh(self.inertia_tensor).min() <= 0.0:
                raise ValueError("the inertia tensor (inertia and products_of_inertia) is not "
                                 "positive definite")

    @property
    def inertia_tensor(self) -> np.ndarray:
        """The 3x3 inertia tensor in the body frame, kg m^2."""
        (jxx, jyy, jzz), (jxy, jxz, jyz) = self.inertia, self.products_of_inertia
        return np.array([[jxx, jxy, jxz], [jxy, jyy, jyz], [jxz, jyz, jzz]], dtype=float)

    @property
    def inertia_vector(self) -> np.ndarray:
        """(I_xx, I_yy, I_zz) as an array."""
        return np.asarray(self.inertia, dtype=float)

    @property
    def uncertain_vector(self) -> np.ndarray:
        """The nominal values of the dynamics' uncertain-parameter input [m, Ixx, Iyy, Izz]."""
        return np.array([self.mass, *self.inertia], dtype=float)

    def without_drag(self) -> RigidBodyParams:
        """A copy with all drag coefficients set to zero (the assumption behind (2-20))."""
        return RigidBodyParams(
            mass=self.mass,
            inertia=self.inertia,
            arm_length=self.arm_length,
            translational_drag=(0.0, 0.0, 0.0),
            rotational_drag=(0.0, 0.0, 0.0),
            rotor_inertia=self.rotor_inertia,
            gravity=self.gravity,
            products_of_inertia=self.products_of_inertia,
        )


@dataclass(frozen=True)
class ActuatorParams:
    """Motor and propeller model of (2-11) to (2-13), on a normalised command.

    The thesis gives thrust and torque gains per unit of PWM duty cycle (K_u = 120 N,
    K_y = 4 N m). The Qball-X4's ESCs use the duty-cycle span 0.05 to 0.10, so the normalised
    command u in [0, 1] maps to a PWM change of ``pwm_span`` u and one motor produces at most
    K_u * pwm_span = 6 N of thrust and K_y * pwm_span = 0.2 N m of yaw torque. See
    ``docs/theory.md`` for the derivation.

    The per-motor thrust limit ``max_thrust`` is the parameter that decides which of the
    thesis' fault cases are flyable; :meth:`from_max_thrust` sets it directly and
    :data:`QBALL_X4_CALIBRATIONS` names the Qball-X4 readings (6 N, the default here, and 8 N,
    consistent with the thesis' Table 4.4).

    Parameters
    ----------
    thrust_gain
        K_u in N per unit PWM (Table 3.1: 120 N).
    torque_gain
        K_y in N m per unit PWM (Table 3.1: 4 N m).
    pwm_span
        Duty-cycle span that the normalised command covers (0.05 for 0.05-0.10); sets the
        per-motor limits ``max_thrust`` and ``max_torque`` (see :meth:`from_max_thrust`).
    bandwidth
        Motor bandwidth omega of the first-order lag (2-11), (2-12), in rad/s (Table 3.1: 15).
    max_speed
        Rotor speed at full command, rad/s, used only for the gyroscopic term of (2-9).
        Not given by the thesis; 700 rad/s (about 6700 rpm) is assumed, with speed taken
        proportional to the lagged command (the ESC maps throttle to speed about linearly).
    u_min, u_max
        Limits of the normalised command (0 and 1).
    """

    thrust_gain: float = 120.0
    torque_gain: float = 4.0
    pwm_span: float = 0.05
    bandwidth: float = 15.0
    max_speed: float = 700.0
    u_min: float = 0.0
    u_max: float = 1.0

    def __post_init__(self) -> None:
        require_positive("thrust_gain", self.thrust_gain)
        require_positive("torque_gain", self.torque_gain)
        require_positive("pwm_span", self.pwm_span)
        require_positive("bandwidth", self.bandwidth)
        require_non_negative("max_speed", self.max_speed)
        if not (math.isfinite(self.u_min) and math.isfinite(self.u_max)):
            raise ValueError("u_min and u_max must be finite")
        if self.u_min >= self.u_max:
            raise ValueError(f"u_min {self.u_min} must be below u_max {self.u_max}")

    @classmethod
    def from_max_thrust(cls, max_thrust: float, **others: Any) -> ActuatorParams:
        """Motors whose full command gives ``max_thrust`` newtons each.

        Sets ``pwm_span = max_thrust / thrust_gain``: the normalised command covers a longer
        (or shorter) PWM span, K_u stays Table 3.1's. Thrust (2-11) and yaw torque (2-13) are
        both proportional to the same lagged PWM input u*_i (2-12), so the yaw torque at full
        command, K_y * pwm_span, scales with the thrust: the torque-to-thrust ratio
        K_y / K_u (1/30 m with Table 3.1) is kept. ``max_speed`` (used only by the small
        gyroscopic term) is not changed.

        Parameters
        ----------
        max_thrust
            Thrust of one healthy motor at full command, N (> 0, finite).
        **others
            Any other field (``thrust_gain``, ``torque_gain``, ``bandwidth``, ``u_max``, ...);
            not ``pwm_span``, which ``max_thrust`` sets.

        Raises
        ------
        ValueError
            If ``max_thrust`` is not a positive finite number, ``pwm_span`` is also given, or
            another field is invalid.

        Examples
        --------
        >>> a = ActuatorParams.from_max_thrust(8.0, bandwidth=100.0)
        >>> round(a.max_thrust, 12), round(a.max_torque, 12), a.bandwidth
        (8.0, 0.266666666667, 100.0)
        """
        thrust = positive("max_thrust", max_thrust)
        if "pwm_span" in others:
            raise ValueError("give max_thrust or pwm_span, not both (max_thrust sets the span)")
        gain = others.get("thrust_gain", cls.thrust_gain)
        require_positive("thrust_gain", gain)
        return cls(pwm_span=thrust / gain, **others)

    @property
    def max_thrust(self) -> float:
        """Thrust of one healthy motor at full command, K_u * pwm_span (N)."""
        return self.thrust_gain * self.pwm_span

    @property
    def max_torque(self) -> float:
        """Yaw reaction torque of one healthy motor at full command, K_y * pwm_span (N m)."""
        return self.torque_gain * self.pwm_span


def qball_x4_rigid_body() -> RigidBodyParams:
    """Airframe of the Quanser Qball-X4, Table 3.1."""
    return RigidBodyParams()


def qball_x4_max_thrust(calibration: str) -> float:
    """The per-motor thrust limit (N) of a named Qball-X4 calibration.

    Raises
    ------
    ValueError
        If ``calibration`` is not a key of :data:`QBALL_X4_CALIBRATIONS` (the message lists
        them).
    """
    try:
        return QBALL_X4_CALIBRATIONS[calibration]
    except (KeyError, TypeError):
        known = ", ".join(f"{name!r} ({value:g} N)"
                          for name, value in QBALL_X4_CALIBRATIONS.items())
        raise ValueError(f"unknown Qball-X4 calibration {calibration!r}; known: {known}") \
            from None


def qball_x4_actuators(calibration: str | None = None, **others: Any) -> ActuatorParams:
    """Motors of the Quanser Qball-X4, Table 3.1, on the normalised command.

    Parameters
    ----------
    calibration
        A key of :data:`QBALL_X4_CALIBRATIONS` fixing the per-motor thrust limit; None keeps
        :class:`ActuatorParams`' span (0.05, i.e. 6 N, the ``"pwm-span"`` reading).
    **others
        Other :class:`ActuatorParams` fields (``bandwidth``, ``u_max``, ...).

    Examples
    --------
    >>> qball_x4_actuators().max_thrust, qball_x4_actuators("table-4.4").max_thrust
    (6.0, 8.0)
    """
    if calibration is None:
        return ActuatorParams(**others)
    return ActuatorParams.from_max_thrust(qball_x4_max_thrust(calibration), **others)


def octorotor_rigid_body() -> RigidBodyParams:
    """Airframe of the coaxial octorotor of Chapter 6 (a Qball-X4 with four added motors).

    The thesis gives no parameters for it. Assumed: each added motor, ESC and propeller weighs
    0.06 kg and sits on the arm tip (L_d = 0.2 m) just below the original one, and the mounts
    add 0.06 kg at the centre, so m = 1.4 + 4 * 0.06 + 0.06 = 1.7 kg. The point masses add
    2 * 0.06 * 0.2^2 = 0.0048 kg m^2 to I_xx and I_yy and 4 * 0.06 * 0.2^2 = 0.0096 kg m^2
    to I_zz.
    """
    return RigidBodyParams(mass=1.7, inertia=(0.0348, 0.0348, 0.0496))
