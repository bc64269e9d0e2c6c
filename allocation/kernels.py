"""Numpy kernels of the allocators: the linear algebra and iterations, free of allocator state.

This module imports nothing from the package, so that every allocator (and the solver-failure
fallback of :class:`~allocation.base.Allocator`) can use it. Its functions take plain arrays;
the rules they are fed with (pinning, fault-updated weights, starting points) are those of
:mod:`allocation.rules`.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack

__all__ = [
    "MULTIPLIER_TOL",
    "affine_first_step",
    "cascading_inverse",
    "desaturation_gain",
    "diagonal_of",
    "min_norm_solution",
    "redistribution_step",
    "spd_solve",
    "wls_active_set",
]

_dposv = lapack.dposv

#: Relative tolerance of the active-set multiplier test: a multiplier counts as non-negative
#: down to ``-MULTIPLIER_TOL * max(1, max |c|)``.
MULTIPLIER_TOL = 1e-12


def min_norm_solution(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Minimum-norm least-squares solution ``pinv(A) b``.

    For a well-conditioned full-row-rank ``A`` this is ``A' (A A')^-1 b`` by one LAPACK
    Cholesky solve (``dposv``), an order of magnitude cheaper than an SVD for the small matrices
    of allocation; any other case (rank deficiency after failures, fewer columns than rows) uses
    the SVD.
    """
    rows, cols = A.shape
    if cols >= rows:
        factor, x, info = _dposv(A @ A.T, b)
        if info == 0:
            pivots = factor.diagonal()
            # Pivots below ~1e-6 of the largest signal a near-singular Gram matrix, whose
            # inverse would amplify round-off; the SVD then truncates the weak direction.
            if pivots.min() > 1e-6 * pivots.max():
                return A.T @ x
    return np.linalg.pinv(A) @ b


