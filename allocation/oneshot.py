"""QCAT-style one-shot allocation for scripts and cross-checks."""

from __future__ import annotations

import numpy as np

from .base import Allocator
from .problem import AllocationProblem
from .result import AllocationResult

__all__ = ["METHODS", "allocate", "make_allocator"]


def _registry() -> dict[str, type[Allocator]]:
    from .compiled_allocator import CompiledAllocator
    from .desaturation import SequentialDesaturation
    from .pseudo_inverse import RedistributedPseudoInverse, WeightedPseudoInverse
    from .qp import QPAllocator
    from .wls import WLSActiveSet

    return {"wpi": WeightedPseudoInverse, "rpi": RedistributedPseudoInverse,
            "wls": WLSActiveSet, "qp": QPAllocator, "seqdesat": SequentialDesaturation,
            "compiled": CompiledAllocator}


#: The Python allocators, accepted by :func:`allocate` and :func:`make_allocator`. The latter
#: also takes ``"compiled"`` (generated C, ``method=`` one of wpi, rpi, wls, qp).
METHODS: tuple[str, ...] = ("wpi", "rpi", "wls", "qp", "seqdesat")


def make_allocator(name: str, problem: AllocationProblem, /, **options) -> Allocator:
    """The allocator called ``name`` for ``problem``; ``options`` go to its constructor
    (``make_allocator("compiled", problem, method="rpi")`` for generated C)."""
    registry = _registry()
    if name not in registry:
        raise ValueError(f"unknown allocation method {name!r}; choose one of "
                         f"{', '.join(registry)}")
    return registry[name](problem, **options)


def allocate(
    method: str,
    B: np.ndarray,
    v: np.ndarray,
    umin: np.ndarray | float,
    umax: np.ndarray | float,
    Wv: np.ndarray | None = None,
    Wu: np.ndarray | None = None,
    ud: np.ndarray | None = None,
    gamma: float = 1e6,
    **options,
) -> AllocationResult:
    """Allocate ``v`` once, QCAT style; ``B`` is the effective matrix (health already in it).

    ``"wls"`` solves ``min ||Wu (u - ud)||^2 + gamma ||Wv (B u - v)||^2`` on the limits, as
    QCAT's ``wls_alloc``; ``"qp"`` the same problem with a QP solver (``solver=...``, OSQP by
    default); ``"rpi"`` is QCAT's ``cgi_alloc``; ``"wpi"`` the clipped weighted pseudo-inverse;
    ``"seqdesat"`` PX4-style sequential desaturation.
    """
    problem = AllocationProblem(B, umin, umax, Wv=Wv, Wu=Wu, u_pref=ud)
    if method in ("wls", "qp"):
        options = {"gamma": gamma, "normalize_gamma": False, **options}
    return make_allocator(method, problem, **options).allocate(v)
