"""Dynamic control allocation (Härkegård 2004; QCAT ``dyn_alloc``).

Härkegård, "Dynamic control allocation using constrained quadratic programming", Journal of
Guidance, Control, and Dynamics 27(6), 2004, pp. 1028-1034, and ``dyn_alloc`` of his QCAT
toolbox: at each sample the command solves

``u(t) = argmin_{u in M} ||W1 (u - u_s)||^2 + ||W2 (u - u(t - T))||^2``,
``M = argmin_{lo <= u <= hi} ||Wv (B u - v)||``,

so that besides meeting the demand the command stays near the steady-state distribution
``u_s = S v`` (weight ``W1``) and near the previous command (weight ``W2``). The second term
shapes the frequency content each motor receives: without limits the command is the linear
filter ``u(t) = E u(t - T) + F v(t)`` (Härkegård 2004, closed form)

``E = (I - G B) W^-2 W2^2``,  ``F = G + (I - G B) W^-2 W1^2 S``,  ``G = W^-1 (B W^-1)^+``,
``W = (W1^2 + W2^2)^(1/2)``,

whose steady state is ``u_s``: the demand is met at every sample, and the distribution over the
motors (the null-space component of ``B``) moves towards ``u_s`` as a first-order filter. With
per-motor rate weights a step is taken first by the motors with small ``W2`` and handed over
gradually to the steady-state distribution: low frequencies go where ``S`` puts them, high
frequencies to the fast motors. With scalar weights (``W1 = w1 I``, ``W2 = w2 I``)
``E = rho (I - B^+ B)``, ``rho = w2^2 / (w1^2 + w2^2)``: only a command off the steady-state
distribution (after a limit bound, or any other ``u_prev``) is filtered, by ``rho`` per sample;
from the steady state of another demand the step is taken at once.

Here ``S`` is the fault-updated weighted pseudo-inverse (6-13) about ``u_pref`` and ``W1`` the
problem's ``Wu``, so the steady state is the thesis' allocation. Then on ``M`` (where ``B u``
is one value, ``Wv`` being nonsingular) ``||W1 (u - u_s)||^2`` and ``||W1 (u - u_pref)||^2``
differ by a constant (``u_s - u_pref`` lies in the range of ``W1^-2 B'``, orthogonal in the
``W1^2`` metric to every move within ``M``), and the problem is QCAT's static reformulation

``min_{u in M} ||W (u - u_0)||^2``,  ``W' W = W1' W1 + W2' W2``,
``u_0 = (W' W)^-1 (W1' W1 u_pref + W2' W2 u(t - T))``.

:class:`DynamicAllocation` evaluates the closed form when no limit binds and otherwise solves
the weighted form of that problem, ``min gamma ||Wv (B u - v)||^2 + ||W (u - u_0)||^2`` on the
limits (QCAT's ``wls_alloc`` form of the priority, as :class:`~allocation.wls.WLSActiveSet`),
by the WLS active set warm-started at the previous command. Fault-updated weights (6-12),
(6-13) divide both ``W1`` and ``W2`` of motor j by ``sqrt(l_cj / l_min)`` (the rule of
:meth:`allocation.problem.AllocationProblem.effective_Wu` applied to the combined metric), so
for diagonal weights ``u_0`` does not depend on the health.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from .base import Allocator
from .casadi_problem import OUTPUTS, mx_inputs, symbols
from .kernels import diagonal_of
from .problem import WEIGHT_RANGE, AllocationProblem
from .rules import CASADI, NUMPY, effort_scale, pinned_bounds, working_motors
from .status import AllocationStatus
from .wls import WLSActiveSet

__all__ = ["DynamicAllocation", "dyn_closed_form", "rate_weight"]


def rate_weight(value: Any, m: int) -> np.ndarray:
    """``W2`` as an (m x m) matrix: a scalar (times I), m per-motor weights or a matrix.

    A string (from an allocator label such as ``dyn-10``) is read as a number. Entries must be
    finite; scalar and per-motor weights non-negative (zero: no rate term).

    Raises
    ------
    ValueError
        Naming ``W2``, for anything else.
    """
    if isinstance(value, str):
        try:
            value = float(value)
        except ValueError:
            raise ValueError(f"W2 must be a number, got {value!r}") from None
    try:
        w = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"W2 must be numeric, got {value!r}") from None
    if not np.all(np.isfinite(w)):
        raise ValueError("W2 must be finite")
    if np.abs(w).max(initial=0.0) > WEIGHT_RANGE[1]:
        raise ValueError(f"W2's largest entry {np.abs(w).max():.3g} is beyond the "
                         f"{WEIGHT_RANGE[1]:g} the allocators answer right in "
                         f"(allocation.problem.WEIGHT_RANGE)")
    if w.ndim == 0 or w.ndim == 1:
        w = np.broadcast_to(w, (m,)) if w.ndim == 0 else w
        if w.shape != (m,):
            raise ValueError(f"W2 needs {m} per-motor weights, got {w.size}")
        if np.any(w < 0):
            raise ValueError("W2 weights must be >= 0")
        return np.diag(w)
    if w.shape != (m, m):
        raise ValueError(f"W2 must be a scalar, {m} weights or ({m}, {m}), got {w.shape}")
    return w.copy()


def dyn_closed_form(B: np.ndarray, W1: np.ndarray, W2: np.ndarray,
                    S: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(E, F)`` of Härkegård's closed form ``u(t) = E u(t - T) + F v(t)`` (no limits).

    ``E = (I - G B) W^-2 W2^2`` and ``F = G + (I - G B) W^-2 W1^2 S`` with
    ``W = (W1^2 + W2^2)^(1/2)`` (symmetric square root), ``G = W^-1 (B W^-1)^+`` and ``S``
    the steady-state distribution (default the W1-weighted pseudo-inverse
    ``W1^-2 B' (B W1^-2 B')^-1``). ``W1`` and ``W2`` are symmetric; the formula as printed,
    written independently of :class:`DynamicAllocation` (a cross-check of it).
    """
    from scipy.linalg import sqrtm

    m = B.shape[1]
    W1_2, W2_2 = W1 @ W1, W2 @ W2
    W = np.real(sqrtm(W1_2 + W2_2))
    W_inv = np.linalg.inv(W)
    G = W_inv @ np.linalg.pinv(B @ W_inv)
    if S is None:
        W1_inv2 = np.linalg.inv(W1_2)
        S = W1_inv2 @ B.T @ np.linalg.inv(B @ W1_inv2 @ B.T)
    W_inv2 = W_inv @ W_inv
    null = np.eye(m) - G @ B
    return null @ W_inv2 @ W2_2, G + null @ W_inv2 @ W1_2 @ S


