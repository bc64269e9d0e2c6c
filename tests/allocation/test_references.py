"""Allocators against independent references: bounded least squares, KKT, QCAT cgi_alloc."""

import numpy as np
import pytest
from scipy.optimize import lsq_linear

from allocation import (
    AllocationProblem,
    RedistributedPseudoInverse,
    WeightedPseudoInverse,
    WLSActiveSet,
    allocate,
)


def random_problem(rng, *, square_weights=False):
    """A random bounded allocation problem, demands attainable or not."""
    m = int(rng.integers(4, 9))
    k = int(rng.integers(1, 5))
    B = rng.normal(size=(k, m)) * rng.uniform(0.1, 10.0)
    lo = rng.uniform(-1.0, 0.0, m)
    hi = lo + rng.uniform(0.1, 2.0, m)
    if square_weights:
        Wv = np.diag(rng.uniform(0.5, 2.0, k))
        Wu = np.diag(rng.uniform(0.5, 2.0, m))
    else:
        Wv, Wu = np.eye(k), np.eye(m)
    ud = rng.uniform(lo, hi)
    # Half the demands are attainable by construction, half are scaled out of reach.
    v = B @ rng.uniform(lo, hi) * (1.0 if rng.random() < 0.5 else rng.uniform(2.0, 10.0))
    return B, v, lo, hi, Wv, Wu, ud


def bvls_reference(B, v, lo, hi, Wv, Wu, ud, gamma):
    """The exact optimum of the WLS problem: bounded least squares on the stacked system."""
    A = np.vstack([np.sqrt(gamma) * Wv @ B, Wu])
    b = np.concatenate([np.sqrt(gamma) * Wv @ v, Wu @ ud])
    return lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-15).x


def test_wls_equals_the_bounded_least_squares_optimum_on_1000_problems():
    rng = np.random.default_rng(10)
    worst = 0.0
    statuses = set()
    for _ in range(1000):
        B, v, lo, hi, Wv, Wu, ud = random_problem(rng, square_weights=True)
        result = allocate("wls", B, v, lo, hi, Wv, Wu, ud, gamma=1e6)
        statuses.add(result.status)
        worst = max(worst, np.max(np.abs(result.u - bvls_reference(B, v, lo, hi, Wv, Wu, ud,
                                                                    1e6))))
    assert worst <= 1e-8
    assert {"optimal", "infeasible_demand"} <= statuses


def test_weighted_pseudo_inverse_is_the_equality_constrained_minimum_when_no_bound_binds():
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(300):
        m, k = int(rng.integers(4, 9)), int(rng.integers(1, 5))
        B = rng.normal(size=(k, m))
        Wu = np.diag(rng.uniform(0.5, 2.0, m))
        ud = rng.uniform(-0.5, 0.5, m)
        v = rng.normal(size=k)
        # KKT system of min ||Wu (u - ud)||^2 subject to B u = v.
        kkt = np.block([[2 * Wu.T @ Wu, B.T], [B, np.zeros((k, k))]])
        rhs = np.concatenate([2 * Wu.T @ Wu @ ud, v])
        expected = np.linalg.solve(kkt, rhs)[:m]
        problem = AllocationProblem(B, -10.0, 10.0, Wu=Wu, u_pref=ud)
        result = WeightedPseudoInverse(problem).allocate(v)
        if np.all(np.abs(expected) < 10.0):
            checked += 1
            np.testing.assert_allclose(result.u, expected, atol=1e-9)
            assert result.status == "optimal"
    assert checked > 250


def cgi_alloc_reference(B, v, umin, umax, Wv, Wu, ud, imax=100):
    """Numpy transcription of the cascading generalised inverse as QCAT defines it."""
    u = ud + np.linalg.solve(Wu, np.linalg.pinv(Wv @ B @ np.linalg.inv(Wu)) @ (Wv @ (v - B @ ud)))
    i_min, i_max = u < umin, u > umax
    u = np.clip(u, umin, umax)
    i_free = ~(i_min | i_max)
    iterations = 1
    while (i_min | i_max).any() and i_free.any() and iterations < imax:
        iterations += 1
        wu1 = Wu[i_free, :]
        wu11 = wu1[:, i_free]
        b1 = B[:, i_free]
        a = Wv @ b1 @ np.linalg.inv(wu11)
        b = Wv @ (v - B @ u - b1 @ np.linalg.solve(wu11, wu1 @ (ud - u)))
        p1 = np.linalg.solve(wu11, np.linalg.pinv(a) @ b + wu1 @ (ud - u))
        u[i_free] += p1
        i_min, i_max = u < umin, u > umax
        u = np.clip(u, umin, umax)
        i_free = i_free & ~(i_min | i_max)
    return u, iterations


