"""``sls`` and ``mls``, the two solvers of the sequential least-squares problem, checked together
(each check run on both or comparing the two): against a two-stage reference built from kept
solvers (scipy's bvls, then quadprog) and against each other on random problems and on the
octorotor and Qball-X4 fault cases; then the allocator properties, bad options, the iteration
cap, the warm start, the fault-updated weights of (6-13), the fault cases and the one-shot
form."""

import numpy as np
import pytest
import quadprog
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.optimize import lsq_linear

from allocation import (
    AllocationProblem,
    MinimalLeastSquares,
    SequentialLeastSquares,
    allocate,
    make_allocator,
)
from allocation.rules import FAILED_BELOW, NUMPY, pinned_bounds, working_motors
from models.vehicle import qball_x4
from tests.allocation.sequential_cases import (
    HOVER_OCTO,
    OCTO,
    OCTO_CASES,
    SEQUENTIAL,
    build,
    effective,
    octo_demands,
    random_problem,
    stage_one_set_is_a_point,
)

QUAD = qball_x4().effectiveness


HOVER_QUAD = np.array([1.4 * 9.8, 0.0, 0.0, 0.0])


hyp = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
health_values = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0))
# mls works in x = Wu_eff (u - u_pref), where the fault-updated weights spread the columns of
# Wv B Wu^-1 as (l_min / l_max)^(3/2): a motor much weaker than 1e-3 (the failure threshold is
# 1e-6) makes that matrix too ill-conditioned for 1e-9 (mls_health); sls, in u, takes any.
mls_health = st.one_of(st.just(0.0), st.just(1.0), st.floats(1e-3, 1.0))
HEALTH = {"sls": health_values, "mls": mls_health}
# Commands exactly on their limits make degenerate vertices (more active bounds than the null
# space has dimensions): the case the working-set handling of the kernels is for.
unit_commands = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0))


def two_stage_reference(B, v, lo, hi, Wv, Wu, ud):
    """The sequential least-squares solution from kept solvers.

    Stage 1, ``min ||Wv (B u - v)||`` on the box, by scipy's bounded-variable least squares; its
    attained ``B u_1`` is unique. Stage 2, ``min ||Wu (u - ud)||`` on the box subject to
    ``B u = B u_1`` (the rows of B reduced to its range), by quadprog's dual active set. Motors
    with ``lo == hi`` are eliminated. quadprog may call a vertex-tight feasible set
    inconsistent by round-off; the box is then widened by 1e-14 (1e-12, 1e-10) of its range.
    """
    k = B.shape[0]
    free = lo < hi
    u = lo.copy()
    if not free.any():
        return u
    A = Wv @ B
    b = Wv @ v - A[:, ~free] @ lo[~free]
    u1 = lsq_linear(A[:, free], b, bounds=(lo[free], hi[free]), method="bvls", tol=1e-15).x
    b_f = B[:, free]
    left, sv, _ = np.linalg.svd(b_f, full_matrices=False)
    rows = left[:, sv > 1e-10 * sv[0]].T if sv[0] > 0 else np.zeros((0, k))
    E = rows @ b_f
    Q = Wu.T @ Wu
    held = np.where(free, 0.0, lo)
    n = int(free.sum())
    for relax in (0.0, 1e-14, 1e-12, 1e-10):
        eps = relax * (hi[free] - lo[free])
        C = np.hstack([E.T, np.eye(n), -np.eye(n)])
        rhs = np.concatenate([E @ u1, lo[free] - eps, -(hi[free] + eps)])
        try:
            x = quadprog.solve_qp(Q[np.ix_(free, free)], (Q @ (ud - held))[free], C, rhs,
                                  meq=E.shape[0])[0]
        except ValueError:
            continue
        u[free] = np.clip(x, lo[free], hi[free])
        return u
    raise AssertionError("the reference QP failed")


# Against the reference and each other.

def check_random_problems(n, seed):
    rng = np.random.default_rng(seed)
    worst = {"sls": 0.0, "sls coupled": 0.0, "mls": 0.0, "sls-mls": 0.0}
    statuses = set()
    for _ in range(n):
        B, v, lo, hi, Wv, Wu, ud = random_problem(rng)
        sls = allocate("sls", B, v, lo, hi, Wv, Wu, ud)
        mls = allocate("mls", B, v, lo, hi, Wv, Wu, ud)
        reference = two_stage_reference(B, v, lo, hi, Wv, Wu, ud)
        statuses |= {sls.status, mls.status}
        worst["sls"] = max(worst["sls"], np.abs(sls.u - reference).max())
        worst["mls"] = max(worst["mls"], np.abs(mls.u - reference).max())
        worst["sls-mls"] = max(worst["sls-mls"], np.abs(sls.u - mls.u).max())
        B, v, lo, hi, Wv, Wu, ud = random_problem(rng, coupled=True)
        sls = allocate("sls", B, v, lo, hi, Wv, Wu, ud)
        statuses.add(sls.status)
        reference = two_stage_reference(B, v, lo, hi, Wv, Wu, ud)
        worst["sls coupled"] = max(worst["sls coupled"], np.abs(sls.u - reference).max())
    return worst, statuses