def spd_solve(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Solve ``H x = g`` for a symmetric positive definite ``H`` (LAPACK ``dposv``)."""
    _, x, info = _dposv(H, g)
    if info != 0:
        raise np.linalg.LinAlgError(f"normal equations not positive definite (info {info})")
    return x


def wls_active_set(
    H: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray, u0: np.ndarray,
    working: np.ndarray | None = None, max_iter: int = 100,
    stacked: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """Bounded least squares ``min ||A u - b||, lo <= u <= hi`` by a primal active set.

    The problem enters through its normal equations, ``H = A' A`` and ``c = A' b``, so that
    each iteration solves a small symmetric system instead of a least-squares problem.

    Parameters
    ----------
    H, c
        Normal-equation matrix (positive definite) and right-hand side.
    lo, hi
        Bounds (lo < hi elementwise; pinned variables are removed by the caller).
    u0
        Feasible starting point.
    working
        Initial working set: -1 at the lower bound, +1 at the upper bound, 0 free. Entries must
        agree with ``u0``.
    max_iter
        Iteration cap.
    stacked
        ``(A, b)`` themselves, for one step of iterative refinement of the final solution with
        the residual ``A' (b - A u)`` computed from ``A`` rather than from ``H`` (the
        semi-normal equations, as accurate as a QR solution while ``c - H u`` would lose
        digits to cancellation when gamma is large).

    Returns
    -------
    tuple
        ``(u, working, iterations, converged)``.
    """
    n = H.shape[0]
    u = u0.copy()
    w = np.zeros(n) if working is None else working.astype(float).copy()
    free = w == 0
    for iteration in range(1, max_iter + 1):
        g = c - H @ u  # minus the gradient of ||A u - b||^2 / 2
        if free.all():
            p = spd_solve(H, g)
        else:
            p = np.zeros(n)
            if free.any():
                p[free] = spd_solve(H[free][:, free], g[free])
        u_opt = u + p
        outside = free & ((u_opt < lo) | (u_opt > hi))
        if not outside.any():
            u = u_opt
            g = c - H @ u
            # Lagrange multipliers of the bounds in the working set; all >= 0 at the optimum.
            lam = w * g
            if (lam >= -MULTIPLIER_TOL * max(1.0, float(abs(c).max()))).all():
                if stacked is not None and free.any():
                    a, b = stacked
                    g = a.T @ (b - a @ u)
                    if free.all():
                        u += spd_solve(H, g)
                    else:
                        u[free] += spd_solve(H[free][:, free], g[free])
                    u = np.minimum(np.maximum(u, lo), hi)
                return u, w, iteration, True
            release = int(np.argmin(lam))
            w[release] = 0.0
            free[release] = True
        else:
            # Step as far as the first bound along p and add that bound to the working set.
            ratio = np.full(n, np.inf)
            down, up = free & (p < 0), free & (p > 0)
            ratio[down] = (lo[down] - u[down]) / p[down]
            ratio[up] = (hi[up] - u[up]) / p[up]
            hit = int(np.argmin(ratio))
            alpha = min(max(ratio[hit], 0.0), 1.0)
            u = u + alpha * p
            w[hit] = 1.0 if p[hit] > 0 else -1.0
            u[hit] = hi[hit] if p[hit] > 0 else lo[hit]
            free[hit] = False
    return u, w, max_iter, False


def redistribution_step(
    B: np.ndarray, v: np.ndarray, u: np.ndarray, free: np.ndarray, Wv: np.ndarray,
    Wu: np.ndarray, ud: np.ndarray, wu_diag: np.ndarray | None = None,
) -> np.ndarray:
    """Optimal move of the free commands, the others held at ``u`` (the step of ``cgi_alloc``).

    With ``F`` the free motors, ``Wu_F`` the rows of ``Wu`` belonging to them,
    ``A = Wv B_F Wu_FF^-1`` and ``b = Wv (v - B u - B_F Wu_FF^-1 Wu_F (ud - u))``, the move is
    ``p = Wu_FF^-1 (pinv(A) b + Wu_F (ud - u))``.

    Parameters
    ----------
    wu_diag
        The diagonal of ``Wu`` when ``Wu`` is diagonal (the usual case), which turns the
        solves with ``Wu_FF`` into divisions.

    Returns
    -------
    numpy.ndarray
        A copy of ``u`` with the free entries moved.
    """
    b_f = B[:, free]
    out = u.copy()
    if wu_diag is not None:
        w = wu_diag[free]
        coupling = (ud - u)[free]
        a = Wv @ (b_f / w)
        step = min_norm_solution(a, Wv @ (v - B @ u - b_f @ coupling)) / w
    else:
        wu_f = Wu[free]
        wu_ff = wu_f[:, free]
        coupling = np.linalg.solve(wu_ff, wu_f @ (ud - u))
        a = Wv @ np.linalg.solve(wu_ff.T, b_f.T).T
        step = np.linalg.solve(wu_ff, min_norm_solution(a, Wv @ (v - B @ u - b_f @ coupling)))
    out[free] += step + coupling
    return out


def diagonal_of(W: np.ndarray) -> np.ndarray | None:
    """The diagonal of ``W`` if ``W`` is diagonal, else None."""
    d = np.diag(W)
    return d.copy() if np.array_equal(W, np.diag(d)) else None


def affine_first_step(
    B: np.ndarray, u_start: np.ndarray, free: np.ndarray, Wv: np.ndarray, Wu: np.ndarray,
    ud: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """``(offset, gain)`` with ``redistribution_step(B, v, u_start, free, ...) = offset + gain v``.

    The first pseudo-inverse solution depends on health and weights only, so allocators
    precompute it once per health change and a call costs one matrix-vector product.
    """
    k = B.shape[0]
    offset = redistribution_step(B, np.zeros(k), u_start, free, Wv, Wu, ud)
    gain = np.column_stack([
        redistribution_step(B, e, u_start, free, Wv, Wu, ud) - offset for e in np.eye(k)
    ])
    return offset, gain


def cascading_inverse(
    B: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray, Wv: np.ndarray,
    Wu: np.ndarray, ud: np.ndarray, *, fixed: np.ndarray | None = None,
    start: np.ndarray | None = None, max_iter: int = 100, first: np.ndarray | None = None,
    wu_diag: np.ndarray | None = None,
) -> tuple[np.ndarray, int]:
    """Cascading generalised inverse (redistributed pseudo-inverse), QCAT ``cgi_alloc``.

    Parameters
    ----------
    B, v, lo, hi, Wv, Wu, ud
        Effectiveness, demand, limits, weights and preferred command.
    fixed
        Motors held at ``lo`` (= ``hi``) throughout, e.g. failed ones.
    start
        Where the first pseudo-inverse solution starts, :func:`allocation.rules.starting_point`
        (fixed motors at ``lo``, free ones at ``ud``); needed unless ``first`` is given.
    max_iter
        Largest number of pseudo-inverse solutions.
    first
        The first pseudo-inverse solution if already known (see :func:`affine_first_step`).
    wu_diag
        Diagonal of ``Wu`` if it is diagonal (see :func:`redistribution_step`).

    Returns
    -------
    tuple
        ``(u, iterations)``, u within the limits.
    """
    m = B.shape[1]
    fixed = np.zeros(m, dtype=bool) if fixed is None else fixed
    free = ~fixed
    if not free.any():
        return lo.copy(), 0
    if first is None and start is None:
        raise ValueError("cascading_inverse needs the starting point or the first solution")
    u = first if first is not None else redistribution_step(
        B, v, start, free, Wv, Wu, ud, wu_diag)
    iterations = 1
    while True:
        violated = free & ((u < lo) | (u > hi))
        u = np.minimum(np.maximum(u, lo), hi)
        free = free & ~violated
        if not violated.any() or not free.any() or iterations >= max_iter:
            return u, iterations
        u = redistribution_step(B, v, u, free, Wv, Wu, ud, wu_diag)
        iterations += 1


def desaturation_gain(u: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      usable: np.ndarray) -> float:
    """Step along ``d`` that reduces the saturation of ``u`` as much as possible (PX4 rule).

    For each usable motor ``j`` outside ``[lo_j, hi_j]`` the step that brings it back to the
    violated limit is ``k_j = (lo_j - u_j) / d_j`` (below) or ``k_j = (hi_j - u_j) / d_j``
    (above). With ``k_min = min(0, min_j k_j)`` and ``k_max = max(0, max_j k_j)`` the gain is
    ``k_min + k_max``: the full correction when all violations ask for the same direction, a
    compromise (their difference) when they pull in opposite directions.

    Parameters
    ----------
    u
        Commands (m,).
    d
        Desaturation vector (m,).
    lo, hi
        Limits (m,).
    usable
        Motors whose entry of ``d`` is strong enough to desaturate with.

    Returns
    -------
    float
        The gain; 0 when no usable motor is saturated.
    """
    below = usable & (u < lo)
    above = usable & (u > hi)
    if not (below.any() or above.any()):
        return 0.0
    k = np.concatenate(((lo - u)[below] / d[below], (hi - u)[above] / d[above]))
    return min(float(k.min()), 0.0) + max(float(k.max()), 0.0)


# --- Sequential and minimal least squares (allocation/sls.py, allocation/mls.py) -------------

__all__ += [  # the kernels of this section
    "LSQ_RANK_TOL",
    "bounded_min_norm",
    "column_tolerance",
    "min_norm_lstsq",
    "null_space_active_set",
    "null_space_basis",
]

_dpotrs = lapack.dpotrs

#: Rank decisions of the sequential/minimal least-squares kernels: a singular value below this
#: fraction of the largest counts as zero in a minimum-norm step; a row of an orthonormal
#: null-space basis whose part outside the span of the other working rows is below it counts
#: as implied by them.
LSQ_RANK_TOL = 1e-10


def min_norm_lstsq(A: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``pinv(A) r``, the minimum-norm minimiser of ``||A p - r||``, for any shape and rank.

    A wide, well-conditioned ``A`` (the usual free-motor block) takes ``A' (A A')^-1 r`` by one
    Cholesky factorisation and one step of iterative refinement on the residual, which keeps
    the residual at round-off however the Gram matrix squares the condition; every other case
    (fewer columns than rows, coplanar columns, a motor too weak to count) an SVD truncated at
    :data:`LSQ_RANK_TOL` of the largest singular value.
    """
    rows, cols = A.shape
    if cols >= rows:
        factor, x, info = _dposv(A @ A.T, r)
        if info == 0:
            pivots = factor.diagonal()
            if pivots.min() > 1e-4 * pivots.max():
                p = A.T @ x
                dx, _ = _dpotrs(factor, r - A @ p)
                return p + A.T @ dx
    u, s, vt = np.linalg.svd(A, full_matrices=False)
    if s.size == 0 or s[0] <= 0.0:
        return np.zeros(cols)
    keep = s > LSQ_RANK_TOL * s[0]
    return vt[keep].T @ ((u[:, keep].T @ r) / s[keep])


