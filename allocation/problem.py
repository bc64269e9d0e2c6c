"""The control allocation problem: effectiveness, limits, weights and actuator health.

Given the nominal effectiveness ``B`` (k x m) and health ``l_c``, the allocators distribute a
demanded virtual control ``v_d`` over the motors against the effective matrix
``B diag(l_c)`` (6-4). The actuator weights are fault-updated as in (6-12), (6-13): the
quadratic effort cost of motor j is divided by ``l_cj``, so a weakened motor is asked for less
and a failed one (``l_cj = 0``) is removed. The thesis prints the weighting matrix of (6-13)
where its inverse is meant; see docs/theory.md.
"""

from __future__ import annotations

import numpy as np

from models.validation import require_positive

from .rules import FAILED_BELOW, NUMPY, effort_scale, hold_default, working_motors

__all__ = ["B_RANGE", "FAILED_BELOW", "LIMIT_RANGE", "WEIGHT_RANGE", "AllocationProblem",
           "per_motor", "validate_health"]

#: Largest magnitude of a command limit the allocators are tested to answer right at. The
#: toolkit's commands are normalised to [0, 1]; beyond 1e6 the iterative methods' absolute
#: tolerances fail (at 1e12 sls and mls returned u = 0 for an easy hover demand, ip missed by
#: 3e3 N): such limits are refused, not answered wrongly.
LIMIT_RANGE = 1e6
#: Range of the largest magnitude of an entry of ``B`` (an all-zero ``B`` is allowed): beyond,
#: squares of ``Wv B`` overflow (1e160) or vanish below the solvers' tolerances.
B_RANGE = (1e-6, 1e6)
#: Range of the largest magnitude of an entry of a weighting matrix ``Wv``, ``Wu``.
WEIGHT_RANGE = (1e-6, 1e6)


def _matrix(name: str, value: np.ndarray | None, n: int, check_range: bool) -> np.ndarray:
    if value is None:
        return np.eye(n)
    w = np.asarray(value, dtype=float)
    if w.ndim == 1:
        w = np.diag(w)
    if w.shape != (n, n):
        raise ValueError(f"{name} must be ({n}, {n}) or a vector of {n} weights, got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError(f"{name} must be finite")
    if check_range and np.any(w):  # an all-zero W is refused below as singular
        _in_range(name, w, WEIGHT_RANGE, "WEIGHT_RANGE")
    # The weights enter as ||W x||; W must be nonsingular and W'W positive definite.
    eig = np.linalg.eigvalsh(w.T @ w)
    if eig[0] <= 1e-12 * max(eig[-1], 1.0):
        raise ValueError(f"{name} must be nonsingular (W'W positive definite)")
    return w


def _in_range(name: str, value: np.ndarray, bounds: tuple[float, float], constant: str) -> None:
    largest = float(np.abs(value).max())
    if not bounds[0] <= largest <= bounds[1]:
        raise ValueError(f"{name}'s largest entry {largest:.3g} is outside the range "
                         f"[{bounds[0]:g}, {bounds[1]:g}] the allocators answer right in "
                         f"(allocation.problem.{constant}): rescale its units")


def per_motor(name: str, value: np.ndarray | float, m: int) -> np.ndarray:
    """``value`` as m finite floats, one per motor (a scalar is broadcast).

    Raises
    ------
    ValueError
        Naming ``name``, if ``value`` is not numeric, has another number of values or is not
        finite.
    """
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numeric, got {value!r}") from None
    v = np.broadcast_to(v, (m,)) if v.ndim == 0 else v.reshape(-1)
    if v.shape != (m,):
        raise ValueError(f"{name} needs {m} values (one per motor), got {v.size}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite")
    return v.copy()


def validate_health(health: np.ndarray | None, m: int) -> np.ndarray:
    """Health vector in [0, 1]^m (ones if None); ValueError naming the motor otherwise."""
    if health is None:
        return np.ones(m)
    lc = np.asarray(health, dtype=float).reshape(-1)
    if lc.shape != (m,):
        raise ValueError(f"health needs {m} values (one per motor), got {lc.size}")
    values = lc.tolist()
    # One comparison per motor on Python floats (NaN fails both); numpy scalars cost more than
    # the check is worth at a health change per control period (a ramp fault).
    if not all(0.0 <= value <= 1.0 for value in values):
        for j, value in enumerate(values):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"health of motor {j + 1} is {value}, outside [0, 1]")
    return lc.copy()


