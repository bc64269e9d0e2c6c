"""Direct allocation (``dir``, :class:`~allocation.direct.DirectAllocation`) against linprog on
independent LPs: the scale along the demand's direction for every solver, origin and fault
case, unattainable demands, the facet normals, rank-deficient, rate-limited and degenerate
demands, and its properties. The reference states the LP over the commands themselves
(``max a  s.t.  B_eff u - a d = B_eff u_ref``), as :func:`allocation.max_along` does, where the
allocator solves it over ``u - u_ref`` with a normalised direction or by its facet form."""

import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import linprog

from allocation import AllocationProblem, DirectAllocation, allocate, max_along
from allocation.direct import DIRECT_SOLVERS, MAX_FACET_SUBSETS, facet_normals
from tests.allocation.lp_cases import (
    CASE_2,
    CASES,
    HOVER,
    MOTOR_1,
    MOTORS_1_5,
    OCTO,
    demands,
    finite,
    health_values,
    hyp,
    pinned_limits,
    random_problem,
)


def reference_scale(B_eff, lo, hi, u_ref, v) -> float:
    """``max a  s.t.  B_eff u - a (v - B_eff u_ref) = B_eff u_ref, lo <= u <= hi`` (commands
    as variables, the direction unscaled)."""
    m = B_eff.shape[1]
    v_ref = B_eff @ u_ref
    d = v - v_ref
    res = linprog(np.r_[np.zeros(m), -1.0], A_eq=np.hstack([B_eff, -d[:, None]]), b_eq=v_ref,
                  bounds=[*zip(lo, hi, strict=True), (0.0, None)], method="highs")
    assert res.status == 0
    return float(res.x[-1])


def test_facet_normals_of_the_octorotor_and_the_limits_of_enumeration():
    normals = facet_normals(OCTO)
    # 56 triples of columns span 20 distinct planes (coaxial structure: b1 + b2 = b7 + b8).
    assert normals.shape == (40, 4)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    np.testing.assert_array_equal(facet_normals(np.array([[2.0, -1.0, 3.0]])), [[1.0], [-1.0]])
    assert facet_normals(np.ones((3, 5))) is None  # rank 1: no plane spanned by 2 columns
    wide = math.ceil(MAX_FACET_SUBSETS ** (1 / 3)) * 3
    assert facet_normals(np.ones((4, wide))) is None


@pytest.mark.parametrize("solver", DIRECT_SOLVERS)
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("scale", [1.0, 4.0])
def test_direct_scale_matches_linprog_on_the_command_formulation(solver, case, scale):
    health = CASES[case]
    allocator = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0, health=health),
                                 solver=solver)
    B_eff = OCTO * health
    lo, hi = pinned_limits(health, np.zeros(8))
    u_ref, v_ref = allocator.reference()
    np.testing.assert_allclose(u_ref, 0.5 * (lo + hi))
    for v in demands(25, scale, seed=int(10 * scale) + len(case)):
        result = allocator.allocate(v)
        a = allocator.last_scale
        assert a == pytest.approx(reference_scale(B_eff, lo, hi, u_ref, v), rel=1e-7, abs=1e-9)
        assert allocator.direct_scale(v) == pytest.approx(a, rel=1e-12, abs=1e-12)
        # a >= 1: the demand met; a < 1: the boundary point along the demand's direction.
        np.testing.assert_allclose(result.v, v_ref + min(a, 1.0) * (v - v_ref), atol=1e-9)
        assert result.status == ("optimal" if a >= 1.0 - 1e-9 else "infeasible_demand")
        assert np.all((result.u >= lo) & (result.u <= hi))


def test_direct_scale_agrees_with_max_along():
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=CASE_2)
    allocator = DirectAllocation(problem)
    _, v_ref = allocator.reference()
    for v in demands(10, 4.0, seed=3):
        reach = max_along(OCTO, 0.0, 1.0, v - v_ref, health=CASE_2, origin=v_ref)
        assert allocator.direct_scale(v) == pytest.approx(reach.alpha, rel=1e-7)