def null_space_basis(A: np.ndarray) -> np.ndarray:
    """Orthonormal basis (columns) of the null space of ``A``, rank at :data:`LSQ_RANK_TOL`."""
    cols = A.shape[1]
    if A.shape[0] == 0:
        return np.eye(cols)
    _, s, vt = np.linalg.svd(A, full_matrices=True)
    rank = int(np.count_nonzero(s > LSQ_RANK_TOL * s[0])) if s.size and s[0] > 0 else 0
    return vt[rank:].T.copy()


def column_tolerance(A: np.ndarray, b: np.ndarray, rel: float,
                     norms: np.ndarray | None = None) -> np.ndarray:
    """Per-variable tolerance ``rel * ||a_j|| * max(1, max |b|)`` of a multiplier ``a_j' r``
    of ``min ||A u - b||`` (``norms``: the column norms ``||a_j||`` if already known).

    The round-off of ``a_j' r`` is about ``eps ||a_j|| max |b|``; a tolerance common to all
    variables, scaled by the strongest column, would leave the residual along the column of a
    weak motor (health near the failure threshold: a column 1e-6 of the others) unresolved.
    """
    if norms is None:
        norms = np.sqrt(np.einsum("ij,ij->j", A, A))
    return (rel * max(1.0, float(np.abs(b).max(initial=0.0)))) * norms


