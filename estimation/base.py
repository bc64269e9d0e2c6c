"""What a fault estimator is to the flight-control system: the protocol it implements.

An estimator estimates the actuator health from what the control system sees; the
:class:`~simulation.flight_control.FlightControlSystem` combines its estimate with the reported
health (elementwise minimum) and tells the allocator and the controller.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

__all__ = ["Estimator"]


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
