"""QP allocation (OSQP, DAQP, ProxQP, quadprog, CVXPY) against the WLS active set."""

import json
import math

import numpy as np
import pytest

from allocation.problem import AllocationProblem
from allocation.qp import SOLVERS, QPAllocator, csc_pattern
from allocation.rpi import RedistributedPseudoInverse
from allocation.wls import WLSActiveSet
from models.vehicle import coaxial_octorotor_vehicle

OCTO_HOVER = np.array([1.7 * 9.8, 0.0, 0.0, 0.0])
QPSOLVERS_BACKENDS = ("daqp", "proxqp", "quadprog")


def random_case(rng: np.random.Generator) -> tuple[AllocationProblem, np.ndarray]:
    """A random problem (k in 1..4, m in 4..8, diagonal weights) and a demand that is
    attainable, slightly or far out of reach (a third each)."""
    k, m = int(rng.integers(1, 5)), int(rng.integers(4, 9))
    B = rng.normal(size=(k, m)) * rng.uniform(0.5, 5.0)
    umin = rng.uniform(-1.0, 0.0, m)
    umax = umin + rng.uniform(0.2, 2.0, m)
    problem = AllocationProblem(B, umin, umax, Wv=rng.uniform(0.5, 2.0, k),
                                Wu=rng.uniform(0.5, 2.0, m), u_pref=rng.uniform(umin, umax))
    v = B @ rng.uniform(umin, umax)
    kind = rng.integers(3)
    if kind == 1:
        v = v + rng.normal(size=k) * 0.3
    elif kind == 2:
        v = v + rng.normal(size=k) * 3.0
    return problem, v


@pytest.fixture(scope="module")
def random_cases():
    """250 random problems with their demand and the WLS active-set solution."""
    rng = np.random.default_rng(20240611)
    cases = []
    for _ in range(250):
        problem, v = random_case(rng)
        cases.append((problem, v, WLSActiveSet(problem).allocate(v)))
    return cases


@pytest.fixture(scope="module")
def cvxpy_solutions(random_cases):
    """The CVXPY (CLARABEL) reference solution of each random case."""
    return [QPAllocator(problem, solver="cvxpy").allocate(v) for problem, v, _ in random_cases]


@pytest.fixture(scope="module")
def octo_B():
    return coaxial_octorotor_vehicle().effectiveness


def octo_health(**levels: float) -> np.ndarray:
    """Octorotor health with ``m<k>=level`` for the named 1-based motors."""
    health = np.ones(8)
    for key, level in levels.items():
        health[int(key[1:]) - 1] = level
    return health


OCTO_CASES = {
    "healthy": (octo_health(), OCTO_HOVER),
    "motor1_failed": (octo_health(m1=0.0), OCTO_HOVER),
    "motor1_failed_motor5_60pct": (octo_health(m1=0.0, m5=0.6), OCTO_HOVER),
    "motors1_5_failed_pitch": (octo_health(m1=0.0, m5=0.0),
                               OCTO_HOVER + np.array([0.0, 0.0, 2.0, 0.0])),
}


# --- agreement on random problems -------------------------------------------------------------


def test_polished_osqp_matches_cvxpy_and_wls_on_random_problems(random_cases, cvxpy_solutions):
    for (problem, v, wls), ref in zip(random_cases, cvxpy_solutions, strict=True):
        osqp = QPAllocator(problem, solver="osqp").allocate(v)
        assert osqp.status in ("optimal", "infeasible_demand")
        assert osqp.status == wls.status
        np.testing.assert_allclose(osqp.u, wls.u, rtol=0, atol=1e-5)
        if ref.status != "solver_failed":  # CLARABEL: ~0.3 % of far unattainable demands
            assert ref.status == osqp.status
            np.testing.assert_allclose(osqp.u, ref.u, rtol=0, atol=1e-5)


def test_cvxpy_reference_converges_on_almost_all_random_problems(cvxpy_solutions):
    failed = sum(ref.status == "solver_failed" for ref in cvxpy_solutions)
    assert failed <= 0.02 * len(cvxpy_solutions)


def test_plain_osqp_matches_cvxpy_whenever_it_reports_convergence(random_cases,
                                                                  cvxpy_solutions):
    # Without the active-set finish the ADMM solution itself must be right when accepted;
    # OSQP does not converge within 4000 iterations on a few percent of the problems.
    accepted = 0
    for (problem, v, _), ref in zip(random_cases, cvxpy_solutions, strict=True):
        plain = QPAllocator(problem, solver="osqp", polish=False).allocate(v)
        if "solver_failed" in (plain.status, ref.status):
            continue
        accepted += 1
        np.testing.assert_allclose(plain.u, ref.u, rtol=0, atol=1e-5)
    assert accepted >= 0.9 * len(random_cases)


