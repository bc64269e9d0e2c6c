"""Control allocation: virtual command (U_z, U_phi, U_theta, U_psi) to motor commands.

Every allocator is built from an :class:`AllocationProblem`, allocates with
``allocate(v_d, u_prev=None) -> AllocationResult`` and takes fault information through
``set_health(l_c)``, which applies the fault-updated weights of (6-12), (6-13). One module per
method holds its numpy class and its CasADi form (``wpi``, ``rpi``, ``wls``, ``qp``; ``seqdesat``
has none); :mod:`allocation.registry` lists the methods. For example::

    problem = AllocationProblem(vehicle.effectiveness, 0.0, 1.0)
    wls = WLSActiveSet(problem, gamma=1e6)
    wls.set_health(l_c)
    u = wls.allocate(v_d).u
    c_wls = CompiledAllocator(wls)              # the same method as generated C
    rpi = make_allocator("compiled-rpi", problem)  # by label, as study designs name them
    u = allocate("wls", B, v, 0.0, 1.0).u       # one-shot, QCAT style
    yaw_last = make_allocator("yawlast-wls", problem)  # yaw given up first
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
from .direct import DirectAllocation
from .dyn import DynamicAllocation
from .fxp import FixedPoint
from .ip import InteriorPoint
from .l1 import L1Allocation
from .mls import MinimalLeastSquares
from .oneshot import allocate
from .predictive import LagAwareAllocation
from .problem import AllocationProblem
from .qp import QPAllocator
from .registry import (
    ALLOCATORS,
    CASADI_METHODS,
    METHODS,
    allocation_function,
    make_allocator,
    parse_label,
)
from .result import AllocationResult
from .rpi import RedistributedPseudoInverse
from .seqdesat import SequentialDesaturation
from .sls import SequentialLeastSquares
from .status import ALLOCATION_STATUSES, AllocationStatus
from .wls import WLSActiveSet
from .wpi import WeightedPseudoInverse
from .yawlast import YawLast

__all__ = [
    "ALLOCATION_STATUSES",
    "ALLOCATORS",
    "CASADI_METHODS",
    "METHODS",
    "AllocationProblem",
    "AllocationResult",
    "AllocationStatus",
    "Allocator",
    "CompiledAllocator",
    "DirectAllocation",
    "DynamicAllocation",
    "FixedPoint",
    "HoverCheck",
    "InteriorPoint",
    "L1Allocation",
    "LagAwareAllocation",
    "MinimalLeastSquares",
    "MomentEnvelope",
    "QPAllocator",
    "RedistributedPseudoInverse",
    "SequentialDesaturation",
    "SequentialLeastSquares",
    "WLSActiveSet",
    "WeightedPseudoInverse",
    "YawLast",
    "allocate",
    "allocation_function",
    "check_hover",
    "check_vehicle_hover",
    "make_allocator",
    "max_along",
    "moment_envelope",
    "parse_label",
]
