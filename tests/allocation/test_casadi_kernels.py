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
