"""Weighted least-squares allocation as a quadratic program solved by a general QP solver.

Solves the problem of :class:`~allocation.wls.WLSActiveSet`,
``min ||Wu_eff (u - u_pref)||^2 + gamma ||Wv (B_eff u - v)||^2`` on the limits, with the
weighted error as a variable, ``x = (u, e)``:
``min 1/2 (u - u_pref)' W (u - u_pref) + gamma/2 e'e`` subject to ``Wv B_eff u - e = Wv v`` and
``lo <= u <= hi``, ``W = Wu_eff' Wu_eff`` (the condensed QP in ``u`` alone has condition 1e7-1e9
at ``gamma = 1e6``, which the solvers do not survive); backends OSQP (sparse, persistent, with
an exact active-set finish, :func:`active_set_finish`), DAQP, ProxQP, quadprog (dense, through
:mod:`qpsolvers`) and a literal CVXPY/CLARABEL reference. The CasADi form uses ``qrqp`` and the
same finish. Why this formulation and the finish: docs/theory.md, "QP allocation".
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import casadi as ca
import numpy as np
import scipy.sparse as sp

from models.validation import require_positive

from .base import Allocator, iteration_cap
from .casadi_problem import (
    OUTPUTS,
    Constants,
    Faulted,
    mx_inputs,
    symbols,
    tolerances,
)
from .kernels import wls_active_set
from .problem import AllocationProblem
from .rules import CASADI, NUMPY, error_weight, warm_start
from .status import AllocationStatus
from .wls import SXActiveSet

__all__ = ["FINISH_MAX_ITER", "SOLVERS", "CscPattern", "LiftedQP", "QPAllocator",
           "active_set_finish", "csc_pattern", "osqp_patterns", "qp_function",
           "reduced_dense_qp"]

#: The QP solvers :class:`QPAllocator` accepts.
SOLVERS: tuple[str, ...] = ("osqp", "daqp", "proxqp", "quadprog", "cvxpy")
#: Largest constraint value handed to OSQP, DAQP, ProxQP or quadprog; OSQP treats 1e30 as
#: infinite and its scaling squares the data, so demands beyond this skip the solver.
_DATA_LIMIT = 1e15

#: Iteration cap of the active-set finish after OSQP (each step frees or fixes one motor).
FINISH_MAX_ITER = 100


def _block_diag(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[[a, 0], [0, b]]`` for two square blocks (SciPy's ``block_diag`` costs more than the
    solve it sets up when the health changes at every period)."""
    n = a.shape[0]
    out = np.zeros((n + b.shape[0], n + b.shape[0]), dtype=np.result_type(a, b))
    out[:n, :n] = a
    out[n:, n:] = b
    return out


@dataclass(frozen=True, slots=True)
class LiftedQP:
    """Health-dependent data of the allocation QP in ``x = (u, e)`` (the module docstring).

    Attributes
    ----------
    Wu_eff, u_pref
        Fault-updated actuator weighting and preferred command.
    W
        Effort Hessian ``Wu_eff' Wu_eff`` (m x m, positive definite).
    q_u
        Effort gradient at ``u = 0``: ``-W u_pref``.
    wv_b
        ``Wv B_eff`` (k x m).
    Wv
        Axis priority (k x k); the equality right-hand side is ``Wv v``.
    gamma
        Weight of the allocation error (after any normalisation).
    """

    Wu_eff: np.ndarray
    u_pref: np.ndarray
    W: np.ndarray
    q_u: np.ndarray
    wv_b: np.ndarray
    Wv: np.ndarray
    gamma: float

    @classmethod
    def build(cls, problem: AllocationProblem, B_eff: np.ndarray, Wu_eff: np.ndarray,
              gamma: float) -> LiftedQP:
        """The QP data for effectiveness ``B_eff`` and weighting ``Wu_eff``."""
        W = Wu_eff.T @ Wu_eff
        return cls(Wu_eff=Wu_eff, u_pref=problem.u_pref, W=W, q_u=-W @ problem.u_pref,
                   wv_b=problem.Wv @ B_eff, Wv=problem.Wv, gamma=float(gamma))

    @property
    def shape(self) -> tuple[int, int]:
        """``(k, m)``: virtual axes and motors."""
        return self.wv_b.shape

    def hessian(self) -> np.ndarray:
        """Dense ``P = blkdiag(W, gamma I_k)`` ((m + k) square)."""
        return _block_diag(self.W, self.gamma * np.eye(self.shape[0]))

    def linear(self) -> np.ndarray:
        """``q = (-W u_pref, 0)``."""
        return np.concatenate((self.q_u, np.zeros(self.shape[0])))

    def equality(self) -> np.ndarray:
        """Dense ``[Wv B_eff, -I_k]`` (k x (m + k)); its right-hand side is :meth:`target`."""
        return np.hstack((self.wv_b, -np.eye(self.shape[0])))

    def target(self, v: np.ndarray) -> np.ndarray:
        """``Wv v``."""
        return self.Wv @ v


