"""The allocators as CasADi expressions, for C code generation.

Each builder returns a :class:`casadi.Function` that implements one allocator of this package
(the ``_solve`` of the class, the pinning of failed motors and the final clip of
:meth:`allocation.base.Allocator.allocate`) with

    alloc(v[k], l_c[m], umin[m], umax[m]) -> (u[m], v_achieved[k], iterations, converged)

(WLS has a fifth input ``u_prev[m]``, the warm start). Health, limits and the demand are inputs,
so fault-updated weights work in generated C exactly as in Python; the vehicle's effectiveness
``B``, the weights ``Wv`` and ``Wu``, ``u_pref`` and ``gamma`` are constants of the function.

Semantics (those of :class:`~allocation.problem.AllocationProblem` and the allocator classes):

- a motor with ``l_c < FAILED_BELOW`` is failed and pinned at ``clip(u_pref, umin, umax)``;
- the effectiveness is ``B diag(l_c)`` and the effort weighting the fault-updated
  :meth:`~allocation.problem.AllocationProblem.effective_Wu` (``l_min / l_cj`` normalisation);
- WLS and QP weight the error by ``gamma`` divided by the squared smallest nonzero singular value
  of ``Wv B_eff`` over the working motors (:func:`~allocation.problem.error_weight`) unless
  ``normalize_gamma=False``;
- the result is clipped to the (pinned) limits and ``v_achieved = B diag(l_c) u``.

The expressions are SX with ``if_else`` selections and 0/1 masks instead of branches. Iterative
methods are unrolled to their cap: the redistribution to its m passes (branch-free by default),
the WLS active set to its 100 iterations, where each iteration after the first sits in the
``else`` branch of a CasADi ``Switch`` on "converged" (an ``if`` in C), so that the time
follows the iterations taken (the redistribution can do the same, ``early_exit=True``). The QP
is CasADi's ``qrqp``, whose solution starts the exact active-set finish of WLS, as OSQP's does
in :class:`~allocation.qp.QPAllocator`.

Pseudo-inverses without an SVD. A redistribution or WLS step needs ``pinv(A) b`` for the
effectiveness of the free motors, ``A = Wv B_F`` (k x |F|, any rank: the free set changes at
run time, and 3 free motors of 4 axes, or coaxial pairs, make ``A A'`` singular). The branch-free
form ``A' (A A' + eps I)^-1 b`` is *not* accurate enough: its bias is ``eps / sigma^2`` and, when
``b`` has a component ``b_N`` in the null space of ``A'``, the solve returns ``b_N / eps``, which
``A'`` annihilates only up to round-off ``eps_mach |A| |b_N| / eps`` (errors of 1e-8 to 1e-4 on
the octorotor for any ``eps``). Instead the null space of ``G = A A'`` is found by a semidefinite
LDL' factorisation (a pivot below ``tol`` times its diagonal marks a dependent row; the vectors
``z_j = L^-T e_j`` of those pivots span ``null(G)``), and ``G`` is completed there:
``N = s sum_j z_j z_j'`` with ``s = trace(G) / k``. ``G + N`` is then nonsingular and well
conditioned, maps ``range(G)`` and ``null(G)`` to themselves, and agrees with ``G`` on the range;
so ``A' (G + N)^-1 b = A' pinv(G) b = pinv(A) b`` exactly: the null-space part of the solve,
now of size ``|b_N| / s``, is annihilated by ``A'`` (``A' N = 0``) without amplified round-off.
WLS adds its regulariser ``I / gamma`` (its subproblem is ``W^-1 A' (A W^-1 A' + I/gamma)^-1``,
the Woodbury form of the normal equations, with condition ~1e3 instead of ~1e9 for the normal
equations at ``gamma = 1e6``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import casadi as ca
import numpy as np

from .problem import FAILED_BELOW, AllocationProblem

__all__ = [
    "ALLOCATION_METHODS",
    "INPUT_DESCRIPTIONS",
    "OUTPUT_DESCRIPTIONS",
    "Tolerances",
    "allocation_function",
    "qp_function",
    "rpi_function",
    "tolerances",
    "wls_function",
    "wpi_function",
]

#: Methods with a CasADi transcription.
ALLOCATION_METHODS: tuple[str, ...] = ("wpi", "rpi", "wls", "qp")

#: Meaning of each input of the generated allocation functions (used in generated READMEs).
INPUT_DESCRIPTIONS: Mapping[str, str] = MappingProxyType({
    "v": "demanded virtual control (U_z in N, U_phi, U_theta, U_psi in N m), length k",
    "l_c": "health of each motor, 1 healthy ... 0 failed; below 1e-6 the motor counts as failed "
           "and is pinned at clip(u_pref, umin, umax); entry j-1 is motor j",
    "umin": "lower command limit of each motor (normalised command; include any rate limit "
            "here: max(umin, u_prev - rate dt))",
    "umax": "upper command limit of each motor (normalised command; include any rate limit "
            "here: min(umax, u_prev + rate dt)); umin <= umax",
    "u_prev": "warm start of the active set, e.g. the previous command (or the midpoint of the "
              "limits); changes only the number of iterations, not the optimum",
})

#: Meaning of each output of the generated allocation functions.
OUTPUT_DESCRIPTIONS: Mapping[str, str] = MappingProxyType({
    "u": "motor commands, within [umin, umax], failed motors at their pinned value",
    "v_achieved": "achieved virtual control B diag(l_c) u",
    "iterations": "pseudo-inverse solutions (wpi, rpi) or active-set iterations (wls; for qp "
                  "those of the active-set finish after qrqp, 1 when qrqp was right)",
    "converged": "1 if the method converged, 0 if the active set (wls, qp) stopped at its "
                 "iteration cap (u is then its last feasible iterate); a failure of qrqp (qp) "
                 "is the nonzero return value of the function instead",
})

_INPUTS = ("v", "l_c", "umin", "umax")
_OUTPUTS = ("u", "v_achieved", "iterations", "converged")


@dataclass(frozen=True, slots=True)
class Tolerances:
    """Precision-dependent constants baked into a generated allocator.

    Attributes
    ----------
    rank
        A pivot of the LDL' factorisation of a Gram matrix below ``rank`` times its diagonal
        marks a dependent row (squared sine of the angle to the previous rows).
    eigen
        An eigenvalue of ``Wv B_eff (Wv B_eff)'`` below ``eigen`` times the largest counts as
        zero in the gamma normalisation.
    multiplier
        Relative tolerance of the active-set multiplier test.
    qp
        Primal and dual tolerance of qrqp.
    gradient_scaled
        Scale the multiplier tolerance by the size of the gradient terms at the iterate instead
        of Python's ``max(1, max |c|)`` (``c = gamma A' Wv v + ...``, of the order of gamma):
        in single precision that scale would accept any working set.
    refine
        Finish WLS with the refinement step of Python. Its gradient
        ``gamma A' (Wv v - A u)`` needs the residual to ~1/gamma of the demand, which single
        precision does not resolve: there the step adds errors of ~1e-4 instead of removing
        them, and it is left out.
    """

    rank: float
    eigen: float
    multiplier: float
    qp: float
    gradient_scaled: bool = False
    refine: bool = True


def tolerances(float32: bool = False) -> Tolerances:
    """The tolerances for double (default) or single precision generated code."""
    if float32:
        return Tolerances(rank=1e-5, eigen=1e-5, multiplier=1e-5, qp=1e-5, gradient_scaled=True,
                          refine=False)
    return Tolerances(rank=1e-12, eigen=1e-12, multiplier=1e-12, qp=1e-10)


# ---------------------------------------------------------------------------------------------
# Small dense linear algebra on SX scalars (lists), branch-free.
# ---------------------------------------------------------------------------------------------

def _entries(M: ca.SX) -> list[list[ca.SX]]:
    return [[M[i, j] for j in range(M.size2())] for i in range(M.size1())]


def _cholesky_solve(M: ca.SX, b: ca.SX) -> ca.SX:
    """``M^-1 b`` for a symmetric positive definite ``M`` (Cholesky, no pivoting)."""
    n = M.size1()
    a = _entries(M)
    L = [[ca.SX(0)] * n for _ in range(n)]
    inv = [ca.SX(0)] * n  # reciprocals of the diagonal of L
    for j in range(n):
        inv[j] = 1 / ca.sqrt(a[j][j] - sum((L[j][p] * L[j][p] for p in range(j)), ca.SX(0)))
        for i in range(j + 1, n):
            L[i][j] = (a[i][j] - sum((L[i][p] * L[j][p] for p in range(j)), ca.SX(0))) * inv[j]
    y = [ca.SX(0)] * n
    for i in range(n):
        y[i] = (b[i] - sum((L[i][p] * y[p] for p in range(i)), ca.SX(0))) * inv[i]
    x = [ca.SX(0)] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum((L[p][i] * x[p] for p in range(i + 1, n)), ca.SX(0))) * inv[i]
    return ca.vertcat(*x)


def _null_completion(G: ca.SX, tol: float) -> ca.SX:
    """A positive semidefinite ``N`` with ``range(N) = null(G)`` for a PSD Gram matrix ``G``.

    A semidefinite LDL' factorisation without pivoting: pivot j counts as zero when it is at
    most ``tol * G_jj`` (row j of the factor depends on the previous ones); its column of L is
    then e_j. For each zero pivot, ``z_j = L^-T e_j`` satisfies ``G z_j = L D e_j = 0``. The
    ``z_j`` span ``null(G)``, and ``N = s sum z_j z_j'`` with ``s = trace(G) / k`` (1 if G = 0)
    puts the eigenvalues of ``G + N`` on the null space at the scale of the others. The zero
    pivots are 0/1 masks that multiply (all values are finite, so this is exact).
    """
    k = G.size1()
    g = _entries(G)
    L = [[ca.SX(1) if i == j else ca.SX(0) for j in range(k)] for i in range(k)]
    d: list[ca.SX] = []
    zero: list[ca.SX] = []
    for j in range(k):
        dj = g[j][j] - sum((L[j][p] * L[j][p] * d[p] for p in range(j)), ca.SX(0))
        is_zero = dj <= tol * g[j][j]
        keep = 1 - is_zero
        inv = keep / (dj * keep + is_zero)  # 1/d_j, or 0 for a zero pivot
        for i in range(j + 1, k):
            L[i][j] = (g[i][j] - sum((L[i][p] * L[j][p] * d[p] for p in range(j)), ca.SX(0))) * inv
        d.append(dj * keep)
        zero.append(is_zero)
    trace = sum((g[i][i] for i in range(k)), ca.SX(0))
    s = ca.if_else(trace > 0, trace / k, 1)
    N = [[ca.SX(0)] * k for _ in range(k)]
    for j in range(k):
        z = [ca.SX(0)] * k
        z[j] = ca.SX(1)
        for i in reversed(range(j)):
            z[i] = -sum((L[p][i] * z[p] for p in range(i + 1, j + 1)), ca.SX(0))
        weight = s * zero[j]
        for i in range(j + 1):
            for q in range(i, j + 1):
                N[i][q] = N[i][q] + weight * z[i] * z[q]
    return ca.vertcat(*[ca.horzcat(*[N[min(i, q)][max(i, q)] for q in range(k)])
                        for i in range(k)])


def _gram_solve(G: ca.SX, rhs: ca.SX, reg: ca.SX | float, tol: float) -> tuple[ca.SX, ca.SX]:
    """``y = (G + reg I + N)^-1 rhs`` with ``N`` of :func:`_null_completion`, and ``N y``.

    ``A' y`` is ``A' (G + reg I)^+ rhs`` for any ``A`` with ``G = A W A'`` (``pinv`` for
    ``reg = 0``), and ``rhs - G y = reg y + N y`` is the residual.
    """
    k = G.size1()
    N = _null_completion(G, tol)
    M = G + N if isinstance(reg, float) and reg == 0.0 else G + reg * ca.SX.eye(k) + N
    y = _cholesky_solve(M, rhs)
    return y, ca.mtimes(N, y)


def _half_product(P: ca.SX, Q: ca.SX) -> ca.SX:
    """``P Q'`` for a product known to be symmetric: one triangle computed."""
    k = P.size1()
    G = [[ca.SX(0)] * k for _ in range(k)]
    for i in range(k):
        for j in range(i, k):
            G[i][j] = G[j][i] = ca.dot(P[i, :], Q[j, :])
    return ca.vertcat(*[ca.horzcat(*row) for row in G])


