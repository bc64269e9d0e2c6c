"""Small dense linear algebra on CasADi SX scalars, branch-free, for the generated allocators.

Solves, factorisations, eigenvalues and selections written with ``if_else`` and 0/1 masks
instead of branches, so that they code-generate to straight-line C; plus the early-exit loop
that turns an iteration into a chain of CasADi ``Switch`` calls. Pseudo-inverses of the
possibly rank-deficient free-motor effectiveness are taken without an SVD by completing the
Gram matrix on its null space (:func:`null_completion`, :func:`gram_solve`); the derivation is
in docs/theory.md, "Generated allocators". This module imports nothing from the package.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = [
    "CholeskyFactor",
    "all_true",
    "any_true",
    "cholesky_solve",
    "clip",
    "const_times",
    "desaturation_gain_sx",
    "early_exit_loop",
    "entries",
    "first_argmin",
    "gram_factor",
    "gram_solve",
    "half_product",
    "masked",
    "null_completion",
    "smallest_nonzero_eigenvalue",
]


def entries(M: ca.SX) -> list[list[ca.SX]]:
    """The entries of ``M`` as nested lists of scalars."""
    return [[M[i, j] for j in range(M.size2())] for i in range(M.size1())]


@dataclass(frozen=True)
class CholeskyFactor:
    """``M = L L'`` of a symmetric positive definite ``M`` (no pivoting), as SX scalars: the
    entries ``L[i][j]`` below the diagonal and its diagonal ``diag[j]``.

    Kept as an object (and packed into a vector, :meth:`packed`) so that a caller can solve
    another right-hand side with a factor computed elsewhere: the same operations on the same
    numbers as factoring again. The substitutions divide by the diagonal: CasADi rewrites
    ``x * (1 / d)`` as ``x / d`` in an expression, so a product with a stored reciprocal
    would round differently from the same solve on a factor that is still an expression.
    """

    lower: tuple[tuple[ca.SX, ...], ...]  # lower[i][j] = L[i][j] for j < i
    diag: tuple[ca.SX, ...]

    @classmethod
    def of(cls, M: ca.SX) -> CholeskyFactor:
        """The factor of ``M``."""
        n = M.size1()
        a = entries(M)
        L = [[ca.SX(0)] * n for _ in range(n)]
        diag = [ca.SX(0)] * n
        for j in range(n):
            diag[j] = ca.sqrt(a[j][j] - sum((L[j][p] * L[j][p] for p in range(j)), ca.SX(0)))
            for i in range(j + 1, n):
                L[i][j] = (a[i][j] - sum((L[i][p] * L[j][p] for p in range(j)), ca.SX(0))
                           ) / diag[j]
        return cls(tuple(tuple(L[i][:i]) for i in range(n)), tuple(diag))

    @staticmethod
    def size(n: int) -> int:
        """Length of :meth:`packed` for an ``n x n`` matrix."""
        return n * (n + 1) // 2

    def packed(self) -> ca.SX:
        """The entries below the diagonal, row by row, then the diagonal."""
        return ca.vertcat(*[x for row in self.lower for x in row], *self.diag)

    @classmethod
    def unpacked(cls, p: ca.SX, n: int) -> CholeskyFactor:
        """The factor whose :meth:`packed` vector is ``p``."""
        rows, at = [], 0
        for i in range(n):
            rows.append(tuple(p[at + j] for j in range(i)))
            at += i
        return cls(tuple(rows), tuple(p[at + j] for j in range(n)))

    def solve(self, b: ca.SX) -> ca.SX:
        """``M^-1 b`` by forward and back substitution."""
        L, d, n = self.lower, self.diag, len(self.diag)
        y = [ca.SX(0)] * n
        for i in range(n):
            y[i] = (b[i] - sum((L[i][p] * y[p] for p in range(i)), ca.SX(0))) / d[i]
        x = [ca.SX(0)] * n
        for i in reversed(range(n)):
            x[i] = (y[i] - sum((L[p][i] * x[p] for p in range(i + 1, n)), ca.SX(0))) / d[i]
        return ca.vertcat(*x)


def cholesky_solve(M: ca.SX, b: ca.SX) -> ca.SX:
    """``M^-1 b`` for a symmetric positive definite ``M`` (Cholesky, no pivoting)."""
    return CholeskyFactor.of(M).solve(b)


def null_completion(G: ca.SX, tol: float) -> ca.SX:
    """A positive semidefinite ``N`` with ``range(N) = null(G)`` for a PSD Gram matrix ``G``.

    A semidefinite LDL' factorisation without pivoting: pivot j counts as zero when it is at
    most ``tol * G_jj`` (row j of the factor depends on the previous ones); its column of L is
    then e_j. For each zero pivot, ``z_j = L^-T e_j`` satisfies ``G z_j = L D e_j = 0``. The
    ``z_j`` span ``null(G)``, and ``N = s sum z_j z_j'`` with ``s = trace(G) / k`` (1 if G = 0)
    puts the eigenvalues of ``G + N`` on the null space at the scale of the others. The zero
    pivots are 0/1 masks that multiply (all values are finite, so this is exact).
    """
    k = G.size1()
    g = entries(G)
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


def gram_factor(G: ca.SX, reg: ca.SX | float, tol: float) -> tuple[CholeskyFactor, ca.SX]:
    """The Cholesky factor of ``G + reg I + N`` and ``N`` (:func:`null_completion`)."""
    k = G.size1()
    N = null_completion(G, tol)
    M = G + N if isinstance(reg, float) and reg == 0.0 else G + reg * ca.SX.eye(k) + N
    return CholeskyFactor.of(M), N


def gram_solve(G: ca.SX, rhs: ca.SX, reg: ca.SX | float, tol: float) -> tuple[ca.SX, ca.SX]:
    """``y = (G + reg I + N)^-1 rhs`` with ``N`` of :func:`null_completion`, and ``N y``.

    ``A' y`` is ``A' (G + reg I)^+ rhs`` for any ``A`` with ``G = A W A'`` (``pinv`` for
    ``reg = 0``), and ``rhs - G y = reg y + N y`` is the residual.
    """
    factor, N = gram_factor(G, reg, tol)
    y = factor.solve(rhs)
    return y, ca.mtimes(N, y)


def half_product(P: ca.SX, Q: ca.SX) -> ca.SX:
    """``P Q'`` for a product known to be symmetric: one triangle computed."""
    k = P.size1()
    G = [[ca.SX(0)] * k for _ in range(k)]
    for i in range(k):
        for j in range(i, k):
            G[i][j] = G[j][i] = ca.dot(P[i, :], Q[j, :])
    return ca.vertcat(*[ca.horzcat(*row) for row in G])