@dataclass(frozen=True, slots=True)
class CscPattern:
    """A fixed CSC sparsity pattern: the stored entries and the column pointers.

    Attributes
    ----------
    rows, cols
        Row and column of each stored entry, in CSC order (by column, then row).
    indptr
        CSC column pointers.
    shape
        Matrix shape.
    """

    rows: np.ndarray
    cols: np.ndarray
    indptr: np.ndarray
    shape: tuple[int, int]

    def values(self, dense: np.ndarray) -> np.ndarray:
        """The entries of ``dense`` at the pattern, zeros included, in CSC order."""
        return dense[self.rows, self.cols]

    def matrix(self, dense: np.ndarray) -> sp.csc_matrix:
        """``dense`` as a CSC matrix storing exactly this pattern (explicit zeros kept)."""
        return sp.csc_matrix((self.values(dense), self.rows.copy(), self.indptr.copy()),
                             shape=self.shape)


def csc_pattern(mask: np.ndarray) -> CscPattern:
    """The CSC pattern of the True entries of ``mask``, independent of any matrix values.

    Building matrices from a pattern (not from their values) keeps entries that happen to be
    zero, e.g. the effectiveness of a failed motor, so updating values never changes it.
    """
    cols, rows = np.nonzero(np.asarray(mask, dtype=bool).T)  # column-major order
    counts = np.bincount(cols, minlength=mask.shape[1])
    indptr = np.concatenate(([0], np.cumsum(counts)))
    return CscPattern(rows=rows.astype(np.int64), cols=cols.astype(np.int64),
                      indptr=indptr.astype(np.int64), shape=(mask.shape[0], mask.shape[1]))


def osqp_patterns(k: int, m: int) -> tuple[CscPattern, CscPattern]:
    """Patterns of OSQP's ``P`` (upper triangle) and ``A`` for ``k`` axes and ``m`` motors.

    ``P = blkdiag(W, gamma I_k)`` with the full upper triangle of ``W`` (any ``Wu``);
    ``A = [[Wv B_eff, -I_k], [I_m, 0]]``, the first rows the error definition, the others the
    bounds, with the full ``Wv B_eff`` block.
    """
    p_mask = _block_diag(np.triu(np.ones((m, m))), np.eye(k)) > 0
    a_mask = np.block([[np.ones((k, m)), np.eye(k)], [np.eye(m), np.zeros((m, k))]]) > 0
    return csc_pattern(p_mask), csc_pattern(a_mask)


def active_set_finish(
    data: LiftedQP, v: np.ndarray, lo: np.ndarray, hi: np.ndarray, x: np.ndarray,
    max_iter: int = FINISH_MAX_ITER,
) -> tuple[np.ndarray, int, bool]:
    """The exact optimum, by the primal active set of WLS started from an approximation ``x``.

    The bounds that ``x`` lies on (to 1e-6 of the range, :func:`allocation.rules.warm_start`)
    form the initial working set, so an
    iterate that has found the active set finishes in one step; otherwise the method goes on
    to the optimum. The problem is the bounded least squares
    ``min ||[sqrt(gamma) Wv B_eff; Wu_eff] u - [sqrt(gamma) Wv v; Wu_eff u_pref]||`` with
    pinned motors moved to the right-hand side.

    Returns
    -------
    tuple
        ``(u, iterations, converged)``.
    """
    sqrt_gamma = math.sqrt(data.gamma)
    A = np.vstack((sqrt_gamma * data.wv_b, data.Wu_eff))
    b = np.concatenate((sqrt_gamma * data.target(v), data.Wu_eff @ data.u_pref))
    free = lo < hi
    if not free.all():
        b = b - A[:, ~free] @ lo[~free]
        A = A[:, free]
    lo_f, hi_f = lo[free], hi[free]
    start, working = warm_start(x[free], lo_f, hi_f, NUMPY, snap=True)
    u_f, _, iterations, converged = wls_active_set(A.T @ A, A.T @ b, lo_f, hi_f, start,
                                                   working, max_iter, stacked=(A, b))
    u = lo.copy()
    u[free] = u_f
    return u, iterations, converged