def _smallest_nonzero_eigenvalue(G: ca.SX, tol: float, sweeps: int = 6) -> tuple[ca.SX, ca.SX]:
    """Smallest eigenvalue above ``tol`` times the largest of a symmetric PSD ``G`` (cyclic
    Jacobi, a fixed number of sweeps) and whether there is one."""
    k = G.size1()
    a = _entries(G)
    tiny = float(np.finfo(float).eps) ** 2
    for _ in range(sweeps):
        for p in range(k - 1):
            for q in range(p + 1, k):
                apq, app, aqq = a[p][q], a[p][p], a[q][q]
                skip = ca.fabs(apq) <= tiny * (ca.fabs(app) + ca.fabs(aqq))
                theta = (aqq - app) / (2 * ca.if_else(skip, 1, apq))
                t = ca.if_else(theta >= 0, 1, -1) / (ca.fabs(theta) + ca.hypot(theta, 1))
                t = ca.if_else(skip, 0, t)
                c = 1 / ca.sqrt(1 + t * t)
                s = t * c
                for r in range(k):
                    if r in (p, q):
                        continue
                    arp, arq = a[r][p], a[r][q]
                    a[r][p] = a[p][r] = c * arp - s * arq
                    a[r][q] = a[q][r] = s * arp + c * arq
                a[p][p] = app - t * apq
                a[q][q] = aqq + t * apq
                a[p][q] = a[q][p] = ca.SX(0)
    eig = [ca.fmax(a[i][i], 0) for i in range(k)]
    largest = eig[0]
    for e in eig[1:]:
        largest = ca.fmax(largest, e)
    smallest = largest
    found = ca.SX(0)
    for e in eig:
        nonzero = ca.logic_and(e > tol * largest, largest > 0)
        smallest = ca.if_else(nonzero, ca.fmin(smallest, e), smallest)
        found = ca.logic_or(found, nonzero)
    return smallest, found


