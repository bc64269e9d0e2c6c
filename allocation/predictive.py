"""Motor-lag-aware predictive allocation: commands whose lagged thrusts track the demand.

The motors are first-order lags, ``u*' = omega (u - u*)`` ((2-11), (2-12); Table 3.1:
``omega = 15 rad/s``), and the plant's virtual control is ``B diag(l_c) u*`` of the *lagged*
commands. This allocator (beyond QCAT) looks ``N`` samples ahead: with the command held over
each period the lag is ``x_{i+1} = a x_i + (1 - a) u_i``, ``a = exp(-omega dt)``, and the
commands ``u_0 .. u_{N-1}`` solve

``min sum_{i=1..N} gamma ||Wv (B_eff x_i - v)||^2 + c_{i-1} ||Wu_eff (u_{i-1} - u_pref)||^2``

subject to the (pinned, rate-limited) limits on ``u_0``, the position limits on the later
commands and, with a rate limit, ``|u_i - u_{i-1}| <= rate dt``; ``u_0`` is applied (receding
horizon), with WLS's error weight and the effort weights ``c_j = 1 - a^(N - j)``. Without the
inter-stage rate rows the plan is WLS on a stacked Toeplitz problem, solved by the same exact
active set in Python and in the CasADi form; with them Python uses DAQP or OSQP. The lagged
state ``x_0`` is estimated inside the allocator from its own applied commands
(:meth:`LagAwareAllocation.set_lagged_state` overrides it). Why WLS is the static counterpart
twice over, the stacked problem, and the findings are in ``docs/theory.md`` ("Motor-lag-aware
allocation").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from ctypes import c_int
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np
import scipy.sparse as sp

from codegen.guards import all_finite as all_finite_sx
from codegen.loop import NotFusable
from models.validation import require_positive

from .base import Allocator, FusedAllocation, _real, all_finite, iteration_cap
from .casadi_problem import OUTPUTS, guard_non_finite, symbols
from .problem import AllocationProblem
from .qp import CscPattern, csc_pattern
from .result import AllocationResult
from .rules import CASADI, error_weight, pinned_bounds, working_motors
from .status import AllocationStatus
from .wls import WLSActiveSet

__all__ = ["HOLD_TOL", "SOLVERS", "HorizonData", "LagAwareAllocation", "LagMemory", "lag_pole",
           "lag_run", "lag_states", "lag_step", "lag_toeplitz", "stage_weights"]

#: Solvers of :class:`LagAwareAllocation` (None picks "active-set" where it applies, else
#: "daqp").
SOLVERS: tuple[str, ...] = ("active-set", "daqp", "osqp")
#: When the lagged state is within this fraction of the range of the static (WLS) command,
#: the motors have settled and that command is held (the optimum of the plan there).
HOLD_TOL = 1e-10
#: Default control period when neither the option nor the problem gives one, s (the 1 kHz of
#: the studies).
DEFAULT_DT = 1e-3


def lag_pole(bandwidth: float, dt: float) -> float:
    """``a = exp(-omega dt)``: the lag over one period with the command held."""
    return math.exp(-bandwidth * dt)


def stage_weights(a: float, horizon: int) -> np.ndarray:
    """``c_j = 1 - a^(N - j)``, j = 0 .. N - 1: the effort weight of planned command j (the share
    of its step the lag passes by the end of the horizon; 1 without lag)."""
    return -np.expm1((horizon - np.arange(horizon)) * math.log(a)) if a > 0 \
        else np.ones(horizon)


def lag_toeplitz(a: float, horizon: int) -> np.ndarray:
    """``T`` (N x N), ``T_ij = (1 - a) a^(i - j)`` for ``j <= i``: ``x_{i+1}`` in terms of the
    planned commands (a scalar motor, ``x_0 = 0``)."""
    i, j = np.indices((horizon, horizon))
    return np.where(j <= i, (1.0 - a) * a ** np.maximum(i - j, 0), 0.0)


def lag_step(x: Any, applied: Any, a: float) -> Any:
    """The lag over one period with ``applied`` held, ``x + (1 - a) (applied - x)``: the
    estimate's update (numpy arrays or CasADi SX)."""
    return x + (1.0 - a) * (applied - x)


def lag_states(a: float, horizon: int, x0: Any, U: Any) -> list[Any]:
    """The lagged commands ``x_1 .. x_N`` under the plan ``U`` (``x_{i+1} = a x_i + (1 - a)
    u_i``, the command held over each period), for numpy arrays or CasADi SX."""
    m = x0.shape[0]
    states, x = [], x0
    for i in range(horizon):
        x = a * x + (1.0 - a) * U[i * m:(i + 1) * m]
        states.append(x)
    return states