@pytest.mark.parametrize("origin", ["center", "pref", "zero"])
def test_direct_allocation_of_random_problems_matches_linprog(origin):
    rng = np.random.default_rng(7)
    for _ in range(60):
        problem, v = random_problem(rng)
        for solver in DIRECT_SOLVERS:
            allocator = DirectAllocation(problem, solver=solver, origin=origin)
            result = allocator.allocate(v)
            u_ref, v_ref = allocator.reference()
            a = allocator.last_scale
            expected = reference_scale(problem.B, problem.umin, problem.umax, u_ref, v)
            assert a == pytest.approx(expected, rel=1e-6, abs=1e-8), (solver, problem.B, v)
            np.testing.assert_allclose(result.v, v_ref + min(a, 1.0) * (v - v_ref),
                                       atol=1e-8 * max(1.0, np.abs(v).max()))


def test_qcat_origin_for_symmetric_limits_is_the_centre():
    """With limits symmetric about 0, QCAT's dir_alloc (origin u = 0; u = u*/a if a > 1)."""
    B = OCTO[1:]  # the three moments, umin = -1, umax = 1 (QCAT's convention)
    for v in demands(10, 10.0, seed=5)[:, 1:]:
        result = allocate("dir", B, v, -1.0, 1.0)
        a = reference_scale(B, -np.ones(8), np.ones(8), np.zeros(8), v)
        np.testing.assert_allclose(result.v, min(a, 1.0) * v, atol=1e-9)
        zero = allocate("dir", B, v, -1.0, 1.0, origin="zero")
        np.testing.assert_allclose(zero.v, result.v, atol=1e-9)


def test_unattainable_demand_keeps_its_direction_and_reports_a_below_one():
    allocator = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0, health=MOTORS_1_5))
    _, v_ref = allocator.reference()
    v = HOVER + np.array([0.0, 0.0, 0.2, 0.0])  # positive pitch: lost with the pair 1, 5
    result = allocator.allocate(v)
    a = allocator.last_scale
    assert 0.0 <= a < 1.0
    assert result.status == "infeasible_demand"
    achieved, wanted = result.v - v_ref, v - v_ref
    cosine = achieved @ wanted / (np.linalg.norm(achieved) * np.linalg.norm(wanted))
    assert cosine == pytest.approx(1.0, abs=1e-12)
    assert result.v[2] <= 1e-9
    assert result.u[0] == 0.0 and result.u[4] == 0.0


def test_octorotor_with_motor_1_failed_meets_hover_with_a_margin():
    healthy = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0))
    failed = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0, health=MOTOR_1))
    for allocator in (healthy, failed):
        result = allocator.allocate(HOVER)
        assert result.status == "optimal"
        np.testing.assert_allclose(result.v, HOVER, atol=1e-9)
    assert failed.allocate(HOVER).u[0] == 0.0
    # Losing motor 1 shrinks the attainable set: the same demand is nearer its boundary.
    assert 1.0 < failed.direct_scale(HOVER) < healthy.direct_scale(HOVER)


def test_set_health_updates_the_attainable_set():
    allocator = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0))
    v = HOVER + np.array([0.0, 0.0, 0.3, 0.0])
    before = allocator.direct_scale(v)
    allocator.set_health(MOTORS_1_5)
    fresh = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0, health=MOTORS_1_5))
    assert allocator.direct_scale(v) == pytest.approx(fresh.direct_scale(v), rel=1e-12)
    np.testing.assert_allclose(allocator.allocate(v).u, fresh.allocate(v).u, atol=1e-12)
    assert allocator.direct_scale(v) < 1.0 < before


