"""What the allocator and controller are told about actuator health.

A fault-tolerant scheme is only as good as its fault information. These reporters turn the
true health table of a run into the health the control system is told, vectorised over the
time grid (no per-step Python work). Motors are named by their 1-based numbers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["HealthInformation", "NoInformation", "PartialInformation", "PerfectInformation"]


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
