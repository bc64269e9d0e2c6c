"""What the allocator and controller are told about actuator health.

A fault-tolerant scheme is only as good as its fault information. These reporters turn the
true health table of a run into the health the control system is told, vectorised over the
time grid (no per-step Python work). Motors are named by their 1-based numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["FAILURE_POLICIES", "HealthInformation", "NoInformation", "PartialInformation",
           "PerfectInformation", "StopOpposite", "opposite_motors"]

#: PX4's ``CA_FAILURE_MODE`` choices for a failed motor: "remove" takes it out of the
#: allocation (what the fault information tells the allocator anyway); "remove-opposite" also
#: stops the motor opposite it (:class:`StopOpposite`), which keeps a symmetric yaw balance on
#: a hexa or octo at the cost of one more motor.
FAILURE_POLICIES: tuple[str, ...] = ("remove", "remove-opposite")


class HealthInformation(Protocol):
    """Maps the true health table to the reported one."""

    def report(self, t: np.ndarray, health: np.ndarray) -> np.ndarray:
        """Reported health, shape (N, m), for true health (N, m) at times t (N,)."""
        ...

    def to_dict(self) -> dict:
        """JSON-able description."""
        ...


@dataclass(frozen=True)
class PerfectInformation:
    """Reports the true health after a detection delay (s); healthy before it is known."""

    delay: float = 0.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.delay) or self.delay < 0:
            raise ValueError(f"delay must be non-negative and finite, got {self.delay}")

    def report(self, t: np.ndarray, health: np.ndarray) -> np.ndarray:
        """Health delayed by ``delay`` (zero-order hold on the time grid)."""
        if self.delay == 0.0:
            return health.copy()
        idx = np.searchsorted(t, t - self.delay, side="right") - 1
        reported = np.ones_like(health)
        known = idx >= 0
        reported[known] = health[idx[known]]
        return reported

    def to_dict(self) -> dict:
        """JSON-able description."""
        return {"type": "perfect", "delay": self.delay}


@dataclass(frozen=True)
class PartialInformation:
    """Reports the true health of the listed motors only; the others look healthy.

    Models an incomplete diagnosis, for example the allocator being told of motor 1's failure
    but not of motor 5's loss of effectiveness (Section 6.3.1, the virtual-control error of
    (6-14)).
    """

    motors: tuple[int, ...]

    def __post_init__(self) -> None:
        for motor in self.motors:
            if int(motor) != motor or motor < 1:
                raise ValueError(f"motor {motor} is not a 1-based motor number")

    def report(self, t: np.ndarray, health: np.ndarray) -> np.ndarray:
        """True health on ``motors``, 1 elsewhere."""
        m = health.shape[1]
        for motor in self.motors:
            if motor > m:
                raise ValueError(f"motor {motor} out of range 1..{m}")
        reported = np.ones_like(health)
        cols = [motor - 1 for motor in self.motors]
        reported[:, cols] = health[:, cols]
        return reported

    def to_dict(self) -> dict:
        """JSON-able description."""
        return {"type": "partial", "motors": list(self.motors)}


@dataclass(frozen=True)
class NoInformation:
    """Reports every motor healthy: a scheme without fault diagnosis."""

    def report(self, t: np.ndarray, health: np.ndarray) -> np.ndarray:
        """All ones."""
        return np.ones_like(health)

    def to_dict(self) -> dict:
        """JSON-able description."""
        return {"type": "none"}


def opposite_motors(positions: np.ndarray) -> tuple[int, ...]:
    """For each rotor, the 1-based number of the rotor opposite it: the one nearest to its
    position mirrored through the vertical axis, ``(-x, -y, z)`` (a coaxial partner, above or
    below, is not opposite).

    Raises
    ------
    ValueError
        If some rotor has no distinct opposite (an odd layout): name it.
    """
    p = np.asarray(positions, dtype=float)
    out = []
    for i, (x, y, z) in enumerate(p):
        distance = np.linalg.norm(p - np.array([-x, -y, z]), axis=1)
        distance[i] = np.inf
        j = int(np.argmin(distance))
        if not np.isfinite(distance[j]) or distance[j] > 0.25 * max(np.hypot(x, y), 1e-9):
            raise ValueError(f"motor {i + 1} has no motor opposite it (none within 25 % of its "
                             "arm of the mirrored position)")
        out.append(j + 1)
    return tuple(out)


@dataclass(frozen=True)
class StopOpposite:
    """PX4's "remove-opposite" failure policy on top of another fault information: when a
    motor is reported failed, the motor opposite it is reported failed too, so the allocator
    pins it at its preferred command (stopped, for ``u_pref = 0``).

    Parameters
    ----------
    inner
        The fault information this policy acts on.
    opposite
        1-based opposite of each motor (:func:`opposite_motors`).
    failed_below
        Reported health below which a motor counts as failed (the allocators' threshold,
        :data:`allocation.rules.FAILED_BELOW`).
    """

    inner: HealthInformation
    opposite: tuple[int, ...]
    failed_below: float

    def report(self, t: np.ndarray, health: np.ndarray) -> np.ndarray:
        """The inner report with each failed motor's opposite set to 0."""
        reported = np.array(self.inner.report(t, health), dtype=float)
        if len(self.opposite) != reported.shape[1]:
            raise ValueError(f"opposite names {len(self.opposite)} motors, the vehicle has "
                             f"{reported.shape[1]}")
        failed = reported < self.failed_below
        for j, partner in enumerate(self.opposite):
            reported[failed[:, j], partner - 1] = 0.0
        return reported

    def to_dict(self) -> dict:
        """JSON-able description."""
        return {"type": "stop-opposite", "inner": self.inner.to_dict(),
                "opposite": list(self.opposite)}