def _masked(M: ca.SX | ca.DM, free: ca.SX) -> ca.SX:
    """``D M D + I - D`` with ``D = diag(free)``: ``M_FF`` on the free block, identity else."""
    n = free.size1()
    return ca.SX(M) * ca.mtimes(free, free.T) + ca.diag(1 - free) * ca.SX.eye(n)


def _first_argmin(values: ca.SX, valid: ca.SX) -> ca.SX:
    """One-hot vector of the first smallest of ``values`` among ``valid`` (numpy argmin)."""
    n = values.size1()
    best, index, have = values[0], ca.SX(0), valid[0]
    for j in range(1, n):
        take = ca.logic_and(valid[j], ca.logic_or(ca.logic_not(have), values[j] < best))
        best = ca.if_else(take, values[j], best)
        index = ca.if_else(take, j, index)
        have = ca.logic_or(have, valid[j])
    return ca.vertcat(*[ca.logic_and(have, index == j) for j in range(n)])


def _any(mask: ca.SX) -> ca.SX:
    out = mask[0]
    for j in range(1, mask.size1()):
        out = ca.logic_or(out, mask[j])
    return out


def _all(mask: ca.SX) -> ca.SX:
    out = mask[0]
    for j in range(1, mask.size1()):
        out = ca.logic_and(out, mask[j])
    return out


def _clip(u: ca.SX, lo: ca.SX, hi: ca.SX) -> ca.SX:
    return ca.fmin(ca.fmax(u, lo), hi)


# ---------------------------------------------------------------------------------------------
# The allocation problem in SX: constants, fault-updated data, the free-set subproblem.
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Constants:
    """The constants of the generated function (the vehicle's part of the problem)."""

    B: np.ndarray
    Wv: np.ndarray
    Wu: np.ndarray
    u_pref: np.ndarray
    wu_diag: np.ndarray | None

    @classmethod
    def build(cls, B: np.ndarray, Wv: np.ndarray | None, Wu: np.ndarray | None,
              u_pref: np.ndarray | None) -> _Constants:
        problem = AllocationProblem(B, -1.0, 1.0, Wv=Wv, Wu=Wu, u_pref=u_pref)  # validation
        d = np.diag(problem.Wu)
        diagonal = np.array_equal(problem.Wu, np.diag(d))
        return cls(B=problem.B, Wv=problem.Wv, Wu=problem.Wu, u_pref=problem.u_pref,
                   wu_diag=d.copy() if diagonal else None)

    @property
    def shape(self) -> tuple[int, int]:
        return self.B.shape


