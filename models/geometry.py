"""Rotor geometry and the control effectiveness matrix, (2-14) to (2-18) and (6-2).

Body frame: x forward, y left, z up (the frame of Chapter 2, in which a positive pitch tilts the
thrust towards +x, so that (2-20) reads x'' = g theta). Rotor ``i`` sits at ``(x_i, y_i)``
and pushes along +z with thrust ``T_i``, so it produces the moments ``y_i T_i`` about x and
``-x_i T_i`` about y. Its reaction torque about z is ``s_i tau_i`` with ``s_i = +1`` for a
rotor spinning clockwise seen from above: the motor drives the rotor about -z and the airframe
feels the opposite torque. This reproduces (2-15) to (2-17): the front and rear rotors of the
Qball-X4 spin clockwise and enter U_psi with a plus sign.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = [
    "VIRTUAL_AXES",
    "WRENCH_AXES",
    "RotorGeometry",
    "coaxial_octorotor",
    "effectiveness_matrix",
    "flat_multirotor",
    "qball_x4_cross",
    "wrench_effectiveness",
]

#: Rows of the effectiveness matrix, in the thesis' order (2-18).
VIRTUAL_AXES: tuple[str, str, str, str] = ("U_z", "U_phi", "U_theta", "U_psi")


@dataclass(frozen=True)
class RotorGeometry:
    """Where the rotors are and which way they spin.

    Parameters
    ----------
    positions
        (m, 3) rotor hub positions in the body frame, m. The z coordinate only records
        coaxial stacking; it does not enter the moments of vertical thrust.
    spin
        (m,) +1 for a rotor spinning clockwise seen from above, -1 for counter-clockwise.
    thrust_scale
        (m,) multiplies the thrust coefficient of each rotor: 1 for an isolated rotor, below 1
        for the lower rotor of a coaxial pair working in the upper one's wake. The thesis'
        (6-2) assumes 1 for all eight rotors.
    name
        Human-readable layout name.
    axes
        (m, 3) unit thrust directions in the body frame (normalised here); None: straight up,
        ``(0, 0, 1)``, for every rotor. A tilted rotor enters the 6-row
        :func:`wrench_effectiveness`; the 4-row :func:`effectiveness_matrix` of the allocators
        and the plant needs upright rotors (it says so otherwise).
    torque_scale
        (m,) multiplies the reaction-torque coefficient of each rotor (a rotor whose moment
        ratio differs from the vehicle's); None: 1 for every rotor.
    """

    positions: np.ndarray
    spin: np.ndarray
    thrust_scale: np.ndarray
    name: str = "custom"
    axes: np.ndarray | None = None
    torque_scale: np.ndarray | None = None

    def __post_init__(self) -> None:
        positions = np.atleast_2d(np.asarray(self.positions, dtype=float))
        if positions.ndim != 2 or positions.shape[1] not in (2, 3):
            raise ValueError(f"positions must have shape (m, 2) or (m, 3), got {positions.shape}")
        if positions.shape[1] == 2:
            positions = np.column_stack([positions, np.zeros(len(positions))])
        m = positions.shape[0]
        spin = np.asarray(self.spin, dtype=float).reshape(-1)
        scale = np.asarray(self.thrust_scale, dtype=float).reshape(-1)
        if spin.shape != (m,):
            raise ValueError(f"spin needs {m} values (one per rotor), got {spin.size}")
        if scale.shape != (m,):
            raise ValueError(f"thrust_scale needs {m} values (one per rotor), got {scale.size}")
        if not np.all(np.isfinite(positions)):
            raise ValueError("positions must be finite")
        if not np.all(np.isin(spin, (-1.0, 1.0))):
            raise ValueError(f"spin values must be +1 (clockwise) or -1, got {spin.tolist()}")
        if not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError(f"thrust_scale must be positive, got {scale.tolist()}")
        axes = np.tile([0.0, 0.0, 1.0], (m, 1)) if self.axes is None else \
            np.atleast_2d(np.asarray(self.axes, dtype=float))
        if axes.shape != (m, 3):
            raise ValueError(f"axes must have shape ({m}, 3) (one per rotor), got {axes.shape}")
        norms = np.linalg.norm(axes, axis=1)
        if not np.all(np.isfinite(norms)):
            raise ValueError("axes must be finite")
        for i, norm in enumerate(norms):
            if norm <= 1e-9:
                raise ValueError(f"rotor {i + 1}: axis is a zero vector")
        axes = axes / norms[:, None]
        torque = np.ones(m) if self.torque_scale is None else \
            np.asarray(self.torque_scale, dtype=float).reshape(-1)
        if torque.shape != (m,):
            raise ValueError(f"torque_scale needs {m} values (one per rotor), got {torque.size}")
        if not np.all(np.isfinite(torque)) or np.any(torque < 0):
            raise ValueError(f"torque_scale must be non-negative, got {torque.tolist()}")
        for attr, value in (("positions", positions), ("spin", spin), ("thrust_scale", scale),
                            ("axes", axes), ("torque_scale", torque)):
            value.setflags(write=False)
            object.__setattr__(self, attr, value)

    @property
    def n_rotors(self) -> int:
        """Number of rotors m."""
        return int(self.positions.shape[0])

    @property
    def tilted(self) -> tuple[int, ...]:
        """1-based numbers of the rotors whose axis is not straight up (beyond 1e-9)."""
        off = np.abs(self.axes - np.array([0.0, 0.0, 1.0])).max(axis=1) > 1e-9
        return tuple(int(i) + 1 for i in np.flatnonzero(off))


def effectiveness_matrix(
    geometry: RotorGeometry, thrust_coefficient: float, torque_coefficient: float
) -> np.ndarray:
    """Control effectiveness B mapping rotor commands to (U_z, U_phi, U_theta, U_psi).

    Implements (2-14) to (2-17) for any layout: ``U_z = sum T_i``,
    ``U_phi = sum y_i T_i``, ``U_theta = -sum x_i T_i``, ``U_psi = sum s_i tau_i`` with
    ``T_i = thrust_coefficient * thrust_scale_i * u_i`` and ``tau_i = torque_coefficient * u_i``.
    With the Qball-X4 cross layout and the coefficients K_u, K_y it is (2-18); with the coaxial
    octorotor it is (6-2).

    Parameters
    ----------
    geometry
        Rotor layout.
    thrust_coefficient
        Thrust per unit command, N (K_u for PWM units, K_u * pwm_span for the normalised one).
    torque_coefficient
        Reaction torque per unit command, N m.

    Returns
    -------
    numpy.ndarray
        (4, m) effectiveness matrix.
    """
    _check_coefficients(thrust_coefficient, torque_coefficient)
    if geometry.tilted:
        raise ValueError(f"rotors {list(geometry.tilted)} of layout {geometry.name!r} are "
                         "tilted: their lateral force needs force allocation, which the 4-row "
                         "model (U_z, U_phi, U_theta, U_psi) of the allocators and the plant "
                         "does not do (see wrench_effectiveness for the 6-row matrix)")
    thrust = thrust_coefficient * geometry.thrust_scale
    x, y = geometry.positions[:, 0], geometry.positions[:, 1]
    # torque_scale is 1 unless a rotor says otherwise, and x * 1.0 is x exactly: (2-17).
    torque = torque_coefficient * geometry.spin * geometry.torque_scale
    return np.vstack([thrust, y * thrust, -x * thrust, torque])


#: Rows of :func:`wrench_effectiveness`: body-frame force (N) and moment (N m).
WRENCH_AXES: tuple[str, ...] = ("F_x", "F_y", "F_z", "M_x", "M_y", "M_z")


def wrench_effectiveness(
    geometry: RotorGeometry, thrust_coefficient: float, torque_coefficient: float
) -> np.ndarray:
    """The 6-row force and moment effectiveness of any layout, tilted rotors included.

    Rotor i pushes along its unit axis ``a_i`` with ``T_i = thrust_coefficient thrust_scale_i
    u_i`` and its reaction torque acts along the axis, ``s_i tau_i a_i`` with
    ``tau_i = torque_coefficient torque_scale_i u_i`` (``s_i = +1`` clockwise seen from above
    the rotor): force ``T_i a_i``, moment ``T_i (p_i x a_i) + s_i tau_i a_i``. For upright
    rotors rows ``F_z, M_x, M_y, M_z`` are :func:`effectiveness_matrix` ((2-14) to (2-17)).

    Returns
    -------
    numpy.ndarray
        (6, m), rows :data:`WRENCH_AXES`.
    """
    _check_coefficients(thrust_coefficient, torque_coefficient)
    thrust = thrust_coefficient * geometry.thrust_scale
    torque = torque_coefficient * geometry.spin * geometry.torque_scale  # as the 4 rows
    a, p = geometry.axes, geometry.positions
    force = thrust[:, None] * a
    moment = thrust[:, None] * np.cross(p, a) + torque[:, None] * a
    return np.vstack([force.T, moment.T])


def _check_coefficients(thrust_coefficient: float, torque_coefficient: float) -> None:
    for name, value in (("thrust_coefficient", thrust_coefficient),
                        ("torque_coefficient", torque_coefficient)):
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be positive and finite, got {value!r}")


def qball_x4_cross(arm_length: float = 0.2) -> RotorGeometry:
    """The Qball-X4 cross layout of Fig. 2.2.

    Motor 1 rear, 2 front (both clockwise), 3 left, 4 right (both counter-clockwise), so that
    (2-15) U_phi = L_d (T3 - T4) and (2-16) U_theta = L_d (T1 - T2).
    """
    L = _check_arm(arm_length)
    positions = [(-L, 0.0), (L, 0.0), (0.0, L), (0.0, -L)]
    return RotorGeometry(positions, spin=[1, 1, -1, -1], thrust_scale=np.ones(4),
                         name="qball-x4-cross")


def coaxial_octorotor(
    arm_length: float = 0.2, stack_offset: float = 0.05, lower_thrust_scale: float = 1.0
) -> RotorGeometry:
    """The coaxial octorotor of Fig. 6.1: motors 5-8 under motors 1-4, spinning the other way.

    Parameters
    ----------
    arm_length
        L_d, m.
    stack_offset
        Vertical distance of the lower rotors below the upper ones, m (recorded, not used by
        the moments).
    lower_thrust_scale
        Thrust efficiency of the lower rotors; 1 reproduces (6-2).
    """
    upper = qball_x4_cross(arm_length)
    lower_pos = upper.positions - np.array([0.0, 0.0, stack_offset])
    return RotorGeometry(
        positions=np.vstack([upper.positions, lower_pos]),
        spin=np.concatenate([upper.spin, -upper.spin]),
        thrust_scale=np.concatenate([np.ones(4), np.full(4, lower_thrust_scale)]),
        name="coaxial-octorotor",
    )


def flat_multirotor(n_rotors: int, arm_length: float, *, first_angle_deg: float = 0.0,
                    first_spin: int = 1) -> RotorGeometry:
    """A flat layout: ``n_rotors`` evenly spaced on a circle with alternating spin.

    Rotor 1 sits at ``first_angle_deg`` from the body x axis (0 = straight ahead) and the
    numbering runs counter-clockwise seen from above; 6 gives a flat hexarotor, 8 a flat
    octorotor, 4 with 45 degrees an X quadrotor.
    """
    if n_rotors < 4 or n_rotors % 2:
        raise ValueError(f"a flat layout needs an even number of rotors >= 4, got {n_rotors}")
    if first_spin not in (-1, 1):
        raise ValueError(f"first_spin must be +1 or -1, got {first_spin}")
    L = _check_arm(arm_length)
    angles = np.deg2rad(first_angle_deg) + 2.0 * np.pi * np.arange(n_rotors) / n_rotors
    positions = np.column_stack([L * np.cos(angles), L * np.sin(angles)])
    spin = first_spin * (-1.0) ** np.arange(n_rotors)
    return RotorGeometry(positions, spin=spin, thrust_scale=np.ones(n_rotors),
                         name=f"flat-{n_rotors}")


def _check_arm(arm_length: float) -> float:
    if not math.isfinite(arm_length) or arm_length <= 0:
        raise ValueError(f"arm_length must be positive and finite, got {arm_length!r}")
    return float(arm_length)