def _ratio_step(u: np.ndarray, p: np.ndarray, free: np.ndarray, lo: np.ndarray,
                hi: np.ndarray) -> tuple[np.ndarray, int, float]:
    """Step from ``u`` along ``p`` to the first bound a free variable crosses:
    ``(u_new, index, side)`` with the variable placed exactly on its bound (side -1 or +1)."""
    ratio = np.full(u.shape[0], np.inf)
    down, up = free & (p < 0), free & (p > 0)
    # A subnormal step of a variable far from its bound overflows to inf: no bound for it.
    with np.errstate(over="ignore"):
        ratio[down] = (lo[down] - u[down]) / p[down]
        ratio[up] = (hi[up] - u[up]) / p[up]
    hit = int(np.argmin(ratio))
    alpha = min(max(ratio[hit], 0.0), 1.0)
    u = u + alpha * p
    side = 1.0 if p[hit] > 0 else -1.0
    u[hit] = hi[hit] if side > 0 else lo[hit]
    return u, hit, side


def bounded_min_norm(
    A: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray, u0: np.ndarray,
    working: np.ndarray | None = None, max_iter: int = 100, norms: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """Bounded least squares ``min ||A u - b||, lo <= u <= hi`` for any ``A`` (wide, tall or
    rank-deficient) by a primal active set with minimum-norm steps.

    The first phase of QCAT's ``sls_alloc`` and ``mls_alloc`` (Härkegård, "Efficient active set
    algorithms for solving constrained least squares problems in aircraft control allocation",
    CDC 2002): each iteration moves the free variables by the minimum-norm solution of
    ``min ||A_F p_F - (b - A u)||`` (:func:`min_norm_lstsq`), steps to the first bound that step
    crosses and adds it to the working set, or, when no bound is crossed, releases the bound
    with the most negative multiplier ``lambda = w * A' (b - A u)``, each tested against
    :func:`column_tolerance` of :data:`MULTIPLIER_TOL`. The minimiser need not be unique; the
    attained ``A u`` is.

    Parameters
    ----------
    A, b
        The least-squares problem.
    lo, hi
        Bounds, ``lo < hi`` (pinned variables are removed by the caller).
    u0
        Feasible starting point.
    working
        Initial working set: -1 at the lower bound, +1 at the upper, 0 free; must agree with
        ``u0``.
    max_iter
        Iteration cap.
    norms
        Column norms of ``A``, if precomputed.

    Returns
    -------
    tuple
        ``(u, working, iterations, converged)``.
    """
    n = A.shape[1]
    u = u0.copy()
    w = np.zeros(n) if working is None else working.astype(float).copy()
    free = w == 0
    tol = column_tolerance(A, b, MULTIPLIER_TOL, norms)
    for iteration in range(1, max_iter + 1):
        p = np.zeros(n)
        if free.any():
            p[free] = min_norm_lstsq(A[:, free], b - A @ u)
        u_opt = u + p
        if not (free & ((u_opt < lo) | (u_opt > hi))).any():
            u = u_opt
            lam = w * (A.T @ (b - A @ u))
            if (lam >= -tol).all():
                return u, w, iteration, True
            release = int(np.argmin(lam))
            w[release] = 0.0
            free[release] = True
        else:
            u, hit, side = _ratio_step(u, p, free, lo, hi)
            w[hit] = side
            free[hit] = False
    return u, w, max_iter, False


def _basic_rows(Z: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The rows of ``Z`` (orthonormal columns) among ``rows`` that are linearly independent,
    kept in order (a row within :data:`LSQ_RANK_TOL` of the span of those before it is not)."""
    basis: list[np.ndarray] = []
    keep = np.zeros(rows.shape[0], dtype=bool)
    for j, i in enumerate(rows):
        z = Z[i].copy()
        for q in basis:
            z -= (q @ z) * q
        size = float(np.sqrt(z @ z))
        if size > LSQ_RANK_TOL:
            basis.append(z / size)
            keep[j] = True
    return rows[keep]


#: Working sets whose factors :func:`null_space_active_set` keeps per ``(Z, Q)``.
_FACTOR_CACHE_LIMIT = 4096


def _working_set_factors(Z: np.ndarray, Q: np.ndarray | None, held: np.ndarray) -> tuple:
    """What a working set ``held`` costs :func:`null_space_active_set`, for its cache:
    ``(held_rows, basic, U, S, V', rank, Z Y, fixed, Y' Z' Q Z Y)``."""
    held_rows = np.flatnonzero(held)
    basic = held_rows
    u_w = s = vt = None
    rank = 0
    if held_rows.size:
        u_w, s, vt = np.linalg.svd(Z[held_rows], full_matrices=True)
        rank = int(np.count_nonzero(s > LSQ_RANK_TOL))
        if rank < held_rows.size:
            basic = _basic_rows(Z, held_rows)
    # The moves that keep the working set: y + Z Y t (Y = I with nothing held).
    zy = Z @ vt[rank:].T if held_rows.size else Z
    fixed = held | (np.einsum("ij,ij->i", zy, zy) <= LSQ_RANK_TOL**2)
    reduced = None if Q is None or not zy.shape[1] else zy.T @ Q @ zy
    return held_rows, basic, u_w, s, vt, rank, zy, fixed, reduced


def null_space_active_set(
    Z: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray, y0: np.ndarray,
    working: np.ndarray, max_iter: int = 100, Q: np.ndarray | None = None,
    factors: dict[bytes, tuple] | None = None,
) -> tuple[np.ndarray, np.ndarray, int, bool]:
    """``min 1/2 y' Q y - c' y`` over ``y in y0 + range(Z)``, ``lo <= y <= hi``, by a primal
    active set in the null-space coordinates ``y = y0 + Z s``.

    The second phase of QCAT's ``sls_alloc`` and ``mls_alloc`` (Härkegård, CDC 2002): ``Z``
    spans the moves that keep the first phase's attained ``A u`` (the null space of ``A`` over
    the variables that may still move), so every iterate stays a first-phase minimiser. An
    iteration solves the subproblem with the working set held, ``s = Y t`` with ``Y`` the null
    space of the working rows ``Z_W``; steps to the first bound crossed, or releases the bound
    with the most negative multiplier ``lambda = -w * nu``, ``Z_W' nu = Z' (Q y - c)``.

    Working rows that depend on the others (a vertex where more bounds are active than the
    null space has dimensions, e.g. a demand met with motors exactly on their limits) are held
    with a zero multiplier; the multipliers come from an independent subset, so they are unique.

    Parameters
    ----------
    Z
        (n, d) orthonormal basis of the allowed moves, ``d >= 1``.
    c
        Linear term; the gradient is ``Q y - c``.
    lo, hi
        Bounds of ``y``.
    y0
        Feasible starting point.
    working
        Initial working set (-1 lower, +1 upper, 0 free), agreeing with ``y0``.
    max_iter
        Iteration cap.
    Q
        (n, n) positive definite Hessian; None for the identity (then ``Z' Q Z = I``).
    factors
        A cache of what each working set costs (the SVD of ``Z_W``, the moves ``Z Y`` and
        their reduced Hessian), for one ``(Z, Q)``: the caller keeps it beside ``Z`` (a control
        loop meets the same few working sets call after call). None computes them each time.

    Returns
    -------
    tuple
        ``(y, working, iterations, converged)``.
    """
    n = Z.shape[0]
    y = y0.copy()
    w = working.astype(float).copy()
    for iteration in range(1, max_iter + 1):
        held = w != 0
        if factors is None:
            cached = _working_set_factors(Z, Q, held)
        else:
            key = held.tobytes()
            cached = factors.get(key)
            if cached is None:
                cached = _working_set_factors(Z, Q, held)
                if len(factors) < _FACTOR_CACHE_LIMIT:
                    factors[key] = cached
        held_rows, basic, u_w, s, vt, rank, zy, fixed, reduced = cached
        grad = (y if Q is None else Q @ y) - c
        p = np.zeros(n)
        if zy.shape[1]:
            g_t = zy.T @ grad
            # Y has orthonormal columns, so Y' Z' Q Z Y is the identity when Q is.
            p = zy @ (-g_t if Q is None else -spd_solve(reduced, g_t))
            # Variables the held rows fix (their row of Z Y vanishes) do not move; round-off
            # would otherwise push one off its bound and re-add a bound just released.
            p[fixed] = 0.0
        free = ~held
        y_opt = y + p
        if not (free & ((y_opt < lo) | (y_opt > hi))).any():
            y = y_opt
            if not held_rows.size:
                return y, w, iteration, True
            grad = (y if Q is None else Q @ y) - c
            if basic.size == held_rows.size:
                # Z_W = U S V': Z_W' nu = Z' grad has the unique solution U S^-1 V' Z' grad.
                nu = u_w[:, :rank] @ ((vt[:rank] @ (Z.T @ grad)) / s[:rank])
            else:
                nu = np.linalg.lstsq(Z[basic].T, Z.T @ grad, rcond=None)[0]
            lam = -w[basic] * nu
            # nu can exceed the gradient by the condition of Z_W (a weak motor's row of Z is
            # small), and so can its round-off: the tolerance scales with both.
            scale = max(1.0, float(np.abs(grad).max()), float(np.abs(nu).max(initial=0.0)))
            if (lam >= -MULTIPLIER_TOL * scale).all():
                return y, w, iteration, True
            w[basic[int(np.argmin(lam))]] = 0.0
        else:
            y, hit, side = _ratio_step(y, p, free, lo, hi)
            w[hit] = side
    return y, w, max_iter, False