def lag_run(a: float, horizon: int, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
    """:func:`lag_states` as an (N x m) array."""
    return np.array(lag_states(a, horizon, x0, U))


@dataclass(frozen=True)
class HorizonData:
    """The health-dependent data of the horizon QP.

    With ``U = (u_0, .., u_{N-1})`` the weighted errors ``e_i = Wv (B_eff x_{i+1} - v)`` are
    ``L U + Fx x_0 - tile(Wv v)``.

    Attributes
    ----------
    L
        (N k x N m) ``T (x) Wv B_eff``: block (i, j) is ``(1 - a) a^(i - j) Wv B_eff``.
    Fx
        (N k x m) map of the initial lagged state: block i is ``a^(i + 1) Wv B_eff``.
    Wu_eff, W
        Fault-updated effort weighting and ``W = Wu_eff' Wu_eff``.
    stage_weights
        ``c_j = 1 - a^(N - j)``, the effort weight of command j.
    gamma
        Error weight (after the normalisation of WLS).
    a
        Lag pole.
    horizon
        ``N``.
    """

    L: np.ndarray
    Fx: np.ndarray
    Wu_eff: np.ndarray
    W: np.ndarray
    gamma: float
    a: float
    horizon: int
    stage_weights: np.ndarray

    @classmethod
    def build(cls, problem: AllocationProblem, B_eff: np.ndarray, Wu_eff: np.ndarray,
              gamma: float, a: float, horizon: int) -> HorizonData:
        """The data for effectiveness ``B_eff``, weighting ``Wu_eff`` and pole ``a``."""
        wv_b = problem.Wv @ B_eff
        powers = a ** np.arange(1, horizon + 1)
        return cls(L=np.kron(lag_toeplitz(a, horizon), wv_b),
                   Fx=np.kron(powers[:, None], wv_b), Wu_eff=Wu_eff, W=Wu_eff.T @ Wu_eff,
                   gamma=float(gamma), a=float(a), horizon=int(horizon),
                   stage_weights=stage_weights(a, horizon))

    def effort(self) -> np.ndarray:
        """The effort Hessian of the plan, ``diag(c) (x) W``."""
        return np.kron(np.diag(self.stage_weights), self.W)

    def effort_gradient(self, u_pref: np.ndarray) -> np.ndarray:
        """The effort gradient at ``U = 0``, ``-(c (x) W u_pref)``."""
        return -np.kron(self.stage_weights, self.W @ u_pref)

    def target(self, Wv_v: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """Right-hand side of ``L U - e = tile(Wv v) - Fx x0``."""
        return np.tile(Wv_v, self.horizon) - self.Fx @ x0

    def difference(self) -> np.ndarray:
        """``D`` ((N - 1) m x N m), ``(D U)_i = u_{i+1} - u_i``."""
        n, m = self.horizon, self.Wu_eff.shape[0]
        return np.kron(np.eye(n - 1, n, 1) - np.eye(n - 1, n), np.eye(m))


class _DAQPHorizon:
    """DAQP on the condensed QP in ``U``: ``min 1/2 U' H U + f' U`` with
    ``H = gamma L' L + diag(c) (x) W``, simple bounds and, with ``rate_rows``, the rate rows
    ``-step <= D U <= step``. One workspace is kept; DAQP starts each solve from the previous
    working set."""

    def __init__(self, settings: dict[str, Any], rate_rows: bool) -> None:
        self._settings = settings
        self._rate_rows = rate_rows
        self._model: Any = None
        self._data: HorizonData | None = None

    def configure(self, data: HorizonData, u_pref: np.ndarray) -> None:
        self._data = data
        self._H = data.gamma * data.L.T @ data.L + data.effort()
        self._f_u = data.effort_gradient(u_pref)
        self._D = data.difference() if self._rate_rows \
            else np.zeros((0, data.horizon * data.W.shape[0]))
        self._model = None

    def solve(self, target: np.ndarray, LO: np.ndarray, HI: np.ndarray, step: np.ndarray,
              start: np.ndarray) -> tuple[np.ndarray | None, int]:
        import daqp

        data = self._data
        f = self._f_u - data.gamma * (data.L.T @ target)
        steps = np.tile(step, self._D.shape[0] // step.size)
        upper = np.concatenate((HI, steps))
        lower = np.concatenate((LO, -steps))
        if self._model is None:
            self._model = daqp.Model()
            flag, _ = self._model.setup(self._H, f, self._D, upper, lower,
                                        np.zeros(upper.size, dtype=c_int), primal_start=start)
            self._model.settings = {**self._model.settings, **self._settings}
            if flag < 0:
                self._model = None
                return None, 0
        else:
            self._model.update(f=f, bupper=upper, blower=lower)
        U, _, flag, info = self._model.solve()
        iterations = int(info.get("iterations", 1))
        if flag < 0 or not np.isfinite(U).all():
            return None, iterations
        return np.array(U, dtype=float), iterations


class _OSQPHorizon:
    """OSQP on the horizon QP in ``(U, e)``, matrices in fixed patterns (health changes update
    values only), warm-started and polished."""

    def __init__(self, k: int, m: int, horizon: int, rate_rows: bool,
                 settings: dict[str, Any]) -> None:
        self._k, self._m, self._n = k, m, horizon
        self._rate_rows = rate_rows
        self._settings = settings
        nu, ne = horizon * m, horizon * k
        p_mask = sp.block_diag((sp.kron(sp.eye(horizon), np.triu(np.ones((m, m)))),
                                sp.eye(ne))).toarray() > 0
        blocks = [[np.kron(np.tril(np.ones((horizon, horizon))), np.ones((k, m))), np.eye(ne)],
                  [np.eye(nu), np.zeros((nu, ne))]]
        if rate_rows:
            difference = np.kron(np.eye(horizon - 1, horizon, 1) - np.eye(horizon - 1, horizon),
                                 np.eye(m))
            blocks.append([difference != 0, np.zeros(((horizon - 1) * m, ne))])
        a_mask = np.block(blocks) > 0
        self._patterns: tuple[CscPattern, CscPattern] = (csc_pattern(p_mask),
                                                         csc_pattern(a_mask))
        self._solver: Any = None
        self._data: HorizonData | None = None

    def configure(self, data: HorizonData) -> None:
        import osqp

        k, m, n = self._k, self._m, self._n
        nu, ne = n * m, n * k
        P = sp.block_diag((data.effort(), data.gamma * sp.eye(ne))).toarray()
        rows = [np.hstack((data.L, -np.eye(ne))), np.eye(nu, nu + ne)]
        if self._rate_rows:
            rows.append(np.hstack((data.difference(), np.zeros(((n - 1) * m, ne)))))
        A = np.vstack(rows)
        Px, Ax = self._patterns[0].values(np.triu(P)), self._patterns[1].values(A)
        self._q = np.zeros(nu + ne)
        self._data = data
        if self._solver is None:
            self._solver = osqp.OSQP()
            lower = np.zeros(A.shape[0])
            self._solver.setup(self._patterns[0].matrix(np.triu(P)), self._q,
                               self._patterns[1].matrix(A), lower, lower, **self._settings)
        else:
            self._solver.update(Px=Px.copy(), Ax=Ax.copy())

    def set_effort_target(self, u_pref: np.ndarray) -> None:
        """The linear term ``-W u_pref`` of every stage."""
        self._q[:self._n * self._m] = self._data.effort_gradient(u_pref)
        self._solver.update(q=self._q.copy())

    def solve(self, target: np.ndarray, LO: np.ndarray, HI: np.ndarray, step: np.ndarray | None,
              start: np.ndarray) -> tuple[np.ndarray | None, int]:
        from osqp import SolverStatus

        bounds_lo = [target, LO]
        bounds_hi = [target, HI]
        if self._rate_rows:
            steps = np.tile(step, self._n - 1)
            bounds_lo.append(-steps)
            bounds_hi.append(steps)
        self._solver.update(l=np.concatenate(bounds_lo), u=np.concatenate(bounds_hi))
        self._solver.warm_start(x=np.concatenate((start, self._data.L @ start - target)))
        result = self._solver.solve(raise_error=False)
        iterations = int(result.info.iter)
        if result.info.status_val not in (SolverStatus.OSQP_SOLVED,
                                          SolverStatus.OSQP_SOLVED_INACCURATE):
            return None, iterations
        U = np.array(result.x[:self._n * self._m], dtype=float)
        return (U if np.isfinite(U).all() else None), iterations


@dataclass(frozen=True)
class LagMemory:
    """Layout of what :class:`LagAwareAllocation` carries from call to call, as one vector for
    the fused loop (:meth:`LagAwareAllocation.fused_form`).

    ``[has_x, skip, x (m), has_plan, plan (N m), has_static, static (m), has_pred,
    prediction (k)]``: the lagged-state estimate (``has_x`` 0: None), whether the next period
    skips the lag (after :meth:`~LagAwareAllocation.set_lagged_state`), the last plan, the last
    static command and the last prediction; a flag 0 stands for Python's None.
    """

    k: int
    m: int
    horizon: int

    @property
    def widths(self) -> dict[str, int]:
        """The fields in order, with their lengths."""
        m = self.m
        return {"has_x": 1, "skip": 1, "x": m, "has_plan": 1, "plan": self.horizon * m,
                "has_static": 1, "static": m, "has_pred": 1, "prediction": self.k}

    @property
    def size(self) -> int:
        """Length of the vector."""
        return sum(self.widths.values())

    def fields(self, memory: ca.SX) -> dict[str, ca.SX]:
        """The fields of a symbolic memory."""
        out, at = {}, 0
        for key, width in self.widths.items():
            out[key] = memory[at] if width == 1 else memory[at:at + width]
            at += width
        return out

    def packed(self, fields: dict[str, ca.SX], **changes: Any) -> ca.SX:
        """The vector of ``fields`` with ``changes``."""
        merged = {**fields, **changes}
        return ca.vertcat(*[ca.SX(merged[key]) if not isinstance(merged[key], ca.SX)
                            else merged[key] for key in self.widths])

    def pack(self, allocator: LagAwareAllocation) -> np.ndarray:
        """The memory of ``allocator``'s Python state."""
        def flagged(value: np.ndarray | None, width: int) -> list[float]:
            return [0.0, *np.zeros(width)] if value is None else [1.0, *np.asarray(value)]

        x = flagged(allocator._xhat, self.m)
        return np.array([x[0], float(allocator._skip_advance), *x[1:],
                         *flagged(allocator._plan, self.horizon * self.m),
                         *flagged(allocator._static_prev, self.m),
                         *flagged(allocator.prediction, self.k)], dtype=float)

    def load(self, allocator: LagAwareAllocation, memory: np.ndarray) -> None:
        """Set ``allocator``'s Python state from ``memory``."""
        memory = np.asarray(memory, dtype=float).reshape(-1)
        if memory.shape != (self.size,):
            raise ValueError(f"the memory needs {self.size} values, got {memory.size}")
        values, at = {}, 0
        for key, width in self.widths.items():
            values[key] = memory[at:at + width].copy()
            at += width

        def unflagged(key: str) -> np.ndarray | None:
            has = "has_" + ("pred" if key == "prediction" else key)
            return values[key] if values[has][0] > 0.5 else None

        allocator._xhat = unflagged("x")
        allocator._skip_advance = bool(values["skip"][0] > 0.5)
        allocator._plan = unflagged("plan")
        allocator._static_prev = unflagged("static")
        allocator.prediction = unflagged("prediction")


class LagAwareAllocation(Allocator):
    """Motor-lag-aware predictive allocation: over ``N`` samples, the commands whose lagged
    thrusts (the first-order motor model (2-11), (2-12)) track the demanded virtual control,
    within the box and rate limits (see the module docstring).

    Parameters
    ----------
    problem
        The allocation problem; its rate limit (with its ``dt``) constrains the plan.
    bandwidth
        Motor bandwidth ``omega`` of the model, rad/s (Table 3.1: 15). A string (an allocator
        label ``lagaware-15``) is read as a number.
    horizon
        Prediction horizon ``N``, samples. Without a rate limit one step is enough (a pitch
        step through the 15 rad/s lag settles to 1 % in 8 ms for any ``N``; the Chapter 3 and
        6 flights are the same with 1, 3 or 5) and is the cheapest, in C above all; with a
        rate limit the horizon plans the way back (overshoot of that step at 20/s: 49 % with
        ``N = 1``, 11 % with 10).
    dt
        Allocation period, s; default the problem's ``dt``, else 1e-3. Must equal the
        problem's ``dt`` when that is set.
    gamma, normalize_gamma
        Error weight and its normalisation, as in :class:`~allocation.wls.WLSActiveSet`.
    solver
        "active-set" (exact; not for a rate limit with ``N > 1``), "daqp" (exact to ~1e-7,
        any limits) or "osqp" (any limits; with the rate rows it needs ~2000 iterations a
        call even warm-started and misses its cap on about 1 % of the calls, then falling
        back); None (default) takes "active-set" where it applies, else "daqp".
    max_iter
        Iteration cap of the solver.
    eps
        OSQP ``eps_abs`` = ``eps_rel``.
    tol
        See :class:`~allocation.base.Allocator`; the demand counts as met when the predicted
        lagged virtual control at the end of the horizon meets it to this tolerance.

    Raises
    ------
    ValueError
        For a non-positive or non-finite bandwidth or dt, a horizon below 1, an unknown solver,
        the active set with a rate limit and ``N > 1``, a dt other than the problem's, or a bad
        gamma, eps, max_iter.

    Notes
    -----
    ``AllocationResult.v`` is ``B_eff u`` of the command, as for every allocator (the lag
    makes the command overshoot the demand in transients, so ``v_error`` is not the error the
    plant sees); :attr:`prediction` is the predicted lagged virtual control at the next sample.
    The status is "optimal" when the predicted lagged virtual control at the end of the horizon
    meets the demand, "saturated" when the limits (or the lag) keep it from doing so within
    the horizon (``exact`` is False: that does not prove the demand unattainable), and
    "solver_failed" when the solver failed (then the redistributed pseudo-inverse).
    """

    method: ClassVar[str] = "lagaware"
    title: ClassVar[str] = ("motor-lag-aware predictive allocation: lagged thrusts track the "
                            "demand over a short horizon")
    exact: ClassVar[bool] = False
    # The CasADi form has a sixth input (the lagged state) that the generic compiled wrapper
    # and exporter do not pass; casadi_function() builds it all the same.
    has_casadi_form: ClassVar[bool] = False
    variant_option: ClassVar[str] = "bandwidth"
    stateful: ClassVar[bool] = True

    def __init__(self, problem: AllocationProblem, *, bandwidth: float | str = 15.0,
                 horizon: int = 3, dt: float | None = None, gamma: float = 1e6,
                 normalize_gamma: bool = True, solver: str | None = None, max_iter: int = 4000,
                 eps: float = 1e-9, tol: float = 1e-6) -> None:
        if isinstance(bandwidth, str):
            try:
                bandwidth = float(bandwidth)
            except ValueError:
                raise ValueError(f"bandwidth must be a number, got {bandwidth!r}") from None
        require_positive("bandwidth", bandwidth)
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) \
                or horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1, got {horizon!r}")
        if dt is None:
            dt = problem.dt if problem.dt is not None else DEFAULT_DT
        require_positive("dt", dt)
        if problem.dt is not None and not math.isclose(dt, problem.dt, rel_tol=1e-12):
            raise ValueError(f"dt {dt} differs from the problem's dt {problem.dt} (its rate "
                             "limit is per that period)")
        self.horizon = int(horizon)
        rate_rows = problem.rate_limit is not None and self.horizon > 1
        if solver is None:
            solver = "daqp" if rate_rows else "active-set"
        if solver not in SOLVERS:
            raise ValueError(f"unknown solver {solver!r}; valid: {', '.join(SOLVERS)}")
        if solver == "active-set" and rate_rows:
            raise ValueError("the active-set solver handles box limits only; with a rate limit "
                             "and horizon > 1 use solver='daqp' or 'osqp'")
        require_positive("gamma", gamma)
        require_positive("eps", eps)
        self.bandwidth = float(bandwidth)
        self.dt = float(dt)
        self.a = lag_pole(self.bandwidth, self.dt)
        self.gamma = float(gamma)
        self.normalize_gamma = bool(normalize_gamma)
        self.solver = solver
        self.max_iter = iteration_cap("max_iter", max_iter)
        self.eps = float(eps)
        self._rate_rows = rate_rows
        self._toeplitz = lag_toeplitz(self.a, self.horizon)
        #: The static counterpart: where the motors settle, and the first plan.
        self._static = WLSActiveSet(problem, gamma=gamma, normalize_gamma=normalize_gamma,
                                    max_iter=min(self.max_iter, 100), tol=tol)
        #: The plan as WLS on the stacked problem (box limits; also the CasADi form).
        self._stacked = WLSActiveSet(self._stacked_problem(problem),
                                     gamma=self._stacked_gamma(), normalize_gamma=normalize_gamma,
                                     max_iter=min(self.max_iter, 100 * self.horizon), tol=tol)
        self._daqp = _DAQPHorizon({"primal_tol": 1e-10, "iter_limit": self.max_iter},
                                  rate_rows) if solver == "daqp" else None
        self._osqp = _OSQPHorizon(problem.k, problem.m, self.horizon, rate_rows, {
            "verbose": False, "polishing": True, "eps_abs": self.eps, "eps_rel": self.eps,
            "max_iter": self.max_iter, "warm_starting": True, "check_dualgap": False,
            "adaptive_rho_tolerance": 2.0}) if solver == "osqp" else None
        self._xhat: np.ndarray | None = None
        self._skip_advance = False
        self._plan: np.ndarray | None = None
        self._static_prev: np.ndarray | None = None
        #: Predicted lagged virtual control ``B_eff x_1`` at the next sample (last call).
        self.prediction: np.ndarray | None = None
        self._fused_forms: tuple[ca.Function, ca.Function, ca.Function] | None = None
        super().__init__(problem, tol=tol)

    def _stacked_problem(self, problem: AllocationProblem) -> AllocationProblem:
        """The plan's WLS problem: effectiveness ``T (x) B``, weights ``I (x) Wv``,
        ``diag(sqrt(c)) (x) Wu``, limits and ``u_pref`` tiled (health ``tile(l_c)`` is set per
        call)."""
        n = self.horizon
        c = stage_weights(self.a, n)
        return AllocationProblem(np.kron(self._toeplitz, problem.B), np.tile(problem.umin, n),
                                 np.tile(problem.umax, n), Wv=np.kron(np.eye(n), problem.Wv),
                                 Wu=np.kron(np.diag(np.sqrt(c)), problem.Wu),
                                 u_pref=np.tile(problem.u_pref, n), check_range=False)

    def _stacked_gamma(self) -> float:
        """gamma of the stacked WLS: times ``sigma_min(T)^2`` when normalised, so that its
        normalisation divides by ``sigma_min(Wv B_eff)^2`` as WLS does."""
        if not self.normalize_gamma:
            return self.gamma
        return self.gamma * float(np.linalg.svd(self._toeplitz, compute_uv=False)[-1]) ** 2

    # -- the lagged-state estimate --------------------------------------------------------

    @property
    def lagged_estimate(self) -> np.ndarray | None:
        """The current estimate of the lagged commands (None before the first call)."""
        return None if self._xhat is None else self._xhat.copy()

    def set_lagged_state(self, x: np.ndarray) -> None:
        """Use ``x`` as the lagged commands at the coming call (e.g. measured rotor speeds);
        the estimate goes on from there.

        Raises
        ------
        ValueError
            If ``x`` does not have m finite entries.
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.shape != (self.problem.m,) or not np.all(np.isfinite(x)):
            raise ValueError(f"the lagged state needs {self.problem.m} finite values")
        self._xhat = x.copy()
        self._skip_advance = True

    def reset(self) -> None:
        """Forget the estimate, the plan and the last command (a new run)."""
        super().reset()
        self._xhat = None
        self._skip_advance = False
        self._plan = None
        self._static_prev = None
        self.prediction = None

    def _advance(self, u_prev: np.ndarray | None) -> None:
        """Run the lag over the period that ended: the command applied was ``u_prev`` (if
        usable), else this allocator's last output."""
        if self._xhat is None:
            return
        if self._skip_advance:
            self._skip_advance = False
            return
        applied = None
        if u_prev is not None:
            # Refused here, before the lag moves, as the base class refuses it (complex).
            u = _real("u_prev", u_prev).reshape(-1)
            if u.shape == (self.problem.m,) and all_finite(u.tolist()):
                applied = u
        if applied is None:
            applied = self._last_u
        if applied is None:
            return
        applied = np.minimum(np.maximum(applied, self.problem.umin), self.problem.umax)
        self._xhat = lag_step(self._xhat, applied, self.a)

    def fused_form(self) -> FusedAllocation:
        """This allocator for the fused loop: the whole of :meth:`allocate` as CasADi
        functions, with its carried state (:class:`LagMemory`) riding in the loop.

        Per period the loop runs ``advance`` (the lag over the period that ended, and the
        plan forgotten where the health was told, as
        :meth:`~allocation.base.Allocator.set_health` forgets it), then
        ``step``: the static WLS command, the hold test, the plan warm-started from the
        shifted last plan, the verdict on the predicted lagged thrust, the next memory. Each
        WLS is the generated form of :class:`~allocation.wls.WLSActiveSet`, so a fused flight
        equals the stepwise one to round-off, not bit for bit (a note says so).

        Raises
        ------
        codegen.loop.NotFusable
            With a rate limit and ``N > 1`` (DAQP or OSQP solve the plan: not CasADi
            functions) or another solver than the active set.
        """
        if self.solver != "active-set":
            raise NotFusable(f"allocator {self.method} solves its plan with {self.solver}, "
                             "which is not a CasADi function (the active set is, without "
                             "a rate limit or with N = 1)")
        if self._fused_forms is None:
            self._fused_forms = self._fused_functions()
        stage, step, advance = self._fused_forms
        note = (f"allocator {self.method} ran as its generated CasADi form (its two WLS "
                "solves as compiled-wls; equal to the Python method to round-off, not bit "
                "for bit)")
        return self._fused_allocation(step, (note,), stage, memory=self._packed_memory,
                                      advance=advance, restore=self._restore,
                                      judges_status=True)

    def _memory(self) -> LagMemory:
        return LagMemory(self.problem.k, self.problem.m, self.horizon)

    def _packed_memory(self) -> np.ndarray:
        return self._memory().pack(self)

    def _restore(self, memory: np.ndarray) -> None:
        self._memory().load(self, memory)

    def _fused_functions(self) -> tuple[ca.Function, ca.Function, ca.Function]:
        """``(stage, step, advance)`` of :meth:`fused_form`."""
        p = self.problem
        k, m, n = p.k, p.m, self.horizon
        layout = self._memory()
        name = f"fused_{self.method}"
        stage, static_solve = self._static._casadi_split(name=f"{name}_static")
        # The plan's error weight is the static one: the stacked matrix is T (x) Wv B_eff, its
        # singular values sigma_i(T) sigma_j(Wv B_eff), and its gamma carries sigma_min(T)^2
        # (_stacked_gamma), so its normalised weight is gamma / sigma_min(Wv B_eff)^2 again
        # (equal to round-off). The stacked Jacobi solve (24 x 24 for N = 3) is not needed.
        plan_solve = self._stacked._casadi_solve(name=f"{name}_plan")

        # advance(memory, u_prev, told): the lag over the period that ended (_advance).
        mem, u_prev, told = ca.SX.sym("memory", layout.size), ca.SX.sym("u_prev", m), \
            ca.SX.sym("told")
        f = layout.fields(mem)
        applied = ca.fmin(ca.fmax(u_prev, ca.DM(p.umin)), ca.DM(p.umax))
        moved = lag_step(f["x"], applied, self.a)
        run = ca.logic_and(f["has_x"], ca.logic_not(f["skip"]))
        advance = ca.Function(f"{name}_advance", [mem, u_prev, told], [layout.packed(
            f, has_x=f["has_x"], skip=ca.if_else(f["has_x"], 0, f["skip"]),
            x=ca.if_else(run, moved, f["x"]), has_plan=f["has_plan"] * (1 - told))],
            ["memory", "u_prev", "told"], ["memory_next"])

        # The call (_solve), for a finite demand: bounds, lagged state, hold test, guess.
        x = symbols(k, m, ("u_prev",))
        x["memory"] = ca.SX.sym("memory", layout.size)
        v, h, lo, hi, u0 = x["v"], x["l_c"], x["umin"], x["umax"], x["u_prev"]
        f = layout.fields(x["memory"])
        healthy, failed = working_motors(h, CASADI)
        lo_s, hi_s = pinned_bounds(healthy, failed, ca.DM(p.umin), ca.DM(p.umax),
                                   ca.DM(p.u_pref), CASADI)
        static = ca.SX.sym("static", m)
        x0 = ca.if_else(f["has_x"], f["x"], u0)
        hold = ca.mmax(ca.fabs(x0 - static)) <= HOLD_TOL * ca.mmax(ca.fmax(1.0, hi_s - lo_s))
        later_lo, later_hi = ca.if_else(healthy, lo_s, lo), ca.if_else(healthy, hi_s, hi)
        LO = ca.vertcat(lo, ca.repmat(later_lo, n - 1))
        HI = ca.vertcat(hi, ca.repmat(later_hi, n - 1))
        shifted = ca.vertcat(f["plan"][m:], f["plan"][-m:]) if n > 1 else f["plan"]
        guess = ca.if_else(f["has_plan"], shifted, ca.repmat(static, n))
        guess = ca.fmin(ca.fmax(guess, LO), HI)
        demands = self._stacked_demands(v, ca.mtimes(ca.mtimes(ca.DM(p.B), ca.diag(h)), x0))
        static_bounds = ca.Function(f"{name}_bounds", [h], [lo_s, hi_s])
        prepare = ca.Function(f"{name}_prepare", [*x.values(), static],
                              [x0, hold, demands, ca.repmat(h, n), LO, HI, guess])

        # The plan, or the static command held (the settled optimum): a Switch on the hold
        # test, so that a settled call does not solve the stacked problem.
        q = ca.MX.sym("q", stage.nnz_out(0))
        d_mx, h_mx = ca.MX.sym("demands", n * k), ca.MX.sym("l_tiled", n * m)
        LO_mx, HI_mx, g_mx = (ca.MX.sym(key, n * m) for key in ("LO", "HI", "guess"))
        st_mx = ca.MX.sym("static", m)
        U, _, iterations, converged = plan_solve(d_mx, h_mx, LO_mx, HI_mx, g_mx, q)
        branch_in = [d_mx, h_mx, LO_mx, HI_mx, g_mx, q, st_mx]
        planned = ca.Function(f"{name}_planned", branch_in, [U, iterations, converged])
        held = ca.Function(f"{name}_held", branch_in,
                           [ca.repmat(st_mx, n), ca.MX(1), ca.MX(1)])
        choose = ca.Function.if_else(f"{name}_choose", held, planned)

        # The verdict on the predicted lagged thrust, the command and the next memory.
        Us, it_s, ok_s = ca.SX.sym("U", n * m), ca.SX.sym("iterations"), ca.SX.sym("ok")
        x0s, sts = ca.SX.sym("x0", m), ca.SX.sym("static", m)
        B_eff = ca.mtimes(ca.DM(p.B), ca.diag(h))
        lagged = lag_states(self.a, n, x0s, Us)
        prediction, reached = ca.mtimes(B_eff, lagged[0]), ca.mtimes(B_eff, lagged[-1])
        worst = ca.mmax(ca.fabs(v - reached))
        met = worst <= self.tol * ca.fmax(1.0, ca.mmax(ca.fabs(v)))
        u = ca.fmin(ca.fmax(Us[:m], lo), hi)
        # A plan that broke down (non-finite) is not kept: the memory stays finite.
        ok = ca.logic_and(ok_s > 0.5, all_finite_sx([Us]))
        memory_next = layout.packed(
            f, has_x=1, x=x0s, has_plan=ok, plan=ca.if_else(ok, Us, 0), has_static=1,
            static=sts, has_pred=ok, prediction=ca.if_else(ok, prediction, 0))
        conclude = ca.Function(f"{name}_conclude", [*x.values(), x0s, sts, Us, it_s, ok_s],
                               [u, ca.mtimes(B_eff, u), it_s,
                                ca.if_else(ok, ca.if_else(met, 1, 2), 0), memory_next])

        # The inputs in the loop's order: the health stage's p before the memory.
        inputs = {key: ca.MX.sym(key, sym.sparsity()) for key, sym in x.items()
                  if key != "memory"}
        inputs["p"] = ca.MX.sym("p", stage.nnz_out(0))
        inputs["memory"] = ca.MX.sym("memory", layout.size)
        args = [inputs[key] for key in x]
        lo_mx, hi_mx = static_bounds(inputs["l_c"])
        st, _, _, _ = static_solve(inputs["v"], inputs["l_c"], lo_mx, hi_mx, inputs["u_prev"],
                                   inputs["p"])
        x0_mx, hold_mx, dem, lt, LOm, HIm, gm = prepare(*args, st)
        U_mx, it_mx, ok_mx = choose(hold_mx, dem, lt, LOm, HIm, gm, inputs["p"], st)
        outputs = conclude(*args, x0_mx, st, U_mx, it_mx, ok_mx)
        core = ca.Function(f"{name}_core", list(inputs.values()), list(outputs), list(inputs),
                           [*OUTPUTS, "memory_next"])
        return stage, guard_non_finite(core, p, f"{name}_step"), advance

    def allocate(self, v_d: np.ndarray, u_prev: np.ndarray | None = None) -> AllocationResult:
        """See :meth:`allocation.base.Allocator.allocate`; first advances the lagged-state
        estimate by the period that ended (``u_prev`` is the command applied over it)."""
        self._advance(u_prev)
        return super().allocate(v_d, u_prev)

    # -- the QP ---------------------------------------------------------------------------

    def _configure(self) -> None:
        p = self.problem
        self._static.set_health(self._health)
        self._stacked.set_health(np.tile(self._health, self.horizon))
        self._powers = self.a ** np.arange(1, self.horizon + 1)
        # The later planned commands' limits, per health (lo, hi vary on u_0 only).
        lo_s, hi_s = self._static_bounds
        self._later_bounds = (np.tile(lo_s, self.horizon - 1), np.tile(hi_s, self.horizon - 1))
        self._plan = None
        self._data = None
        if self._daqp is None and self._osqp is None:
            # The active set solves the stacked WLS, configured above; the QP data (two
            # Kronecker products and an SVD per health: a ramp fault tells one per step)
            # would go unused.
            return
        gamma = error_weight(self.gamma, p.Wv @ self._B_eff, self._healthy, self.normalize_gamma)
        self._data = HorizonData.build(p, self._B_eff, self._Wu_eff, gamma, self.a,
                                       self.horizon)
        if self._daqp is not None:
            self._daqp.configure(self._data, p.u_pref)
        if self._osqp is not None:
            self._osqp.configure(self._data)
            self._osqp.set_effort_target(p.u_pref)

    def _horizon_bounds(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the plan: ``[lo, hi]`` on ``u_0``, the position limits later; failed
        motors held at their pinned value of this call throughout."""
        if self._any_failed:
            lo_s, hi_s = self._static_bounds
            n = self.horizon
            lo_s = np.where(self._healthy, lo_s, lo)
            hi_s = np.where(self._healthy, hi_s, hi)
            return (np.concatenate((lo, np.tile(lo_s, n - 1))),
                    np.concatenate((hi, np.tile(hi_s, n - 1))))
        later_lo, later_hi = self._later_bounds
        return np.concatenate((lo, later_lo)), np.concatenate((hi, later_hi))

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray | None, int, AllocationStatus]:
        p = self.problem
        m, n = p.m, self.horizon
        lo_s, hi_s = self._static_bounds
        start = u0 if u0 is not None else self._static_prev
        static, _, _ = self._static._solve(v, lo_s, hi_s, start)
        self._static_prev = static
        if self._xhat is None:
            self._xhat = (u0 if u0 is not None else static).copy()
        x0 = self._xhat
        if abs(x0 - static).max() <= HOLD_TOL * max(1.0, float((hi_s - lo_s).max())):
            # Settled at the static command: holding it is the optimum (module docstring).
            U, iterations = np.tile(static, n), 1
        else:
            LO, HI = self._horizon_bounds(lo, hi)
            if self._plan is not None:
                guess = np.concatenate((self._plan[m:], self._plan[-m:]))
            else:
                guess = np.tile(static, n)
            guess = np.minimum(np.maximum(guess, LO), HI)
            if self._daqp is not None or self._osqp is not None:
                target = self._data.target(p.Wv @ v, x0)
                step = np.zeros(m) if p.rate_limit is None else p.rate_limit * p.dt
                backend = self._daqp if self._daqp is not None else self._osqp
                U, iterations = backend.solve(target, LO, HI, step, guess)
            else:
                U, iterations, status = self._stacked._solve(self.stage_demands(v, x0), LO, HI,
                                                             guess)
                if status != AllocationStatus.OPTIMAL:
                    U = None
            if U is None:
                self._plan = None
                self.prediction = None
                return None, iterations, AllocationStatus.SOLVER_FAILED
        self._plan = U
        lagged = lag_run(self.a, n, x0, U)
        self.prediction = self._B_eff @ lagged[0]
        reached = self._B_eff @ lagged[-1]
        # ndarray methods: numpy's function wrappers cost more than these 4-vectors' work.
        worst = float(abs(v - reached).max())
        met = worst <= self.tol * max(1.0, float(abs(v).max()))
        return U[:m].copy(), iterations, (AllocationStatus.OPTIMAL if met
                                          else AllocationStatus.SATURATED)

    def stage_demands(self, v: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """The demand of the stacked problem: ``v - a^(i+1) B_eff x_0`` for stage i."""
        # = tile(v, N) - kron(a^(i+1), B_eff x_0), without kron's reshaping (per call).
        return (v - self._powers[:, None] * (self._B_eff @ x0)).ravel()

    def _stacked_demands(self, v: ca.SX, lagged_v: ca.SX) -> ca.SX:
        """:meth:`stage_demands` in SX, ``lagged_v = B_eff x_0``."""
        return ca.vertcat(*[v - float(power) * lagged_v
                            for power in self.a ** np.arange(1, self.horizon + 1)])

    def _result(self, u: np.ndarray, v_d: np.ndarray | None, iterations: int,
                status: AllocationStatus, start: float, lo: np.ndarray,
                hi: np.ndarray) -> AllocationResult:
        result = super()._result(u, v_d, iterations, status, start, lo, hi)
        if v_d is not None:
            # Judged on the predicted lagged thrust in _solve, not on B_eff u.
            result.status = status
        return result

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        return {"bandwidth": self.bandwidth, "horizon": self.horizon, "dt": self.dt,
                "gamma": self.gamma, "normalize_gamma": self.normalize_gamma,
                "solver": self.solver, "max_iter": self.max_iter, "eps": self.eps}

    @classmethod
    def code_note(cls, options: Mapping[str, Any]) -> str:
        """How the CasADi form iterates, for generated READMEs."""
        return (" (the WLS active set on the stacked horizon problem; a sixth input x_lag is "
                "the lagged-command estimate, x_lag <- x_lag + (1 - exp(-omega dt)) "
                "(u_prev - x_lag) each period)")

    # -- the CasADi form ------------------------------------------------------------------

    def casadi_function(self, *, float32: bool = False, name: str | None = None,
                        **form_options: Any) -> ca.Function:
        """The CasADi form, with the input guard of the other methods.

        ``alloc(v[k], l_c[m], umin[m], umax[m], u_prev[m], x_lag[m]) -> (u[m],
        v_achieved[k], iterations, converged)``: ``umin``, ``umax`` limit every planned
        command (include a rate window for ``N = 1``, as for the other forms); ``u_prev`` is
        the warm start (the plan starts at ``tile(u_prev)``); ``x_lag`` the lagged-command
        estimate at this sample (the caller runs ``x_lag <- x_lag + (1 - a) (u_prev -
        x_lag)``, ``a = exp(-omega dt)``, after each period, as ``allocate`` does). Any
        non-finite input gives the hold command (``u_prev`` if finite, else the midpoint of
        the limits or ``clip(u_pref)``), ``iterations = -1`` and ``converged = 0``.

        Parameters
        ----------
        float32, name
            See :meth:`allocation.base.Allocator.casadi_function`.
        early_exit
            See ``allocation.wls.WLSActiveSet._casadi_form``.

        Raises
        ------
        ValueError
            With a rate limit and ``N > 1``: the rate constraints between planned commands
            are not box limits (Python solves that case with DAQP or OSQP).
        """
        name = name or f"alloc_{self.method}"
        core = self._casadi_form(float32=float32, name=f"{name}_core", **form_options)
        return guard_non_finite(core, self.problem, name)

    def _casadi_form(self, *, float32: bool = False, name: str | None = None,
                     early_exit: bool = True) -> ca.Function:
        """The unguarded form: the CasADi form of the stacked WLS, its demand
        ``v - a^(i+1) B diag(l_c) x_lag``, health ``tile(l_c)``, limits and warm start tiled;
        ``u`` is the plan's first command."""
        if self._rate_rows:
            raise ValueError("no CasADi form with a rate limit and horizon > 1: the rate "
                             "constraints between planned commands are not box limits")
        name = name or f"alloc_{self.method}"
        p = self.problem
        k, m, n = p.k, p.m, self.horizon
        inner = self._stacked._casadi_form(float32=float32, name=f"{name}_wls",
                                           early_exit=early_exit)
        x = symbols(k, m, ("u_prev",))
        x["x_lag"] = ca.SX.sym("x_lag", m)
        l_c = x["l_c"]
        B_eff = ca.mtimes(ca.DM(p.B), ca.diag(l_c))
        lagged_v = ca.mtimes(B_eff, x["x_lag"])
        demands = self._stacked_demands(x["v"], lagged_v)
        healthy, failed = working_motors(l_c, CASADI)
        lo, hi = pinned_bounds(healthy, failed, x["umin"], x["umax"], ca.DM(p.u_pref), CASADI)
        tile = ca.Function(f"{name}_stack", list(x.values()),
                           [demands, ca.repmat(l_c, n), ca.repmat(x["umin"], n),
                            ca.repmat(x["umax"], n), ca.repmat(x["u_prev"], n), lo, hi])
        plan, lo_sym, hi_sym = ca.SX.sym("plan", n * m), ca.SX.sym("lo", m), ca.SX.sym("hi", m)
        u = ca.fmin(ca.fmax(plan[:m], lo_sym), hi_sym)
        first = ca.Function(f"{name}_first", [plan, lo_sym, hi_sym, l_c],
                            [u, ca.mtimes(B_eff, u)])
        inputs = [ca.MX.sym(key, sym.sparsity()) for key, sym in x.items()]
        v_s, l_s, lo_s, hi_s, warm_s, lo_mx, hi_mx = tile(*inputs)
        U, _, iterations, converged = inner(v_s, l_s, lo_s, hi_s, warm_s)
        u_mx, v_mx = first(U, lo_mx, hi_mx, inputs[1])
        return ca.Function(name, inputs, [u_mx, v_mx, iterations, converged], list(x),
                           list(OUTPUTS))
