"""Weighted least-squares allocation by a primal-dual interior point method (QCAT ``ip_alloc``).

Solves the problem of :mod:`allocation.wls`,
``min ||Wu_eff (u - u_pref)||^2 + gamma ||Wv (B_eff u - v)||^2`` subject to ``lo <= u <= hi``
(the same fault-updated weights and gamma normalisation), as the bound-constrained QP
``min 1/2 u' H u - c' u``, ``H = gamma A' A + Wu_eff' Wu_eff``, ``A = Wv B_eff``, by the
primal-dual path-following method of Petersen and Bodson, "Constrained quadratic programming
techniques for control allocation", IEEE Trans. Control Systems Technology 14(1), 2006,
contributed by John Petersen to QCAT (Härkegård) as ``ip_alloc``. QCAT's ``ip_alloc`` takes unit
weights only; here the Newton system carries the weighted Hessian itself.

With ``x = u - lo``, the slack ``w = hi - lo - x`` and the multipliers ``s`` of ``x >= 0`` and
``z`` of ``w >= 0``, the method follows the central path ``grad(u) = s - z``, ``x s = mu``,
``w z = mu`` towards ``mu = 0``. Each iteration is one Newton step on these equations, an
``n x n`` solve with ``H + diag(s / x + z / w)``, taken ``0.9995`` of the way to the boundary
(``rho`` of QCAT); the centring target is ``mu = min(0.1, 100 gap) gap``, with ``gap`` the mean
complementarity product ``(x's + w'z) / 2n`` (``0.1 gap`` at the start). It starts at the centre
of the box with multipliers that satisfy the stationarity equation exactly (QCAT's ``startpt``).
Two changes to QCAT's iteration, both for accuracy at gamma = 1e6 (``cond(H) ~ 1e9``):

- the gradient is computed from the residual, ``gamma A' (A u - Wv v) + W (u - u_pref)``, and
  its error enters the Newton right-hand side (QCAT assumes it stays zero); from ``H u - c``
  it would carry errors of ~``eps cond(H)``, ~1e-7 of the range where the effort decides;
- it stops when ``gap <= gap_tol * w_max * x_max^2`` (``w_max`` the largest effort weight of
  the free motors, ``x_max`` their largest range), a duality-gap tolerance in units of the
  effort that does not depend on gamma. QCAT stops on ``mu < tol`` (1e-6 in ``qp_sim``) for
  its objective divided by gamma, about ``gap_tol = 150`` here: on the seeded octorotor cases
  that leaves the commands up to 0.6 of the range from the optimum (the split that only the
  effort decides) and the demand ~1e-2 off; ``gap_tol = 1e-9`` gives 2e-6, the default 1e-12
  5e-9 in 15-27 iterations (see docs/theory.md).

There is no warm start (QCAT's has none; interior point methods do not profit from one). An
approximate method (``exact = False``): reaching the iteration cap gives "solver_failed".
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from models.validation import require_positive

from .base import Allocator, WeightedObjective
from .casadi_kernels import cholesky_solve, early_exit_loop, masked
from .casadi_problem import (
    OUTPUTS,
    Constants,
    Faulted,
    allocation_outputs,
    mx_inputs,
    symbols,
    tolerances,
)
from .kernels import spd_solve
from .problem import AllocationProblem
from .status import AllocationStatus

__all__ = [
    "CENTRING",
    "CENTRING_GAP",
    "STEP_FRACTION",
    "InteriorPoint",
    "box_qp_interior_point",
]

#: Fraction of the step to the boundary of the positive orthant that is taken (QCAT's rho).
STEP_FRACTION = 0.9995
#: Centring: the target is ``mu = min(CENTRING, CENTRING_GAP * gap) * gap`` (QCAT's rule; the
#: first target is ``CENTRING * gap``).
CENTRING = 0.1
CENTRING_GAP = 100.0

def _max_step(values: np.ndarray, steps: np.ndarray) -> float:
    """Largest step in [0, 1] that keeps ``values + step * steps`` >= 0 (values > 0)."""
    down = steps < 0
    if not down.any():
        return 1.0
    return min(1.0, float((values[down] / -steps[down]).min()))


def box_qp_interior_point(
    A: np.ndarray, t: np.ndarray, gamma: float, W: np.ndarray, e: np.ndarray, lo: np.ndarray,
    hi: np.ndarray, *, gap_tol: float, max_iter: int, H: np.ndarray | None = None,
) -> tuple[np.ndarray, int, bool]:
    """``min gamma/2 |A u - t|^2 + 1/2 u' W u - e' u`` on ``lo < u < hi`` (strictly: pinned
    variables are removed by the caller) by the primal-dual interior point method of the module
    docstring.

    The gradient ``gamma A' (A u - t) + W u - e`` is computed from the residual ``A u - t``,
    not as ``H u - c``: with ``H = gamma A'A + W`` of condition ~1e9 (gamma = 1e6) the latter
    loses ~9 digits, which would limit the commands to ~1e-7 where the effort decides them.

    Parameters
    ----------
    A, t, gamma
        The error term (``A = Wv B_eff`` of the free motors, ``t`` the weighted demand less the
        pinned motors' part).
    W, e
        Effort Hessian (positive definite) and linear term.
    lo, hi
        Bounds, ``lo < hi``.
    gap_tol
        Stop once the mean complementarity is at most ``gap_tol * w_max * x_max^2``
        (``w_max`` the largest diagonal entry of ``W``, ``x_max`` the largest ``hi - lo``).
    max_iter
        Iteration cap.
    H
        ``gamma A'A + W`` if already known.

    Returns
    -------
    tuple
        ``(u, iterations, converged)``; ``u`` within the bounds.
    """
    n = lo.size
    if H is None:
        H = gamma * A.T @ A + W
    xmax = hi - lo
    x_max = float(xmax.max())
    effort_scale = float(W.diagonal().max())

    def gradient(x: np.ndarray) -> np.ndarray:
        u = lo + x
        return gamma * (A.T @ (A @ u - t)) + W @ u - e

    # QCAT's startpt: the centre of the box, multipliers with s - z the gradient there.
    x = 0.5 * xmax
    w = xmax - x
    g = gradient(x)
    unit = effort_scale * x_max
    s = np.where(g > 0, 1.1 * g, np.where(g < 0, -0.1 * g, unit))
    z = np.where(g > 0, 0.1 * g, np.where(g < 0, -1.1 * g, unit))
    stop = gap_tol * effort_scale * x_max * x_max
    # One array of the four blocks (x, w, s, z), so that a step is one update.
    y = np.concatenate((x, w, s, z))
    x, w, s, z = y[:n], y[n:2 * n], y[2 * n:3 * n], y[3 * n:]
    dy = np.empty_like(y)
    dx, dw, ds, dz = dy[:n], dy[n:2 * n], dy[2 * n:3 * n], dy[3 * n:]
    diagonal = np.arange(n) * (n + 1)
    comp = y[:2 * n] * y[2 * n:]  # (x s, w z)
    gap = comp.sum() / (2 * n)
    mu = CENTRING * gap
    iterations, converged = 0, bool(gap <= stop)
    while not converged and iterations < max_iter:
        iterations += 1
        r = gradient(x) - s + z  # stationarity residual
        rxs, rwz = comp[:n] - mu, comp[n:] - mu
        M = H.copy()
        M.flat[diagonal] += s / x + z / w
        dx[:] = spd_solve(M, rwz / w - rxs / x - r)
        dw[:] = -dx
        ds[:] = -(s * dx + rxs) / x
        dz[:] = (z * dx - rwz) / w
        y += (STEP_FRACTION * _max_step(y, dy)) * dy
        np.multiply(y[:2 * n], y[2 * n:], out=comp)
        gap = comp.sum() / (2 * n)
        mu = min(CENTRING, CENTRING_GAP * gap) * gap
        converged = bool(gap <= stop)
    # Read each command from its nearer bound (w is more accurate than xmax - x near hi).
    u = np.where(x <= w, lo + x, hi - w)
    return np.minimum(np.maximum(u, lo), hi), iterations, converged


class InteriorPoint(WeightedObjective, Allocator):
    """Weighted least-squares allocation by a primal-dual interior point method (QCAT
    ``ip_alloc``, Petersen & Bodson 2006), with the fault-updated weights of WLS.

    Parameters
    ----------
    problem
        The allocation problem.
    gamma, normalize_gamma
        Error weight and its normalisation, as in :class:`~allocation.wls.WLSActiveSet`.
    max_iter
        Iteration cap (QCAT: 100); the method takes 15-27 iterations on the octorotor and
        Qball-X4 at the default ``gap_tol``. Reaching it returns the last iterate with status
        "solver_failed".
    gap_tol
        Stopping tolerance on the mean complementarity product, relative to the largest effort
        weight times the largest squared range of the free motors (see the module docstring).
    tol
        See :class:`~allocation.base.Allocator`.
    """

    method: ClassVar[str] = "ip"
    title: ClassVar[str] = ("weighted least squares by the primal-dual interior point of QCAT "
                            "ip_alloc (Petersen & Bodson)")
    exact: ClassVar[bool] = False
    has_casadi_form: ClassVar[bool] = True

    def __init__(self, problem: AllocationProblem, *, gamma: float = 1e6, max_iter: int = 50,
                 gap_tol: float = 1e-12, normalize_gamma: bool = True,
                 tol: float = 1e-6) -> None:
        self._set_objective(gamma, normalize_gamma, max_iter)
        require_positive("gap_tol", gap_tol)
        self.gap_tol = float(gap_tol)
        super().__init__(problem, tol=tol)

    def _configure(self) -> None:
        p = self.problem
        self._gamma_eff = self._error_weight()
        self._A = p.Wv @ self._B_eff
        self._W = self._effort_hessian()
        self._W_pref = self._W @ p.u_pref
        self._reduced_cache: dict[bytes, tuple[np.ndarray, ...]] = {}

    def _reduced(self, pinned: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(free, A_F, A_P, W_FF, W_FP, H_FF)`` for a set of pinned motors, cached until the
        next health change (failed motors pin the same set at every call)."""
        key = pinned.tobytes()
        if key not in self._reduced_cache:
            free = ~pinned
            a_f = self._A[:, free]
            w_ff = self._W[np.ix_(free, free)]
            self._reduced_cache[key] = (free, a_f, self._A[:, pinned], w_ff,
                                        self._W[np.ix_(free, pinned)],
                                        self._gamma_eff * a_f.T @ a_f + w_ff)
        return self._reduced_cache[key]

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, AllocationStatus]:
        pinned = lo == hi
        free, a_f, a_p, w_ff, w_fp, H = self._reduced(pinned)
        if not free.any():
            return lo.copy(), 0, AllocationStatus.OPTIMAL
        t = self.problem.Wv @ v
        e = self._W_pref[free]
        if pinned.any():
            # Pinned motors move to the right-hand side.
            t = t - a_p @ lo[pinned]
            e = e - w_fp @ lo[pinned]
        u_f, iterations, converged = box_qp_interior_point(
            a_f, t, self._gamma_eff, w_ff, e, lo[free], hi[free], gap_tol=self.gap_tol,
            max_iter=self.max_iter, H=H)
        u = lo.copy()
        u[free] = u_f
        return u, iterations, (AllocationStatus.OPTIMAL if converged
                               else AllocationStatus.SOLVER_FAILED)

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        return {"gamma": self.gamma, "max_iter": self.max_iter, "gap_tol": self.gap_tol,
                "normalize_gamma": self.normalize_gamma}

    @classmethod
    def code_note(cls, options: Mapping[str, Any]) -> str:
        """How the CasADi form iterates, for generated READMEs."""
        cap = options.get("max_iter", 50)
        how = ("iterations stop once converged" if options.get("early_exit", True)
               else "all iterations evaluated, branch-free")
        return f" (interior-point iteration cap {cap}; {how})"

    def _casadi_form(self, *, float32: bool = False, name: str | None = None,
                        early_exit: bool = True) -> ca.Function:
        """The CasADi form: the iterations of :func:`box_qp_interior_point` in SX.

        Pinned (failed) motors are kept in the iteration with a dummy box, masked out of the
        Newton system (an identity block), the step length and the gap, so that every call
        runs the same expressions; the Newton system is an ``m x m`` Cholesky solve.

        Parameters
        ----------
        float32, name
            See :meth:`allocation.base.Allocator.casadi_function`. There is no single-precision
            form: the stationarity residual ``gamma A' (A u - Wv v)`` is resolved only to
            ~``eps gamma_eff |A|^2`` (~1e2 in float32 at gamma = 1e6), which the method cannot
            converge past (half the octorotor test cases reach the cap, with commands up to the
            whole range off).
        early_exit
            Stop iterating once converged: each iteration sits in the ``else`` branch of a
            CasADi ``Switch`` on "done" (:func:`~allocation.casadi_kernels.early_exit_loop`),
            so the time grows with the iterations taken, bounded by ``max_iter`` of them.
            False evaluates all ``max_iter`` iterations branch-free (a finished state passes
            through unchanged).

        Returns
        -------
        casadi.Function
            ``(v, l_c, umin, umax) -> (u, v_achieved, iterations, converged)``; converged is 0
            when the cap was reached.
        """
        if float32:
            raise ValueError("the interior point method (ip) has no single-precision form: "
                             "float32 does not resolve its stationarity residual")
        name = name or f"alloc_{self.method}"
        c = Constants.of(self.problem)
        k, m = c.shape
        tol = tolerances(float32)
        gap_tol = self.gap_tol
        x = symbols(k, m)
        f = Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
        gamma = f.error_weight(self.gamma, self.normalize_gamma, tol.eigen)
        state0, params = _sx_start(c, x, f, gamma, gap_tol)
        pre = ca.Function(f"{name}_start", list(x.values()), [state0, params])
        iteration = _sx_iteration(c, self.max_iter, name)
        if early_exit:
            loop = early_exit_loop(iteration, self.max_iter, 4 * m + 3, name)
        else:
            s = ca.SX.sym("state", iteration.size1_in(0))
            p = ca.SX.sym("p", iteration.size1_in(1))
            out = s
            for _ in range(self.max_iter):
                out = iteration(out, p)
            loop = ca.Function(f"{name}_loop", [s, p], [out])
        final = ca.SX.sym("final", iteration.size1_in(0))
        post = allocation_outputs(f"{name}_finish", {**x, "final": final}, _sx_command(final, f),
                                  f, final[4 * m + 2], final[4 * m + 4])
        inputs = mx_inputs(x)
        start, p_mx = pre(*inputs)
        outputs = post(*inputs, loop(start, p_mx))
        return ca.Function(name, inputs, list(outputs), list(x), list(OUTPUTS))


