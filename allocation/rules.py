"""The rules every allocator applies, written once for the numpy classes and the CasADi forms.

Failed motors and their pinning, the fault-updated effort weights of (6-12), (6-13), the
normalisation of the error weight ``gamma``, the starting point of the pseudo-inverse cascade and
the warm-started working set of the active set. Each rule takes a :class:`Backend`,
:data:`NUMPY` (what :meth:`allocation.base.Allocator.set_health` and the solvers compute) or
:data:`CASADI` (the SX expressions of the generated code), for its selections and minima; the
arithmetic is the same lines for both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "CASADI",
    "FAILED_BELOW",
    "NEAR_BOUND",
    "NUMPY",
    "SINGULAR_VALUE_FLOOR",
    "Backend",
    "counts_as_nonzero",
    "effort_scale",
    "error_weight",
    "hold_default",
    "normalised_gamma",
    "pinned_bounds",
    "starting_point",
    "warm_start",
    "working_motors",
]

#: Health below which a motor counts as failed and is removed from the allocation (pinned): its
#: weight 1/l_c would otherwise make the problem numerically singular.
FAILED_BELOW = 1e-6
#: An approximate solution within this fraction of the range of a bound starts the active set
#: on that bound (the finish after a QP solver).
NEAR_BOUND = 1e-6
#: A singular value of ``Wv B_eff`` below this fraction of the largest counts as zero in the
#: numpy gamma normalisation (an SVD; the CasADi form compares eigenvalues of the Gram matrix
#: with its precision's ``Tolerances.eigen``).
SINGULAR_VALUE_FLOOR = 1e-9

Array = Any  # a numpy array or a casadi.SX


@dataclass(frozen=True)
class Backend:
    """The elementwise operations a rule needs, for numpy arrays or CasADi SX.

    Attributes
    ----------
    where
        ``where(condition, a, b)``: ``np.where`` or ``casadi.if_else``.
    minimum, maximum
        Elementwise ``np.minimum``/``np.maximum`` or ``fmin``/``fmax``.
    clip
        ``clip(x, lo, hi)``: ``np.clip`` or ``fmin(fmax(x, lo), hi)``.
    logical_and
        ``np.logical_and`` or ``casadi.logic_and``.
    complement
        The complement of a mask: ``~mask`` or ``1 - mask`` (a 0/1 SX).
    merge
        ``merge(mask, complement, a, b)``: ``a`` where the mask is set, else ``b``; numpy
        selects (``np.where``), SX multiplies by the 0/1 masks (exact: one term is 0).
    smallest
        ``smallest(x, initial)``: the least entry of ``x`` and ``initial``.
    const
        A constant array as an operand of the backend: ``np.asarray`` or ``casadi.DM``.
    absolute
        Elementwise ``np.abs`` or ``fabs``.
    largest
        The largest entry: ``np.max`` or ``mmax``.
    """

    name: str
    where: Callable[..., Array]
    minimum: Callable[[Array, Array], Array]
    maximum: Callable[[Array, Array], Array]
    clip: Callable[[Array, Array, Array], Array]
    logical_and: Callable[[Array, Array], Array]
    complement: Callable[[Array], Array]
    merge: Callable[[Array, Array, Array, Array], Array]
    smallest: Callable[[Array, float], Array]
    const: Callable[[np.ndarray], Array]
    absolute: Callable[[Array], Array]
    largest: Callable[[Array], Array]


def _fold_fmin(x: ca.SX, initial: float) -> ca.SX:
    out = ca.SX(initial)
    for j in range(x.size1()):
        out = ca.fmin(out, x[j])
    return out


#: The rules on numpy arrays: what the allocators compute in Python.
NUMPY = Backend(
    name="numpy", where=np.where, minimum=np.minimum, maximum=np.maximum, clip=np.clip,
    logical_and=np.logical_and, complement=np.logical_not,
    merge=lambda mask, complement, a, b: np.where(mask, a, b),
    smallest=lambda x, initial: x.min(initial=initial),
    const=np.asarray, absolute=np.abs, largest=np.max,
)

#: The rules on CasADi SX expressions: what the generated code computes.
CASADI = Backend(
    name="casadi", where=ca.if_else, minimum=ca.fmin, maximum=ca.fmax,
    clip=lambda x, lo, hi: ca.fmin(ca.fmax(x, lo), hi), logical_and=ca.logic_and,
    complement=lambda mask: 1 - mask,
    merge=lambda mask, complement, a, b: mask * a + complement * b,
    smallest=_fold_fmin,
    const=ca.DM, absolute=ca.fabs, largest=ca.mmax,
)


def working_motors(health: Array, ops: Backend) -> tuple[Array, Array]:
    """``(working, failed)`` masks: a motor with ``l_c < FAILED_BELOW`` is failed."""
    working = health >= FAILED_BELOW
    return working, ops.complement(working)


def pinned_bounds(working: Array, failed: Array, lo: Array, hi: Array, u_pref: Array,
                  ops: Backend) -> tuple[Array, Array]:
    """Bounds with each failed motor pinned at ``clip(u_pref, lo, hi)``."""
    pin = ops.clip(u_pref, lo, hi)
    return ops.merge(working, failed, lo, pin), ops.merge(working, failed, hi, pin)


def effort_scale(health: Array, working: Array, failed: Array, ops: Backend) -> Array:
    """``l_cj / l_min`` for the working motors, 1 for the failed ones, (6-12), (6-13).

    The fault-updated effort weighting is ``Wu_eff = Wu diag(1 / sqrt(scale))``, so the effort
    of motor j is weighted by ``l_min / l_cj`` with ``l_min`` the lowest health of a working
    motor (1 if none works: health never exceeds 1).
    """
    share = ops.merge(working, failed, health, 1.0)
    return share / ops.smallest(share, 1.0)


def starting_point(lo: Array, u_pref: Array, ops: Backend, *, fixed: Array | None = None,
                   free: Array | None = None) -> Array:
    """Where the pseudo-inverse cascade starts: fixed motors at their (pinned) limit ``lo``,
    free ones at ``u_pref`` (the start of QCAT ``cgi_alloc``). Give either mask."""
    if fixed is not None:
        return ops.where(fixed, lo, u_pref)
    return ops.where(free, u_pref, lo)


def warm_start(u: Array, lo: Array, hi: Array, ops: Backend, *,
               snap: bool = False) -> tuple[Array, Array]:
    """``(start, working)``: ``u`` clipped to the bounds and the initial working set of the
    active set, -1 for a start on its lower bound, +1 on its upper, 0 free.

    With ``snap`` (an approximate solution, e.g. a QP solver's) a start within
    :data:`NEAR_BOUND` of the range from a bound counts as on it and is moved there.
    """
    start = ops.minimum(ops.maximum(u, lo), hi)
    if not snap:
        return start, ops.where(start <= lo, -1.0, ops.where(start >= hi, 1.0, 0.0))
    near = NEAR_BOUND * (hi - lo)
    working = ops.where(start <= lo + near, -1.0, ops.where(start >= hi - near, 1.0, 0.0))
    return ops.where(working < 0, lo, ops.where(working > 0, hi, start)), working


def hold_default(lo: Array, hi: Array, u_pref: np.ndarray, ops: Backend) -> Array:
    """The command held for an invalid demand when no previous command is usable:
    ``u_pref`` clipped to the limits if a preferred command was given (nonzero), else the
    midpoint of the limits."""
    if np.any(u_pref):
        return ops.clip(u_pref, lo, hi)
    return 0.5 * (lo + hi)


def counts_as_nonzero(value: Array, largest: Array, rel: float, ops: Backend) -> Array:
    """Whether a singular value or eigenvalue counts as nonzero: above ``rel`` times the
    largest, which must be positive."""
    return ops.logical_and(value > rel * largest, largest > 0)


def normalised_gamma(gamma: float, smallest: Array, found: Array, ops: Backend) -> Array:
    """``gamma`` divided by the smallest nonzero squared singular value ``smallest`` of
    ``Wv B_eff`` over the working motors; ``gamma`` itself if there is none (``found`` false)."""
    return ops.where(found, gamma / ops.where(found, smallest, 1), gamma)


def error_weight(gamma: float, wv_b: np.ndarray, working: np.ndarray, normalize: bool) -> float:
    """Weight of the allocation error against the effort in WLS and QP allocation.

    With ``normalize`` the user's ``gamma`` is divided by the squared smallest nonzero singular
    value of ``Wv B_eff`` over the working motors (:func:`normalised_gamma`, singular values
    from an SVD). The residual of an attainable demand is then about
    ``|Wu (u - u_pref)| / gamma`` whatever the units of the virtual axes: with newtons on U_z
    and a yaw row twenty times weaker (the octorotor's smallest singular value is 0.57), a raw
    ``gamma = 1e6`` would leave errors of several 1e-6 on yaw.
    """
    if not normalize or not working.any():
        return float(gamma)
    sv = np.linalg.svd(wv_b[:, working], compute_uv=False)
    nonzero = counts_as_nonzero(sv, sv[0], SINGULAR_VALUE_FLOOR, NUMPY)
    found = bool(nonzero.any())
    smallest = float(sv[nonzero][-1]) ** 2 if found else 1.0
    return float(normalised_gamma(float(gamma), smallest, found, NUMPY))
