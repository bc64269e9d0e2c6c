"""Yaw-last allocation: keep thrust, roll and pitch; let yaw go when the demand is unattainable.

A vehicle without redundancy (a quadrotor with a weakened motor) may be unable to meet the whole
demand yet able to meet thrust, roll and pitch if yaw is let go: with 6 N Qball-X4 motors and
motor 1 at 50 %, hover with yaw held needs 13.7 N that the zero-moment thrust (12 N) cannot
give, but with yaw free up to 18 N of thrust is attainable and the vehicle hovers in a steady
yaw spin. :class:`YawLast` wraps any Python allocator: a demand the inner method meets is
returned as it is; otherwise the yaw demand is moved to the nearest attainable value for the
demanded thrust, roll and pitch (the interval of attainable yaw, from the affine solution of a
square effectiveness matrix or from two linear programmes otherwise), and if thrust, roll and
pitch themselves are unattainable the allocator minimises their error with yaw weighted 1e-4.
This is what PX4's sequential desaturation does by construction (yaw desaturated first); here
the optimal methods keep their optimality on the axes that are kept. No CasADi form.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from scipy.optimize import linprog

from .base import Allocator
from .methods import make_method
from .problem import AllocationProblem
from .status import AllocationStatus

__all__ = ["YawLast"]

YAW = 3
#: Round-off allowed at the edge of the attainable set, N m.
_EDGE = 1e-9
#: Weight of the yaw error when thrust, roll and pitch cannot all be met.
_SOFT_YAW_WEIGHT = 1e-4


class YawLast(Allocator):
    """An allocator that gives up yaw first when the demand is unattainable.

    Parameters
    ----------
    problem
        The allocation problem (``B`` with the 4 rows U_z, U_phi, U_theta, U_psi).
    method
        Label of the inner allocator (``wls`` by default; any label of a Python method,
        such as ``qp-osqp``, built with :func:`allocation.methods.make_method`).
    tol
        See :class:`~allocation.base.Allocator`; also the inner allocator's.
    **options
        Options of the inner allocator.

    Notes
    -----
    The status compares with the demand as given: a call that had to give up yaw reports
    "saturated" (or "infeasible_demand" for an exact inner method), with ``v_error`` on yaw.
    """

    method: ClassVar[str] = "yawlast"
    title: ClassVar[str] = "any method, yaw given up first when the demand is unattainable"
    variant_option: ClassVar[str] = "method"

    def __init__(self, problem: AllocationProblem, *, method: str = "wls", tol: float = 1e-6,
                 **options: Any) -> None:
        if problem.k != 4:
            raise ValueError("yaw-last allocation needs the 4 virtual axes (U_z, U_phi, "
                             f"U_theta, U_psi), got k = {problem.k}")
        if method.partition("-")[0] in (self.method, "compiled"):
            raise ValueError(f"yaw-last allocation needs a Python method inside, got {method!r}")
        self.inner_method = method
        self.options = dict(options)
        self._inner = make_method(method, problem, tol=tol, **options)
        if self._inner.stateful:
            # Yaw-last calls the inner solve, twice at most per call: the state the inner
            # method's allocate() advances (the lag-aware estimate) would stand still.
            raise ValueError(f"yaw-last allocation cannot wrap {method!r}: it carries a state "
                             "from call to call that only its own allocate() advances")
        soft = np.ones(problem.k)
        soft[YAW] = _SOFT_YAW_WEIGHT
        # gamma used as given: normalised by the smallest singular value of the yaw-deweighted
        # matrix (~1e-4 of the others) it would grow by ~1e8 and the normal equations would
        # not factor (LinAlgError, then the fallback and "solver_failed").
        self._soft = make_method("wls", AllocationProblem(
            problem.B, problem.umin, problem.umax, Wv=np.diag(soft) @ problem.Wv,
            Wu=problem.Wu, u_pref=problem.u_pref), tol=tol, normalize_gamma=False)
        self.exact = self._inner.exact
        super().__init__(problem, tol=tol)

    def _configure(self) -> None:
        self._inner.set_health(self._health)
        self._soft.set_health(self._health)
        B = self._B_eff
        self._square = B.shape[0] == B.shape[1] and np.linalg.matrix_rank(B) == B.shape[0]
        if self._square:
            inverse = np.linalg.inv(B)
            # u(y) = base(v) + y * slope: the command for (U_z, U_phi, U_theta, y).
            self._base_gain, self._slope = inverse[:, :YAW], inverse[:, YAW]

    def yaw_interval(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray
                     ) -> tuple[float, float] | None:
        """The attainable yaw moments for the demanded thrust, roll and pitch ``v[:3]`` within
        ``[lo, hi]``; None if those three are not attainable together."""
        if self._square:
            base = self._base_gain @ v[:YAW]
            lower, upper = -np.inf, np.inf
            for b, s, a, c in zip(base, self._slope, lo, hi, strict=True):
                if s == 0.0:
                    if not a - 1e-12 <= b <= c + 1e-12:
                        return None
                    continue
                y1, y2 = (a - b) / s, (c - b) / s
                lower, upper = max(lower, min(y1, y2)), min(upper, max(y1, y2))
            if lower > upper + _EDGE:
                return None
            # At the edge of the attainable set the interval is a point, up to round-off.
            return (lower, upper) if lower <= upper else ((lower + upper) / 2,) * 2
        B = self._B_eff
        bounds = list(zip(lo, hi, strict=True))
        ends = []
        for sign in (1.0, -1.0):
            res = linprog(sign * B[YAW], A_eq=B[:YAW], b_eq=v[:YAW], bounds=bounds,
                          method="highs")
            if res.status != 0:
                return None
            ends.append(sign * res.fun)
        return ends[0], ends[1]

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, AllocationStatus]:
        u, iterations, status = self._inner._solve(v, lo, hi, u0)
        if u is not None and status == AllocationStatus.OPTIMAL:
            error = np.abs(v - self._B_eff @ np.minimum(np.maximum(u, lo), hi)).max()
            if error <= self.tol * max(1.0, float(np.abs(v).max())):
                return u, iterations, status
        interval = self.yaw_interval(v, lo, hi)
        if interval is None:
            return self._soft._solve(v, lo, hi, u0)
        kept = v.copy()
        kept[YAW] = min(max(v[YAW], interval[0]), interval[1])
        u, more, status = self._inner._solve(kept, lo, hi, u0)
        return u, iterations + more, status

    def settings(self) -> dict[str, Any]:
        """The inner method and its options."""
        return {"inner": self.inner_method, **self.options}