def reduced_dense_qp(
    data: LiftedQP, v: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The lifted QP over the motors with ``lo < hi``, the pinned ones held at ``lo``.

    Returns
    -------
    tuple
        ``(free, qp)``: the mask of the kept motors and the dense QP as keyword arguments of
        :class:`qpsolvers.Problem` (``P, q, A, b, lb, ub`` in ``(u_free, e)``).
    """
    k = data.shape[0]
    free = lo < hi
    pinned = ~free
    u_pinned = lo[pinned]
    q_f = data.q_u[free] + data.W[np.ix_(free, pinned)] @ u_pinned
    qp = {
        "P": _block_diag(data.W[np.ix_(free, free)], data.gamma * np.eye(k)),
        "q": np.concatenate((q_f, np.zeros(k))),
        "A": np.hstack((data.wv_b[:, free], -np.eye(k))),
        "b": data.target(v) - data.wv_b[:, pinned] @ u_pinned,
        "lb": np.concatenate((lo[free], np.full(k, -np.inf))),
        "ub": np.concatenate((hi[free], np.full(k, np.inf))),
    }
    return free, qp


class _Backend(Protocol):
    """What :class:`QPAllocator` needs from a solver backend."""

    def configure(self, data: LiftedQP) -> None:
        """Take the (new) health-dependent data."""

    def solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              start: np.ndarray | None) -> tuple[np.ndarray | None, int]:
        """``(u, iterations)``; u None if the solver did not converge."""


class _OSQPBackend:
    """OSQP with a persistent solver object; health changes update matrix values only.

    With ``finish`` a successfully polished solution is taken as it is and any other ADMM
    iterate, whatever OSQP's status, starts :func:`active_set_finish`; without, the iterate is
    accepted only if OSQP solved the problem (see :func:`_osqp_converged`).
    """

    def __init__(self, settings: dict[str, Any], warm_start: bool, finish: bool,
                 tol: float) -> None:
        self._settings = settings
        self._warm_start = warm_start
        self._finish = finish
        self._tol = tol
        self._solver: Any = None
        self._patterns: tuple[CscPattern, CscPattern] | None = None
        self._matrices: tuple[sp.csc_matrix, sp.csc_matrix] | None = None
        self._data: LiftedQP | None = None
        self._u_prev: np.ndarray | None = None

    @property
    def matrices(self) -> tuple[sp.csc_matrix, sp.csc_matrix] | None:
        """Copies of the ``(P, A)`` last handed to OSQP (None before setup)."""
        return None if self._matrices is None else tuple(M.copy() for M in self._matrices)

    def configure(self, data: LiftedQP) -> None:
        import osqp

        k, m = data.shape
        P_dense = data.hessian()
        A_dense = np.vstack((data.equality(), np.eye(m, m + k)))
        if self._patterns is None or self._patterns[1].shape != A_dense.shape:
            self._patterns = osqp_patterns(k, m)
            self._matrices = (self._patterns[0].matrix(P_dense),
                              self._patterns[1].matrix(A_dense))
            self._solver = osqp.OSQP()
            # OSQP keeps the matrices it is given and overwrites them on update: pass copies.
            lower = np.concatenate((np.zeros(k), np.full(m, -np.inf)))
            self._solver.setup(self._matrices[0].copy(), data.linear(),
                               self._matrices[1].copy(), lower, -lower, **self._settings)
            self._u_prev = None
        else:
            # Values only, in the order of the fixed patterns: OSQP does not check that an
            # update keeps the pattern and silently misreads one that does not.
            Px, Ax = self._patterns[0].values(P_dense), self._patterns[1].values(A_dense)
            self._solver.update(q=data.linear(), Px=Px.copy(), Ax=Ax.copy())
            self._matrices[0].data[:] = Px
            self._matrices[1].data[:] = Ax
        self._data = data

    def solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              start: np.ndarray | None) -> tuple[np.ndarray | None, int]:
        m = lo.size
        target = self._data.target(v)
        if float(np.abs(target).max()) > _DATA_LIMIT:
            # OSQP rejects such data (printing to the terminal from C).
            return _finish_from_middle(self._data, v, lo, hi) if self._finish else (None, 0)
        self._solver.update(l=np.concatenate((target, lo)), u=np.concatenate((target, hi)))
        start = start if start is not None else self._u_prev
        if self._warm_start and start is not None:
            self._solver.warm_start(x=np.concatenate((start, self._data.wv_b @ start - target)))
        result = self._solver.solve(raise_error=False)
        iterations = int(result.info.iter)
        u = np.array(result.x[:m], dtype=float)  # the solver reuses its solution buffer
        if not self._finish:
            scale = max(1.0, float(np.abs(target).max()), float(np.abs(lo).max()),
                        float(np.abs(hi).max()))
            converged = _osqp_converged(result.info, scale, self._data, self._tol)
        elif _osqp_polished(result.info):
            converged = True
        elif np.isfinite(u).all():
            u, steps, converged = active_set_finish(self._data, v, lo, hi, u)
            iterations += steps
        else:
            converged = False
        if not converged:
            return None, iterations
        self._u_prev = u.copy()
        return u, iterations


def _osqp_polished(info: Any) -> bool:
    """OSQP solved the problem and its polishing succeeded (the result is then exact)."""
    from osqp import SolverStatus

    return bool(info.status_val == SolverStatus.OSQP_SOLVED and info.status_polish == 1)


def _osqp_converged(info: Any, scale: float, data: LiftedQP, tol: float) -> bool:
    """OSQP solved, or solved inaccurately with residuals within ``tol`` (relative)."""
    from osqp import SolverStatus

    if info.status_val == SolverStatus.OSQP_SOLVED:
        return True
    if info.status_val != SolverStatus.OSQP_SOLVED_INACCURATE:
        return False
    dual_scale = max(1.0, float(np.abs(data.q_u).max()))
    return bool(info.prim_res <= tol * scale and info.dual_res <= tol * dual_scale)


class _QPSolversBackend:
    """DAQP, ProxQP or quadprog through :func:`qpsolvers.solve_problem` (dense, reduced)."""

    def __init__(self, solver: str, options: dict[str, Any], warm_start: bool) -> None:
        self._solver = solver
        self._options = options
        # Of the three, only ProxQP uses a primal warm start (the others would warn).
        self._warm_start = warm_start and solver == "proxqp"
        self._data: LiftedQP | None = None

    def configure(self, data: LiftedQP) -> None:
        self._data = data

    def solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              start: np.ndarray | None) -> tuple[np.ndarray | None, int]:
        from qpsolvers import Problem, solve_problem

        if float(np.abs(self._data.target(v)).max()) > _DATA_LIMIT:
            # ProxQP ran 6,004,000 inner iterations (13 s) on a demand of 1e300.
            return _finish_from_middle(self._data, v, lo, hi)
        free, qp = reduced_dense_qp(self._data, v, lo, hi)
        if self._solver == "quadprog":
            # The same minimiser with the cost scaled to a unit largest Hessian entry (divided
            # by ~gamma): quadprog's tolerances are absolute, and at the cost scale of an
            # unattainable demand (gamma |e|^2 up to 1e14) it returns wrong solutions. (ProxQP
            # would then stop with errors ~eps gamma; DAQP does not need it.)
            scale = float(np.abs(qp["P"]).max())
            qp["P"], qp["q"] = qp["P"] / scale, qp["q"] / scale
        initvals = None
        if self._warm_start and start is not None:
            initvals = np.concatenate((start[free], self._data.wv_b @ start - self._data.target(v)))
        solution = solve_problem(Problem(**qp), solver=self._solver, initvals=initvals,
                                 **self._options)
        iterations = _qpsolvers_iterations(solution.extras)
        if not solution.found or solution.x is None:
            return None, iterations
        u = lo.copy()
        u[free] = solution.x[:free.sum()]
        return u, iterations


def _finish_from_middle(data: LiftedQP, v: np.ndarray, lo: np.ndarray, hi: np.ndarray
                        ) -> tuple[np.ndarray | None, int]:
    """The answer to a demand whose target is beyond :data:`_DATA_LIMIT`, which no solver is
    handed: the exact active-set finish from the middle of the box; ``(u, steps)``, u None
    unless it converged."""
    u, steps, converged = active_set_finish(data, v, lo, hi, 0.5 * (lo + hi))
    return (u if converged else None), steps


def _qpsolvers_iterations(extras: dict[str, Any]) -> int:
    """Iteration count reported by a qpsolvers backend, 1 if it reports none (DAQP)."""
    if "iterations" in extras:  # quadprog: (iterations, deleted constraints)
        return int(np.ravel(extras["iterations"])[0])
    info = extras.get("info")  # ProxQP
    return int(getattr(info, "iter", 1)) if info is not None else 1


class _CvxpyBackend:
    """The allocation cost written out literally in CVXPY (DPP) and solved by CLARABEL."""

    def __init__(self, options: dict[str, Any]) -> None:
        self._options = options
        self._problem: Any = None
        self._params: dict[str, Any] = {}
        self._u: Any = None
        self._Wv: np.ndarray | None = None
        self._sqrt_gamma = 1.0

    def configure(self, data: LiftedQP) -> None:
        k, m = data.shape
        if self._problem is None or self._u.shape != (m,):
            self._build(k, m, data.u_pref)
        self._sqrt_gamma = math.sqrt(data.gamma)
        self._params["wv_b"].value = self._sqrt_gamma * data.wv_b
        self._params["Wu"].value = data.Wu_eff
        self._Wv = data.Wv

    def _build(self, k: int, m: int, u_pref: np.ndarray) -> None:
        import cvxpy as cp

        u = cp.Variable(m, name="u")
        params = {"wv_b": cp.Parameter((k, m), name="sqrt_gamma_Wv_B_eff"),
                  "target": cp.Parameter(k, name="sqrt_gamma_Wv_v"),
                  "Wu": cp.Parameter((m, m), name="Wu_eff"),
                  "lo": cp.Parameter(m, name="lo"), "hi": cp.Parameter(m, name="hi")}
        # Literally ||Wu_eff (u - u_pref)||^2 + ||sqrt(gamma) Wv (B_eff u - v)||^2; gamma goes
        # inside the norm (into the parameters, which keeps the problem DPP when the weight
        # changes with health): as a factor of the norm CLARABEL stops early ("almost
        # solved") on about 1 in 1000 random problems.
        cost = (cp.sum_squares(params["Wu"] @ (u - u_pref))
                + cp.sum_squares(params["wv_b"] @ u - params["target"]))
        problem = cp.Problem(cp.Minimize(cost), [u >= params["lo"], u <= params["hi"]])
        if not problem.is_dpp():  # pragma: no cover - a guard on the formulation above
            raise RuntimeError("the CVXPY allocation problem is not DPP")
        self._problem, self._params, self._u = problem, params, u

    def solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
              start: np.ndarray | None) -> tuple[np.ndarray | None, int]:
        import cvxpy as cp

        self._params["target"].value = self._sqrt_gamma * (self._Wv @ v)
        self._params["lo"].value = lo
        self._params["hi"].value = hi
        try:
            self._problem.solve(solver=cp.CLARABEL, **self._options)
        except cp.error.SolverError:
            return None, 0
        stats = self._problem.solver_stats
        iterations = int(stats.num_iters) if stats is not None and stats.num_iters else 1
        if self._problem.status != cp.OPTIMAL or self._u.value is None:
            return None, iterations
        return np.array(self._u.value, dtype=float), iterations


def _make_backend(solver: str, *, eps: float, max_iter: int, polish: bool, warm_start: bool,
                  tol: float) -> _Backend:
    """The backend for ``solver`` with its settings."""
    if solver == "osqp":
        # The duality-gap test of OSQP >= 1.0 is dominated by the gamma-weighted terms and
        # keeps well-converged iterates running (the residual tests alone give commands to
        # ~1e-7); a readier rho adaptation halves the calls that reach the iteration cap.
        settings = {"verbose": False, "polishing": polish, "eps_abs": eps, "eps_rel": eps,
                    "max_iter": max_iter, "warm_starting": warm_start, "check_dualgap": False,
                    "adaptive_rho_tolerance": 2.0}
        return _OSQPBackend(settings, warm_start, polish, tol)
    if solver == "cvxpy":
        return _CvxpyBackend({"max_iter": max_iter, "tol_gap_abs": eps, "tol_gap_rel": eps,
                              "tol_feas": eps})
    options: dict[str, dict[str, Any]] = {
        "daqp": {"iter_limit": max_iter},
        # The gamma-scaled residuals of an unattainable demand can sit at the round-off floor
        # above eps_abs; without a (tiny) relative term ProxQP then runs for seconds.
        "proxqp": {"eps_abs": eps, "eps_rel": 1e-3 * eps, "max_iter": max_iter},
        "quadprog": {},
    }
    return _QPSolversBackend(solver, options[solver], warm_start)


class QPAllocator(Allocator):
    """Weighted least-squares allocation solved as a QP by OSQP, DAQP, ProxQP, quadprog or CVXPY.

    Minimises ``||Wu_eff (u - u_pref)||^2 + gamma ||Wv (B_eff u - v)||^2`` within the bounds,
    the problem of :class:`~allocation.wls.WLSActiveSet`, with the fault-updated weights of the
    problem (failed motors pinned). The large ``gamma`` makes the allocation error come first
    and the effort second: of the commands that (nearly) minimise the weighted error, the one
    with the least weighted effort is chosen. The solvers see the problem with the weighted
    error as a variable (see the module docstring); CVXPY states the cost literally.

    Parameters
    ----------
    problem
        The allocation problem.
    solver
        One of :data:`SOLVERS`: "osqp" (default), "daqp", "proxqp", "quadprog" or "cvxpy"
        (CLARABEL, the reference formulation).
    gamma
        Weight of the allocation error against the effort (1e6 as in QCAT).
    normalize_gamma
        Divide ``gamma`` by the squared smallest singular value of ``Wv B_eff`` (see
        :func:`~allocation.rules.error_weight`), as :class:`~allocation.wls.WLSActiveSet`
        does by default; False solves QCAT's problem literally.
    tol
        See :class:`~allocation.base.Allocator`; also how far (relative) an OSQP "solved
        inaccurate" result may miss the optimality conditions and still be accepted.
    max_iter
        Iteration cap of the solver.
    eps
        Solver tolerance: OSQP ``eps_abs`` = ``eps_rel``, ProxQP ``eps_abs`` (``eps_rel`` is
        ``1e-3 eps``), CLARABEL gap and feasibility tolerances (DAQP and quadprog are exact
        active-set methods).
    polish
        OSQP: polish the ADMM solution (OSQP's polishing) and, if that does not succeed,
        finish it exactly by an active set (see the module docstring). False: the plain ADMM
        solution, accepted only when OSQP reports it solved (or solved inaccurately within
        ``tol``).
    warm_start
        Warm start from the previous command, else the previous solution (OSQP, ProxQP).

    Raises
    ------
    ValueError
        For an unknown solver or a non-positive gamma, eps or max_iter.

    Notes
    -----
    When the solver does not converge (unpolished OSQP: status not "solved", or "solved
    inaccurate" beyond ``tol``) the base class falls back to the redistributed pseudo-inverse
    and reports "solver_failed"; the iterations are still the solver's (for polished OSQP,
    ADMM iterations plus active-set steps).
    """

    method: ClassVar[str] = "qp"
    title: ClassVar[str] = ("weighted least squares as a QP (CasADi qrqp) finished exactly by the "
                            "active set")
    exact: ClassVar[bool] = True
    has_casadi_form: ClassVar[bool] = True
    variant_option: ClassVar[str] = "solver"

    def __init__(self, problem: AllocationProblem, *, solver: str = "osqp", gamma: float = 1e6,
                 normalize_gamma: bool = True, tol: float = 1e-6, max_iter: int = 4000,
                 eps: float = 1e-9, polish: bool = True, warm_start: bool = True) -> None:
        if solver not in SOLVERS:
            raise ValueError(f"unknown QP solver {solver!r}; valid: {', '.join(SOLVERS)}")
        require_positive("gamma", gamma)
        require_positive("eps", eps)
        self.solver = solver
        self.gamma = float(gamma)
        self.normalize_gamma = bool(normalize_gamma)
        self.eps = float(eps)
        self.max_iter = iteration_cap("max_iter", max_iter)
        self.polish = bool(polish)
        self.warm_start = bool(warm_start)
        self._backend = _make_backend(solver, eps=self.eps, max_iter=self.max_iter,
                                      polish=self.polish, warm_start=self.warm_start, tol=tol)
        super().__init__(problem, tol=tol)

    @property
    def qp_data(self) -> LiftedQP:
        """The QP data for the current health."""
        return self._data

    @property
    def osqp_matrices(self) -> tuple[sp.csc_matrix, sp.csc_matrix] | None:
        """Copies of OSQP's ``(P, A)`` (P upper triangular); None for the other solvers."""
        return self._backend.matrices if isinstance(self._backend, _OSQPBackend) else None

    def _configure(self) -> None:
        gamma = error_weight(self.gamma, self.problem.Wv @ self._B_eff, self._healthy,
                             self.normalize_gamma)
        self._data = LiftedQP.build(self.problem, self._B_eff, self._Wu_eff, gamma)
        self._backend.configure(self._data)

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray | None, int, AllocationStatus]:
        if (lo == hi).all():
            return lo.copy(), 0, AllocationStatus.OPTIMAL
        u, iterations = self._backend.solve(v, lo, hi, u0)
        return u, iterations, (AllocationStatus.OPTIMAL if u is not None
                               else AllocationStatus.SOLVER_FAILED)

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        return {"solver": self.solver, "gamma": self.gamma,
                "normalize_gamma": self.normalize_gamma, "eps": self.eps,
                "max_iter": self.max_iter, "polish": self.polish, "warm_start": self.warm_start}

    @classmethod
    def code_note(cls, options: Mapping[str, Any]) -> str:
        """How the CasADi form iterates, for generated READMEs."""
        cap = options.get("finish_max_iter", 100)
        return f" (active-set iteration cap {cap}; iterations stop once converged)"

    def _casadi_form(self, *, float32: bool = False, name: str | None = None,
                        qrqp_max_iter: int = 100,
                        finish_max_iter: int = FINISH_MAX_ITER) -> ca.Function:
        """The CasADi form with this allocator's gamma and normalisation: the QP solved by
        CasADi's ``qrqp`` in place of the solver, then finished exactly by the active set, as
        polished OSQP is (see :func:`qp_function`).

        Parameters
        ----------
        float32, name
            See :meth:`allocation.base.Allocator.casadi_function`; float32 is not supported.
        qrqp_max_iter
            qrqp iteration cap (``max_iter`` is that of the Python solver).
        finish_max_iter
            Iteration cap of the active-set finish (Python: :data:`FINISH_MAX_ITER`).
        """
        return _qp_form(Constants.of(self.problem), self.gamma, self.normalize_gamma,
                        qrqp_max_iter, finish_max_iter, float32, name or f"alloc_{self.method}")


def qp_function(
    B: np.ndarray,
    *,
    Wv: np.ndarray | None = None,
    Wu: np.ndarray | None = None,
    u_pref: np.ndarray | None = None,
    gamma: float = 1e6,
    normalize_gamma: bool = True,
    max_iter: int = 100,
    finish_max_iter: int = FINISH_MAX_ITER,
    float32: bool = False,
    name: str = "alloc_qp",
) -> ca.Function:
    """The WLS problem as a QP solved by CasADi's ``qrqp``, then finished exactly by the
    active set (:class:`QPAllocator` with OSQP and its active-set finish), for ``B`` and the
    weights directly (``QPAllocator.casadi_function`` for an allocator).

    The QP is the lifted problem of the module docstring, its cost divided by gamma for qrqp
    (which does not equilibrate): ``x = (u, e)``,
    ``min 1/(2 gamma) (u - u_pref)' W (u - u_pref) + 1/2 e'e`` subject to
    ``Wv B_eff u - e = Wv v`` and the (pinned) limits, ``W = Wu_eff' Wu_eff``. (Of the scalings
    tried on 8000 random octorotor problems this one never made qrqp fail; with the cost of the
    Python solvers or with ``sqrt(gamma)`` in the constraint it fails on 0.5-1 %.) qrqp still
    declares convergence at points that violate the bounds or the optimality conditions on
    about one problem in ten, so its solution, as OSQP's in Python, only starts the exact
    active-set finish of :func:`active_set_finish` (one iteration when qrqp was right).

    Parameters
    ----------
    B, Wv, Wu, u_pref
        Nominal effectiveness and the weights and preferred command, as in
        :class:`~allocation.problem.AllocationProblem`.
    gamma, normalize_gamma
        Error weight and its normalisation, as in :class:`QPAllocator`.
    max_iter
        qrqp iteration cap.
    finish_max_iter
        Iteration cap of the active-set finish.
    float32
        Not supported (ValueError): qrqp's generated code does not work with ``float``.
    name
        Function name.

    Returns
    -------
    casadi.Function
        ``(v, l_c, umin, umax) -> (u, v_achieved, iterations, converged)``; iterations and
        converged are those of the finish. When qrqp itself fails (it reports no search
        direction or reaches its cap), the generated function returns a nonzero status, as
        CasADi functions do; the caller then falls back (the Python allocators use the
        redistributed pseudo-inverse).
    """
    require_positive("gamma", gamma)
    problem = AllocationProblem(B, -1.0, 1.0, Wv=Wv, Wu=Wu, u_pref=u_pref)
    return _qp_form(Constants.of(problem), float(gamma), normalize_gamma, max_iter,
                    finish_max_iter, float32, name)


def _qp_form(c: Constants, gamma: float, normalize_gamma: bool, qrqp_max_iter: int,
             finish_max_iter: int, float32: bool, name: str) -> ca.Function:
    """The CasADi form of the QP allocator (see :func:`qp_function`)."""
    qrqp_max_iter = iteration_cap("max_iter", qrqp_max_iter)
    finish_max_iter = iteration_cap("finish_max_iter", finish_max_iter)
    if float32:
        raise ValueError("qrqp does not run in single precision (CasADi 3.8: its generated code "
                         "fails even on a 3-variable QP with casadi_real float); use wls")
    k, m = c.shape
    tol = tolerances(float32)
    active = SXActiveSet(c, tol, finish_max_iter, name)
    x = symbols(k, m)
    f = Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
    gamma_eff = f.error_weight(gamma, normalize_gamma, tol.eigen)
    W = f.effort_hessian()
    H_sp = ca.diagcat(ca.Sparsity.diag(m) if f.diagonal else ca.Sparsity.dense(m, m),
                      ca.Sparsity.diag(k))
    A_sp = ca.horzcat(ca.Sparsity.dense(k, m), ca.Sparsity.diag(k))
    target = f.target
    big = ca.SX.ones(k) * ca.inf
    data = [ca.project(ca.diagcat(W / gamma_eff, ca.SX.eye(k)), H_sp),
            ca.vertcat(-ca.mtimes(W, ca.DM(c.u_pref)) / gamma_eff, ca.SX.zeros(k)),
            ca.project(ca.horzcat(f.matrix(), -ca.SX.eye(k)), A_sp), target, target,
            ca.vertcat(f.lo, -big), ca.vertcat(f.hi, big)]
    names = ("h", "g", "a", "lba", "uba", "lbx", "ubx")
    solver = ca.conic(f"{name}_qrqp", "qrqp", {"h": H_sp, "a": A_sp}, {
        "print_iter": False, "print_header": False, "print_info": False,
        "max_iter": qrqp_max_iter, "constr_viol_tol": tol.qp, "dual_inf_tol": tol.qp,
        "error_on_fail": False,
    })
    pre = ca.Function(f"{name}_data", list(x.values()), [*data, gamma_eff], [*x], [*names, "g_e"])
    # The finish starts from the qrqp solution snapped to the bounds it (nearly) lies on.
    u_qp = ca.SX.sym("u_qp", m)
    g_sym = ca.SX.sym("gamma")
    start, working = warm_start(u_qp, f.lo, f.hi, CASADI, snap=True)
    middle = ca.Function(f"{name}_warm", [*x.values(), u_qp, g_sym],
                         [active.initial(f, start, working), active.parameters(x, f, g_sym)])
    post = active.finish_function(x, f, g_sym)
    inputs = mx_inputs(x)
    *qp_data, gamma_mx = pre(*inputs)
    sol = solver(**dict(zip(names, qp_data, strict=True)))
    state0, params = middle(*inputs, sol["x"][:m], gamma_mx)
    outputs = post(*inputs, active.loop(True)(state0, params), gamma_mx)
    return ca.Function(name, inputs, list(outputs), list(x), list(OUTPUTS))