def test_sls_and_mls_equal_the_two_stage_reference_on_random_problems():
    # Random columns are never coplanar, so the stage-1 minimiser of an unmet demand is unique
    # and mls solves the sequential problem too. bvls ends up to ~1e-10 short of the stage-1
    # optimum on a few problems; that is the reference's share of the deviation.
    worst, statuses = check_random_problems(300, seed=20)
    assert worst["sls"] <= 1e-9 and worst["sls coupled"] <= 1e-9 and worst["mls"] <= 1e-9
    assert worst["sls-mls"] <= 1e-9
    assert statuses == {"optimal", "infeasible_demand"}


@pytest.mark.slow
def test_sls_and_mls_equal_the_two_stage_reference_on_5000_random_problems():
    worst, statuses = check_random_problems(5000, seed=21)
    assert max(worst.values()) <= 1e-9
    assert statuses == {"optimal", "infeasible_demand"}


def check_octorotor(n, seed):
    """sls against the reference on every demand; mls against sls wherever the sequential
    problem is one mls's formulation settles (the demand met, or a unique stage-1 minimiser)."""
    rng = np.random.default_rng(seed)
    counts = {"met": 0, "unmet, one minimiser": 0, "unmet, a segment": 0}
    worst_sls = worst_mls = 0.0
    for health, spread in OCTO_CASES.values():
        problem = AllocationProblem(OCTO, 0.0, 1.0, health=health)
        B, lo, hi, Wu = effective(problem, health)
        sls, mls = SequentialLeastSquares(problem), MinimalLeastSquares(problem)
        u_sls = u_mls = None
        for v in octo_demands(n, spread, rng):
            a, b = sls.allocate(v, u_sls), mls.allocate(v, u_mls)
            u_sls, u_mls = a.u, b.u
            reference = two_stage_reference(B, v, lo, hi, problem.Wv, Wu, problem.u_pref)
            worst_sls = max(worst_sls, np.abs(a.u - reference).max())
            if a.status == "optimal":
                case = "met"
            elif stage_one_set_is_a_point(B, a.v, lo, hi, rng):
                case = "unmet, one minimiser"
            else:
                case = "unmet, a segment"
            counts[case] += 1
            if case != "unmet, a segment":
                worst_mls = max(worst_mls, np.abs(b.u - a.u).max())
            assert np.abs(b.v - a.v).max() <= 1e-9  # the same attained virtual control
    return worst_sls, worst_mls, counts


def test_octorotor_fault_cases_against_the_reference_and_each_other():
    worst_sls, worst_mls, counts = check_octorotor(40, seed=22)
    assert worst_sls <= 1e-9
    assert worst_mls <= 1e-9
    assert min(counts.values()) > 0


@pytest.mark.slow
def test_octorotor_fault_cases_against_the_reference_on_1000_demands_each():
    worst_sls, worst_mls, counts = check_octorotor(1000, seed=23)
    assert worst_sls <= 1e-9 and worst_mls <= 1e-9
    assert min(counts.values()) > 0


@pytest.mark.parametrize("health", [np.ones(4), np.array([0.8, 1, 1, 1]),
                                    np.array([0.5, 1, 1, 1]), np.array([1, 0, 1, 1.0])])
def test_qball_x4_demands_against_the_reference(health):
    """Square B: stage 1 decides the command unless a motor failed or the demand is unmet."""
    rng = np.random.default_rng(24)
    problem = AllocationProblem(QUAD, 0.0, 1.0, health=health)
    B, lo, hi, Wu = effective(problem, health)
    sls, mls = SequentialLeastSquares(problem), MinimalLeastSquares(problem)
    statuses = set()
    for _ in range(60):
        v = HOVER_QUAD + rng.uniform(-1, 1, 4) * np.array([6.0, 0.6, 0.6, 0.15])
        a, b = sls.allocate(v), mls.allocate(v)
        statuses.add(a.status)
        reference = two_stage_reference(B, v, lo, hi, problem.Wv, Wu, problem.u_pref)
        np.testing.assert_allclose(a.u, reference, atol=1e-9)
        np.testing.assert_allclose(b.u, a.u, atol=1e-9)
    assert "infeasible_demand" in statuses


# Properties, as for the other allocators.

