"""The record of one closed-loop run, and its atomic storage as ``.npz`` plus JSON."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from codegen import atomic_write_text, atomic_writer
from models.dynamics import RIGID_STATE_NAMES
from models.references import CHANNELS

__all__ = ["SimulationResult"]

_ARRAYS = ("t", "state", "command", "applied", "health", "reported_health", "reference",
           "disturbance", "uncertain", "invalid_command")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot store {type(value).__name__} in run metadata")


@dataclass
class SimulationResult:
    """Time series of a closed-loop run, sampled at the controller rate.

    Row ``k`` holds the state at ``t[k]`` and what the loop did over ``[t[k], t[k] + dt)``.

    Attributes
    ----------
    t
        (N,) sample times, s.
    state
        (N, 12 + m) plant state (see ``models.dynamics``).
    command
        (N, m) motor commands from the controller or allocator.
    applied
        (N, m) commands the motors received (stuck-at faults override ``command``).
    health
        (N, m) true actuator health l_c.
    reported_health
        (N, m) health the allocator and controller were told.
    reference
        (N, 6, 3) reference value, rate and acceleration for ``CHANNELS``.
    disturbance
        (N, 6) force (navigation frame) and torque (body frame).
    uncertain
        (N, 4) true [m, I_xx, I_yy, I_zz].
    invalid_command
        (N,) True where the controller produced a non-finite or wrongly shaped command (the
        previous one was held, or the allocator held its safe command).
    signals
        Whatever the controller and allocator expose (sliding variables, adaptive parameters,
        demanded and achieved virtual commands, solver status codes), each (N, ...).
    metadata
        Configuration, seeds and package versions (JSON-able).
    """

    t: np.ndarray
    state: np.ndarray
    command: np.ndarray
    applied: np.ndarray
    health: np.ndarray
    reported_health: np.ndarray
    reference: np.ndarray
    disturbance: np.ndarray
    uncertain: np.ndarray
    invalid_command: np.ndarray
    signals: dict[str, np.ndarray] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    @property
    def n_motors(self) -> int:
        """Number of motors m."""
        return int(self.command.shape[1])

    def rigid(self, name: str) -> np.ndarray:
        """A rigid-body state by name (``"z"``, ``"theta"``, ``"p"`` ...)."""
        try:
            return self.state[:, RIGID_STATE_NAMES.index(name)]
        except ValueError:
            raise ValueError(
                f"unknown state {name!r}; choose one of {', '.join(RIGID_STATE_NAMES)}"
            ) from None

    def reference_of(self, channel: str, derivative: int = 0) -> np.ndarray:
        """Reference of a channel (``"x"`` .. ``"psi"``) or one of its first two derivatives."""
        if channel not in CHANNELS:
            raise ValueError(f"unknown channel {channel!r}; choose one of {', '.join(CHANNELS)}")
        if derivative not in (0, 1, 2):
            raise ValueError(f"derivative must be 0, 1 or 2, got {derivative}")
        return self.reference[:, CHANNELS.index(channel), derivative]

    def tracking_error(self, channel: str) -> np.ndarray:
        """State minus reference for a channel."""
        return self.rigid(channel) - self.reference_of(channel)

    def save(self, directory: str | os.PathLike, *, compress: bool = False) -> tuple[Path, Path]:
        """Write ``timeseries.npz`` and ``run.json`` into ``directory``, each atomically.

        Parameters
        ----------
        directory
            Folder of the run (created if needed).
        compress
            Deflate the archive (``numpy.savez_compressed``): about a third of the size, but
            some 30 times slower to write (0.5 s for a 30 s flight at 1 kHz).

        Returns
        -------
        tuple of pathlib.Path
            Paths of the two files.
        """
        directory = Path(directory)
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays.update({f"signal:{key}": value for key, value in self.signals.items()})
        npz = directory / "timeseries.npz"
        with atomic_writer(npz) as handle:
            (np.savez_compressed if compress else np.savez)(handle, **arrays)
        meta = atomic_write_text(directory / "run.json", self.metadata_text())
        return npz, meta

    def metadata_text(self) -> str:
        """``run.json`` as :meth:`save` writes it (sorted keys; arrays, numpy scalars and
        paths as JSON values)."""
        return json.dumps(self.metadata, indent=2, sort_keys=True, default=_json_default) + "\n"

    def as_stored(self) -> SimulationResult:
        """This result as :meth:`load` would read it back after :meth:`save`: the same
        arrays, the metadata through JSON (tuples become lists, numpy scalars numbers)."""
        return SimulationResult(**{name: getattr(self, name) for name in _ARRAYS},
                                signals=dict(self.signals),
                                metadata=json.loads(self.metadata_text()))

    @classmethod
    def load(cls, directory: str | os.PathLike) -> SimulationResult:
        """Read a result written by :meth:`save`."""
        directory = Path(directory)
        with np.load(directory / "timeseries.npz") as data:
            arrays = {name: data[name] for name in _ARRAYS}
            signals = {key.split(":", 1)[1]: data[key] for key in data.files
                       if key.startswith("signal:")}
        meta_path = directory / "run.json"
        metadata: Mapping[str, Any] = json.loads(meta_path.read_text()) if meta_path.exists() \
            else {}
        return cls(**arrays, signals=signals, metadata=dict(metadata))
