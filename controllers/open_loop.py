"""The open loop: fixed motor commands, no feedback (what an uncompensated fault does)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import casadi as ca
import numpy as np

from .base import FusedLaw

__all__ = ["OpenLoop"]


@dataclass
class OpenLoop:
    """A controller that holds fixed motor commands (no feedback, no compensation).

    It runs in either engine; its fused form is a CasADi step that returns the command.
    """

    command: np.ndarray
    output: Literal["motor", "virtual"] = "motor"
    _fused: tuple[bytes, FusedLaw] | None = field(default=None, init=False, repr=False,
                                                   compare=False)

    def reset(self, t0: float, measurement: np.ndarray, reference: np.ndarray) -> None:
        """Nothing to reset."""

    def step(
        self, t: float, measurement: np.ndarray, reference: np.ndarray
    ) -> tuple[np.ndarray, Mapping[str, Any]]:
        """The fixed command."""
        return np.asarray(self.command, dtype=float), {}

    @property
    def state(self) -> np.ndarray:
        """No state (an empty array)."""
        return np.zeros(0)

    def load_state(self, state: np.ndarray) -> None:
        """Nothing to load (the open loop has no state)."""

    def fused_form(self) -> FusedLaw:
        """``open_loop_step(t, y, r, s, dt) -> (command, [], [])``, built once per command."""
        command = np.asarray(self.command, dtype=float).reshape(-1)
        if self._fused is None or self._fused[0] != command.tobytes():
            t, y, r = ca.SX.sym("t"), ca.SX.sym("y", 12), ca.SX.sym("r", 18)
            s, dt = ca.SX.sym("s", 0, 1), ca.SX.sym("dt")
            fn = ca.Function("open_loop_step", [t, y, r, s, dt],
                             [ca.DM(command), ca.SX(0, 1), ca.SX(0, 1)],
                             ["t", "y", "r", "s", "dt"], ["command", "s_next", "diagnostics"])
            self._fused = (command.tobytes(), FusedLaw(step=fn, dt=1.0, diagnostics={}))
        return self._fused[1]

    def describe(self) -> dict:
        """JSON-able description."""
        return {"type": "open_loop", "command": np.asarray(self.command).tolist()}