# ---------------------------------------------------------------------------------------------
# The SX form. State: (x[m], w[m], s[m], z[m], mu, gap, iterations, done, converged);
# parameters: (v, l_c, umin, umax, gamma, stop, H[m*m]) with H masked to the free motors.
# ---------------------------------------------------------------------------------------------

def _fold_max(values: list[ca.SX], initial: float) -> ca.SX:
    out = ca.SX(initial)
    for value in values:
        out = ca.fmax(out, value)
    return out


def _mean_gap(x: ca.SX, w: ca.SX, s: ca.SX, z: ca.SX, free: ca.SX) -> ca.SX:
    return ca.dot(free, x * s + w * z) / (2 * ca.fmax(ca.sum1(free), 1))


def _box(f: Faulted) -> tuple[ca.SX, ca.SX]:
    """``(free, xmax)``: the pinned motors get the dummy box ``[0, 2]``."""
    free = ca.logic_not(f.fixed)
    return free, ca.if_else(free, f.hi - f.lo, 2)


def _gradient(f: Faulted, gamma: ca.SX, x: ca.SX, free: ca.SX) -> ca.SX:
    """``gamma A' (A u - Wv v) + W (u - u_pref)`` at ``u = lo + x`` (pinned motors at ``lo``),
    from the residual as in :func:`box_qp_interior_point`."""
    u = f.lo + free * x
    return gamma * f.apply_t(f.apply(u) - f.target) + f.effort(u - ca.DM(f.c.u_pref))


