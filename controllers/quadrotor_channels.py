"""The four channels of the motor-output quadrotor laws of Chapters 4 and 5.

Both chapters' laws act on the attitude (roll, pitch, yaw) and the height of a quadrotor whose
four motors set thrust and the three moments independently, ``u = E^+ nu``. What they share is
here, written once: the channel order and its rows in the reference and the virtual control,
the channels' references (with the optional x, y position loop), the quadrotor checks and
``E^+``, and each channel's control authority.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from models.references import CHANNELS as REFERENCE_CHANNELS
from models.vehicle import Vehicle

from .smc import PositionLoop

__all__ = [
    "CHANNELS",
    "CHANNEL_NAMES",
    "REFERENCE_ROWS",
    "VIRTUAL_ROWS",
    "channel_authority",
    "channel_references",
    "quadrotor_pseudo_inverse",
]

#: The channels, in the order of every per-channel gain and diagnostic: the attitude, then the
#: height.
CHANNELS: tuple[str, ...] = ("phi", "theta", "psi", "z")
#: The channels as error messages name them.
CHANNEL_NAMES = ", ".join(CHANNELS)
#: Row of the reference (``models.references.CHANNELS``) of each channel.
REFERENCE_ROWS: tuple[int, ...] = tuple(REFERENCE_CHANNELS.index(c) for c in CHANNELS)
#: Row of the virtual control (U_z, U_phi, U_theta, U_psi) each channel drives.
VIRTUAL_ROWS: tuple[int, ...] = (1, 2, 3, 0)

Symbolic = ca.SX | ca.MX


def channel_references(y: Symbolic, r: Symbolic, vehicle: Vehicle, loop: PositionLoop | None
                       ) -> tuple[Symbolic, Symbolic, Symbolic, Symbolic]:
    """Value, rate and acceleration of the four channels' references, and the six used.

    ``r`` is the (6, 3) reference flattened row-major. With a position loop, ``theta_d`` and
    ``phi_d`` come from the x, y PD law through the hover rows of (2-20), ``x'' = g theta``,
    ``y'' = -g phi`` (as for the Chapter 3 laws, Remark 3.9), with zero rate and acceleration.
    """
    ref = ca.reshape(r, 3, 6).T  # CasADi reshapes column-major
    value = ca.vertcat(*[ref[i, 0] for i in range(6)])
    rate = ca.vertcat(*[ref[i, 1] for i in range(6)])
    accel = ca.vertcat(*[ref[i, 2] for i in range(6)])
    if loop is not None:
        g = vehicle.body.gravity
        demand = [ref[i, 2] - loop.kd[i] * (y[3 + i] - ref[i, 1]) - loop.kp[i] * (y[i] - ref[i, 0])
                  for i in (0, 1)]
        theta_d, phi_d = demand[0] / g, -demand[1] / g
        value = ca.vertcat(value[0:3], phi_d, theta_d, value[5])
        rate = ca.vertcat(rate[0:3], 0.0, 0.0, rate[5])
        accel = ca.vertcat(accel[0:3], 0.0, 0.0, accel[5])
    rows = list(REFERENCE_ROWS)
    return value[rows], rate[rows], accel[rows], value


def quadrotor_pseudo_inverse(vehicle: Vehicle, laws: str) -> np.ndarray:
    """``E^+ = E' (E E')^-1`` of the vehicle's effectiveness, after the quadrotor checks.

    Raises
    ------
    ValueError
        Naming ``laws`` (e.g. "the Chapter 4 laws ... (4 motors, Fig. 4.1)"), if the vehicle
        has other than 4 motors or its effectiveness is not of rank 4.
    """
    e = vehicle.effectiveness
    if vehicle.n_motors != 4:
        raise ValueError(f"{laws} are designed for a quadrotor; {vehicle.name} has "
                         f"{vehicle.n_motors} (use an allocation design)")
    if np.linalg.matrix_rank(e) != 4:
        raise ValueError(f"the effectiveness of {vehicle.name} does not have rank 4: its motors "
                         "cannot set thrust, roll, pitch and yaw independently")
    return e.T @ np.linalg.inv(e @ e.T)


def channel_authority(vehicle: Vehicle) -> np.ndarray:
    """Largest ``|nu|`` the healthy motors produce per channel (``sum_j |E_ij| u_max``)."""
    e = np.abs(vehicle.effectiveness) * max(abs(vehicle.actuators.u_min),
                                            abs(vehicle.actuators.u_max))
    return e.sum(axis=1)[list(VIRTUAL_ROWS)]
