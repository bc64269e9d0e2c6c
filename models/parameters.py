"""Physical and actuator parameters of the studied vehicles.

The Qball-X4 defaults are those of Table 3.1 of the thesis. Values the thesis does not give
(drag coefficients K1..K6, rotor inertia I_r, maximum rotor speed, the octorotor's mass and
inertia) are assumptions, each documented at its field and in ``docs/theory.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .validation import require_non_negative, require_positive

__all__ = [
    "ActuatorParams",
    "RigidBodyParams",
    "octorotor_rigid_body",
    "qball_x4_actuators",
    "qball_x4_rigid_body",
]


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
    """

    mass: float = 1.4
    inertia: tuple[float, float, float] = (0.03, 0.03, 0.04)
    arm_length: float = 0.2
    translational_drag: tuple[float, float, float] = (0.01, 0.01, 0.01)
    rotational_drag: tuple[float, float, float] = (0.012, 0.012, 0.012)
    rotor_inertia: float = 3.0e-5
    gravity: float = 9.8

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
        )


@dataclass(frozen=True)
class ActuatorParams:
    """Motor and propeller model of (2-11) to (2-13), on a normalised command.

    The thesis gives thrust and torque gains per unit of PWM duty cycle (K_u = 120 N,
    K_y = 4 N m). The Qball-X4's ESCs use the duty-cycle span 0.05 to 0.10, so the normalised
    command u in [0, 1] maps to a PWM change of ``pwm_span`` u and one motor produces at most
    K_u * pwm_span = 6 N of thrust and K_y * pwm_span = 0.2 N m of yaw torque. See
    ``docs/theory.md`` for the derivation.

    Parameters
    ----------
    thrust_gain
        K_u in N per unit PWM (Table 3.1: 120 N).
    torque_gain
        K_y in N m per unit PWM (Table 3.1: 4 N m).
    pwm_span
        Duty-cycle span that the normalised command covers (0.05 for 0.05-0.10).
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


def qball_x4_actuators() -> ActuatorParams:
    """Motors of the Quanser Qball-X4, Table 3.1, on the normalised command."""
    return ActuatorParams()


def octorotor_rigid_body() -> RigidBodyParams:
    """Airframe of the coaxial octorotor of Chapter 6 (a Qball-X4 with four added motors).

    The thesis gives no parameters for it. Assumed: each added motor, ESC and propeller weighs
    0.06 kg and sits on the arm tip (L_d = 0.2 m) just below the original one, and the mounts
    add 0.06 kg at the centre, so m = 1.4 + 4 * 0.06 + 0.06 = 1.7 kg. The point masses add
    2 * 0.06 * 0.2^2 = 0.0048 kg m^2 to I_xx and I_yy and 4 * 0.06 * 0.2^2 = 0.0096 kg m^2
    to I_zz.
    """
    return RigidBodyParams(mass=1.7, inertia=(0.0348, 0.0348, 0.0496))
