"""Seeded noise: on the measured rigid-body states, and on the commands the motors are applied.

Both are drawn whole before a flight from a ``numpy.random.Generator`` of their own seed, so a
run is reproducible, the simulator tabulates them like every other time-only input, and either
engine adds the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import RIGID_STATE_NAMES

__all__ = ["ActuatorNoise", "MeasurementNoise"]


@dataclass(frozen=True)
class MeasurementNoise:
    """White Gaussian noise added to the 12 measured rigid-body states.

    Parameters
    ----------
    std
        Standard deviation per state (12 values, in the order of ``RIGID_STATE_NAMES``) or one
        value for all.
    seed
        Seed of the ``numpy.random.Generator`` that draws the whole sequence at once, so a run
        is reproducible and the loop does no per-step random-number work.
    """

    std: tuple[float, ...] | float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        std = np.broadcast_to(np.asarray(self.std, dtype=float), (12,))
        if not np.all(np.isfinite(std)) or np.any(std < 0):
            raise ValueError(f"noise std must be non-negative and finite, got {self.std}")

    @property
    def std_vector(self) -> np.ndarray:
        """Standard deviation of each of the 12 states."""
        return np.broadcast_to(np.asarray(self.std, dtype=float), (12,)).copy()

    def sample(self, n_steps: int) -> np.ndarray:
        """(n_steps, 12) noise sequence."""
        rng = np.random.default_rng(self.seed)
        return rng.standard_normal((n_steps, 12)) * self.std_vector

    def to_dict(self) -> dict:
        """JSON-able description."""
        return {"std": dict(zip(RIGID_STATE_NAMES, self.std_vector.tolist(), strict=True)),
                "seed": self.seed}


@dataclass(frozen=True)
class ActuatorNoise:
    """White Gaussian noise added to the normalised command each motor is applied.

    Section 5.4.1: "noises are added to actuators to make the diagnosis process more
    challenging and closer to practical cases". The noise acts where the command reaches the
    motor, after the control system (which knows only the command it sent) and before the
    motor lag and the ESC's clip of (2-12); a stuck motor (``models.faults.StuckAt``) stays at
    its frozen value.

    Parameters
    ----------
    std
        Standard deviation per control period, in units of the normalised command (one value
        for every motor, or one per motor).
    seed
        Seed of the ``numpy.random.Generator`` that draws the whole sequence at once.
    """

    std: tuple[float, ...] | float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        std = np.asarray(self.std, dtype=float)
        if std.ndim > 1 or std.size == 0 or not np.all(np.isfinite(std)) or np.any(std < 0):
            raise ValueError(f"actuator noise std must be one or one per motor non-negative "
                             f"finite value(s), got {self.std}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ValueError(f"actuator noise seed must be an integer, got {self.seed!r}")
        object.__setattr__(self, "std", float(std) if std.ndim == 0
                           else tuple(float(v) for v in std))

    def std_vector(self, n_motors: int) -> np.ndarray:
        """Standard deviation of each of ``n_motors`` motors.

        Raises
        ------
        ValueError
            If per-motor values are given for another number of motors.
        """
        std = np.asarray(self.std, dtype=float)
        if std.ndim == 1 and std.size != n_motors:
            raise ValueError(f"actuator noise has {std.size} std values, the vehicle "
                             f"{n_motors} motors")
        return np.broadcast_to(std, (n_motors,)).copy()

    def sample(self, n_steps: int, n_motors: int) -> np.ndarray:
        """(n_steps, n_motors) noise sequence, row by row from the seed's generator."""
        rng = np.random.default_rng(self.seed)
        return rng.standard_normal((n_steps, n_motors)) * self.std_vector(n_motors)

    def to_dict(self) -> dict:
        """JSON-able description."""
        return {"type": "actuator_noise",
                "std": self.std if isinstance(self.std, float) else list(self.std),
                "seed": int(self.seed)}