@pytest.mark.parametrize("solver", QPSOLVERS_BACKENDS)
def test_qpsolvers_backends_match_wls_on_random_problems(random_cases, solver):
    # On far unattainable demands with a large normalised gamma, ProxQP (about 1 % of such
    # random problems) and DAQP (rarely) report no solution; that must be flagged, never a
    # wrong answer.
    failed = 0
    for problem, v, wls in random_cases:
        result = QPAllocator(problem, solver=solver).allocate(v)
        if result.status == "solver_failed":
            failed += 1
            continue
        assert result.status == wls.status
        np.testing.assert_allclose(result.u, wls.u, rtol=0, atol=1e-6)
    assert failed <= 0.02 * len(random_cases)


def test_demands_in_the_random_set_are_both_attainable_and_unattainable(random_cases):
    statuses = {wls.status for _, _, wls in random_cases}
    assert statuses == {"optimal", "infeasible_demand"}


@pytest.mark.parametrize("solver", SOLVERS)
def test_full_weighting_matrices_match_wls(solver):
    rng = np.random.default_rng(3)
    B = rng.normal(size=(3, 6)) * 3.0
    Wu = np.eye(6) + 0.3 * rng.normal(size=(6, 6))
    Wv = np.eye(3) + 0.2 * rng.normal(size=(3, 3))
    problem = AllocationProblem(B, -1.0, 1.0, Wv=Wv, Wu=Wu, u_pref=np.full(6, 0.1),
                                health=[1.0, 0.7, 0.0, 1.0, 1.0, 0.4])
    for v in (B @ rng.uniform(-0.5, 0.5, 6), np.array([9.0, -4.0, 6.0])):
        expected = WLSActiveSet(problem).allocate(v)
        result = QPAllocator(problem, solver=solver).allocate(v)
        assert result.status == expected.status
        np.testing.assert_allclose(result.u, expected.u, rtol=0, atol=1e-5)


@pytest.mark.parametrize("solver", SOLVERS)
def test_rate_limit_pins_match_wls(solver):
    # A rate window clipped at the limits pins a motor through lo == hi, not through a failure.
    rng = np.random.default_rng(5)
    B = rng.normal(size=(3, 6)) * 2.0
    problem = AllocationProblem(B, 0.0, 1.0, rate_limit=0.5, dt=0.1)
    u_prev = np.array([0.0, 0.3, 0.5, 1.0, 0.7, 0.2])
    v = B @ np.array([0.2, 0.4, 0.5, 0.9, 0.6, 0.1])
    expected = WLSActiveSet(problem).allocate(v, u_prev)
    result = QPAllocator(problem, solver=solver).allocate(v, u_prev)
    assert result.status == expected.status
    np.testing.assert_allclose(result.u, expected.u, rtol=0, atol=1e-5)
    lo, hi = problem.bounds(u_prev)
    assert np.all(result.u >= lo) and np.all(result.u <= hi)


# --- octorotor -----------------------------------------------------------------------------


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("case", list(OCTO_CASES))
def test_octorotor_allocation_matches_wls(octo_B, solver, case):
    health, v = OCTO_CASES[case]
    problem = AllocationProblem(octo_B, 0.0, 1.0, health=health)
    expected = WLSActiveSet(problem).allocate(v)
    result = QPAllocator(problem, solver=solver).allocate(v)
    tolerance = 1e-5 if solver in ("osqp", "cvxpy") else 1e-6
    np.testing.assert_allclose(result.u, expected.u, rtol=0, atol=tolerance)
    assert result.status == expected.status
    assert np.all(result.u >= 0.0) and np.all(result.u <= 1.0)
    assert np.all(result.u[health == 0.0] == 0.0)


@pytest.mark.parametrize("solver", SOLVERS)
def test_octorotor_with_two_failures_cannot_meet_a_pitch_demand(octo_B, solver):
    health, v = OCTO_CASES["motors1_5_failed_pitch"]
    result = QPAllocator(AllocationProblem(octo_B, 0.0, 1.0, health=health),
                         solver=solver).allocate(v)
    assert result.status == "infeasible_demand"
    assert np.all(result.u >= 0.0) and np.all(result.u <= 1.0)
    assert abs(result.v_error).max() > 0.1


