"""The outcome of one allocation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

__all__ = ["STATUSES", "AllocationResult", "Status"]

Status = Literal["optimal", "saturated", "infeasible_demand", "solver_failed", "invalid_input"]

#: Meaning of each status:
#:
#: ``optimal``  the demand is met (to the tolerance) and the solver converged;
#: ``saturated``  a heuristic method (pseudo-inverse, redistribution, desaturation) hit the
#:     limits and does not meet the demand; a better allocation may exist;
#: ``infeasible_demand``  an optimal method shows the demand lies outside the attainable set; u
#:     is the best bounded approximation;
#: ``solver_failed``  the numerical solver failed or hit its iteration cap; u comes from the
#:     redistributed pseudo-inverse fallback or the last feasible iterate;
#: ``invalid_input``  the demand was not finite; u is the safe hold command.
STATUSES: tuple[str, ...] = (
    "optimal", "saturated", "infeasible_demand", "solver_failed", "invalid_input",
)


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
        See ``STATUSES``.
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
