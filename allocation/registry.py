"""The allocation methods, listed once: the names that ``allocate``, ``make_allocator``, code
generation, the command line and the studies accept.

Each method is a class with its name (``method``), a one-line ``title``, whether it is exact and
whether it has a CasADi form (``has_casadi_form``); :data:`~allocation.methods.ALLOCATORS` maps
the names to the classes and everything else is derived from it. Labels, as study designs write
them (``"ASMCA/<label>"``), follow the grammar ``<method>[-<variant>]``:

- ``<method>``: a name of :data:`~allocation.methods.METHODS` with its default options: ``wpi``,
  ``rpi``, ``wls``, ``qp``, ``seqdesat``;
- ``qp-<solver>``: :class:`~allocation.qp.QPAllocator` with ``solver=<solver>`` (one of
  :data:`allocation.qp.SOLVERS`), e.g. ``qp-osqp``; the class's ``variant_option`` names the
  option a variant sets;
- ``compiled-<method>``: :class:`~allocation.compiled_allocator.CompiledAllocator`, the
  generated C of ``<method>`` (one of :data:`~allocation.methods.CASADI_METHODS`), e.g.
  ``compiled-wls``; ``compiled`` alone takes ``method=`` as an option (default ``rpi``);
- ``yawlast-<method>``: :class:`~allocation.yawlast.YawLast` around the Python ``<method>``:
  yaw is given up first when the demand is unattainable, e.g. ``yawlast-wls``.

:func:`parse_label` splits a label into ``(name, options)``; :func:`make_allocator` accepts
labels directly, so ``make_allocator("compiled-wls", problem, gamma=1e5)`` is
``CompiledAllocator(problem, method="wls", gamma=1e5)``. A design's
``(allocator, allocator_options)`` gives the label ``f"{allocator}-{options[variant_option]}"``
when the variant option is set, else ``allocator``.

The table of Python methods (:data:`~allocation.methods.ALLOCATORS`,
:data:`~allocation.methods.METHODS`, :data:`~allocation.methods.CASADI_METHODS`,
:func:`~allocation.methods.allocation_function`) lives in :mod:`allocation.methods`, below the
wrappers, which build their inner method through it; this module adds the wrappers
(:data:`WRAPPERS`) and re-exports the table, so nothing in the package imports back a module
that imports it.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from .base import Allocator
from .compiled_allocator import CompiledAllocator
from .methods import ALLOCATORS as ALLOCATORS
from .methods import CASADI_METHODS as CASADI_METHODS
from .methods import HEALTH_STAGE_METHODS as HEALTH_STAGE_METHODS
from .methods import METHODS as METHODS
from .methods import allocation_function as allocation_function
from .methods import build_allocator, class_of, split_label
from .problem import AllocationProblem
from .yawlast import YawLast

# The method table (ALLOCATORS, METHODS, CASADI_METHODS, allocation_function) is importable
# from here too, re-exported from allocation.methods, where it is defined and documented.
__all__ = ["WRAPPERS", "allocator_class", "make_allocator", "parse_label"]

#: Allocators built on a method rather than being one, by name: the generated C
#: (``compiled-<method>``) and yaw given up first (``yawlast-<method>``).
#:
#: :meta hide-value:
WRAPPERS: Mapping[str, type[Allocator]] = MappingProxyType({
    cls.method: cls for cls in (CompiledAllocator, YawLast)
})
#: Every class a label may name: the methods, then the wrappers.
_CLASSES: Mapping[str, type[Allocator]] = MappingProxyType({**ALLOCATORS, **WRAPPERS})


def allocator_class(name: str) -> type[Allocator]:
    """The class of method (or wrapper, ``compiled``) ``name``.

    Raises
    ------
    ValueError
        For an unknown name, listing the valid ones.
    """
    return class_of(name, _CLASSES)


def parse_label(label: str) -> tuple[str, dict[str, Any]]:
    """``(name, options)`` of a label (see the module docstring).

    ``"wls"`` gives ``("wls", {})``, ``"qp-osqp"`` ``("qp", {"solver": "osqp"})`` and
    ``"compiled-wls"`` ``("compiled", {"method": "wls"})``.

    Raises
    ------
    ValueError
        For an unknown method, or a variant of a method that has none.
    """
    return split_label(label, _CLASSES)


def make_allocator(label: str, problem: AllocationProblem, /, **options: Any) -> Allocator:
    """The allocator of ``label`` (a method name or a label such as ``qp-osqp`` or
    ``compiled-wls``, see the module docstring) for ``problem``; ``options`` go to its
    constructor (``make_allocator("compiled", problem, method="rpi")`` for generated C).

    Raises
    ------
    ValueError
        For an unknown method, or a variant given both in the label and as an option.
    """
    return build_allocator(_CLASSES, label, problem, **options)