def test_octorotor_hover_is_met_healthy_and_with_one_failure(octo_B):
    for case in ("healthy", "motor1_failed", "motor1_failed_motor5_60pct"):
        health, v = OCTO_CASES[case]
        result = QPAllocator(AllocationProblem(octo_B, 0.0, 1.0, health=health)).allocate(v)
        assert result.status == "optimal"
        np.testing.assert_allclose(result.v, v, atol=1e-5)


# --- health updates keep OSQP's sparsity pattern ------------------------------------------------


def test_health_updates_keep_the_osqp_sparsity_pattern_and_stay_correct(octo_B):
    problem = AllocationProblem(octo_B, 0.0, 1.0)
    allocator = QPAllocator(problem)
    P0, A0 = allocator.osqp_matrices
    k, m = octo_B.shape
    assert P0.nnz == m * (m + 1) // 2 + k  # the full upper triangle, zeros stored
    assert A0.nnz == k * m + k + m
    for case in ("motor1_failed", "motor1_failed_motor5_60pct", "motors1_5_failed_pitch",
                 "healthy"):
        health, v = OCTO_CASES[case]
        allocator.set_health(health)
        P, A = allocator.osqp_matrices
        for before, after in ((P0, P), (A0, A)):
            np.testing.assert_array_equal(after.indices, before.indices)
            np.testing.assert_array_equal(after.indptr, before.indptr)
        expected = WLSActiveSet(AllocationProblem(octo_B, 0.0, 1.0, health=health)).allocate(v)
        result = allocator.allocate(v)
        assert result.status == expected.status
        np.testing.assert_allclose(result.u, expected.u, rtol=0, atol=1e-5)


def test_health_update_changes_the_osqp_values_of_a_failed_motor(octo_B):
    allocator = QPAllocator(AllocationProblem(octo_B, 0.0, 1.0))
    _, A_healthy = allocator.osqp_matrices
    allocator.set_health(octo_health(m1=0.0))
    _, A_failed = allocator.osqp_matrices
    column = slice(A_failed.indptr[0], A_failed.indptr[1])  # motor 1: B rows, then bound row
    np.testing.assert_array_equal(A_failed.data[column][:4], 0.0)
    assert np.any(A_healthy.data[column][:4] != 0.0)
    assert A_failed.data[column][4] == 1.0


def test_csc_pattern_stores_zero_entries():
    mask = np.triu(np.ones((3, 3))) > 0
    pattern = csc_pattern(mask)
    M = pattern.matrix(np.zeros((3, 3)))
    assert M.nnz == 6
    np.testing.assert_array_equal(M.indptr, [0, 1, 3, 6])
    np.testing.assert_array_equal(M.indices, [0, 0, 1, 0, 1, 2])


# --- failure, warm start, input guarding -----------------------------------------------------


def test_unconverged_osqp_falls_back_to_the_redistributed_pseudo_inverse(octo_B):
    problem = AllocationProblem(octo_B, 0.0, 1.0, health=octo_health(m1=0.0))
    v = OCTO_HOVER + np.array([0.0, 0.5, -0.4, 0.05])
    result = QPAllocator(problem, max_iter=1, polish=False, eps=1e-12).allocate(v)
    expected = RedistributedPseudoInverse(problem).allocate(v)
    assert result.status == "solver_failed"
    assert result.iterations == 1
    np.testing.assert_allclose(result.u, expected.u, rtol=0, atol=1e-12)
    assert np.all(result.u >= 0.0) and np.all(result.u <= 1.0)


def test_polished_osqp_is_exact_even_when_admm_stops_early(octo_B):
    problem = AllocationProblem(octo_B, 0.0, 1.0, health=octo_health(m1=0.0, m5=0.6))
    v = OCTO_HOVER + np.array([0.0, 0.3, -0.2, 0.04])
    expected = WLSActiveSet(problem).allocate(v)
    result = QPAllocator(problem, max_iter=5).allocate(v)
    assert result.status == "optimal"
    np.testing.assert_allclose(result.u, expected.u, rtol=0, atol=1e-9)


def test_plain_osqp_solves_the_octorotor_hover(octo_B):
    for case in ("healthy", "motor1_failed", "motor1_failed_motor5_60pct"):
        health, v = OCTO_CASES[case]
        problem = AllocationProblem(octo_B, 0.0, 1.0, health=health)
        result = QPAllocator(problem, polish=False).allocate(v)
        assert result.status == "optimal"
        np.testing.assert_allclose(result.u, WLSActiveSet(problem).allocate(v).u, atol=1e-6)