def smallest_nonzero_eigenvalue(
    G: ca.SX, is_nonzero: Callable[[ca.SX, ca.SX], ca.SX], sweeps: int = 6
) -> tuple[ca.SX, ca.SX]:
    """Smallest nonzero eigenvalue of a symmetric PSD ``G`` (cyclic Jacobi, a fixed number of
    sweeps) and whether there is one; ``is_nonzero(eigenvalue, largest)`` decides which count
    (e.g. :func:`allocation.rules.counts_as_nonzero`)."""
    k = G.size1()
    a = entries(G)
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
        nonzero = is_nonzero(e, largest)
        smallest = ca.if_else(nonzero, ca.fmin(smallest, e), smallest)
        found = ca.logic_or(found, nonzero)
    return smallest, found


def masked(M: ca.SX | ca.DM, free: ca.SX) -> ca.SX:
    """``D M D + I - D`` with ``D = diag(free)``: ``M_FF`` on the free block, identity else."""
    n = free.size1()
    return ca.SX(M) * ca.mtimes(free, free.T) + ca.diag(1 - free) * ca.SX.eye(n)


def first_argmin(values: ca.SX, valid: ca.SX) -> ca.SX:
    """One-hot vector of the first smallest of ``values`` among ``valid`` (numpy argmin; all
    zero if none is valid): the smallest valid value, then the first valid entry equal to it
    (two passes of about five operations per entry)."""
    n = values.size1()
    best = ca.SX(ca.inf)
    for j in range(n):
        best = ca.if_else(valid[j], ca.fmin(best, values[j]), best)
    hits, found = [], ca.SX(0)
    for j in range(n):
        hit = ca.logic_and(ca.logic_and(valid[j], values[j] == best), ca.logic_not(found))
        hits.append(hit)
        found = ca.logic_or(found, hit)
    return ca.vertcat(*hits)


