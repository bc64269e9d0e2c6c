"""Minimum-effort allocation in the 1-norm: the fuel-optimal linear programme.

Solves

    min ||W1 (u - u_pref)||_1 + gamma ||Wv (B_eff u - v)||_1   subject to   lo <= u <= hi,

the "mixed optimization" of M. Bodson, "Evaluation of optimization methods for control
allocation", J. Guidance, Control, and Dynamics 25(4), 2002, pp. 703-711 (the 1-norm error and
control effort, as a linear programme solved by the simplex method; there with a small weight
``epsilon = 1/gamma`` on the effort). The 1-norm penalty is exact: once ``gamma`` exceeds
the largest Lagrange multiplier of ``B_eff u = v``, the solution of an attainable demand meets
it exactly and is the solution of

    min ||W1 (u - u_pref)||_1   subject to   B_eff u = v,   lo <= u <= hi,

while an unattainable demand gets the least weighted 1-norm error (``Wv``), and of those
commands the least effort: the weighted error form, with no switch between the two. The
effort weighting is the fault-updated one of (6-12), (6-13) in the 1-norm:
``W1 = Wu diag(l_min / l_cj)``, so that the effort ``|u_j - u_pref_j|`` of motor j costs
``l_min / l_cj`` times its nominal weight (:func:`allocation.rules.effort_scale`); failed motors
are pinned.

As a linear programme, with the error split into ``e+ - e- = Wv (B_eff u - v)``, ``e+-`` >= 0:
for a diagonal ``W1`` (the usual case) the commands are split too, ``u = u_pref + p - q``, so
that ``min w'(p + q) + gamma 1'(e+ + e-)`` subject to
``Wv B_eff (p - q) - e+ + e- = Wv (v - B_eff u_pref)`` and bounds on ``p, q`` that keep ``u``
within its limits (``k`` rows); for a full ``W1`` the effort is bounded by ``t``,
``-t <= W1 (u - u_pref) <= t``, and ``min 1't + gamma 1'(e+ + e-)`` (``k + 2m`` rows). Solved by
HiGHS's dual simplex: a persistent ``highspy`` model (``solver="highs"``) whose bounds are
updated at each call, whose entries are updated at a health change, and whose basis
warm-starts the next call across both (a new run starts cold: :meth:`L1Allocation.reset`), or
SciPy's ``linprog`` (``"linprog"``, stateless). Both return vertex solutions; where the
optimum is not a unique vertex, the one reached depends on the basis it started from.

A vertex solution moves at most ``k`` motors off their preferred command and off their limits:
the effort is concentrated on few motors, where the 2-norm methods spread it over all. LP
solutions need not be unique: with ``u_pref = 0`` on a multirotor every command meeting the
thrust demand has the same 1-norm (the total thrust), so give ``u_pref`` (e.g. the hover command)
for a meaningful 1-norm allocation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from scipy.optimize import linprog

from models.validation import require_positive

from .base import Allocator
from .kernels import diagonal_of
from .problem import AllocationProblem
from .rules import (
    NUMPY,
    SINGULAR_VALUE_FLOOR,
    counts_as_nonzero,
    effort_scale,
    normalised_gamma,
)
from .status import AllocationStatus

__all__ = ["L1_SOLVERS", "L1Allocation", "l1_error_weight"]

#: The LP solvers of :class:`L1Allocation`.
L1_SOLVERS: tuple[str, ...] = ("highs", "linprog")


def l1_error_weight(gamma: float, wv_b: np.ndarray, working: np.ndarray,
                    normalize: bool) -> float:
    """Weight of the 1-norm allocation error against the 1-norm effort.

    With ``normalize``, ``gamma`` divided by the smallest nonzero singular value of ``Wv B_eff``
    over the working motors (not its square, as :func:`allocation.rules.error_weight` for the
    2-norm: the exact-penalty threshold, the multipliers of ``B_eff u = v``, scales as
    ``|W1| / sigma``), so that the priority of the error does not depend on the units of the
    virtual axes.
    """
    if not normalize or not working.any():
        return float(gamma)
    sv = np.linalg.svd(wv_b[:, working], compute_uv=False)
    nonzero = counts_as_nonzero(sv, sv[0], SINGULAR_VALUE_FLOOR, NUMPY)
    found = bool(nonzero.any())
    smallest = float(sv[nonzero][-1]) if found else 1.0
    return float(normalised_gamma(float(gamma), smallest, found, NUMPY))


@dataclass(frozen=True, slots=True)
class L1Programme:
    """The l1 allocation LP for one health (the module docstring), rows ``row_lo <= A x <=
    row_hi``; the first ``k`` rows (the error) are equalities whose right-hand side depends on
    the demand, the column bounds on the limits of the call.

    Attributes
    ----------
    cost, A
        Objective and constraint matrix.
    row_lo, row_hi
        Bounds of the effort rows (after the ``k`` error rows; none for a diagonal ``W1``).
    split
        True for the diagonal form ``x = (p, q, e+, e-)``, False for ``x = (u, t, e+, e-)``.
    """

    cost: np.ndarray
    A: np.ndarray
    row_lo: np.ndarray
    row_hi: np.ndarray
    split: bool

    @classmethod
    def build(cls, G: np.ndarray, W1: np.ndarray, u_pref: np.ndarray,
              gamma: float) -> L1Programme:
        """The LP for ``G = Wv B_eff`` and effort weighting ``W1``."""
        k, m = G.shape
        eye_k = np.eye(k)
        error = np.full(2 * k, gamma)
        w = diagonal_of(W1)
        if w is not None and np.all(w > 0):
            A = np.hstack([G, -G, -eye_k, eye_k])
            return cls(cost=np.concatenate([w, w, error]), A=A, row_lo=np.zeros(0),
                       row_hi=np.zeros(0), split=True)
        # -t <= W1 (u - u_pref) <= t as W1 u - t <= W1 u_pref and W1 u + t >= W1 u_pref.
        eye_m, zeros = np.eye(m), np.zeros((m, 2 * k))
        A = np.block([[G, np.zeros((k, m)), -eye_k, eye_k], [W1, -eye_m, zeros],
                      [W1, eye_m, zeros]])
        target = W1 @ u_pref
        return cls(cost=np.concatenate([np.zeros(m), np.ones(m), error]), A=A,
                   row_lo=np.concatenate([np.full(m, -np.inf), target]),
                   row_hi=np.concatenate([target, np.full(m, np.inf)]), split=False)

    def columns(self, lo: np.ndarray, hi: np.ndarray,
                u_pref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Column bounds for command limits ``[lo, hi]`` (pinned motors: ``lo == hi``)."""
        free = np.full(self.A.shape[1] - 2 * lo.size, np.inf)
        if self.split:
            col_lo = np.concatenate([np.maximum(lo - u_pref, 0.0),
                                     np.maximum(u_pref - hi, 0.0), np.zeros(free.size)])
            col_hi = np.concatenate([np.maximum(hi - u_pref, 0.0),
                                     np.maximum(u_pref - lo, 0.0), free])
        else:
            col_lo = np.concatenate([lo, np.zeros(lo.size + free.size)])
            col_hi = np.concatenate([hi, np.full(lo.size, np.inf), free])
        return col_lo, col_hi

    def target(self, G: np.ndarray, Wv: np.ndarray, v: np.ndarray,
               u_pref: np.ndarray) -> np.ndarray:
        """Right-hand side of the error rows."""
        return Wv @ v - G @ u_pref if self.split else Wv @ v

    def commands(self, x: np.ndarray, u_pref: np.ndarray) -> np.ndarray:
        """The commands of a solution ``x``."""
        m = u_pref.size
        return u_pref + x[:m] - x[m:2 * m] if self.split else x[:m].copy()


