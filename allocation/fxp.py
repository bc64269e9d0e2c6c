"""Weighted least-squares allocation by fixed-point iteration (QCAT ``fxp_alloc``).

The fixed-point method of Burken, Lu, Wu and Bahm, "Two reconfigurable flight-control design
methods: robust servomechanism and control allocation", J. Guidance, Control, and Dynamics
24(3), 2001, as in QCAT (Härkegård) ``fxp_alloc``, for the problem of :mod:`allocation.wls`:
``min ||Wu_eff (u - u_pref)||^2 + gamma ||Wv (B_eff u - v)||^2`` on ``lo <= u <= hi`` (the same
fault-updated weights and gamma normalisation). With Burken's ``epsilon = 1 / (gamma + 1)`` the
objective is ``(1 - epsilon) |A u - t|^2 + epsilon |Wu_eff (u - u_pref)|^2``, ``A = Wv B_eff``,
``t = Wv v``, of Hessian ``2 H_B`` with ``H_B = H / (gamma + 1)``, ``H = gamma A'A + W``,
``W = Wu_eff' Wu_eff``; the iteration is

    u <- sat(u - omega (H_B u - c_B)),   omega = 1 / ||H_B||_F     (Burken's eq. 25)

a projected gradient step of length ``1 / ||H||_F`` on ``1/2 u' H u - c' u`` (the factor
``gamma + 1`` cancels), ``c = gamma A' t + W u_pref``. QCAT's ``fxp_alloc`` omits the ``u_pref``
part of the demand (``B u_pref``) after its change of variables ``x = u - ud``, so that it solves
another problem whenever ``ud != 0``; this module uses the stated objective. Pinned (failed)
motors stay at their value (the saturation pins them) and ``||H||_F`` is taken over the free
motors.

The iteration count is fixed (QCAT: no stopping test, ``imax`` iterations, default 100). The
start is ``u_prev`` clipped to the bounds (QCAT's ``u0``), else the allocator's last command,
else the midpoint of the limits (QCAT's default); the CasADi form takes ``u_prev`` as an input.
Each iteration shrinks the error along an eigenvector of ``H`` of eigenvalue ``lambda`` by
``1 - lambda / ||H||_F`` at best: on the octorotor at gamma = 1e6 (``gamma_eff = 3.1e6``,
eigenvalues 9e8, 1.8e7 (twice), 1e6 and 1 (four times, the null space of B)) that is 0.9989
per iteration along yaw and 1 - 1e-9 in the null space. 100 iterations leave most of an unmet
yaw demand unmet, ~1e4 are needed for yaw, and the split of the commands along the null space
of ``B`` (the effort optimum) barely moves from the start (only where a limit cuts in). A
heuristic in practice (``exact = False``): an unmet demand is "saturated"; warm-started in a
control loop, the iterations of consecutive calls add up.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from .base import Allocator, WeightedObjective
from .casadi_kernels import clip
from .casadi_problem import (
    OUTPUTS,
    Constants,
    Faulted,
    allocation_outputs,
    mx_inputs,
    symbols,
    tolerances,
)
from .problem import AllocationProblem
from .status import AllocationStatus

__all__ = ["FixedPoint", "fixed_point_iteration"]


def fixed_point_iteration(G: np.ndarray, F: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                          u0: np.ndarray, iterations: int) -> np.ndarray:
    """``iterations`` steps of ``u <- min(max(G u + F, lo), hi)`` from ``min(max(u0, lo), hi)``.

    With ``G = I - omega H`` and ``F = omega c`` this is the projected gradient iteration of
    :mod:`allocation.fxp` (QCAT ``fxp_alloc``) for ``min 1/2 u' H u - c' u``.
    """
    u = np.minimum(np.maximum(u0, lo), hi)
    t = np.empty_like(u)
    for _ in range(iterations):
        np.dot(G, u, out=t)
        t += F
        np.maximum(t, lo, out=t)
        np.minimum(t, hi, out=u)
    return u


class FixedPoint(WeightedObjective, Allocator):
    """Weighted least-squares allocation by the fixed-point iteration of Burken et al. (QCAT
    ``fxp_alloc``), with the fault-updated weights of WLS.

    Parameters
    ----------
    problem
        The allocation problem.
    gamma, normalize_gamma
        Error weight and its normalisation, as in :class:`~allocation.wls.WLSActiveSet`
        (QCAT's ``fxp_alloc`` defaults to gamma = 1e3; 1e6 keeps the objective of ``wls``).
    max_iter
        The number of iterations, all of them taken (there is no stopping test; QCAT: 100).
    tol
        See :class:`~allocation.base.Allocator`.
    """

    method: ClassVar[str] = "fxp"
    title: ClassVar[str] = ("weighted least squares by the fixed-point iteration of QCAT fxp_alloc "
                            "(Burken et al.), a fixed number of iterations")
    exact: ClassVar[bool] = False
    has_casadi_form: ClassVar[bool] = True

    def __init__(self, problem: AllocationProblem, *, gamma: float = 1e6, max_iter: int = 100,
                 normalize_gamma: bool = True, tol: float = 1e-6) -> None:
        self._set_objective(gamma, normalize_gamma, max_iter)
        super().__init__(problem, tol=tol)

    def _configure(self) -> None:
        p = self.problem
        gamma = self._error_weight()
        wv_b = p.Wv @ self._B_eff
        W = self._effort_hessian()
        self._H = gamma * wv_b.T @ wv_b + W
        self._c_v = gamma * wv_b.T @ p.Wv  # c = c_v v + c_u
        self._c_u = W @ p.u_pref
        self._maps: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _map(self, pinned: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(G, omega c_v, omega c_u)`` for a set of pinned motors (``omega`` from the free
        block of H), cached until the next health change."""
        key = pinned.tobytes()
        if key not in self._maps:
            free = ~pinned
            norm = float(np.linalg.norm(self._H[np.ix_(free, free)]))
            omega = 1.0 / norm if norm > 0 else 0.0
            self._maps[key] = (np.eye(self.problem.m) - omega * self._H, omega * self._c_v,
                               omega * self._c_u)
        return self._maps[key]

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, AllocationStatus]:
        pinned = lo == hi
        if pinned.all():
            return lo.copy(), 0, AllocationStatus.OPTIMAL
        G, f_v, f_u = self._map(pinned)
        start = self._last_u if u0 is None else u0
        if start is None:
            start = 0.5 * (lo + hi)
        u = fixed_point_iteration(G, f_v @ v + f_u, lo, hi, start, self.max_iter)
        return u, self.max_iter, AllocationStatus.OPTIMAL

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        return {"gamma": self.gamma, "max_iter": self.max_iter,
                "normalize_gamma": self.normalize_gamma}

    @classmethod
    def code_note(cls, options: Mapping[str, Any]) -> str:
        """How the CasADi form iterates, for generated READMEs."""
        n = options.get("max_iter", 100)
        return (f" ({n} iterations in a loop, branch-free: every call takes the same time; "
                "u_prev is the starting point and changes the result)")

    def _casadi_form(self, *, float32: bool = False, name: str | None = None) -> ca.Function:
        """The CasADi form: ``max_iter`` iterations of :func:`fixed_point_iteration`,
        branch-free (constant time): blocks of about ``sqrt(max_iter)`` unrolled iterations,
        called in sequence, so that code size and work memory stay those of one block.

        Parameters
        ----------
        float32, name
            See :meth:`allocation.base.Allocator.casadi_function`.

        Returns
        -------
        casadi.Function
            ``(v, l_c, umin, umax, u_prev) -> (u, v_achieved, iterations, converged)``;
            iterations is ``max_iter`` (0 when no motor is free) and converged is 1: the method
            has no convergence test, the commands are those after the fixed number of
            iterations.
        """
        name = name or f"alloc_{self.method}"
        c = Constants.of(self.problem)
        k, m = c.shape
        x = symbols(k, m, ("u_prev",))
        f = Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
        gamma = f.error_weight(self.gamma, self.normalize_gamma, tolerances(float32).eigen)
        H = gamma * ca.mtimes(f.A.T, f.A) + f.effort_hessian()
        lin = gamma * f.apply_t(f.target) + f.effort(ca.DM(c.u_pref))
        free = ca.logic_not(f.fixed)
        norm = ca.sqrt(ca.sum1(ca.sum2((H * ca.mtimes(free, free.T)) ** 2)))
        omega = ca.if_else(norm > 0, 1 / ca.if_else(norm > 0, norm, 1), 0)
        G = ca.SX.eye(m) - omega * H
        start = clip(x["u_prev"], f.lo, f.hi)
        params = ca.vertcat(ca.vec(G), omega * lin, f.lo, f.hi)
        pre = ca.Function(f"{name}_start", list(x.values()), [start, params])
        loop = _iteration_loop(m, self.max_iter, name)
        final = ca.SX.sym("final", m)
        iterations = ca.if_else(ca.sum1(free) > 0, self.max_iter, 0)
        post = allocation_outputs(f"{name}_finish", {**x, "final": final}, final, f,
                                  iterations, ca.SX(1))
        inputs = mx_inputs(x)
        u0, p_mx = pre(*inputs)
        u_end = loop(u0, p_mx)
        return ca.Function(name, inputs, list(post(*inputs, u_end)), list(x), list(OUTPUTS))