@dataclass(frozen=True)
class _Faulted:
    """Health-dependent data of one call (SX), as :class:`~allocation.base.Allocator` keeps it
    after ``set_health``.

    For a diagonal ``Wu`` (the usual case) the effort weighting is kept as the vectors
    ``w2 = diag(Wu_eff)^2`` and ``inv_w2 = 1 / w2`` and products with ``A = Wv B diag(l_c)``
    use the constant ``Wv B``, so that an iteration costs a few hundred operations; a general
    ``Wu`` takes the dense path (``Wu_eff`` and ``A`` as matrices).
    """

    c: _Constants
    v: ca.SX
    l_c: ca.SX
    healthy: ca.SX
    lo: ca.SX
    hi: ca.SX
    fixed: ca.SX
    target: ca.SX  # Wv v
    A: ca.SX  # Wv (B diag(l_c)), entries rounded as in Python
    w2: ca.SX | None
    inv_w2: ca.SX | None
    Wu_eff: ca.SX | None

    @classmethod
    def build(cls, c: _Constants, v: ca.SX, l_c: ca.SX, umin: ca.SX, umax: ca.SX) -> _Faulted:
        m = c.shape[1]
        healthy = l_c >= FAILED_BELOW
        failed = 1 - healthy
        pin = _clip(ca.DM(c.u_pref), umin, umax)
        lo = healthy * umin + failed * pin  # exact: one term is 0
        hi = healthy * umax + failed * pin
        # effective_Wu: weights divided by sqrt(l_cj / l_min), l_min the lowest working health
        # (health <= 1, so starting the minimum at 1 also covers "no motor works": scale 1).
        working = healthy * l_c + failed  # failed motors: 1
        l_min = ca.SX(1)
        for j in range(m):
            l_min = ca.fmin(l_min, working[j])
        scale = working / l_min
        target = _const_times(c.Wv, v)
        A = _const_times(c.Wv, ca.mtimes(ca.DM(c.B), ca.diag(l_c)))
        if c.wu_diag is not None:
            wu2 = ca.DM(c.wu_diag ** 2)
            return cls(c, v, l_c, healthy, lo, hi, lo == hi, target, A, wu2 / scale,
                       scale / wu2, None)
        Wu_eff = ca.mtimes(ca.DM(c.Wu), ca.diag(1 / ca.sqrt(scale)))
        return cls(c, v, l_c, healthy, lo, hi, lo == hi, target, A, None, None, Wu_eff)

    @property
    def diagonal(self) -> bool:
        return self.w2 is not None

    def apply(self, u: ca.SX) -> ca.SX:
        """``A u`` with ``A = Wv B diag(l_c)``."""
        return ca.mtimes(self.A, u)

    def apply_t(self, y: ca.SX) -> ca.SX:
        """``A' y``."""
        return ca.mtimes(self.A.T, y)

    def matrix(self) -> ca.SX:
        """``A`` as a (k x m) SX matrix."""
        return self.A

    def effort(self, z: ca.SX) -> ca.SX:
        """``W z`` with the effort Hessian ``W = Wu_eff' Wu_eff``."""
        if self.diagonal:
            return self.w2 * z
        return ca.mtimes(self.effort_hessian(), z)

    def effort_hessian(self) -> ca.SX:
        """``W = Wu_eff' Wu_eff``."""
        if self.diagonal:
            return ca.diag(self.w2)
        return ca.mtimes(self.Wu_eff.T, self.Wu_eff)

    def gram(self, q: ca.SX) -> ca.SX:
        """``A diag(q) A'``."""
        return _half_product(ca.mtimes(self.A, ca.diag(q)), self.A)

    def free_metric(self, u: ca.SX, free: ca.SX,
                    qcat_rows: bool) -> tuple[ca.SX | None, ca.SX, ca.SX]:
        """``(Hinv, x0, u + x0)`` for a general Wu: the inverse effort Hessian of the free block
        (zero elsewhere) and the move of the free commands to their effort optimum, the others
        held at ``u``. With ``qcat_rows`` (RPI) the effort of a free set is
        ``|Wu_F (u - u_pref)|`` over the rows of the free motors, as in ``cgi_alloc``;
        otherwise (WLS) ``|Wu (u - u_pref)|``. The two agree for diagonal Wu, where ``Hinv``
        is None (the diagonal is ``free * inv_w2``) and ``u + x0`` puts the free commands at
        u_pref.
        """
        ud = ca.DM(self.c.u_pref)
        m = free.size1()
        if self.diagonal:
            return None, free * (ud - u), free * ud + (1 - free) * u
        if qcat_rows:
            m_inv = ca.solve(_masked(self.Wu_eff, free), ca.SX.eye(m))
            m_inv_d = ca.mtimes(m_inv, ca.diag(free))
            x0 = ca.mtimes(m_inv, free * ca.mtimes(self.Wu_eff, ud - u))
            return ca.mtimes(m_inv_d, m_inv_d.T), x0, u + x0
        d = ca.diag(free)
        W = self.effort_hessian()
        h_inv = ca.mtimes(d, ca.mtimes(ca.solve(_masked(W, free), ca.SX.eye(m)), d))
        x0 = ca.mtimes(h_inv, ca.mtimes(W, ud - u))
        return h_inv, x0, u + x0

    def _solve_free(self, h_inv: ca.SX | None, free: ca.SX, rhs: ca.SX, reg: ca.SX | float,
                    tol: float) -> tuple[ca.SX, ca.SX, ca.SX]:
        """``(Hinv A' y, y, N y)`` with ``y = (A Hinv A' + reg I + N)^-1 rhs``."""
        if h_inv is None:
            A_h = ca.mtimes(self.A, ca.diag(free * self.inv_w2))
            y, n_y = _gram_solve(_half_product(A_h, self.A), rhs, reg, tol)
            return ca.mtimes(A_h.T, y), y, n_y
        A = self.matrix()
        A_h = ca.mtimes(A, h_inv)
        y, n_y = _gram_solve(ca.mtimes(A_h, A.T), rhs, reg, tol)
        return ca.mtimes(A_h.T, y), y, n_y

    def subproblem(self, u: ca.SX, free: ca.SX, reg: ca.SX | float, qcat_rows: bool,
                   tol: float) -> tuple[ca.SX, ca.SX, ca.SX]:
        """Minimiser over the free commands, the others held at ``u``.

        Minimises ``|Wu (u - u_pref)|^2 + (1/reg) |Wv (B_eff u - v)|^2`` (reg = 0: the
        minimum-effort least-squares solution, the step of ``cgi_alloc``) as
        ``u + x0 + Hinv A' y``, ``y = (A Hinv A' + reg I + N)^-1 (Wv v - A (u + x0))``, with
        ``Hinv`` and ``x0`` of :meth:`free_metric`.

        Returns
        -------
        tuple
            ``(u_opt, y, N y)``; ``Wv v - A u_opt = reg y + N y``.
        """
        h_inv, _, moved = self.free_metric(u, free, qcat_rows)
        step, y, n_y = self._solve_free(h_inv, free, self.target - self.apply(moved), reg, tol)
        return moved + step, y, n_y

    def refine(self, u: ca.SX, free: ca.SX, gamma: ca.SX, tol: float) -> ca.SX:
        """One step of iterative refinement of a WLS solution over the free commands.

        ``u + (W_FF + gamma A_F' A_F)^-1 g_F`` with the gradient
        ``g = gamma A' (Wv v - A u) + W (u_pref - u)`` computed from the data (the refinement of
        :func:`~allocation.wls.wls_active_set`), the inverse in Woodbury form
        ``Hinv - Hinv A' (A Hinv A' + I/gamma)^-1 A Hinv``.
        """
        h_inv, _, _ = self.free_metric(u, free, False)
        g = (gamma * self.apply_t(self.target - self.apply(u))
             + self.effort(ca.DM(self.c.u_pref) - u))
        h_g = free * self.inv_w2 * g if h_inv is None else ca.mtimes(h_inv, g)
        correction, _, _ = self._solve_free(h_inv, free, self.apply(h_g), 1 / gamma, tol)
        return u + h_g - correction

    def achieved(self, u: ca.SX) -> ca.SX:
        return ca.mtimes(ca.mtimes(ca.DM(self.c.B), ca.diag(self.l_c)), u)