def test_redistributed_pseudo_inverse_follows_qcat_cgi_alloc():
    rng = np.random.default_rng(12)
    for _ in range(1000):
        B, v, lo, hi, Wv, Wu, ud = random_problem(rng, square_weights=True)
        expected, iterations = cgi_alloc_reference(B, v, lo, hi, Wv, Wu, ud)
        result = allocate("rpi", B, v, lo, hi, Wv, Wu, ud)
        np.testing.assert_allclose(result.u, expected, atol=1e-9)
        assert result.iterations == iterations


def test_redistributed_pseudo_inverse_follows_cgi_alloc_with_coupled_weights():
    rng = np.random.default_rng(13)
    for _ in range(200):
        B, v, lo, hi, Wv, _, ud = random_problem(rng)
        m = B.shape[1]
        Wu = np.eye(m) + 0.2 * rng.normal(size=(m, m))
        expected, _ = cgi_alloc_reference(B, v, lo, hi, Wv, Wu, ud)
        np.testing.assert_allclose(allocate("rpi", B, v, lo, hi, Wv, Wu, ud).u, expected,
                                   atol=1e-8)


def test_fault_updated_weights_reproduce_6_13_with_the_inverse_weighting():
    """(6-13) with W^-1 = diag(l_c): u = W^-1 B' (B W^-1 B')^-1 v on B diag(l_c)."""
    from models.vehicle import coaxial_octorotor_vehicle

    B = coaxial_octorotor_vehicle().effectiveness
    health = np.array([0.5, 1, 1, 1, 0.6, 1, 1, 0.9])
    v = np.array([1.7 * 9.8, 0.05, -0.1, 0.02])
    b_eff = B * health
    w_inv = np.diag(health)
    expected = w_inv @ b_eff.T @ np.linalg.solve(b_eff @ w_inv @ b_eff.T, v)
    for cls in (WeightedPseudoInverse, RedistributedPseudoInverse, WLSActiveSet):
        allocator = cls(AllocationProblem(B, 0.0, 1.0, health=health))
        result = allocator.allocate(v)
        np.testing.assert_allclose(result.u, expected, atol=1e-6)
        assert result.status == "optimal"


def test_wls_warm_start_gives_the_same_optimum():
    rng = np.random.default_rng(14)
    for _ in range(100):
        B, v, lo, hi, Wv, Wu, ud = random_problem(rng, square_weights=True)
        problem = AllocationProblem(B, lo, hi, Wv=Wv, Wu=Wu, u_pref=ud)
        cold = WLSActiveSet(problem).allocate(v)
        warm = WLSActiveSet(problem).allocate(v, u_prev=rng.uniform(lo, hi))
        np.testing.assert_allclose(warm.u, cold.u, atol=1e-8)


def kkt_violation(B, v, lo, hi, Wv, Wu, ud, gamma, u):
    """Largest violation of the optimality conditions of the bounded least-squares problem."""
    A = np.vstack([np.sqrt(gamma) * Wv @ B, Wu])
    b = np.concatenate([np.sqrt(gamma) * Wv @ v, Wu @ ud])
    grad = A.T @ (A @ u - b)
    scale = max(1.0, np.max(np.abs(A.T @ b)))
    at_lo, at_hi = u <= lo + 1e-12, u >= hi - 1e-12
    free = ~(at_lo | at_hi)
    worst = max(np.max(np.abs(grad[free]), initial=0.0),
                np.max(-grad[at_lo], initial=0.0), np.max(grad[at_hi], initial=0.0))
    return worst / scale


@pytest.mark.slow
def test_wls_is_optimal_on_20000_problems_where_bvls_is_the_reference():
    """Agreement with bvls to 1e-8, or, where the two differ, a certificate that WLS is right.

    scipy's bvls occasionally stops short of the optimum (seen on 1 problem in 20000, with an
    objective 1 % above the active set's); the KKT conditions and the objective then decide.
    """
    rng = np.random.default_rng(15)
    disagreements = 0
    for _ in range(20000):
        B, v, lo, hi, Wv, Wu, ud = random_problem(rng, square_weights=True)
        result = allocate("wls", B, v, lo, hi, Wv, Wu, ud, gamma=1e6)
        reference = bvls_reference(B, v, lo, hi, Wv, Wu, ud, 1e6)
        assert kkt_violation(B, v, lo, hi, Wv, Wu, ud, 1e6, result.u) < 1e-9
        if np.max(np.abs(result.u - reference)) > 1e-8:
            # The problem is strictly convex: a KKT point with the lower objective is the optimum.
            disagreements += 1
            assert objective(B, v, Wv, Wu, ud, 1e6, result.u) < objective(B, v, Wv, Wu, ud, 1e6,
                                                                         reference)
    assert disagreements <= 2


def objective(B, v, Wv, Wu, ud, gamma, u):
    return np.sum((Wu @ (u - ud)) ** 2) + gamma * np.sum((Wv @ (B @ u - v)) ** 2)
