"""Control allocation: virtual command (U_z, U_phi, U_theta, U_psi) to motor commands.

Every allocator is built from an :class:`AllocationProblem`, allocates with
``allocate(v_d, u_prev=None) -> AllocationResult`` and takes fault information through
``set_health(l_c)``, which applies the fault-updated weights of (6-12), (6-13).
"""

from .attainability import (
    HoverCheck,
    MomentEnvelope,
    check_hover,
    check_vehicle_hover,
    max_along,
    moment_envelope,
)
from .base import Allocator
from .compiled_allocator import CompiledAllocator
from .desaturation import SequentialDesaturation
from .oneshot import METHODS, allocate, make_allocator
from .problem import AllocationProblem
from .pseudo_inverse import RedistributedPseudoInverse, WeightedPseudoInverse
from .qp import QPAllocator
from .result import STATUSES, AllocationResult
from .wls import WLSActiveSet

__all__ = [
    "METHODS",
    "STATUSES",
    "AllocationProblem",
    "AllocationResult",
    "Allocator",
    "CompiledAllocator",
    "HoverCheck",
    "MomentEnvelope",
    "QPAllocator",
    "RedistributedPseudoInverse",
    "SequentialDesaturation",
    "WLSActiveSet",
    "WeightedPseudoInverse",
    "allocate",
    "check_hover",
    "check_vehicle_hover",
    "make_allocator",
    "max_along",
    "moment_envelope",
]