def _const_times(M: np.ndarray, x: ca.SX) -> ca.SX:
    """``M x`` for a constant matrix (CasADi drops the products with zero entries)."""
    return ca.mtimes(ca.DM(M), x)


def _symbols(k: int, m: int, extra: Sequence[str] = ()) -> dict[str, ca.SX]:
    sizes = {"v": k, "l_c": m, "umin": m, "umax": m, "u_prev": m}
    return {name: ca.SX.sym(name, sizes[name]) for name in (*_INPUTS, *extra)}


def _function(name: str, inputs: dict[str, ca.SX], u: ca.SX, faulted: _Faulted,
              iterations: ca.SX, converged: ca.SX) -> ca.Function:
    u = _clip(u, faulted.lo, faulted.hi)
    return ca.Function(name, list(inputs.values()),
                       [u, faulted.achieved(u), iterations, converged],
                       list(inputs), list(_OUTPUTS))


def _start(faulted: _Faulted) -> ca.SX:
    """Fixed motors at their limit, free ones at u_pref (the start of ``cgi_alloc``)."""
    return ca.if_else(faulted.fixed, faulted.lo, ca.DM(faulted.c.u_pref))


# ---------------------------------------------------------------------------------------------
# Public builders.
# ---------------------------------------------------------------------------------------------

def wpi_function(
    B: np.ndarray,
    *,
    Wv: np.ndarray | None = None,
    Wu: np.ndarray | None = None,
    u_pref: np.ndarray | None = None,
    float32: bool = False,
    name: str = "alloc_wpi",
) -> ca.Function:
    """Weighted pseudo-inverse (6-13), fault-updated and clipped (:class:`WeightedPseudoInverse`).

    Parameters
    ----------
    B
        Nominal effectiveness (k x m).
    Wv, Wu, u_pref
        Axis priority, actuator weighting and preferred command, as in
        :class:`~allocation.problem.AllocationProblem` (identity, identity, zeros).
    float32
        Tolerances for single-precision generated code.
    name
        Name of the function (and of its C symbol).

    Returns
    -------
    casadi.Function
        ``(v, l_c, umin, umax) -> (u, v_achieved, iterations, converged)``. The free motors
        are the working ones (``l_c >= 1e-6``), as in Python; iterations is 1.
    """
    c = _Constants.build(B, Wv, Wu, u_pref)
    k, m = c.shape
    x = _symbols(k, m)
    f = _Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
    start = ca.if_else(f.healthy, ca.DM(c.u_pref), f.lo)
    u, _, _ = f.subproblem(start, f.healthy, 0.0, True, tolerances(float32).rank)
    return _function(name, x, u, f, ca.SX(1), ca.SX(1))


def rpi_function(
    B: np.ndarray,
    *,
    Wv: np.ndarray | None = None,
    Wu: np.ndarray | None = None,
    u_pref: np.ndarray | None = None,
    max_iter: int | None = None,
    early_exit: bool = False,
    float32: bool = False,
    name: str = "alloc_rpi",
) -> ca.Function:
    """Redistributed pseudo-inverse, QCAT ``cgi_alloc`` (:class:`RedistributedPseudoInverse`).

    The cascade of :func:`~allocation.pseudo_inverse.cascading_inverse` unrolled into
    ``min(max_iter, m)`` passes (each pass fixes at least one motor, so m always suffice), each
    after the first taken only while a free motor violated its limits, selected by 0/1 masks
    and ``if_else``: the generated code is branch-free and takes the same time for every demand.

    Parameters
    ----------
    B, Wv, Wu, u_pref, float32, name
        See :func:`wpi_function`.
    max_iter
        Largest number of pseudo-inverse solutions (default and upper bound: m).
    early_exit
        Skip the passes that are not needed: each pass after the first sits in the ``else``
        branch of a CasADi ``Switch`` (an ``if`` in C) on "done", so the time grows with the
        passes taken (at most ``max_iter``) instead of always being that of all of them.

    Returns
    -------
    casadi.Function
        ``(v, l_c, umin, umax) -> (u, v_achieved, iterations, converged)``; iterations is the
        number of pseudo-inverse solutions (0 if no motor is free), converged is 1.

    Notes
    -----
    The motors fixed from the start are those with ``lo == hi`` after pinning the failed ones,
    the rule of ``cascading_inverse`` (and of the Python allocator under a rate limit). Without
    one, the Python allocator takes its first pass with the working motors free, which differs
    only for a working motor with ``umin == umax``.
    """
    c = _Constants.build(B, Wv, Wu, u_pref)
    k, m = c.shape
    passes = m if max_iter is None else min(int(max_iter), m)
    if passes < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    tol = tolerances(float32).rank
    x = _symbols(k, m)
    f = _Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
    free = ca.logic_not(f.fixed)
    any_free = _any(free)
    u, _, _ = f.subproblem(_start(f), free, 0.0, True, tol)
    u = ca.if_else(any_free, u, f.lo)
    state0 = ca.vertcat(u, free, any_free, ca.logic_not(any_free))
    if not early_exit:
        final = state0
        for _ in range(passes - 1):
            final = _cascade_step(f, final, tol)
        return _function(name, x, final[:m], f, final[2 * m], ca.SX(1))
    s = ca.SX.sym("state", 2 * m + 2)
    p = ca.SX.sym("p", k + 3 * m)
    fs = _Faulted.build(c, p[:k], p[k:k + m], p[k + m:k + 2 * m], p[k + 2 * m:])
    step = ca.Function(f"{name}_pass", [s, p], [_cascade_step(fs, s, tol)],
                       ["state", "p"], ["state_next"])
    pre = ca.Function(f"{name}_first", list(x.values()), [state0, ca.vertcat(*x.values())])
    end = ca.SX.sym("final", 2 * m + 2)
    post = _function(f"{name}_finish", {**x, "final": end}, end[:m], f, end[2 * m], ca.SX(1))
    inputs = [ca.MX.sym(n, sym.sparsity()) for n, sym in x.items()]
    loop = _early_exit_loop(step, passes - 1, 2 * m + 1, name) if passes > 1 else None
    first, p_mx = pre(*inputs)
    last = loop(first, p_mx) if loop is not None else first
    return ca.Function(name, inputs, list(post(*inputs, last)), list(x), list(_OUTPUTS))