def _iteration_loop(m: int, n: int, name: str) -> ca.Function:
    """``(u, p) -> u`` after ``n`` iterations ``u <- clip(G u + F, lo, hi)``,
    ``p = (G[m*m], F, lo, hi)``: blocks of ``isqrt(n)`` iterations unrolled in SX, chained.

    (CasADi's ``fold`` would keep every intermediate state in its work memory.)
    """
    u = ca.SX.sym("u", m)
    p = ca.SX.sym("p", m * m + 3 * m)
    G = ca.reshape(p[:m * m], m, m)
    F, lo, hi = p[m * m:m * m + m], p[m * m + m:m * m + 2 * m], p[m * m + 2 * m:]
    size = max(1, math.isqrt(n))
    blocks: dict[int, ca.Function] = {}

    def block(length: int) -> ca.Function:
        if length not in blocks:
            out = u
            for _ in range(length):
                out = clip(ca.mtimes(G, out) + F, lo, hi)
            blocks[length] = ca.Function(f"{name}_block{length}", [u, p], [out])
        return blocks[length]

    u_mx, p_mx = ca.MX.sym("u", m), ca.MX.sym("p", p.size1())
    out, left = u_mx, n
    while left > 0:
        length = min(size, left)
        out = block(length)(out, p_mx)
        left -= length
    return ca.Function(f"{name}_loop", [u_mx, p_mx], [out])
