"""The outcome of one allocation, with its :class:`~allocation.status.AllocationStatus`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .status import AllocationStatus

__all__ = ["AllocationResult"]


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
        How the allocation went (:class:`~allocation.status.AllocationStatus`; a member
        compares equal to its name, e.g. ``"optimal"``).
    solve_time_s
        Wall time of the call, s.
    """

    u: np.ndarray
    v: np.ndarray
    v_error: np.ndarray
    saturated: np.ndarray
    iterations: int
    status: AllocationStatus
    solve_time_s: float