def _cascade_step(f: _Faulted, state: ca.SX, tol: float) -> ca.SX:
    """One step of the cascade on ``state = (u, free, iterations, done)``: fix the violating
    free motors at their limits and, unless nothing violated or nothing is free, solve again
    over the remaining free motors.

    A finished state comes back unchanged without a test on "done": its commands are within
    the limits, so nothing violates and the step stops again.
    """
    m = f.c.shape[1]
    u, free, iterations = state[:m], state[m:2 * m], state[2 * m]
    violated = free * ca.logic_or(u < f.lo, u > f.hi)
    u = _clip(u, f.lo, f.hi)
    free = free * ca.logic_not(violated)
    stop = ca.logic_or(ca.logic_not(_any(violated)), ca.logic_not(_any(free)))
    u_next, _, _ = f.subproblem(u, free, 0.0, True, tol)
    return ca.vertcat(ca.if_else(stop, u, u_next), free, iterations + 1 - stop, stop)


def _error_weight(f: _Faulted, gamma: float, normalize: bool, tol: float) -> ca.SX:
    """:func:`~allocation.problem.error_weight` in SX (eigenvalues of the Gram matrix)."""
    if not normalize:
        return ca.SX(gamma)
    smallest, found = _smallest_nonzero_eigenvalue(f.gram(f.healthy), tol)
    return ca.if_else(found, gamma / ca.if_else(found, smallest, 1), gamma)


def _check_options(gamma: float, max_iter: int) -> float:
    if not (math.isfinite(gamma) and gamma > 0):
        raise ValueError(f"gamma must be positive and finite, got {gamma}")
    if max_iter < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    return float(gamma)