class DynamicAllocation(Allocator):
    """Dynamic allocation (Härkegård 2004, QCAT ``dyn_alloc``): the demand is met, the command
    kept near the steady-state allocation (6-13) and near the previous command.

    Minimises ``||W1 (u - u_s)||^2 + ||W2 (u - u_prev)||^2`` over the minimisers of
    ``||Wv (B_eff u - v)||`` on the limits (see the module docstring), with ``W1`` the
    problem's ``Wu``, ``u_s`` the fault-updated weighted pseudo-inverse (6-13) about ``u_pref``
    and ``u_prev`` the previous command (the ``u_prev`` of
    :meth:`~allocation.base.Allocator.allocate`, else this allocator's last output, else the
    midpoint of the limits, as the generated code does).
    Without binding limits the closed form; otherwise the weighted problem by the active set of
    WLS (exact: an unmet demand is "infeasible_demand").

    Parameters
    ----------
    problem
        The allocation problem (``Wu`` is ``W1``).
    W2
        Weight of the change of command: a scalar (times I), m per-motor weights or an
        (m x m) matrix; 0 gives the static allocation. Per-motor weights shape the frequency
        content each motor receives (large ``w2``: a slow motor). A scalar filters only a
        distribution off the steady state, by ``rho = w2^2 / (w1^2 + w2^2)`` per sample, a
        time constant of ``-dt / ln(rho)``: about 0.1 s at 1 kHz for the default 10 against
        ``Wu = I`` (see the module docstring).
    gamma
        Weight of the allocation error when a limit binds, multiplied by
        ``lambda_max(W' W) / lambda_max(W1' W1)`` so that the priority of the error over the
        (now larger) effort term is that of WLS.
    normalize_gamma
        Divide gamma by the squared smallest singular value of ``Wv B_eff`` (as WLS).
    max_iter
        Active-set iteration cap.
    tol
        See :class:`~allocation.base.Allocator`.

    Raises
    ------
    ValueError
        For a bad ``W2``, gamma or max_iter.
    """

    method: ClassVar[str] = "dyn"
    title: ClassVar[str] = ("dynamic allocation (Härkegård 2004, QCAT dyn_alloc): closed form, "
                            "WLS active set when a limit binds")
    exact: ClassVar[bool] = True
    has_casadi_form: ClassVar[bool] = True
    variant_option: ClassVar[str] = "W2"

    def __init__(self, problem: AllocationProblem, *, W2: Any = 10.0, gamma: float = 1e6,
                 normalize_gamma: bool = True, max_iter: int = 100, tol: float = 1e-6) -> None:
        m = problem.m
        self.W2 = rate_weight(W2, m)
        Q1 = problem.Wu.T @ problem.Wu
        Q2 = self.W2.T @ self.W2
        Q = Q1 + Q2
        # W with W' W = Q: the upper Cholesky factor (the square root for diagonal weights).
        self.W = np.linalg.cholesky(Q).T
        self._K1 = np.linalg.solve(Q, Q1)  # u_0 = K1 u_pref + K2 u_prev (nominal health)
        self._K2 = np.linalg.solve(Q, Q2)
        self.gamma = float(gamma)
        scale = float(np.linalg.eigvalsh(Q)[-1] / np.linalg.eigvalsh(Q1)[-1])
        # Derived from a checked problem (W combines Wu and W2, each checked): not rechecked.
        inner = AllocationProblem(problem.B, problem.umin, problem.umax, Wv=problem.Wv,
                                  Wu=self.W, u_pref=np.zeros(m), check_range=False)
        # The shifted problem in z = u - u_0: WLS with effort ||W_eff z||^2, no u_pref.
        self._inner = WLSActiveSet(inner, gamma=gamma * scale, max_iter=max_iter,
                                   normalize_gamma=normalize_gamma, tol=tol)
        self.normalize_gamma = bool(normalize_gamma)
        self.max_iter = self._inner.max_iter
        super().__init__(problem, tol=tol)

    def _configure(self) -> None:
        p = self.problem
        self._inner.set_health(self._health)
        working, failed = working_motors(self._health, NUMPY)
        self._d = 1.0 / np.sqrt(effort_scale(self._health, working, failed, NUMPY))
        self._u0_pref = self._K1 @ (self._d * p.u_pref) / self._d
        # Closed form over the working motors, the failed ones held at their pinned value:
        # u_F = d + G (v - B_P u_P - B_F d), d = u0_F - H_FF^-1 H_FP (u_P - u0_P), with
        # H = W_eff' W_eff and G = R^-1 pinv(Wv B_F R^-1) Wv, H_FF = R' R.
        free = working
        self._cf_free = free
        self._cf_pinned = ~free
        if free.any():
            W_eff = self._inner.problem.effective_Wu(self._health)
            H = W_eff.T @ W_eff
            H_ff = H[np.ix_(free, free)]
            R = np.linalg.cholesky(H_ff).T
            R_inv = np.linalg.inv(R)
            B_f = self._B_eff[:, free]
            self._cf_G = R_inv @ np.linalg.pinv(p.Wv @ B_f @ R_inv) @ p.Wv
            self._cf_coupling = np.linalg.solve(H_ff, H[np.ix_(free, ~free)])
            self._cf_B_f = B_f
            self._cf_B_p = self._B_eff[:, ~free]

    def reference_command(self, u_prev: np.ndarray) -> np.ndarray:
        """``u_0 = (W'W)^-1 (W1'W1 u_pref + W2'W2 u_prev)`` with the fault-updated weights: the
        command the effort term pulls towards."""
        return self._u0_pref + self._K2 @ (self._d * u_prev) / self._d

    def _solve(self, v: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               u0: np.ndarray | None) -> tuple[np.ndarray, int, AllocationStatus]:
        prev = u0 if u0 is not None else self._last_u
        if prev is None:
            prev = 0.5 * (lo + hi)
        ref = self.reference_command(prev)
        pinned = lo == hi
        if np.array_equal(pinned, self._cf_pinned):
            u = self._closed_form(v, lo, ref)
            if u is not None and np.all(u >= lo) and np.all(u <= hi):
                return u, 1, AllocationStatus.OPTIMAL
        # A limit binds: the weighted problem in z = u - u_0 by the WLS active set.
        z, iterations, status = self._inner._solve(v - self._B_eff @ ref, lo - ref, hi - ref,
                                                   prev - ref)
        return ref + z, iterations, status

    def _closed_form(self, v: np.ndarray, lo: np.ndarray, ref: np.ndarray) -> np.ndarray | None:
        free, pinned = self._cf_free, self._cf_pinned
        if not free.any():
            return None
        u = lo.copy()
        d = ref[free]
        if pinned.any():
            d = d - self._cf_coupling @ (lo[pinned] - ref[pinned])
            v = v - self._cf_B_p @ lo[pinned]
        u[free] = d + self._cf_G @ (v - self._cf_B_f @ d)
        return u

    def settings(self) -> dict[str, Any]:
        """The method's options."""
        diagonal = diagonal_of(self.W2)
        return {"W2": (diagonal.tolist() if diagonal is not None else self.W2.tolist()),
                "gamma": self.gamma, "normalize_gamma": self.normalize_gamma,
                "max_iter": self.max_iter}

    @classmethod
    def code_note(cls, options: Mapping[str, Any]) -> str:
        """How the CasADi form iterates, for generated READMEs."""
        cap = options.get("max_iter", 100)
        return (f" (the WLS active set on the problem shifted by u_0, iteration cap {cap}; the "
                "input u_prev is the previous command, which the rate term W2 weights)")

    def _casadi_form(self, *, float32: bool = False, name: str | None = None,
                     early_exit: bool = True) -> ca.Function:
        """The CasADi form: the shifted problem by the CasADi form of WLS.

        ``(v, l_c, umin, umax, u_prev) -> (u, v_achieved, iterations, converged)``: ``u_0``
        from ``u_prev`` and the health, the WLS form of
        :meth:`allocation.wls.WLSActiveSet._casadi_form` on ``z = u - u_0`` (demand
        ``v - B_eff u_0``, limits shifted by ``u_0``, failed motors pinned at
        ``clip(u_pref)`` first, warm start ``u_prev - u_0``), then ``u = u_0 + z`` clipped to
        the limits. It has no closed-form branch: where Python takes the closed form (no limit
        binding) the active set gives the weighted solution, which differs from the exact one
        by the allocation error the gamma weighting leaves (about 1e-7 of the command range
        on the octorotor).

        Parameters
        ----------
        float32, name
            See :meth:`allocation.base.Allocator.casadi_function`.
        early_exit
            See :meth:`allocation.wls.WLSActiveSet._casadi_form`.
        """
        name = name or f"alloc_{self.method}"
        p = self.problem
        k, m = p.k, p.m
        inner = self._inner._casadi_form(float32=float32, name=f"{name}_wls",
                                         early_exit=early_exit)
        x = symbols(k, m, ("u_prev",))
        l_c = x["l_c"]
        healthy, failed = working_motors(l_c, CASADI)
        lo, hi = pinned_bounds(healthy, failed, x["umin"], x["umax"], ca.DM(p.u_pref), CASADI)
        d = 1 / ca.sqrt(effort_scale(l_c, healthy, failed, CASADI))
        ref = (ca.mtimes(ca.DM(self._K1), d * ca.DM(p.u_pref))
               + ca.mtimes(ca.DM(self._K2), d * x["u_prev"])) / d
        B_eff = ca.mtimes(ca.DM(p.B), ca.diag(l_c))
        shift = ca.Function(f"{name}_shift", list(x.values()),
                            [x["v"] - ca.mtimes(B_eff, ref), lo - ref, hi - ref,
                             x["u_prev"] - ref, ref, lo, hi])
        z_sym, ref_sym = ca.SX.sym("z", m), ca.SX.sym("u0", m)
        lo_sym, hi_sym = ca.SX.sym("lo", m), ca.SX.sym("hi", m)
        u = ca.fmin(ca.fmax(ref_sym + z_sym, lo_sym), hi_sym)
        back = ca.Function(f"{name}_unshift", [z_sym, ref_sym, lo_sym, hi_sym, l_c],
                           [u, ca.mtimes(B_eff, u)])
        inputs = mx_inputs(x)
        v_z, lo_z, hi_z, warm_z, ref_mx, lo_mx, hi_mx = shift(*inputs)
        z, _, iterations, converged = inner(v_z, inputs[1], lo_z, hi_z, warm_z)
        u_mx, v_mx = back(z, ref_mx, lo_mx, hi_mx, inputs[1])
        return ca.Function(name, inputs, [u_mx, v_mx, iterations, converged], list(x),
                           list(OUTPUTS))