class _HighsModel:
    """A persistent HiGHS model of an :class:`L1Programme`: each call updates the bounds and
    re-solves from the previous basis (dual simplex); a health change updates the entries of
    the programme that changed (:meth:`update`), so the basis carries over it too."""

    def __init__(self, lp: L1Programme, k: int) -> None:
        import highspy

        self._highspy = highspy
        # The raw class: highspy.Highs adds Python callbacks and prints a banner.
        h = highspy._Highs()
        h.setOptionValue("output_flag", False)
        h.setOptionValue("presolve", "off")
        n_rows, n = lp.A.shape
        model = highspy.HighsLp()
        model.num_col_, model.num_row_ = n, n_rows
        model.col_cost_ = lp.cost
        model.col_lower_, model.col_upper_ = np.zeros(n), np.full(n, highspy.kHighsInf)
        model.row_lower_ = np.concatenate([np.zeros(k), _finite(lp.row_lo, highspy.kHighsInf)])
        model.row_upper_ = np.concatenate([np.zeros(k), _finite(lp.row_hi, highspy.kHighsInf)])
        model.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        model.a_matrix_.start_ = np.arange(0, n_rows * n + 1, n_rows, dtype=np.int32)
        model.a_matrix_.index_ = np.tile(np.arange(n_rows, dtype=np.int32), n)
        model.a_matrix_.value_ = lp.A.T.ravel()
        h.passModel(model)
        self._h = h
        self._lp = lp
        self._cols = np.arange(n, dtype=np.int32)
        self._rows = np.arange(k, dtype=np.int32)
        self._inf = highspy.kHighsInf
        self._columns: tuple[np.ndarray, np.ndarray] | None = None

    def update(self, lp: L1Programme) -> bool:
        """Make the model ``lp``, a programme of the same form, by changing the entries that
        differ (under a changing health, the ``Wv B_eff`` blocks, the effort weights and the
        error weight); False, changing nothing, if ``lp`` has another form or size.

        Rebuilding the model at every health change cost twice the solve under a ramping
        fault (and an estimator changes the health at every period) and threw the basis
        away, so each solve after it started cold."""
        old = self._lp
        if lp.split != old.split or lp.A.shape != old.A.shape:
            return False
        h = self._h
        rows, cols = np.nonzero(lp.A != old.A)
        for row, col, value in zip(rows.tolist(), cols.tolist(), lp.A[rows, cols].tolist(),
                                   strict=True):
            h.changeCoeff(row, col, value)
        changed = np.flatnonzero(lp.cost != old.cost).astype(np.int32)
        if changed.size:
            h.changeColsCost(changed.size, changed, lp.cost[changed])
        if not (np.array_equal(lp.row_lo, old.row_lo) and np.array_equal(lp.row_hi, old.row_hi)):
            k = self._rows.size
            effort = np.arange(k, k + lp.row_lo.size, dtype=np.int32)
            h.changeRowsBounds(effort.size, effort, _finite(lp.row_lo, self._inf),
                               _finite(lp.row_hi, self._inf))
        self._lp = lp
        return True

    def forget(self) -> None:
        """Drop the basis (a new run starts cold, as from a new model)."""
        self._h.clearSolver()

    def solve(self, target: np.ndarray, col_lo: np.ndarray,
              col_hi: np.ndarray) -> tuple[np.ndarray | None, int]:
        h = self._h
        last = self._columns
        # Bound changes cost HiGHS a re-initialisation: only when the limits changed.
        if last is None or not (last[0] is col_lo and last[1] is col_hi):
            h.changeColsBounds(self._cols.size, self._cols, col_lo, _finite(col_hi, self._inf))
            self._columns = (col_lo, col_hi)
        h.changeRowsBounds(self._rows.size, self._rows, target, target)
        h.run()
        iterations = int(h.getInfo().simplex_iteration_count)
        if h.getModelStatus() != self._highspy.HighsModelStatus.kOptimal:
            h.clearSolver()  # no basis from a failed solve for the next call
            self._columns = None
            return None, iterations
        return np.asarray(h.getSolution().col_value, dtype=float), iterations