@pytest.mark.parametrize("solver", DIRECT_SOLVERS)
def test_demand_at_the_origin_and_zero_demand(solver):
    allocator = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0), solver=solver)
    u_ref, v_ref = allocator.reference()
    at_origin = allocator.allocate(v_ref)
    assert allocator.last_scale == math.inf
    np.testing.assert_array_equal(at_origin.u, u_ref)
    assert at_origin.status == "optimal"
    zero = allocator.allocate(np.zeros(4))  # all motors off: a vertex, reached exactly at a = 1
    assert allocator.last_scale == pytest.approx(1.0)
    np.testing.assert_allclose(zero.u, 0.0, atol=1e-12)
    assert zero.status == "optimal"


@pytest.mark.parametrize("solver", DIRECT_SOLVERS)
def test_rank_deficient_cases_do_not_raise(solver):
    # Two working motors (rank 2 of 4 axes), none, and a B with two equal rows.
    for health in (np.array([1, 1, 0, 0, 0, 0, 0, 0.0]), np.zeros(8)):
        allocator = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0, health=health),
                                     solver=solver)
        for v in demands(5, 2.0, seed=11):
            result = allocator.allocate(v)
            assert result.status in ("optimal", "infeasible_demand")
            assert 0.0 <= allocator.last_scale < 1.0
    B = np.vstack([OCTO[:2], OCTO[1]])
    allocator = DirectAllocation(AllocationProblem(B, 0.0, 1.0), solver=solver)
    inside = allocator.allocate(B @ np.full(8, 0.3))
    assert inside.status == "optimal" and allocator.last_scale >= 1.0
    outside = allocator.allocate(np.array([20.0, 0.5, -0.5]))  # rows 2 and 3 must agree
    assert outside.status == "infeasible_demand" and allocator.last_scale == 0.0


def test_last_scale_is_nan_after_invalid_input_and_demands_of_any_magnitude_work():
    allocator = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0))
    allocator.allocate(HOVER)
    assert allocator.allocate(np.array([np.nan, 0, 0, 0])).status == "invalid_input"
    assert math.isnan(allocator.last_scale)
    assert math.isnan(allocator.direct_scale(np.array([np.inf, 0, 0, 0])))
    _, v_ref = allocator.reference()
    for size in (1e-12, 1e12):
        direction = np.array([1.0, 0.3, -0.2, 0.05])
        result = allocator.allocate(v_ref + size * direction)
        assert allocator.last_scale == pytest.approx(
            allocator.direct_scale(v_ref + direction) / size, rel=1e-9)
        assert np.all(np.isfinite(result.u))


def test_rate_limited_call_takes_the_direction_from_the_rate_limited_box():
    problem = AllocationProblem(OCTO, 0.0, 1.0, rate_limit=10.0, dt=0.001)
    allocator = DirectAllocation(problem)
    u_prev = np.full(8, 0.3)
    u_ref, _ = allocator.reference(u_prev)
    np.testing.assert_allclose(u_ref, u_prev)
    result = allocator.allocate(HOVER + np.array([0, 0.5, 0, 0]), u_prev=u_prev)
    assert allocator.last_scale < 1.0
    assert np.all(np.abs(result.u - u_prev) <= 0.01 + 1e-12)
    lo, hi = problem.bounds(u_prev)
    assert allocator.last_scale == pytest.approx(
        reference_scale(OCTO, lo, hi, u_ref, HOVER + np.array([0, 0.5, 0, 0])), rel=1e-7)


@hyp
@given(v=arrays(float, 4, elements=finite), health=arrays(float, 8, elements=health_values),
       solver=st.sampled_from(DIRECT_SOLVERS))
# Found by Hypothesis (2026-12-24): three working motors, a demand of 1e-7 N seen from the
# centre's 9 N. The LP keeps B_eff du = a d to its accuracy in units of the direction d (it is
# solved for d / |d|; HiGHS's primal feasibility tolerance is 1e-7 there), 4e-9 of |d| here:
# 3.6e-8 on yaw, which a tolerance of 1e-8 |v| called a broken direction.
@example(v=np.array([1.1920929e-07, 1.1920929e-07, 1.1920929e-07, 0.0]),
         health=np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]), solver="facet")
