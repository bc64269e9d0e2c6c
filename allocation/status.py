"""The outcome codes of one allocation, defined once for allocators, the simulator and tables.

An allocator reports an :class:`AllocationStatus`; the simulator logs its index
(``signals["alloc_status"]``, :attr:`AllocationStatus.index`) and the run's metadata lists the
names in index order (:data:`ALLOCATION_STATUSES`), so a logged run can be read without the
package.
"""

from __future__ import annotations

from collections.abc import Mapping
from enum import StrEnum
from types import MappingProxyType

__all__ = ["ALLOCATION_STATUSES", "STATUS_INDEX", "AllocationStatus"]


class AllocationStatus(StrEnum):
    """How one allocation went.

    ``OPTIMAL``
        The demand is met (to the allocator's tolerance) and the solver converged.
    ``SATURATED``
        A heuristic method (pseudo-inverse, redistribution, desaturation) hit the limits and
        does not meet the demand; a better allocation may exist.
    ``INFEASIBLE_DEMAND``
        An optimal method shows the demand lies outside the attainable set; the command is
        the best bounded approximation.
    ``SOLVER_FAILED``
        The numerical solver failed or hit its iteration cap; the command comes from the
        redistributed pseudo-inverse fallback or the last feasible iterate.
    ``INVALID_INPUT``
        The demand was not finite; the command is the safe hold command.
    """

    OPTIMAL = "optimal"
    SATURATED = "saturated"
    INFEASIBLE_DEMAND = "infeasible_demand"
    SOLVER_FAILED = "solver_failed"
    INVALID_INPUT = "invalid_input"

    @property
    def index(self) -> int:
        """Position in :data:`ALLOCATION_STATUSES` (the code logged per step)."""
        return STATUS_INDEX[self]


#: The status names in code order (index = logged code).
ALLOCATION_STATUSES: tuple[str, ...] = tuple(s.value for s in AllocationStatus)
#: The logged code of each status, looked up by member or by name (a StrEnum member hashes and
#: compares as its name).
STATUS_INDEX: Mapping[str, int] = MappingProxyType(
    {status: i for i, status in enumerate(AllocationStatus)})