def _sx_start(c: Constants, x_in: dict[str, ca.SX], f: Faulted, gamma: ca.SX,
              gap_tol: float) -> tuple[ca.SX, ca.SX]:
    """The initial state and the iteration parameters: the start of
    :func:`box_qp_interior_point` over the free motors, unit multipliers in the dummy box of
    the pinned ones."""
    m = c.shape[1]
    free, xmax = _box(f)
    any_free = ca.sum1(free) > 0
    W = f.effort_hessian()
    effort_scale = _fold_max([ca.if_else(free[j], W[j, j], 0) for j in range(m)], 0.0)
    effort_scale = ca.if_else(any_free, effort_scale, 1)
    x_max = _fold_max([ca.if_else(free[j], xmax[j], 0) for j in range(m)], 0.0)
    x_max = ca.if_else(any_free, x_max, 1)
    x = 0.5 * xmax
    w = xmax - x
    g = free * _gradient(f, gamma, x, free)
    unit = ca.if_else(free, effort_scale * x_max, 1)
    s = ca.if_else(g > 0, 1.1 * g, ca.if_else(g < 0, -0.1 * g, unit))
    z = ca.if_else(g > 0, 0.1 * g, ca.if_else(g < 0, -1.1 * g, unit))
    stop = gap_tol * effort_scale * x_max * x_max
    gap = _mean_gap(x, w, s, z, free)
    done = gap <= stop
    H = masked(gamma * ca.mtimes(f.A.T, f.A) + W, free)
    state = ca.vertcat(x, w, s, z, CENTRING * gap, gap, 0, done, done)
    params = ca.vertcat(x_in["v"], x_in["l_c"], x_in["umin"], x_in["umax"], gamma, stop,
                        ca.vec(H))
    return state, params