def test_direct_allocation_keeps_the_direction_of_any_demand(v, health, solver):
    allocator = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0, health=health),
                                 solver=solver)
    result = allocator.allocate(v)
    a = allocator.last_scale
    _, v_ref = allocator.reference()
    assert np.all(np.isfinite(result.u)) and np.all((result.u >= 0) & (result.u <= 1))
    assert result.status in ("optimal", "infeasible_demand")
    assert a >= 0.0
    np.testing.assert_allclose(result.v, v_ref + min(a, 1.0) * (v - v_ref),
                               atol=1e-7 * max(1.0, np.abs(v - v_ref).max()))


@hyp
@given(u_star=arrays(float, 8, elements=st.floats(0.0, 1.0)),
       health=arrays(float, 8, elements=st.one_of(st.just(0.0), st.floats(0.2, 1.0))))
def test_direct_allocation_meets_every_attainable_demand(u_star, health):
    v = (OCTO * health) @ u_star
    allocator = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0, health=health))
    result = allocator.allocate(v)
    assert allocator.last_scale >= 1.0 - 1e-9
    assert np.max(np.abs(result.v_error)) <= 1e-6 * max(1.0, np.max(np.abs(v)))
    assert result.status == "optimal"


# ------------------------------------------------------------------------------ slow


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_facet_form_matches_linprog_on_1000_octorotor_demands(case):
    health = CASES[case]
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=health)
    facet = DirectAllocation(problem)
    lp = DirectAllocation(problem, solver="linprog")
    lo, hi = pinned_limits(health, np.zeros(8))
    u_ref, _ = facet.reference()
    vs = np.vstack([demands(500, 1.0, seed=100), demands(500, 4.0, seed=101)])
    for i, v in enumerate(vs):
        a_facet = facet.allocate(v)
        a_lp = lp.allocate(v)
        assert facet.last_scale == pytest.approx(lp.last_scale, rel=1e-8, abs=1e-10)
        np.testing.assert_allclose(a_facet.v, a_lp.v, atol=1e-8)
        if i % 10 == 0:
            assert facet.last_scale == pytest.approx(
                reference_scale(OCTO * health, lo, hi, u_ref, v), rel=1e-7)


def test_the_one_shot_call_measures_from_zero_as_qcat_dir_alloc():
    """allocate("dir", ...) is QCAT's dir_alloc: the direction from u = 0 (origin "zero"),
    also when the limits are not symmetric about 0 (where the class default, the middle of
    the box, differs)."""
    B = OCTO
    problem = AllocationProblem(B, 0.0, 1.0)
    differs = 0
    for v in demands(10, 30.0, seed=7):
        one_shot = allocate("dir", B, v, 0.0, 1.0)
        zero = DirectAllocation(problem, origin="zero").allocate(v)
        centre = DirectAllocation(problem).allocate(v)
        np.testing.assert_array_equal(one_shot.u, zero.u)
        differs += not np.allclose(centre.v, zero.v, atol=1e-9)
    assert differs  # the two origins are different answers for some of these demands


def test_daqps_answer_that_cannot_be_made_exact_is_solved_again_by_highs():
    # Found by hypothesis: DAQP left the commands 4e-7 above their lower bounds, where the
    # exact repair could not move them, and the achieved demand was off by 5e-8.
    health = np.array([0.0, 0.25, 0.0, 0.0, 1.0, 0.0, 0.0625, 1.0])
    allocator = DirectAllocation(AllocationProblem(OCTO, 0.0, 1.0, health=health),
                                 solver="daqp")
    v = np.zeros(4)
    result = allocator.allocate(v)
    a = allocator.last_scale
    _, v_ref = allocator.reference()
    np.testing.assert_allclose(result.v, v_ref + min(a, 1.0) * (v - v_ref), atol=1e-12)