def any_true(mask: ca.SX) -> ca.SX:
    """Whether any entry of a 0/1 vector is set (a chain of ``logic_or``)."""
    out = mask[0]
    for j in range(1, mask.size1()):
        out = ca.logic_or(out, mask[j])
    return out


def all_true(mask: ca.SX) -> ca.SX:
    """Whether all entries of a 0/1 vector are set (a chain of ``logic_and``)."""
    out = mask[0]
    for j in range(1, mask.size1()):
        out = ca.logic_and(out, mask[j])
    return out


def desaturation_gain_sx(u: ca.SX, d: ca.SX, lo: ca.SX, hi: ca.SX, usable: ca.SX) -> ca.SX:
    """The CasADi twin of ``allocation.kernels.desaturation_gain`` (PX4's rule): the same
    steps ``k_j`` of the usable motors outside their limits, ``min(0, min k) + max(0, max k)``
    (0 when none is)."""
    k_min, k_max = ca.SX(0.0), ca.SX(0.0)
    for j in range(u.numel()):
        below = usable[j] * (u[j] < lo[j])
        above = usable[j] * (u[j] > hi[j])
        # The step of a motor that is not violated is never used (if_else keeps it out).
        step = ca.if_else(below, (lo[j] - u[j]) / d[j], (hi[j] - u[j]) / d[j])
        violated = below + above
        k_min = ca.if_else(violated, ca.fmin(k_min, step), k_min)
        k_max = ca.if_else(violated, ca.fmax(k_max, step), k_max)
    return k_min + k_max


def clip(u: ca.SX, lo: ca.SX, hi: ca.SX) -> ca.SX:
    """``fmin(fmax(u, lo), hi)``."""
    return ca.fmin(ca.fmax(u, lo), hi)


def const_times(M: np.ndarray, x: ca.SX) -> ca.SX:
    """``M x`` for a constant matrix (CasADi drops the products with zero entries)."""
    return ca.mtimes(ca.DM(M), x)


def early_exit_loop(step: ca.Function, n: int, done_index: int, name: str) -> ca.Function:
    """``state -> state`` after up to ``n`` calls of ``step(state, p)``, stopping once
    ``state[done_index]`` is set.

    A ``Switch`` on "done" (an ``if`` in C) guards each call; the calls are grouped in blocks
    of 1, 2, 4, ... calls, each guarded by one more ``Switch``, so that a call converged after
    ``i`` iterations (one or two in a warm-started control loop) pays for at most ``i`` idle
    guards in its block and one test per later block (about ``log2(n)``), each a copy of the
    state. The chain is sequential (not nested), which keeps the work memory of the generated
    code at that of a few iterations.
    """
    s = ca.MX.sym("state", step.size1_in(0))
    p = ca.MX.sym("p", step.size1_in(1))
    stay = ca.Function(f"{name}_stay", [s, p], [s])
    guarded = ca.Function.if_else(f"{name}_guard", stay, step)
    blocks: dict[int, ca.Function] = {}

    def block(length: int) -> ca.Function:
        if length not in blocks:
            out = s
            for _ in range(length):
                out = guarded(out[done_index], out, p)
            body = ca.Function(f"{name}_block{length}", [s, p], [out])
            blocks[length] = ca.Function.if_else(f"{name}_skip{length}", stay, body)
        return blocks[length]

    out, left, size = s, n, 1
    while left > 0:
        length = min(size, left)
        out = block(length)(out[done_index], out, p)
        left -= length
        size *= 2
    return ca.Function(f"{name}_loop", [s, p], [out])
