"""The finiteness rule of the generated functions' flight-time guards, written once.

A control law's step (:class:`controllers.sliding_mode.SlidingModeBuilder`) and the generated
allocators (:func:`allocation.casadi_problem.guard_non_finite`) both test their inputs in the
generated code, so that a NaN or an infinity yields a flagged safe output instead of
propagating. ``|x| < inf`` is the test: false for NaN (every comparison with NaN is) and for
``+-inf``.
"""

from __future__ import annotations

from collections.abc import Iterable

import casadi as ca

__all__ = ["all_finite", "is_finite"]

Symbolic = ca.SX | ca.MX


def is_finite(x: Symbolic) -> Symbolic:
    """Entrywise 1 where ``x`` is finite, 0 where it is NaN or infinite."""
    return ca.fabs(x) < ca.inf


def all_finite(values: Iterable[Symbolic]) -> Symbolic:
    """1 when every entry of every value is finite (:func:`is_finite`), else 0."""
    flags = ca.vertcat(*[is_finite(v) for v in values])
    return ca.sum1(1 - flags) == 0
