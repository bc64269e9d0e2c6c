"""The flight-control system: what maps measurements to motor commands.

A :class:`FlightControlSystem` composes a control law, the allocator that turns its virtual
control into motor commands (when the law outputs one) and a fault estimator (when there is
one: fault diagnosis as the third stage), behind the one interface the simulator uses
(:class:`ControlSystem`). It keeps the allocation log, so the simulator only steps it, tells
it what is known of actuator health, and stores what it reports. The parts meet it through the
protocols of the layers below: :class:`controllers.base.Controller`,
:class:`allocation.base.AllocatorLike` and :class:`estimation.base.Estimator`.

>>> system = FlightControlSystem(CasadiController(asmca_law(octo), 1e-3),     # doctest: +SKIP
...                              WLSActiveSet(AllocationProblem(octo.effectiveness, 0, 1)))
>>> result = simulate(octo, system, SimulationConfig(duration=30.0))          # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from allocation.base import AllocatorLike
from allocation.status import ALLOCATION_STATUSES, STATUS_INDEX, AllocationStatus
from controllers.base import Controller
from estimation.base import Estimator

__all__ = [
    "ALLOCATION_SIGNALS",
    "ESTIMATE_SIGNAL",
    "ControlSystem",
    "FlightControlSystem",
    "as_control_system",
]

#: The signals a flight-control system with an allocator logs, per step:
#: demanded and allocated virtual control, status code (index into ``ALLOCATION_STATUSES``),
#: solver iterations and the motors at a limit.
ALLOCATION_SIGNALS: tuple[str, ...] = (
    "v_demand", "v_allocated", "alloc_status", "alloc_iterations", "alloc_saturated",
)

_INVALID = AllocationStatus.INVALID_INPUT


#: What a flight-control system with an estimator logs of it: the health it told its parts.
ESTIMATE_SIGNAL = "health_estimate"


@runtime_checkable
class ControlSystem(Protocol):
    """What the simulator flies: measurements and references in, motor commands out.

    The simulator calls :meth:`start` once, then per control period :meth:`set_health` when
    what is known of the health changes and :meth:`step`; after the run, :meth:`log` gives
    the signals to store.
    """

    def start(self, n_steps: int, t0: float, measurement: np.ndarray, reference: np.ndarray,
              n_motors: int) -> None:
        """Reset for a run of ``n_steps`` periods (allocate the log)."""
        ...

    def set_health(self, l_c: np.ndarray) -> None:
        """What the control system is told of the actuator health (1 healthy, 0 failed)."""
        ...

    def step(self, k: int, t: float, measurement: np.ndarray, reference: np.ndarray,
             u_prev: np.ndarray) -> tuple[np.ndarray, bool]:
        """Period ``k``: the motor command and whether the inputs were valid."""
        ...

    def log(self, end: int) -> dict[str, np.ndarray]:
        """The logged signals of periods ``0 .. end - 1``."""
        ...

    def describe(self) -> dict[str, Any]:
        """JSON-able description for run metadata."""
        ...


def _describe(obj: Any) -> Any:
    if obj is None:
        return None
    describe = getattr(obj, "describe", None)
    return describe() if describe is not None else {"type": type(obj).__name__}


class FlightControlSystem:
    """A control law, its allocator (for a virtual-output law) and a fault estimator, as one
    control system.

    Parameters
    ----------
    controller
        The control law (see :class:`controllers.base.Controller`).
    allocator
        Required when ``controller.output == "virtual"``; must be None for a law that outputs
        motor commands.
    estimator
        Fault diagnosis (see :class:`estimation.base.Estimator`), or None. With one, the health
        the parts are told each period is the elementwise minimum of what the simulator
        reports (the fault information: nothing with ``NoInformation``) and the estimate, and
        it is logged as ``health_estimate``.

    Notes
    -----
    Health information goes to the allocator (fault-updated weights (6-12), (6-13)) and to the
    controller if it has ``set_health``. A non-finite virtual demand is flagged (the allocator
    holds a safe command); the log then records the delivered virtual control as the demand,
    so that no NaN reaches the metrics. The allocation signals (:data:`ALLOCATION_SIGNALS`)
    are this object's own record and win over controller diagnostics of the same names.
    """

    def __init__(self, controller: Controller, allocator: AllocatorLike | None = None,
                 estimator: Estimator | None = None) -> None:
        output = getattr(controller, "output", None)
        if output not in ("motor", "virtual"):
            raise ValueError(f"controller.output must be 'motor' or 'virtual', got {output!r}")
        if output == "virtual" and allocator is None:
            raise ValueError("the controller outputs a virtual control: give an allocator")
        if output == "motor" and allocator is not None:
            raise ValueError("the controller outputs motor commands: it takes no allocator")
        if estimator is not None and not all(callable(getattr(estimator, name, None))
                                             for name in ("reset", "step")):
            raise ValueError("the estimator needs reset() and step() (estimation.base."
                             "Estimator)")
        self.controller = controller
        self.allocator = allocator
        self.estimator = estimator
        self._tells_controller = hasattr(controller, "set_health")
        self._reported: np.ndarray | None = None
        self._told: np.ndarray | None = None
        self._signals: dict[str, np.ndarray] = {}
        self._owned = frozenset((ALLOCATION_SIGNALS if allocator is not None else ())
                                + ((ESTIMATE_SIGNAL,) if estimator is not None else ()))
        self._n = 0

    def start(self, n_steps: int, t0: float, measurement: np.ndarray, reference: np.ndarray,
              n_motors: int) -> None:
        """Reset the controller and the allocator (what it carries between calls) and
        allocate the log for ``n_steps`` periods."""
        self._n = int(n_steps)
        self._signals = {}
        # reset() is optional for an AllocatorLike: a method that carries nothing needs none.
        reset = getattr(self.allocator, "reset", None)
        if callable(reset):
            reset()
        if self.allocator is not None:
            n, m = self._n, int(n_motors)
            self._signals = {
                "v_demand": np.zeros((n, 4)), "v_allocated": np.zeros((n, 4)),
                "alloc_status": np.zeros(n, dtype=np.int8),
                "alloc_iterations": np.zeros(n, dtype=np.int32),
                "alloc_saturated": np.zeros((n, m), dtype=bool),
            }
            # Bound once: the hot loop indexes these arrays directly.
            (self._log_demand, self._log_allocated, self._log_status, self._log_iterations,
             self._log_saturated) = (self._signals[key] for key in ALLOCATION_SIGNALS)
        self.controller.reset(t0, measurement, reference)
        if self.estimator is not None:
            m = int(n_motors)
            self._signals[ESTIMATE_SIGNAL] = np.ones((self._n, m))
            self._reported = np.ones(m)
            self._told = np.ones(m)
            self.estimator.reset(t0, measurement, reference, m)

    def set_health(self, l_c: np.ndarray) -> None:
        """Tell the allocator and (if it listens) the controller the actuator health (with an
        estimator: what is reported, combined with the estimate at the next step)."""
        if self.estimator is not None:
            self._reported = np.asarray(l_c, dtype=float).copy()
            return
        self._tell(l_c)

    def _tell(self, l_c: np.ndarray) -> None:
        if self.allocator is not None:
            self.allocator.set_health(l_c)
        if self._tells_controller:
            self.controller.set_health(l_c)

    def step(self, k: int, t: float, measurement: np.ndarray, reference: np.ndarray,
             u_prev: np.ndarray) -> tuple[np.ndarray, bool]:
        """One control period: the motor command and whether the demand was valid."""
        if self.estimator is not None:
            self._estimate(k, t, measurement, reference, u_prev)
        command, diagnostics = self.controller.step(t, measurement, reference)
        valid = True
        if self.allocator is not None:
            res = self.allocator.allocate(command, u_prev)
            valid = res.status != _INVALID
            self._log_demand[k] = command if valid else res.v
            self._log_allocated[k] = res.v
            self._log_status[k] = STATUS_INDEX[res.status]
            self._log_iterations[k] = res.iterations
            self._log_saturated[k] = res.saturated
            command = res.u
        if diagnostics:
            self._record(k, diagnostics)
        return command, valid

    def _estimate(self, k: int, t: float, measurement: np.ndarray, reference: np.ndarray,
                  u_prev: np.ndarray) -> None:
        l_hat, diagnostics = self.estimator.step(t, measurement, reference, u_prev)
        l_hat = np.asarray(l_hat, dtype=float)
        if l_hat.shape != self._told.shape or not np.all(np.isfinite(l_hat)):
            l_hat = self._told  # a bad estimate is not believed: keep what was told
        told = np.minimum(self._reported, np.clip(l_hat, 0.0, 1.0))
        if not np.array_equal(told, self._told):
            self._told = told
            self._tell(told)
        self._signals[ESTIMATE_SIGNAL][k] = told
        if diagnostics:
            self._record(k, diagnostics)

    def _record(self, k: int, diagnostics: Mapping[str, Any]) -> None:
        signals, owned = self._signals, self._owned
        for key, value in diagnostics.items():
            if key in owned:
                continue  # this object's own allocation record is authoritative
            log = signals.get(key)
            if log is None:
                value = np.asarray(value, dtype=float)
                log = signals[key] = np.full((self._n, *value.shape), np.nan)
            log[k] = value

    def log(self, end: int) -> dict[str, np.ndarray]:
        """The logged signals of periods ``0 .. end - 1``."""
        return {key: value[:end] for key, value in self._signals.items()}

    def describe(self) -> dict[str, Any]:
        """JSON-able description: the controller and the allocator."""
        described = {"controller": _describe(self.controller),
                     "allocator": _describe(self.allocator),
                     "allocation_statuses": list(ALLOCATION_STATUSES)
                     if self.allocator is not None else None}
        if self.estimator is not None:
            described["estimator"] = _describe(self.estimator)
        return described


def as_control_system(system: ControlSystem | Controller) -> ControlSystem:
    """``system`` itself if it is a control system, else a motor-output law wrapped in a
    :class:`FlightControlSystem` (so ``simulate(vehicle, OpenLoop(u), ...)`` works)."""
    if isinstance(system, ControlSystem):
        return system
    if getattr(system, "output", None) == "virtual":
        raise ValueError("the controller outputs a virtual control: give an allocator, as "
                         "FlightControlSystem(controller, allocator)")
    return FlightControlSystem(system)