@dataclass(frozen=True)
class _ActiveSet:
    """The primal active set of :func:`~allocation.wls.wls_active_set` on the WLS problem.

    The state is ``(u[m], w[m], iterations, done, converged)`` with the working set ``w``
    (-1 lower bound, +1 upper, 0 free; 0 for pinned motors, which are never free). The
    parameters of an iteration are ``(v, l_c, umin, umax, gamma, multiplier tolerance)``.
    """

    c: _Constants
    tol: Tolerances
    max_iter: int
    name: str

    @property
    def n_state(self) -> int:
        return 2 * self.c.shape[1] + 3

    def initial(self, f: _Faulted, start: ca.SX, working: ca.SX) -> ca.SX:
        """The state for a feasible ``start`` and its working set."""
        done = ca.logic_not(_any(ca.logic_not(f.fixed)))
        return ca.vertcat(start, ca.if_else(f.fixed, 0, working), 0, done, done)

    def parameters(self, x: dict[str, ca.SX], f: _Faulted, gamma: ca.SX) -> ca.SX:
        """Iteration parameters for the inputs ``x``; the multiplier tolerance is Python's,
        ``tol * max(1, max |c|)`` of the reduced problem (pinned motors moved to the
        right-hand side of ``c = gamma A' Wv v + W u_pref``)."""
        m = self.c.shape[1]
        lo_p = f.fixed * f.lo
        c_red = (gamma * f.apply_t(f.target - f.apply(lo_p))
                 + f.effort(ca.DM(self.c.u_pref) - lo_p))
        scale = ca.SX(1)
        for j in range(m):
            scale = ca.if_else(f.fixed[j], scale, ca.fmax(scale, ca.fabs(c_red[j])))
        return ca.vertcat(x["v"], x["l_c"], x["umin"], x["umax"], gamma,
                          self.tol.multiplier * scale)

    def iteration(self) -> ca.Function:
        """``state_next = iteration(state, p)``; a finished state is returned unchanged."""
        k, m = self.c.shape
        c = self.c
        s = ca.SX.sym("state", self.n_state)
        p = ca.SX.sym("p", k + 3 * m + 2)
        f = _Faulted.build(c, p[:k], p[k:k + m], p[k + m:k + 2 * m], p[k + 2 * m:k + 3 * m])
        gamma, lam_tol = p[k + 3 * m], p[k + 3 * m + 1]
        u, w, it, done = s[:m], s[m:2 * m], s[2 * m], s[2 * m + 1]
        free = ca.logic_and(ca.logic_not(f.fixed), w == 0)
        u_opt, y, n_y = f.subproblem(u, free, 1 / gamma, False, self.tol.rank)
        step = u_opt - u
        any_out = _any(free * ca.logic_or(u_opt < f.lo, u_opt > f.hi))
        # No bound crossed: the multipliers at u_opt, from the exact residual of the
        # subproblem, gamma (Wv v - A u_opt) = y + gamma N y (no cancellation).
        error_part = f.apply_t(y + gamma * n_y)
        effort_part = f.effort(ca.DM(c.u_pref) - u_opt)
        g = error_part + effort_part
        lam = w * g
        if self.tol.gradient_scaled:
            size = ca.SX(1)
            for j in range(m):
                size = ca.fmax(size, ca.fabs(error_part[j]) + ca.fabs(effort_part[j]))
            lam_tol = self.tol.multiplier * size
        optimal = _all(lam >= -lam_tol)
        release = _first_argmin(lam, ca.SX.ones(m))
        w_free = ca.if_else(optimal, w, ca.if_else(release, 0, w))
        # A bound crossed: step to the first one and add it to the working set.
        down, up = free * (step < 0), free * (step > 0)
        moving = ca.logic_or(down, up)
        safe = ca.if_else(moving, step, 1)
        ratio = ca.if_else(down, (f.lo - u) / safe, (f.hi - u) / safe)
        hit = _first_argmin(ratio, moving)
        alpha = ca.fmin(ca.fmax(ca.dot(hit, ratio), 0), 1)
        hit_up = ca.dot(hit, step) > 0
        u_hit = ca.if_else(hit, ca.if_else(hit_up, f.hi, f.lo), u + alpha * step)
        w_hit = ca.if_else(hit, ca.if_else(hit_up, 1, -1), w)
        converged = ca.logic_and(ca.logic_not(any_out), optimal)
        it_next = it + 1
        new = ca.vertcat(ca.if_else(any_out, u_hit, u_opt), ca.if_else(any_out, w_hit, w_free),
                         it_next, ca.logic_or(converged, it_next >= self.max_iter), converged)
        return ca.Function(f"{self.name}_iteration", [s, p], [ca.if_else(done, s, new)],
                           ["state", "p"], ["state_next"])

    def finish(self, f: _Faulted, state: ca.SX, gamma: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        """``(u, iterations, converged)``: converged with free motors, one refinement step
        (as :func:`~allocation.wls.wls_active_set`)."""
        m = self.c.shape[1]
        u, w, converged = state[:m], state[m:2 * m], state[2 * m + 2]
        free = ca.logic_and(ca.logic_not(f.fixed), w == 0)
        if self.tol.refine:
            refined = f.refine(u, free, gamma, self.tol.rank)
            u = ca.if_else(ca.logic_and(converged, _any(free)), refined, u)
        return u, state[2 * m], converged

    def loop(self, early_exit: bool) -> ca.Function:
        """``state -> state`` after at most ``max_iter`` iterations."""
        iteration = self.iteration()
        if early_exit:
            return _early_exit_loop(iteration, self.max_iter, 2 * self.c.shape[1] + 1,
                                    self.name)
        s = ca.SX.sym("state", self.n_state)
        p = ca.SX.sym("p", iteration.size1_in(1))
        out = s
        for _ in range(self.max_iter):
            out = iteration(out, p)
        return ca.Function(f"{self.name}_loop", [s, p], [out])


def wls_function(
    B: np.ndarray,
    *,
    Wv: np.ndarray | None = None,
    Wu: np.ndarray | None = None,
    u_pref: np.ndarray | None = None,
    gamma: float = 1e6,
    normalize_gamma: bool = True,
    max_iter: int = 100,
    early_exit: bool = True,
    float32: bool = False,
    name: str = "alloc_wls",
) -> ca.Function:
    """Weighted least squares by the primal active set of QCAT ``wls_alloc``
    (:class:`~allocation.wls.WLSActiveSet`).

    Minimises ``|Wu_eff (u - u_pref)|^2 + gamma |Wv (B_eff u - v)|^2`` on the limits with the
    iteration of :func:`~allocation.wls.wls_active_set`: the same start and working set (the
    bounds ``u_prev``, clipped, lies on), subproblem, ratio test, multiplier test with its
    tolerance, tie-breaking and final refinement step. The subproblems are solved in the
    Woodbury form (see the module docstring) and the multipliers taken from their exact
    residual, so no normal equations (condition ~1e9 at gamma = 1e6) are formed.

    Parameters
    ----------
    B, Wv, Wu, u_pref, float32, name
        See :func:`wpi_function`.
    gamma, normalize_gamma
        Error weight and its normalisation, as in :class:`~allocation.wls.WLSActiveSet`.
    max_iter
        Iteration cap (Python: 100).
    early_exit
        Stop iterating once converged: iteration i + 1 sits in the ``else`` branch of a CasADi
        ``Switch`` on "done" after iteration i, so the time grows with the iterations taken and
        is bounded by ``max_iter`` of them. False evaluates all ``max_iter`` iterations
        branch-free (constant time; practical for small caps only).

    Returns
    -------
    casadi.Function
        ``(v, l_c, umin, umax, u_prev) -> (u, v_achieved, iterations, converged)``.

    Notes
    -----
    Single precision resolves the trade-off between error and effort only while
    ``eps gamma_eff`` is small; at gamma = 1e6 (``gamma_eff ~ 3e6`` on the octorotor,
    ``eps gamma_eff ~ 0.2``) an unattainable demand can end on a different active set than in
    double precision, with commands far apart but a cost within ~1e-5 of the optimum (a few
    cases in 1000). Attainable demands are accurate to ~1e-5 of the range.
    """
    gamma = _check_options(gamma, max_iter)
    c = _Constants.build(B, Wv, Wu, u_pref)
    k, m = c.shape
    tol = tolerances(float32)
    active = _ActiveSet(c, tol, int(max_iter), name)
    x = _symbols(k, m, ("u_prev",))
    f = _Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
    gamma_eff = _error_weight(f, gamma, normalize_gamma, tol.eigen)
    start = _clip(x["u_prev"], f.lo, f.hi)
    working = ca.if_else(start <= f.lo, -1, ca.if_else(start >= f.hi, 1, 0))
    pre = ca.Function(f"{name}_start", list(x.values()),
                      [active.initial(f, start, working), active.parameters(x, f, gamma_eff),
                       gamma_eff])
    final, g_sym = ca.SX.sym("final", active.n_state), ca.SX.sym("gamma")
    post = _function(f"{name}_finish", {**x, "final": final, "gamma": g_sym},
                     *_finish_outputs(active, f, final, g_sym))
    loop = active.loop(early_exit)
    inputs = [ca.MX.sym(n, sym.sparsity()) for n, sym in x.items()]
    state0, params, gamma_mx = pre(*inputs)
    outputs = post(*inputs, loop(state0, params), gamma_mx)
    return ca.Function(name, inputs, list(outputs), list(x), list(_OUTPUTS))


def _finish_outputs(active: _ActiveSet, f: _Faulted, state: ca.SX,
                    gamma: ca.SX) -> tuple[ca.SX, _Faulted, ca.SX, ca.SX]:
    u, iterations, converged = active.finish(f, state, gamma)
    return u, f, iterations, converged


def _early_exit_loop(step: ca.Function, n: int, done_index: int, name: str) -> ca.Function:
    """``state -> state`` after up to ``n`` calls of ``step(state, p)``, stopping once
    ``state[done_index]`` is set.

    A ``Switch`` on "done" (an ``if`` in C) guards each call; the calls are grouped in blocks
    of about ``sqrt(n)``, each guarded by one more ``Switch``, so that once converged at most
    ~2 sqrt(n) tests remain. The chain is sequential (not nested), which keeps the work memory
    of the generated code at that of a few iterations.
    """
    s = ca.MX.sym("state", step.size1_in(0))
    p = ca.MX.sym("p", step.size1_in(1))
    stay = ca.Function(f"{name}_stay", [s, p], [s])
    guarded = ca.Function.if_else(f"{name}_guard", stay, step)
    size = max(1, math.isqrt(n))
    blocks: dict[int, ca.Function] = {}

    def block(length: int) -> ca.Function:
        if length not in blocks:
            out = s
            for _ in range(length):
                out = guarded(out[done_index], out, p)
            body = ca.Function(f"{name}_block{length}", [s, p], [out])
            blocks[length] = ca.Function.if_else(f"{name}_skip{length}", stay, body)
        return blocks[length]

    out, left = s, n
    while left > 0:
        length = min(size, left)
        out = block(length)(out[done_index], out, p)
        left -= length
    return ca.Function(f"{name}_loop", [s, p], [out])


def qp_function(
    B: np.ndarray,
    *,
    Wv: np.ndarray | None = None,
    Wu: np.ndarray | None = None,
    u_pref: np.ndarray | None = None,
    gamma: float = 1e6,
    normalize_gamma: bool = True,
    max_iter: int = 100,
    finish_max_iter: int = 100,
    float32: bool = False,
    name: str = "alloc_qp",
) -> ca.Function:
    """The WLS problem as a QP solved by CasADi's ``qrqp``, then finished exactly by the
    active set (:class:`~allocation.qp.QPAllocator` with OSQP and its active-set finish).

    The QP is the lifted problem of :mod:`allocation.qp` with the weighted error as a variable,
    its cost divided by gamma for qrqp (which does not equilibrate): ``x = (u, e)``,
    ``min 1/(2 gamma) (u - u_pref)' W (u - u_pref) + 1/2 e'e`` subject to
    ``Wv B_eff u - e = Wv v`` and the (pinned) limits, ``W = Wu_eff' Wu_eff``. (Of the scalings
    tried on 8000 random octorotor problems this one never made qrqp fail; with the cost of
    :mod:`allocation.qp` or with ``sqrt(gamma)`` in the constraint it fails on 0.5-1 %.)
    qrqp still declares convergence at points that violate the bounds or the optimality
    conditions on about one problem in ten, so its solution, as OSQP's in Python, only starts
    the exact active-set finish of :func:`~allocation.qp.active_set_finish` (the bounds within
    1e-6 of the range form the working set; one iteration when qrqp was right).

    Parameters
    ----------
    B, Wv, Wu, u_pref, name
        See :func:`wpi_function`.
    float32
        Not supported (ValueError): qrqp's generated code does not work with ``float``.
    gamma, normalize_gamma
        Error weight and its normalisation, as in :class:`~allocation.qp.QPAllocator`.
    max_iter
        qrqp iteration cap.
    finish_max_iter
        Iteration cap of the active-set finish (Python: 100).

    Returns
    -------
    casadi.Function
        ``(v, l_c, umin, umax) -> (u, v_achieved, iterations, converged)``; iterations and
        converged are those of the finish. When qrqp itself fails (it reports no search
        direction or reaches its cap), the generated function returns a nonzero status, as
        CasADi functions do; the caller then falls back (the Python allocators use the
        redistributed pseudo-inverse).
    """
    gamma = _check_options(gamma, max_iter)
    if float32:
        raise ValueError("qrqp does not run in single precision (CasADi 3.8: its generated code "
                         "fails even on a 3-variable QP with casadi_real float); use wls")
    c = _Constants.build(B, Wv, Wu, u_pref)
    k, m = c.shape
    tol = tolerances(float32)
    active = _ActiveSet(c, tol, int(finish_max_iter), name)
    x = _symbols(k, m)
    f = _Faulted.build(c, x["v"], x["l_c"], x["umin"], x["umax"])
    gamma_eff = _error_weight(f, gamma, normalize_gamma, tol.eigen)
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
        "print_iter": False, "print_header": False, "print_info": False, "max_iter": max_iter,
        "constr_viol_tol": tol.qp, "dual_inf_tol": tol.qp, "error_on_fail": False,
    })
    pre = ca.Function(f"{name}_data", list(x.values()), [*data, gamma_eff], [*x], [*names, "g_e"])
    # The finish starts from the qrqp solution snapped to the bounds it (nearly) lies on.
    u_qp = ca.SX.sym("u_qp", m)
    g_sym = ca.SX.sym("gamma")
    start = _clip(u_qp, f.lo, f.hi)
    near = 1e-6 * (f.hi - f.lo)
    working = ca.if_else(start <= f.lo + near, -1, ca.if_else(start >= f.hi - near, 1, 0))
    start = ca.if_else(working < 0, f.lo, ca.if_else(working > 0, f.hi, start))
    middle = ca.Function(f"{name}_warm", [*x.values(), u_qp, g_sym],
                         [active.initial(f, start, working), active.parameters(x, f, g_sym)])
    final = ca.SX.sym("final", active.n_state)
    post = _function(f"{name}_finish", {**x, "final": final, "gamma": g_sym},
                     *_finish_outputs(active, f, final, g_sym))
    inputs = [ca.MX.sym(n, sym.sparsity()) for n, sym in x.items()]
    *qp_data, gamma_mx = pre(*inputs)
    sol = solver(**dict(zip(names, qp_data, strict=True)))
    state0, params = middle(*inputs, sol["x"][:m], gamma_mx)
    outputs = post(*inputs, active.loop(True)(state0, params), gamma_mx)
    return ca.Function(name, inputs, list(outputs), list(x), list(_OUTPUTS))


_BUILDERS: Mapping[str, Callable[..., ca.Function]] = MappingProxyType({
    "wpi": wpi_function, "rpi": rpi_function, "wls": wls_function, "qp": qp_function,
})


def allocation_function(method: str, problem: AllocationProblem, *, float32: bool = False,
                        name: str | None = None, **options) -> ca.Function:
    """The CasADi allocator of ``method`` for the constants of ``problem``.

    Parameters
    ----------
    method
        One of :data:`ALLOCATION_METHODS`.
    problem
        Supplies ``B``, ``Wv``, ``Wu`` and ``u_pref`` (its limits and health are inputs of the
        function, not constants).
    float32
        Tolerances for single-precision code.
    name
        Function name (default ``alloc_<method>``).
    **options
        Passed to the builder (``gamma``, ``normalize_gamma``, ``max_iter``, ``early_exit``).
    """
    if method not in _BUILDERS:
        raise ValueError(f"no CasADi transcription of allocation method {method!r}; choose one "
                         f"of {', '.join(ALLOCATION_METHODS)}")
    return _BUILDERS[method](problem.B, Wv=problem.Wv, Wu=problem.Wu, u_pref=problem.u_pref,
                             float32=float32, name=name or f"alloc_{method}", **options)
