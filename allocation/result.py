"""The outcome of one allocation; the status names are those of :mod:`models.statuses`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from allocation.status import ALLOCATION_STATUSES, AllocationStatus

__all__ = ["STATUSES", "AllocationResult", "AllocationStatus", "Status"]

#: The status names, in code order (:data:`models.statuses.ALLOCATION_STATUSES`); their meaning
#: is documented on :class:`models.statuses.AllocationStatus`.
STATUSES: tuple[str, ...] = ALLOCATION_STATUSES

#: The status strings for type checkers; must list :data:`STATUSES` (checked on import).
Status = Literal["optimal", "saturated", "infeasible_demand", "solver_failed", "invalid_input"]
if get_args(Status) != STATUSES:  # pragma: no cover - a guard on the alias above
    raise RuntimeError("allocation.result.Status disagrees with models.statuses")


@dataclass(slots=True)
class AllocationResult:
    """One allocation (a plain slotted record: allocators create one per call).

    Attributes
    ----------
    u
        Motor commands, always finite and within the limits.
    v
        Achieved virtual control ``B diag(l_c) u`` under the allocator's health.
    v_error
        ``v_d - v`` (zeros for invalid input, where ``v_d`` is not finite).
    saturated
        Boolean mask of the motors at a limit.
    iterations
        Solver iterations (pseudo-inverse solutions, active-set steps or QP iterations).
    status
        One of :data:`STATUSES` (see :class:`models.statuses.AllocationStatus`).
    solve_time_s
        Wall time of the call, s.
    """

    u: np.ndarray
    v: np.ndarray
    v_error: np.ndarray
    saturated: np.ndarray
    iterations: int
    status: Status
    solve_time_s: float
