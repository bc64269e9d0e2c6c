"""The table of allocation methods: the Python allocators by name, those with a CasADi form, and
the label grammar over a table of classes.

This is the lower half of :mod:`allocation.registry`: the allocators built on another method
(:class:`~allocation.compiled_allocator.CompiledAllocator`,
:class:`~allocation.yawlast.YawLast`) build their inner method through this module, and the
registry, which imports them, adds them to the table and re-exports everything here. Users look
methods up in :mod:`allocation.registry`; see there for the label grammar.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import casadi as ca

from .base import Allocator
from .direct import DirectAllocation
from .dyn import DynamicAllocation
from .fxp import FixedPoint
from .ip import InteriorPoint
from .l1 import L1Allocation
from .mls import MinimalLeastSquares
from .predictive import LagAwareAllocation
from .problem import AllocationProblem
from .qp import QPAllocator
from .rpi import RedistributedPseudoInverse
from .seqdesat import SequentialDesaturation
from .sls import SequentialLeastSquares
from .wls import WLSActiveSet
from .wpi import WeightedPseudoInverse

__all__ = [
    "ALLOCATORS",
    "CASADI_METHODS",
    "HEALTH_STAGE_METHODS",
    "METHODS",
    "allocation_function",
    "build_allocator",
    "class_of",
    "make_method",
    "split_label",
]

#: The Python allocators by name: the one list of methods.
#:
#: :meta hide-value:
ALLOCATORS: Mapping[str, type[Allocator]] = MappingProxyType({
    cls.method: cls for cls in (WeightedPseudoInverse, RedistributedPseudoInverse, WLSActiveSet,
                                QPAllocator, SequentialDesaturation, SequentialLeastSquares,
                                MinimalLeastSquares, InteriorPoint, FixedPoint,
                                DirectAllocation, L1Allocation, DynamicAllocation,
                                LagAwareAllocation)
})
#: The names of the Python allocators, accepted by :func:`allocation.allocate` and
#: :func:`allocation.registry.make_allocator`.
METHODS: tuple[str, ...] = tuple(ALLOCATORS)
#: The methods with a CasADi form, hence generated C (:func:`allocation_function`).
CASADI_METHODS: tuple[str, ...] = tuple(n for n, cls in ALLOCATORS.items() if cls.has_casadi_form)
#: The methods whose CasADi form splits at the health
#: (:meth:`allocation.base.Allocator.casadi_stages`): their generated C can run the health stage
#: once per health change.
HEALTH_STAGE_METHODS: tuple[str, ...] = tuple(
    n for n in CASADI_METHODS if ALLOCATORS[n]._casadi_split is not Allocator._casadi_split)


def class_of(name: str, classes: Mapping[str, type[Allocator]] = ALLOCATORS, /
             ) -> type[Allocator]:
    """The class named ``name`` in ``classes`` (the Python methods by default).

    Raises
    ------
    ValueError
        For a name not in ``classes``, listing the valid ones.
    """
    if name not in classes:
        raise ValueError(f"unknown allocation method {name!r}; choose one of "
                         f"{', '.join(classes)}")
    return classes[name]


def split_label(label: str, classes: Mapping[str, type[Allocator]] = ALLOCATORS, /
                ) -> tuple[str, dict[str, Any]]:
    """``(name, options)`` of ``label`` (``<method>[-<variant>]``) among ``classes``.

    The variant sets the option the class names in ``variant_option``: ``"qp-osqp"`` gives
    ``("qp", {"solver": "osqp"})``.

    Raises
    ------
    ValueError
        For an unknown method, or a variant of a method that has none.
    """
    name, dash, variant = label.partition("-")
    cls = class_of(name, classes)
    if not dash:
        return name, {}
    if cls.variant_option is None:
        raise ValueError(f"allocation method {name!r} has no variants (label {label!r})")
    if not variant:
        raise ValueError(f"label {label!r} names no {cls.variant_option} after '-'")
    return name, {cls.variant_option: variant}


def build_allocator(classes: Mapping[str, type[Allocator]], label: str,
                    problem: AllocationProblem, /, **options: Any) -> Allocator:
    """The allocator of ``label`` among ``classes`` for ``problem``; ``options`` go to its
    constructor.

    Raises
    ------
    ValueError
        For an unknown method, or a variant given both in the label and as an option.
    """
    name, variant = split_label(label, classes)
    clash = variant.keys() & options.keys()
    if clash:
        raise ValueError(f"label {label!r} already sets {', '.join(sorted(clash))}")
    return classes[name](problem, **variant, **options)


def make_method(label: str, problem: AllocationProblem, /, **options: Any) -> Allocator:
    """The Python allocator of ``label`` (a name of :data:`METHODS`, or a variant such as
    ``qp-osqp``) for ``problem``: what a wrapper builds its inner method with.

    Raises
    ------
    ValueError
        For a label that names no Python method, or a variant given both in the label and as
        an option.
    """
    return build_allocator(ALLOCATORS, label, problem, **options)


def allocation_function(method: str, problem: AllocationProblem, *, float32: bool = False,
                        name: str | None = None, **options: Any) -> ca.Function:
    """The CasADi form of ``method`` for the constants of ``problem``.

    Builds the Python allocator with its options and returns its
    :meth:`~allocation.base.Allocator.casadi_function`, so that the generated C and the
    Python allocator share gamma, normalisation and iteration caps.

    Parameters
    ----------
    method
        One of :data:`CASADI_METHODS`.
    problem
        Supplies ``B``, ``Wv``, ``Wu`` and ``u_pref`` (its limits and health are inputs of the
        function, not constants).
    float32
        Tolerances for single-precision code.
    name
        Function name (default ``alloc_<method>``).
    **options
        Options of the allocator's constructor (``gamma``, ``normalize_gamma``, ``max_iter``)
        and of its ``casadi_function`` (``early_exit``; for qp ``qrqp_max_iter``,
        ``finish_max_iter``).

    Raises
    ------
    ValueError
        For a method without a CasADi form.
    """
    if method not in CASADI_METHODS:
        raise ValueError(f"no CasADi transcription of allocation method {method!r}; choose one "
                         f"of {', '.join(CASADI_METHODS)}")
    allocator, form_options = method_allocator(method, problem, **options)
    return allocator.casadi_function(float32=float32, name=name or f"alloc_{method}",
                                     **form_options)


def method_allocator(method: str, problem: AllocationProblem,
                     **options: Any) -> tuple[Any, dict[str, Any]]:
    """The Python allocator of ``method`` built with the constructor's part of ``options``,
    and the rest (the options of its CasADi form), as :func:`allocation_function` splits
    them."""
    cls = ALLOCATORS[method]
    form = set(inspect.signature(cls._casadi_form).parameters) - {"self", "float32", "name"}
    form_options = {key: options.pop(key) for key in list(options) if key in form}
    return cls(problem, **options), form_options