class AllocationProblem:
    """Effectiveness, limits, weights and health of an allocation problem.

    Parameters
    ----------
    B
        Nominal effectiveness (k x m), e.g. ``Vehicle.effectiveness``.
    umin, umax
        Command limits, scalars or (m,) arrays.
    health
        Actuator health l_c in [0, 1]^m (1 healthy, 0 failed); ones if None.
    Wv
        (k x k) priority of the virtual axes, entering as ``||Wv (B u - v)||`` (identity).
    Wu
        (m x m) actuator weighting, entering as ``||Wu (u - u_pref)||`` (identity).
    u_pref
        Preferred command (zeros: least effort).
    rate_limit
        Largest change of each command per second (scalar or (m,)); needs ``dt``.
    dt
        Allocation period, s.
    check_range
        Refuse ``B``, the limits and the weights beyond :data:`B_RANGE`, :data:`LIMIT_RANGE`
        and :data:`WEIGHT_RANGE` (the ranges the allocators are tested to answer right in).
        False only for a problem derived from a checked one (the lag-aware plan's stacked
        problem, whose lag factors shrink ``B``).
    """

    def __init__(
        self,
        B: np.ndarray,
        umin: np.ndarray | float,
        umax: np.ndarray | float,
        *,
        health: np.ndarray | None = None,
        Wv: np.ndarray | None = None,
        Wu: np.ndarray | None = None,
        u_pref: np.ndarray | None = None,
        rate_limit: np.ndarray | float | None = None,
        dt: float | None = None,
        check_range: bool = True,
    ) -> None:
        b = np.asarray(B, dtype=float)
        if b.ndim != 2 or b.shape[0] < 1 or b.shape[1] < 1:
            raise ValueError(f"B must be a 2-D (k x m) matrix, got shape {b.shape}")
        if not np.all(np.isfinite(b)):
            raise ValueError("B must be finite")
        if check_range and np.any(b):
            _in_range("B", b, B_RANGE, "B_RANGE")
        self.B = b
        self.k, self.m = b.shape
        self.umin = per_motor("umin", umin, self.m)
        self.umax = per_motor("umax", umax, self.m)
        for name, limit in (("umin", self.umin), ("umax", self.umax)) if check_range else ():
            beyond = np.flatnonzero(np.abs(limit) > LIMIT_RANGE)
            if beyond.size:
                j = int(beyond[0])
                raise ValueError(f"{name} of motor {j + 1} is {limit[j]:.3g}, beyond the "
                                 f"+-{LIMIT_RANGE:g} the allocators answer right in "
                                 f"(allocation.problem.LIMIT_RANGE): rescale the command")
        for j in range(self.m):
            if self.umin[j] > self.umax[j]:
                raise ValueError(f"umin > umax for motor {j + 1}: {self.umin[j]} > "
                                 f"{self.umax[j]}")
        self.Wv = _matrix("Wv", Wv, self.k, check_range)
        self.Wu = _matrix("Wu", Wu, self.m, check_range)
        self.u_pref = np.zeros(self.m) if u_pref is None else per_motor("u_pref", u_pref, self.m)
        if (rate_limit is None) != (dt is None):
            raise ValueError("rate_limit and dt go together: give both or neither")
        self.rate_limit = None
        self.dt = None
        if rate_limit is not None:
            rate = per_motor("rate_limit", rate_limit, self.m)
            if np.any(rate <= 0):
                raise ValueError("rate_limit must be positive")
            require_positive("dt", dt)
            self.rate_limit, self.dt = rate, float(dt)
        self.health = validate_health(health, self.m)

    def effective_B(self, health: np.ndarray) -> np.ndarray:
        """``B diag(l_c)`` (6-4)."""
        return self.B * health

    def effective_Wu(self, health: np.ndarray) -> np.ndarray:
        """Fault-updated actuator weighting of (6-12), (6-13).

        The effort cost ``||Wu_eff (u - u_pref)||^2`` weights motor j by ``l_min / l_cj``
        (for diagonal Wu), where ``l_min`` is the lowest health of a working motor: the
        thesis' ``w_j = 1/l_cj`` up to a common factor. The pseudo-inverse (6-13) is
        invariant to that factor; dividing by it keeps the largest effort weight at the
        nominal one, so that the allocation-error weight ``gamma`` of WLS and QP keeps its
        meaning however weak a motor gets. Failed motors get weight 1; they are pinned, not
        weighted.
        """
        working, failed = working_motors(health, NUMPY)
        return self.Wu / np.sqrt(effort_scale(health, working, failed, NUMPY))

    def bounds(self, u_prev: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Position limits, tightened by the rate limit around ``u_prev`` when given."""
        if self.rate_limit is None or u_prev is None:
            return self.umin, self.umax
        step = self.rate_limit * self.dt
        lo = np.clip(u_prev - step, self.umin, self.umax)
        hi = np.clip(u_prev + step, self.umin, self.umax)
        return lo, hi

    def safe_command(self, u_prev: np.ndarray | None) -> np.ndarray:
        """Command to hold when the demand is invalid: ``u_prev`` if usable, else the midpoint
        of the limits clipped towards ``u_pref`` if one was given."""
        if u_prev is not None:
            u = np.asarray(u_prev, dtype=float).reshape(-1)
            if u.shape == (self.m,) and np.all(np.isfinite(u)):
                return np.clip(u, self.umin, self.umax)
        return hold_default(self.umin, self.umax, self.u_pref, NUMPY)