def _step_limit(alpha: ca.SX, value: ca.SX, step: ca.SX, free: ca.SX) -> ca.SX:
    """``min(alpha, -value_j / step_j)`` over the free ``j`` with ``step_j < 0``."""
    for j in range(value.size1()):
        down = ca.logic_and(free[j], step[j] < 0)
        ratio = -value[j] / ca.if_else(down, step[j], -1)
        alpha = ca.if_else(down, ca.fmin(alpha, ratio), alpha)
    return alpha


def _sx_iteration(c: Constants, max_iter: int, name: str) -> ca.Function:
    """``state_next = iteration(state, p)``: one Newton step of :func:`box_qp_interior_point`;
    a finished state is returned unchanged."""
    k, m = c.shape
    state = ca.SX.sym("state", 4 * m + 5)
    p = ca.SX.sym("p", k + 3 * m + 2 + m * m)
    f = Faulted.from_parameters(c, p)
    gamma, stop = p[k + 3 * m], p[k + 3 * m + 1]
    H = ca.reshape(p[k + 3 * m + 2:], m, m)
    free, _ = _box(f)
    x, w, s, z = (state[i * m:(i + 1) * m] for i in range(4))
    mu, it, done = state[4 * m], state[4 * m + 2], state[4 * m + 3]
    r = free * (_gradient(f, gamma, x, free) - s + z)
    rxs, rwz = x * s - mu, w * z - mu
    rhs = free * (rwz / w - rxs / x - r)
    dx = cholesky_solve(H + ca.diag(free * (s / x + z / w)), rhs)
    ds = free * (-(s * dx + rxs) / x)
    dz = free * ((z * dx - rwz) / w)
    dw = -dx
    alpha = ca.SX(1)
    for value, step in ((x, dx), (w, dw), (s, ds), (z, dz)):
        alpha = _step_limit(alpha, value, step, free)
    step = STEP_FRACTION * alpha
    x, w, s, z = x + step * dx, w + step * dw, s + step * ds, z + step * dz
    gap = _mean_gap(x, w, s, z, free)
    mu = ca.fmin(CENTRING, CENTRING_GAP * gap) * gap
    converged = gap <= stop
    it_next = it + 1
    new = ca.vertcat(x, w, s, z, mu, gap, it_next,
                     ca.logic_or(converged, it_next >= max_iter), converged)
    return ca.Function(f"{name}_iteration", [state, p], [ca.if_else(done, state, new)],
                       ["state", "p"], ["state_next"])


def _sx_command(state: ca.SX, f: Faulted) -> ca.SX:
    """The commands of a state, each read from its nearer bound; pinned motors at ``lo``."""
    m = f.lo.size1()
    x, w = state[:m], state[m:2 * m]
    u = ca.if_else(x <= w, f.lo + x, f.hi - w)
    return ca.if_else(f.fixed, f.lo, u)