def _finite(values: np.ndarray, inf: float) -> np.ndarray:
    """``values`` with numpy's infinities as HiGHS's."""
    return np.clip(values, -inf, inf)


def _linprog(lp: L1Programme, target: np.ndarray, col_lo: np.ndarray,
             col_hi: np.ndarray) -> tuple[np.ndarray | None, int]:
    """The LP by :func:`scipy.optimize.linprog` (HiGHS, no state kept)."""
    k = target.size
    A_ub = b_ub = None
    if not lp.split:
        m = lp.row_lo.size // 2
        # W1 u - t <= W1 u_pref; -(W1 u + t) <= -W1 u_pref.
        A_ub = np.vstack([lp.A[k:k + m], -lp.A[k + m:]])
        b_ub = np.concatenate([lp.row_hi[:m], -lp.row_lo[m:]])
    res = linprog(lp.cost, A_ub=A_ub, b_ub=b_ub, A_eq=lp.A[:k], b_eq=target,
                  bounds=np.column_stack([col_lo, col_hi]), method="highs")
    if res.status != 0:
        return None, int(getattr(res, "nit", 0))
    return np.asarray(res.x, dtype=float), int(res.nit)


class L1Allocation(Allocator):
    """Minimum 1-norm effort allocation (Bodson 2002), with the weighted-error form built in.

    See the module docstring for the problem. Exact: the LP optimum, so an unmet demand is
    unattainable ("infeasible_demand") as long as ``gamma`` exceeds the multipliers of the
    equality (1e6 is far above them for a multirotor).

    No CasADi form (``has_casadi_form`` False): CasADi generates no LP solver. Its ``qrqp``
    fails on LPs with a zero Hessian, and with a small proximal Hessian (1e-9 I) the
    octorotor's l1 programme at ``gamma = 1e6`` ends 0.3 % above the optimal cost: a QP that
    is not this problem. DAQP's proximal-point LP mode, tried as the solver, misses the optimum
    at this ``gamma`` and returns points inside the optimal face rather than vertices (the
    sparse solutions that are the reason for the method). A bounded-variable simplex (``k``
    rows, at most a few dozen pivots) would give bounded, heap-free code; it is not written.

    Parameters
    ----------
    problem
        The allocation problem.
    solver
        One of :data:`L1_SOLVERS`: "highs" (default; a persistent ``highspy`` model) or
        "linprog" (SciPy's, stateless; also used where "highs" fails or highspy is missing).
    gamma
        Weight of the 1-norm allocation error against the 1-norm effort.
    normalize_gamma
        Divide ``gamma`` by the smallest singular value of ``Wv B_eff`` (see
        :func:`l1_error_weight`); False uses it literally (the one-shot
        :func:`allocation.allocate` does).
    tol
        See :class:`~allocation.base.Allocator`.

    Raises
    ------
    ValueError
        For an unknown solver or a non-positive gamma or tol.
    """

    method: ClassVar[str] = "l1"
    title: ClassVar[str] = "minimum 1-norm (fuel-optimal) effort by linear programming"
    exact: ClassVar[bool] = True
    has_casadi_form: ClassVar[bool] = False
    variant_option: ClassVar[str] = "solver"

    def __init__(self, problem: AllocationProblem, *, solver: str = "highs", gamma: float = 1e6,
                 normalize_gamma: bool = True, tol: float = 1e-6) -> None:
        if solver not in L1_SOLVERS:
            raise ValueError(f"unknown l1 solver {solver!r}; valid: {', '.join(L1_SOLVERS)}")
        require_positive("gamma", gamma)
        self.solver = solver
        self.gamma = float(gamma)
        self.normalize_gamma = bool(normalize_gamma)
        self._model: _HighsModel | None = None  # built by the first _configure
        super().__init__(problem, tol=tol)

    @property
    def effort_weights(self) -> np.ndarray:
        """The fault-updated 1-norm effort weighting ``W1 = Wu diag(l_min / l_cj)``."""
        return self._W1

    @property
    def error_weight(self) -> float:
        """The error weight in use (``gamma``, normalised if asked)."""
        return self._gamma_eff

    @property
    def programme(self) -> L1Programme:
        """The LP for the current health."""
        return self._lp

    def _configure(self) -> None:
        p = self.problem
        self._W1 = p.Wu / effort_scale(self._health, self._healthy, self._failed, NUMPY)
        self._G = p.Wv @ self._B_eff
        self._gamma_eff = l1_error_weight(self.gamma, self._G, self._healthy,
                                          self.normalize_gamma)
        self._lp = L1Programme.build(self._G, self._W1, p.u_pref, self._gamma_eff)
        model = self._model
        if model is not None and not model.update(self._lp):
            model = None
        if model is None and self.solver == "highs":
            try:
                model = _HighsModel(self._lp, p.k)
            except (ImportError, AttributeError):  # pragma: no cover - highspy comes with cvxpy
                model = None
        self._model = model
        self._static_columns = self._lp.columns(*self._static_bounds, p.u_pref)

    def reset(self) -> None:
        """Forget the last command and the LP's basis (a new run starts as a new allocator
        would)."""
        super().reset()
        if self._model is not None:
            self._model.forget()

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray | None, int, AllocationStatus]:
        p = self.problem
        if lo is self._static_bounds[0] and hi is self._static_bounds[1]:
            col_lo, col_hi = self._static_columns
        else:
            col_lo, col_hi = self._lp.columns(lo, hi, p.u_pref)
        target = self._lp.target(self._G, p.Wv, v, p.u_pref)
        x, iterations = None, 0
        if self._model is not None:
            x, iterations = self._model.solve(target, col_lo, col_hi)
        if x is None:
            x, more = _linprog(self._lp, target, col_lo, col_hi)
            iterations += more
            if x is None:
                return None, iterations, AllocationStatus.SOLVER_FAILED
        return self._lp.commands(x, p.u_pref), iterations, AllocationStatus.OPTIMAL

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        return {"solver": self.solver, "gamma": self.gamma,
                "normalize_gamma": self.normalize_gamma}