@pytest.mark.parametrize("method", SEQUENTIAL)
@hyp
@given(data=st.data(), u_star=arrays(float, 8, elements=unit_commands))
def test_every_attainable_demand_is_met_with_status_optimal(method, data, u_star):
    health = data.draw(arrays(float, 8, elements=HEALTH[method]), label="health")
    # No error weight to trade against: however weak a working motor, the demand is met.
    # (A motor below FAILED_BELOW counts as failed and is pinned at u_pref = 0.)
    v = (OCTO * health) @ np.where(health >= FAILED_BELOW, u_star, 0.0)
    result = build(method, OCTO, health).allocate(v)
    assert result.status == "optimal"
    assert np.max(np.abs(result.v_error)) <= 1e-9 * max(1.0, np.max(np.abs(v)))


@hyp
@given(u_star=arrays(float, 8, elements=unit_commands),
       health=arrays(float, 8, elements=mls_health))
def test_sls_and_mls_agree_on_every_attainable_demand(u_star, health):
    v = (OCTO * health) @ u_star
    sls = build("sls", OCTO, health).allocate(v)
    mls = build("mls", OCTO, health).allocate(v)
    np.testing.assert_allclose(mls.u, sls.u, atol=1e-9)


@pytest.mark.parametrize("method", SEQUENTIAL)
@hyp
@given(data=st.data(), v=arrays(float, 4, elements=st.floats(-50.0, 50.0)),
       u_prev=arrays(float, 8, elements=unit_commands))
def test_commands_are_finite_within_limits_and_least_residual(method, data, v, u_prev):
    """Any finite demand, from any previous command: finite commands within the limits (and
    the rate window), and the residual of stage 1 (bvls reference) whatever the status."""
    health = data.draw(arrays(float, 8, elements=HEALTH[method]), label="health")
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=health, rate_limit=100.0, dt=0.004)
    result = make_allocator(method, problem).allocate(v, u_prev=u_prev)
    assert result.status in ("optimal", "infeasible_demand")
    lo, hi = problem.bounds(u_prev)
    working, failed = working_motors(health, NUMPY)
    lo, hi = pinned_bounds(working, failed, lo, hi, problem.u_pref, NUMPY)
    assert np.all(np.isfinite(result.u))
    assert np.all(result.u >= lo) and np.all(result.u <= hi)
    free = lo < hi
    B = OCTO * health
    if free.any():
        best = lsq_linear(B[:, free], v - B[:, ~free] @ lo[~free], bounds=(lo[free], hi[free]),
                          method="bvls", tol=1e-15).x
        residual = np.linalg.norm(v - B[:, free] @ best - B[:, ~free] @ lo[~free])
        assert np.linalg.norm(result.v_error) <= residual + 1e-9 * max(1.0, np.abs(v).max())


@pytest.mark.parametrize("method", SEQUENTIAL)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_demand_is_flagged_and_holds_the_previous_command(method, bad):
    allocator = build(method, OCTO, np.ones(8))
    result = allocator.allocate(np.array([16.0, 0.0, bad, 0.0]), u_prev=np.full(8, 0.3))
    assert result.status == "invalid_input"
    np.testing.assert_array_equal(result.u, np.full(8, 0.3))


@pytest.mark.parametrize(("method", "options", "message"), [
    ("sls", {"max_iter": 0}, "max_iter must be >= 1"),
    ("mls", {"max_iter": 0}, "max_iter must be >= 1"),
    ("sls", {"tol": 0.0}, "tol"),
])
def test_bad_options_raise_value_error(method, options, message):
    with pytest.raises(ValueError, match=message):
        build(method, OCTO, np.ones(8), **options)


@pytest.mark.parametrize("method", SEQUENTIAL)
def test_set_health_validates_like_the_other_methods(method):
    allocator = build(method, OCTO, np.ones(8))
    with pytest.raises(ValueError, match="health of motor 2"):
        allocator.set_health([1, 1.5, 1, 1, 1, 1, 1, 1])


@pytest.mark.parametrize("method", SEQUENTIAL)
def test_the_iteration_cap_gives_a_flagged_feasible_command(method):
    health = OCTO_CASES["1 and 5 failed"][0]
    v = HOVER_OCTO + np.array([5.0, 1.0, 1.2, 0.3])
    assert build(method, OCTO, health).allocate(v).iterations > 1
    result = build(method, OCTO, health, max_iter=1).allocate(v)
    assert result.status == "solver_failed"
    assert np.all(np.isfinite(result.u)) and np.all((result.u >= 0) & (result.u <= 1))


# Warm start and fault cases.

