"""Seeded measurement noise on the rigid-body states."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dynamics import RIGID_STATE_NAMES

__all__ = ["MeasurementNoise"]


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
