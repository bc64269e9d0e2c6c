"""1-norm allocation (``l1``, :class:`~allocation.l1.L1Allocation`) against linprog on independent
LPs: the least 1-norm effort for attainable demands, the least error and then the least effort
for unattainable ones, full weightings and axis priority, fault-updated weights, the sparsity
of its commands against WLS, the one-shot form and its properties. The reference bounds the
effort by ``t >= |W1 (u - u_pref)|`` with the demand as an equality (for an unattainable
demand the least error first, then the least effort: two LPs), where the allocator solves one
exact-penalty LP with split variables."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import linprog

from allocation import AllocationProblem, L1Allocation, WLSActiveSet, allocate
from allocation.l1 import L1_SOLVERS
from tests.allocation.lp_cases import (
    CASE_2,
    CASES,
    HEALTHY,
    HOVER,
    OCTO,
    U_HOVER,
    demands,
    finite,
    health_values,
    hyp,
    pinned_limits,
    random_problem,
)


def reference_l1(B_eff, lo, hi, W1, u_pref, v, Wv=None) -> tuple[float, float]:
    """``(least 1-norm error, least 1-norm effort at that error)`` with ``t`` and ``s``
    bounding the effort and error rows (inequalities), two LPs."""
    k, m = B_eff.shape
    Wv = np.eye(k) if Wv is None else Wv
    G = Wv @ B_eff
    # x = (u, t, s): -t <= W1 (u - u_pref) <= t, -s <= G u - Wv v <= s.
    z_mk, z_km = np.zeros((m, k)), np.zeros((k, m))
    A_ub = np.block([[W1, -np.eye(m), z_mk], [-W1, -np.eye(m), z_mk],
                     [G, z_km, -np.eye(k)], [-G, z_km, -np.eye(k)]])
    b_ub = np.concatenate([W1 @ u_pref, -W1 @ u_pref, Wv @ v, -(Wv @ v)])
    bounds = [*zip(lo, hi, strict=True)] + [(0.0, None)] * (m + k)
    error = linprog(np.r_[np.zeros(2 * m), np.ones(k)], A_ub=A_ub, b_ub=b_ub, bounds=bounds,
                    method="highs")
    assert error.status == 0
    cap = np.r_[np.zeros(2 * m), np.ones(k)]
    effort = linprog(np.r_[np.zeros(m), np.ones(m), np.zeros(k)],
                     A_ub=np.vstack([A_ub, cap[None]]),
                     b_ub=np.r_[b_ub, error.fun * (1 + 1e-12) + 1e-12], bounds=bounds,
                     method="highs")
    assert effort.status == 0
    return float(error.fun), float(effort.fun)


def effort_of(allocator: L1Allocation, u: np.ndarray) -> float:
    return float(np.abs(allocator.effort_weights @ (u - allocator.problem.u_pref)).sum())


def l1_for(health, solver="highs", **kwargs) -> L1Allocation:
    return L1Allocation(AllocationProblem(OCTO, 0.0, 1.0, health=health, u_pref=U_HOVER,
                                          **kwargs), solver=solver)


@pytest.mark.parametrize("solver", L1_SOLVERS)
@pytest.mark.parametrize("case", CASES)
def test_l1_meets_attainable_demands_with_the_least_1_norm_effort(solver, case):
    health = CASES[case]
    allocator = l1_for(health, solver)
    B_eff = OCTO * health
    lo, hi = pinned_limits(health, U_HOVER)
    W1 = allocator.effort_weights
    met = 0
    for v in demands(20, 1.0, seed=len(case)):
        result = allocator.allocate(v)
        error, effort = reference_l1(B_eff, lo, hi, W1, U_HOVER, v)
        assert np.abs(result.v_error).sum() == pytest.approx(error, abs=1e-9)
        assert effort_of(allocator, result.u) == pytest.approx(effort, rel=1e-7, abs=1e-9)
        if error <= 1e-9:
            met += 1
            assert result.status == "optimal"
            np.testing.assert_allclose(result.v, v, atol=1e-9)
    assert met >= 5


@pytest.mark.parametrize("solver", L1_SOLVERS)
@pytest.mark.parametrize("case", CASES)
def test_l1_unattainable_demands_get_the_least_error_then_the_least_effort(solver, case):
    health = CASES[case]
    allocator = l1_for(health, solver)
    lo, hi = pinned_limits(health, U_HOVER)
    unattainable = 0
    for v in demands(15, 8.0, seed=20 + len(case)):
        result = allocator.allocate(v)
        error, effort = reference_l1(OCTO * health, lo, hi, allocator.effort_weights,
                                     U_HOVER, v)
        assert np.abs(result.v_error).sum() == pytest.approx(error, rel=1e-9, abs=1e-9)
        assert effort_of(allocator, result.u) == pytest.approx(effort, rel=1e-7, abs=1e-9)
        if error > 1e-6:
            unattainable += 1
            assert result.status == "infeasible_demand"
    assert unattainable >= 5


def test_l1_with_a_full_effort_weighting_and_axis_priority():
    rng = np.random.default_rng(2)
    Wu = np.eye(8) + 0.2 * rng.normal(size=(8, 8))
    Wv = np.diag([1.0, 10.0, 10.0, 30.0])
    for solver in L1_SOLVERS:
        allocator = L1Allocation(AllocationProblem(OCTO, 0.0, 1.0, Wu=Wu, Wv=Wv,
                                                   u_pref=U_HOVER, health=CASE_2),
                                 solver=solver)
        assert not allocator.programme.split
        lo, hi = pinned_limits(CASE_2, U_HOVER)
        for v in np.vstack([demands(8, 1.0, seed=1), demands(8, 4.0, seed=2)]):
            result = allocator.allocate(v)
            error, effort = reference_l1(OCTO * CASE_2, lo, hi, allocator.effort_weights,
                                         U_HOVER, v, Wv=Wv)
            assert np.abs(Wv @ result.v_error).sum() == pytest.approx(error, abs=1e-8)
            assert effort_of(allocator, result.u) == pytest.approx(effort, rel=1e-6, abs=1e-8)


def test_l1_fault_updated_weights_follow_set_health():
    allocator = l1_for(HEALTHY)
    np.testing.assert_array_equal(allocator.effort_weights, np.eye(8))
    allocator.set_health(CASE_2)
    # Motor 5 at 60 % is the weakest working motor: weight 1, the others 0.6 (motor 1, failed,
    # is pinned: its weight does not matter).
    np.testing.assert_allclose(np.diag(allocator.effort_weights)[1:],
                               [0.6, 0.6, 0.6, 1, 0.6, 0.6, 0.6])
    fresh = l1_for(CASE_2)
    for v in demands(10, 1.0, seed=4):
        np.testing.assert_allclose(allocator.allocate(v).u, fresh.allocate(v).u, atol=1e-9)
    result = allocator.allocate(HOVER)
    assert result.status == "optimal" and result.u[0] == U_HOVER[0]


def _highs_lp(allocator: L1Allocation) -> tuple[np.ndarray, ...]:
    """The programme the allocator's HiGHS model holds: dense A, costs and the bounds of the
    effort rows (those of the first k rows, the error's, are set by each call's demand)."""
    lp = allocator._model._h.getLp()
    A = np.zeros((lp.num_row_, lp.num_col_))
    start, index, value = (np.asarray(x) for x in (lp.a_matrix_.start_, lp.a_matrix_.index_,
                                                   lp.a_matrix_.value_))
    for col in range(lp.num_col_):
        A[index[start[col]:start[col + 1]], col] = value[start[col]:start[col + 1]]
    k = allocator.problem.k
    return A, np.asarray(lp.col_cost_), np.asarray(lp.row_lower_)[k:], np.asarray(
        lp.row_upper_)[k:]


@pytest.mark.parametrize("full_weighting", [False, True], ids=["diagonal", "full"])
def test_l1_health_changes_update_the_highs_model_to_the_programme_a_new_one_holds(
        full_weighting):
    # The model is updated in place (its basis carries over the change); what it holds must
    # be what a model built for the new health holds, entry for entry.
    rng = np.random.default_rng(5)
    Wu = np.eye(8) + 0.2 * rng.normal(size=(8, 8)) if full_weighting else None
    kwargs = {} if Wu is None else {"Wu": Wu}
    allocator = l1_for(HEALTHY, **kwargs)
    assert allocator.programme.split is not full_weighting
    for health in (CASE_2, np.linspace(1.0, 0.3, 8), HEALTHY, CASE_2 * 0.5):
        allocator.allocate(demands(1, 1.0, seed=9)[0])  # a basis to carry over
        allocator.set_health(health)
        fresh = l1_for(health, **kwargs)
        for got, want in zip(_highs_lp(allocator), _highs_lp(fresh), strict=True):
            np.testing.assert_array_equal(got, want)
        for v in demands(5, 2.0, seed=11):
            a, b = allocator.allocate(v), fresh.allocate(v)
            assert np.abs(a.v_error).sum() == pytest.approx(np.abs(b.v_error).sum(), abs=1e-9)
            assert effort_of(allocator, a.u) == pytest.approx(effort_of(fresh, b.u), abs=1e-9)


def test_l1_a_health_ramp_keeps_the_basis_and_reset_starts_cold():
    allocator, fresh = l1_for(HEALTHY), l1_for(HEALTHY)
    v = demands(1, 1.0, seed=3)[0]
    first = allocator.allocate(v).iterations
    assert first > 0
    # A slow ramp leaves the optimal basis optimal: no pivots after the first solve.
    pivots = 0
    for level in np.linspace(1.0, 0.7, 30):
        allocator.set_health(np.r_[1.0, 1.0, 1.0, 1.0, level, 1.0, 1.0, 1.0])
        pivots += allocator.allocate(v).iterations
    assert pivots <= 2
    # A new run (reset) solves as a new allocator: from no basis.
    allocator.set_health(HEALTHY)
    allocator.reset()
    again = allocator.allocate(v)
    assert again.iterations == first == fresh.allocate(v).iterations


def test_l1_concentrates_the_effort_on_few_motors_where_wls_spreads_it():
    problem = AllocationProblem(OCTO, 0.0, 1.0, u_pref=U_HOVER)
    l1, wls = L1Allocation(problem), WLSActiveSet(problem)
    moved_l1, moved_wls = [], []
    for v in demands(100, 1.0, seed=9):
        moved_l1.append(np.sum(np.abs(l1.allocate(v).u - U_HOVER) > 1e-9))
        moved_wls.append(np.sum(np.abs(wls.allocate(v).u - U_HOVER) > 1e-9))
    assert max(moved_l1) <= 4  # a vertex: at most k motors off their preferred command
    assert min(moved_wls) == 8
    assert np.mean(moved_l1) < 0.6 * np.mean(moved_wls)


def test_l1_one_shot_uses_gamma_literally_and_accepts_ud():
    v = HOVER + np.array([0.0, 0.1, -0.1, 0.02])
    result = allocate("l1", OCTO, v, 0.0, 1.0, ud=U_HOVER)
    assert result.status == "optimal"
    np.testing.assert_allclose(result.v, v, atol=1e-9)
    assert allocate("l1-linprog", OCTO, v, 0.0, 1.0, ud=U_HOVER).status == "optimal"


@hyp
@given(v=arrays(float, 4, elements=finite), health=arrays(float, 8, elements=health_values))
def test_l1_error_never_exceeds_that_of_the_preferred_command(v, health):
    allocator = l1_for(health)
    result = allocator.allocate(v)
    assert np.all(np.isfinite(result.u)) and np.all((result.u >= 0) & (result.u <= 1))
    assert result.status in ("optimal", "infeasible_demand")
    lo, hi = pinned_limits(health, U_HOVER)
    hold = np.clip(U_HOVER, lo, hi)
    assert np.abs(result.v_error).sum() <= np.abs(v - (OCTO * health) @ hold).sum() + 1e-9


@hyp
@given(u_star=arrays(float, 8, elements=st.floats(0.0, 1.0)),
       health=arrays(float, 8, elements=st.one_of(st.just(0.0), st.floats(0.2, 1.0))))
def test_l1_meets_every_attainable_demand(u_star, health):
    v = (OCTO * health) @ u_star
    result = l1_for(health).allocate(v)
    assert np.max(np.abs(result.v_error)) <= 1e-6 * max(1.0, np.max(np.abs(v)))
    assert result.status == "optimal"


@pytest.mark.slow
def test_l1_matches_the_reference_on_many_random_problems():
    rng = np.random.default_rng(12)
    for _ in range(200):
        problem, v = random_problem(rng)
        allocator = L1Allocation(problem)
        result = allocator.allocate(v)
        error, effort = reference_l1(problem.B, problem.umin, problem.umax,
                                     allocator.effort_weights, problem.u_pref, v)
        assert np.abs(result.v_error).sum() == pytest.approx(error, rel=1e-7, abs=1e-8)
        assert effort_of(allocator, result.u) == pytest.approx(effort, rel=1e-6, abs=1e-8)
