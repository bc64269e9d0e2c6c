"""What a fault estimator is to the flight-control system: the protocol it implements.

An estimator estimates the actuator health from what the control system sees; the
:class:`~simulation.flight_control.FlightControlSystem` combines its estimate with the reported
health (elementwise minimum) and tells the allocator and the controller.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import casadi as ca
import numpy as np

__all__ = ["Estimator", "FusableEstimator", "FusedEstimator"]


class Estimator(Protocol):
    """Fault diagnosis: estimates the actuator health from what the control system sees.

    Per control period it gets the measurement, the reference and the previous motor command
    (what was applied, as far as the control system knows) and returns the estimated health
    ``l_hat`` (m,) in [0, 1] (1 healthy) and its diagnostics (logged like a controller's).
    """

    def reset(self, t0: float, measurement: np.ndarray, reference: np.ndarray,
              n_motors: int) -> None:
        """Start a run."""
        ...

    def step(self, t: float, measurement: np.ndarray, reference: np.ndarray,
             u_prev: np.ndarray) -> tuple[np.ndarray, Mapping[str, Any]]:
        """One control period: the health estimate and diagnostics."""
        ...


@dataclass(frozen=True)
class FusedEstimator:
    """What an estimator hands to the fused engine's generated loop (:mod:`simulation.fused`).

    Attributes
    ----------
    step
        ``step(t, y[12], r[18], u_prev[m], e) -> (l_hat[m], e_next, diagnostics)``: one
        control period of :meth:`Estimator.step` (``r`` the reference row, channel-major as
        the simulator tabulates it; ``e`` the estimator's state), with the same floating-point
        operations, so that the fused flight equals the stepwise one. The loop's library is
        cached by this function's identity: hand out the same function for the same
        estimator.
    diagnostics
        Name of each diagnostic and its columns of the ``diagnostics`` output: a slice (a
        vector signal) or an int (a scalar one, logged as one value per step).
    notes
        What the fused run changes against the stepwise one, for the run's ``engine_note``.
    """

    step: ca.Function
    diagnostics: Mapping[str, slice | int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()


@runtime_checkable
class FusableEstimator(Protocol):
    """An estimator that can run inside the generated loop: beside :class:`Estimator`'s
    methods, its fused form and its state as the loop carries it."""

    def fused_form(self) -> FusedEstimator:
        """The estimator's CasADi step (:class:`FusedEstimator`).

        Raises
        ------
        codegen.loop.NotFusable
            With the reason, if it cannot run in the loop.
        """
        ...

    def fused_state(self) -> np.ndarray:
        """The state ``e`` of :attr:`FusedEstimator.step` now (after ``reset``: where the
        loop starts)."""
        ...

    def load_fused_state(self, state: np.ndarray) -> None:
        """Continue from the state the loop ended with (left as the stepwise engine leaves
        the estimator)."""
        ...
