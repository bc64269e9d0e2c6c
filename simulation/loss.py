"""When a flight counts as lost and why: the ground, a tilt, the error envelope, a NaN state.

A run that looks complete must be one: a vehicle that falls through the ground plane, tilts
over, or leaves the envelope of position and attitude error around its reference is lost, with
the time and the :class:`LossReason`. The simulator checks tilt and
finiteness in its loop (they stop the integration); ground and envelope are checked on the
stored trajectory, which gives the same first violation because the trajectory up to it does
not depend on what comes after.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from models.validation import finite, positive

__all__ = ["GROUND_TOLERANCE", "LossCriteria", "LossReason", "first_loss"]


class LossReason(StrEnum):
    """Why a flight was lost (``metadata["lost_control_reason"]``).

    ``GROUND``
        The vehicle went through the ground plane, moving down.
    ``TILT``
        Roll or pitch beyond the tilt limit.
    ``ENVELOPE``
        A position or attitude tracking error beyond the scenario's envelope.
    ``NON_FINITE``
        The state became NaN or infinite.
    """

    GROUND = "ground"
    TILT = "tilt"
    ENVELOPE = "envelope"
    NON_FINITE = "non_finite"


#: A vehicle this far below the ground plane, moving down, has hit it (no contact model: a
#: hover trim at ground level may dip by round-off).
GROUND_TOLERANCE = 0.01

_POSITION, _ATTITUDE = slice(0, 3), slice(6, 9)


@dataclass(frozen=True)
class LossCriteria:
    """The envelope of a flight.

    Parameters
    ----------
    ground
        Height of the ground plane, m (z up); None for no ground.
    max_tilt
        Roll or pitch beyond which the vehicle has tilted over, rad (89 degrees: the Euler
        kinematics (2-3) are singular at 90 degrees of pitch).
    max_position_error
        Largest tracking error in x, y and z, m (``inf`` for a channel left free). By default
        x and y are free, since most references (all the thesis' pitch cases) command attitude
        and height and let the position drift; a position-tracking scenario bounds them.
    max_attitude_error
        Largest tracking error in roll, pitch and yaw, rad (yaw free by default, so that a
        vehicle that gives up yaw is not called lost).
    """

    ground: float | None = 0.0
    max_tilt: float = math.radians(89.0)
    max_position_error: tuple[float, float, float] = (math.inf, math.inf, 5.0)
    max_attitude_error: tuple[float, float, float] = (math.radians(60.0), math.radians(60.0),
                                                      math.inf)

    def __post_init__(self) -> None:
        if self.ground is not None:
            object.__setattr__(self, "ground", finite("ground", self.ground))
        object.__setattr__(self, "max_tilt", positive("max_tilt", self.max_tilt))
        for name in ("max_position_error", "max_attitude_error"):
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != 3 or not all(v > 0 and not math.isnan(v) for v in values):
                raise ValueError(f"{name} needs 3 positive values (inf for a free channel), "
                                 f"got {getattr(self, name)!r}")
            object.__setattr__(self, name, values)

    def to_dict(self) -> dict[str, object]:
        """JSON-able description (inf as None)."""
        def clean(values: tuple[float, ...]) -> list[float | None]:
            return [None if math.isinf(v) else v for v in values]

        return {"ground": self.ground, "max_tilt": self.max_tilt,
                "max_position_error": clean(self.max_position_error),
                "max_attitude_error": clean(self.max_attitude_error)}


def first_loss(criteria: LossCriteria, states: np.ndarray,
               reference: np.ndarray) -> tuple[int, LossReason] | None:
    """The first stored state that hits the ground or leaves the error envelope.

    Parameters
    ----------
    criteria
        The envelope.
    states
        (n, >= 12) states, rigid-body part first (x, y, z, vx, vy, vz, phi, theta, psi, ...).
    reference
        (n, 6, 3) reference (channels x, y, z, phi, theta, psi; value first).

    Returns
    -------
    tuple or None
        ``(index, reason)`` of the first violation, ground before envelope at the same index;
        None if the trajectory stays inside.
    """
    hits = []
    if criteria.ground is not None:
        ground = (states[:, 2] < criteria.ground - GROUND_TOLERANCE) & (states[:, 5] < 0.0)
        hits.append((ground, LossReason.GROUND))
    position = np.abs(states[:, _POSITION] - reference[:, 0:3, 0]) > criteria.max_position_error
    attitude = np.abs(states[:, _ATTITUDE] - reference[:, 3:6, 0]) > criteria.max_attitude_error
    hits.append((position.any(axis=1) | attitude.any(axis=1), LossReason.ENVELOPE))
    first = None
    for mask, reason in hits:
        index = int(np.argmax(mask)) if mask.any() else None
        if index is not None and (first is None or index < first[0]):
            first = (index, reason)
    return first