def test_warm_start_does_not_increase_osqp_iterations_on_a_similar_demand(octo_B):
    problem = AllocationProblem(octo_B, 0.0, 1.0, health=octo_health(m1=0.0, m5=0.6))
    v = OCTO_HOVER + np.array([0.0, 0.2, -0.1, 0.02])
    nearby = v * 1.001
    warm = QPAllocator(problem)
    first = warm.allocate(v)
    second = warm.allocate(nearby)
    cold = QPAllocator(problem, warm_start=False).allocate(nearby)
    assert first.status == second.status == "optimal"
    assert second.iterations <= first.iterations
    assert second.iterations <= cold.iterations
    np.testing.assert_allclose(second.u, cold.u, rtol=0, atol=1e-6)


def test_warm_start_uses_the_previous_command_when_given(octo_B):
    problem = AllocationProblem(octo_B, 0.0, 1.0)
    allocator = QPAllocator(problem)
    u_prev = allocator.allocate(OCTO_HOVER).u
    fresh = QPAllocator(problem)
    with_prev = fresh.allocate(OCTO_HOVER * 1.001, u_prev)
    assert with_prev.status == "optimal"
    assert with_prev.iterations <= QPAllocator(problem).allocate(OCTO_HOVER * 1.001).iterations


@pytest.mark.parametrize("solver", SOLVERS)
def test_nan_demand_is_invalid_input_with_a_finite_command(octo_B, solver):
    allocator = QPAllocator(AllocationProblem(octo_B, 0.0, 1.0), solver=solver)
    result = allocator.allocate(np.array([np.nan, 0.0, 0.0, 0.0]))
    assert result.status == "invalid_input"
    assert np.all(np.isfinite(result.u))
    assert np.all(result.u >= 0.0) and np.all(result.u <= 1.0)


def test_all_motors_pinned_returns_the_pins():
    problem = AllocationProblem(np.ones((1, 4)), 0.0, 1.0, health=np.zeros(4))
    result = QPAllocator(problem).allocate(np.array([1.0]))
    np.testing.assert_array_equal(result.u, 0.0)
    assert result.status == "infeasible_demand"


# --- construction ----------------------------------------------------------------------------


def test_unknown_solver_is_rejected_with_the_valid_names(octo_B):
    problem = AllocationProblem(octo_B, 0.0, 1.0)
    with pytest.raises(ValueError, match="osqp, daqp, proxqp, quadprog, cvxpy"):
        QPAllocator(problem, solver="gurobi")


@pytest.mark.parametrize("gamma", [0.0, -1.0, math.nan, math.inf])
def test_non_positive_or_non_finite_gamma_is_rejected(octo_B, gamma):
    with pytest.raises(ValueError, match="gamma"):
        QPAllocator(AllocationProblem(octo_B, 0.0, 1.0), gamma=gamma)


@pytest.mark.parametrize(("name", "value"), [("eps", 0.0), ("max_iter", 0)])
def test_non_positive_settings_are_rejected(octo_B, name, value):
    with pytest.raises(ValueError, match=name):
        QPAllocator(AllocationProblem(octo_B, 0.0, 1.0), **{name: value})


def test_describe_reports_solver_gamma_and_eps(octo_B):
    allocator = QPAllocator(AllocationProblem(octo_B, 0.0, 1.0), solver="daqp", gamma=1e5,
                            eps=1e-8)
    description = allocator.describe()
    assert description["method"] == "qp"
    assert description["class"] == "QPAllocator"
    assert (description["solver"], description["gamma"], description["eps"]) == \
        ("daqp", 1e5, 1e-8)
    json.dumps(description)
    assert QPAllocator.exact


def test_huge_demands_keep_the_solver_quiet_and_match_wls(capfd):
    B = coaxial_octorotor_vehicle().effectiveness
    problem = AllocationProblem(B, 0.0, 1.0)
    qp, wls = QPAllocator(problem), WLSActiveSet(problem)
    for v in ([1e300, 0.0, 0.0, 0.0], [1e16, 3.0, -2.0, 1.0], [-1e200, 1e200, 0.0, 0.0]):
        result = qp.allocate(np.array(v))
        assert result.status == "infeasible_demand"
        np.testing.assert_allclose(result.u, wls.allocate(np.array(v)).u, atol=1e-12)
    captured = capfd.readouterr()
    assert "ERROR" not in captured.out + captured.err
