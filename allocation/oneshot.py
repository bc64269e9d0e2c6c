"""QCAT-style one-shot allocation for scripts and cross-checks, over the methods of the registry."""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np

from .problem import AllocationProblem
from .registry import allocator_class, make_allocator, parse_label
from .result import AllocationResult

__all__ = ["allocate"]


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
    **options: Any,
) -> AllocationResult:
    """Allocate ``v`` once, QCAT style; ``B`` is the effective matrix (health already in it).

    ``method`` is a name or label of :mod:`allocation.registry` (``"qp-daqp"``). ``"wls"``
    solves ``min ||Wu (u - ud)||^2 + gamma ||Wv (B u - v)||^2`` on the limits, as QCAT's
    ``wls_alloc``; ``"qp"`` the same problem with a QP solver (``solver=...``, OSQP by
    default); ``"rpi"`` is QCAT's ``cgi_alloc``; ``"wpi"`` the clipped weighted pseudo-inverse;
    ``"seqdesat"`` PX4's sequential desaturation; ``"sls"``, ``"mls"``, ``"ip"``, ``"fxp"``,
    ``"dir"``, ``"dyn"`` QCAT's ``sls_alloc``, ``mls_alloc``, ``ip_alloc``, ``fxp_alloc``,
    ``dir_alloc``, ``dyn_alloc``; ``"l1"`` the 1-norm LP. For the methods with an error weight,
    ``gamma`` is used literally (``normalize_gamma=False``) unless ``options`` say otherwise;
    direct allocation measures from ``u = 0`` (``origin="zero"``, QCAT's ``dir_alloc``) unless
    ``options`` give another origin (the :class:`~allocation.direct.DirectAllocation` class
    defaults to the middle of the box).
    """
    problem = AllocationProblem(B, umin, umax, Wv=Wv, Wu=Wu, u_pref=ud)
    name, _ = parse_label(method)
    parameters = inspect.signature(allocator_class(name)).parameters
    if "gamma" in parameters:
        options = {"gamma": gamma, "normalize_gamma": False, **options}
    if "origin" in parameters:
        options = {"origin": "zero", **options}
    return make_allocator(method, problem, **options).allocate(v)