@pytest.mark.parametrize("method", SEQUENTIAL)
def test_warm_start_reduces_the_iterations_and_keeps_the_optimum(method):
    """A demand sweeping in and out of reach (pair 1-5 lost, half the calls unmet): starting
    from the previous command and the bounds it sits on saves iterations."""
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=OCTO_CASES["1 and 5 failed"][0])
    warm = make_allocator(method, problem)
    u, warm_iterations, cold_iterations, unmet = None, 0, 0, 0
    for t in range(100):
        v = HOVER_OCTO + np.array([2.0 * np.sin(t / 15), 1.5 * np.sin(t / 10),
                                   1.5 * np.cos(t / 10), 0.3 * np.sin(t / 7)])
        result = warm.allocate(v, u)
        u = result.u
        cold = make_allocator(method, problem).allocate(v)
        warm_iterations += result.iterations
        cold_iterations += cold.iterations
        unmet += result.status == "infeasible_demand"
        if method == "sls":  # mls's answer on a segment of minimisers depends on the start
            np.testing.assert_allclose(result.u, cold.u, atol=1e-9)
        np.testing.assert_allclose(result.v, cold.v, atol=1e-9)
    assert 20 < unmet < 80
    assert warm_iterations < 0.7 * cold_iterations


@pytest.mark.parametrize("method", SEQUENTIAL)
def test_fault_updated_weights_reproduce_6_13_exactly(method):
    """(6-13) with W^-1 = diag(l_c): u = W^-1 B' (B W^-1 B')^-1 v on B diag(l_c), no bound
    active: stage 2 is the weighted pseudo-inverse."""
    health = np.array([0.5, 1, 1, 1, 0.6, 1, 1, 0.9])
    v = np.array([1.7 * 9.8, 0.05, -0.1, 0.02])
    b_eff = OCTO * health
    w_inv = np.diag(health)
    expected = w_inv @ b_eff.T @ np.linalg.solve(b_eff @ w_inv @ b_eff.T, v)
    allocator = build(method, OCTO, np.ones(8))
    allocator.set_health(health)
    result = allocator.allocate(v)
    np.testing.assert_allclose(result.u, expected, atol=1e-12)
    assert result.status == "optimal"


@pytest.mark.parametrize("method", SEQUENTIAL)
def test_quadrotor_fault_cases(method):
    met = build(method, QUAD, np.array([0.8, 1, 1, 1])).allocate(HOVER_QUAD)
    assert met.status == "optimal"
    assert 0.8 * met.u[0] == pytest.approx(met.u[1], abs=1e-12)
    unmet = build(method, QUAD, np.array([0.5, 1, 1, 1])).allocate(HOVER_QUAD)
    assert unmet.status == "infeasible_demand"
    assert unmet.u[0] == 1.0 and unmet.saturated[0]


@pytest.mark.parametrize("method", SEQUENTIAL)
def test_octorotor_fault_cases(method):
    healthy = build(method, OCTO, np.ones(8)).allocate(HOVER_OCTO)
    one_failed = build(method, OCTO, np.array([0, 1, 1, 1, 1, 1, 1, 1.0])).allocate(HOVER_OCTO)
    assert one_failed.status == "optimal" and one_failed.u[0] == 0.0
    assert one_failed.u[4] > healthy.u[4] + 0.1
    case_2 = build(method, OCTO, np.array([0, 1, 1, 1, 0.6, 1, 1, 1.0])).allocate(
        HOVER_OCTO + np.array([0, 0, 0.05, 0]))
    assert case_2.status == "optimal" and case_2.u[0] == 0.0
    pair_lost = build(method, OCTO, OCTO_CASES["1 and 5 failed"][0]).allocate(
        HOVER_OCTO + np.array([0, 0, 0.2, 0]))
    assert pair_lost.status == "infeasible_demand"
    assert pair_lost.v[2] <= 1e-9


# The one-shot form.

@pytest.mark.parametrize("method", SEQUENTIAL)
def test_one_shot_allocate_is_qcat_with_its_defaults(method):
    """``allocate(method, B, v, umin, umax, Wv, Wu, ud)``: QCAT's defaults (start at the
    midpoint with an empty working set, 100 iterations); gamma does not apply."""
    rng = np.random.default_rng(28)
    B, v, lo, hi, Wv, Wu, ud = random_problem(rng)
    result = allocate(method, B, v, lo, hi, Wv, Wu, ud)
    cls = SequentialLeastSquares if method == "sls" else MinimalLeastSquares
    direct = cls(AllocationProblem(B, lo, hi, Wv=Wv, Wu=Wu, u_pref=ud), max_iter=100).allocate(v)
    np.testing.assert_array_equal(result.u, direct.u)
    assert result.iterations == direct.iterations
    np.testing.assert_array_equal(allocate(method, B, v, lo, hi, Wv, Wu, ud, gamma=1.0).u,
                                  result.u)
    # The cap holds per stage in sls, for both phases together in mls (QCAT's imax).
    capped = allocate(method, B, v, lo, hi, Wv, Wu, ud, max_iter=1)
    assert capped.iterations <= (2 if method == "sls" else 1)
