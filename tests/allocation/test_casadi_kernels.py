"""The CasADi kernels of the generated allocators (:mod:`allocation.casadi_kernels`): the
pseudo-inverse by null-space completion equals numpy's SVD pseudo-inverse on masked and scaled
octorotor columns, rank-deficient ones included."""

from __future__ import annotations

import casadi as ca
import numpy as np

from models.vehicle import coaxial_octorotor_vehicle


def test_pseudo_inverse_by_null_space_completion_equals_the_svd_pinv():
    """``A' (A A' + N)^-1 b`` of the generated code against ``numpy.linalg.pinv``, for masked
    and scaled octorotor columns: full rank, 3 of 4 axes, coaxial pairs (rank 3 with 4 or more
    columns), down to a single column, ``b`` with a component outside the range."""
    from allocation.casadi_kernels import gram_solve
    from allocation.casadi_problem import tolerances

    B = coaxial_octorotor_vehicle().effectiveness
    A_sym, b_sym = ca.SX.sym("A", 4, 8), ca.SX.sym("b", 4)
    y, _ = gram_solve(ca.mtimes(A_sym, A_sym.T), b_sym, 0.0, tolerances().rank)
    pinv_apply = ca.Function("pinv_apply", [A_sym, b_sym], [ca.mtimes(A_sym.T, y)])
    rng = np.random.default_rng(11)
    worst, rank_deficient = 0.0, 0
    for _ in range(2000):
        mask = rng.random(8) < rng.uniform(0.1, 1.0)
        A = B * rng.uniform(0.05, 1.0, 8) * mask
        b = rng.normal(size=4) * np.array([10.0, 1.0, 1.0, 0.3])
        expected = np.linalg.pinv(A) @ b
        worst = max(worst, float(np.abs(np.array(pinv_apply(A, b)).ravel() - expected).max()))
        rank_deficient += int(np.linalg.matrix_rank(A) < 4)
    assert worst <= 1e-10
    assert rank_deficient > 500


def test_a_stored_cholesky_factor_solves_bit_for_bit_as_the_factor_expression():
    """WLS' refinement solves with the factor its converged iteration carried in the state: a
    solve on the stored numbers must round as the solve on the factor expression does (CasADi
    rewrites ``x * (1 / d)`` as ``x / d`` in an expression, so a stored reciprocal would not)."""
    from allocation.casadi_kernels import CholeskyFactor

    n = 4
    b_sym, m_in = ca.SX.sym("b", n), ca.SX.sym("m", n, n)
    sym = (m_in + m_in.T) / 2
    factor = CholeskyFactor.of(sym)
    expression = ca.Function("expression", [m_in, b_sym], [factor.solve(b_sym)])
    packed = ca.Function("packed", [m_in], [factor.packed()])
    stored_sym = ca.SX.sym("f", CholeskyFactor.size(n))
    stored = ca.Function("stored", [stored_sym, b_sym],
                         [CholeskyFactor.unpacked(stored_sym, n).solve(b_sym)])
    rng = np.random.default_rng(5)
    for _ in range(200):
        root = rng.normal(size=(n, n))
        M = root @ root.T + 1e-3 * np.eye(n)
        b = rng.normal(size=n)
        x_expr = np.array(expression(M, b)).ravel()
        x_stored = np.array(stored(packed(M), b)).ravel()
        assert np.array_equal(x_expr.view(np.uint64), x_stored.view(np.uint64))
        assert np.allclose(M @ x_expr, b, rtol=1e-9, atol=1e-9)
