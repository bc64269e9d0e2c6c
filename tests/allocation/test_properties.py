"""Properties every allocator keeps, and its behaviour on bad input and in fault cases."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from allocation import METHODS, AllocationProblem, AllocationStatus, make_allocator
from models.vehicle import coaxial_octorotor_vehicle, qball_x4

OCTO = coaxial_octorotor_vehicle().effectiveness
QUAD = qball_x4().effectiveness
HOVER_OCTO = np.array([1.7 * 9.8, 0.0, 0.0, 0.0])
HOVER_QUAD = np.array([1.4 * 9.8, 0.0, 0.0, 0.0])

finite = st.floats(-50.0, 50.0, allow_nan=False)
health_values = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0))
hyp = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def build(method, B, health):
    return make_allocator(method, AllocationProblem(B, 0.0, 1.0, health=health))


@pytest.mark.parametrize("method", METHODS)
@hyp
@given(v=arrays(float, 4, elements=finite), health=arrays(float, 8, elements=health_values))
def test_commands_are_finite_and_within_limits_for_any_finite_demand(method, v, health):
    result = build(method, OCTO, health).allocate(v)
    assert np.all(np.isfinite(result.u))
    assert np.all(result.u >= 0.0) and np.all(result.u <= 1.0)
    assert result.status in ("optimal", "saturated", "infeasible_demand", "solver_failed")
    np.testing.assert_allclose(result.v, (OCTO * health) @ result.u, atol=1e-12)
    np.testing.assert_allclose(result.v_error, v - result.v, atol=1e-12)


# Motors above 20 % health: a weaker motor contributes so little that, at gamma = 1e6, the
# effort of driving it to its limit can outweigh the allocation error it would remove (the
# residual of the weighted problem grows like 1/(gamma l_c^2)); that is the weighted problem's
# true optimum, not a solver error, and is covered by the bounded-least-squares equivalence.
working_health = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.2, 1.0))


@pytest.mark.parametrize("method", ["wls", "qp"])
@hyp
@given(u_star=arrays(float, 8, elements=st.floats(0.0, 1.0)),
       health=arrays(float, 8, elements=working_health))
def test_optimal_methods_meet_every_attainable_demand(method, u_star, health):
    v = (OCTO * health) @ u_star
    result = build(method, OCTO, health).allocate(v)
    assert np.max(np.abs(result.v_error)) <= 1e-6 * max(1.0, np.max(np.abs(v)))
    assert result.status == "optimal"


@pytest.mark.parametrize("method", ["rpi", "seqdesat"])
@hyp
@given(dv=arrays(float, 4, elements=st.floats(-0.2, 0.2)),
       health=arrays(float, 8, elements=st.floats(0.8, 1.0)))
def test_heuristics_meet_demands_near_hover_with_mild_faults(method, dv, health):
    v = HOVER_OCTO + dv * np.array([10.0, 1.0, 1.0, 0.5])
    result = build(method, OCTO, health).allocate(v)
    # PX4's mixer (seqdesat) zeroes normalised entries below 1e-3, so it meets a demand only
    # to about that precision when degraded motors make some entries small.
    tol = 1e-3 if method == "seqdesat" else 1e-6
    assert np.max(np.abs(result.v_error)) <= tol * np.max(np.abs(v))


@hyp
@given(v=arrays(float, 4, elements=finite), health=arrays(float, 8, elements=health_values))
def test_weighted_pseudo_inverse_meets_the_demand_when_its_solution_needs_no_clipping(v, health):
    clipped = build("wpi", OCTO, health).allocate(v)
    free = make_allocator("wpi", AllocationProblem(OCTO, -1e6, 1e6, health=health)).allocate(v)
    if np.all((free.u >= 0.0) & (free.u <= 1.0)):
        np.testing.assert_array_equal(clipped.u, free.u)
        if free.status == "optimal":
            assert clipped.status == "optimal"


@pytest.mark.parametrize("method", ["rpi"])
@hyp
@given(u_star=arrays(float, 8, elements=st.floats(0.0, 1.0)),
       health=arrays(float, 8, elements=health_values))
def test_redistribution_meets_the_demand_whenever_it_reports_optimal(method, u_star, health):
    v = (OCTO * health) @ u_star
    result = build(method, OCTO, health).allocate(v)
    if result.status == "optimal":
        assert np.max(np.abs(result.v_error)) <= 1e-6 * max(1.0, np.max(np.abs(v)))
    else:
        assert result.status == "saturated"


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_demand_gives_invalid_input_and_holds_previous_command(method, bad):
    allocator = build(method, OCTO, np.ones(8))
    u_prev = np.full(8, 0.4)
    result = allocator.allocate(np.array([16.0, bad, 0.0, 0.0]), u_prev=u_prev)
    assert result.status == "invalid_input"
    np.testing.assert_array_equal(result.u, u_prev)
    assert np.all(np.isfinite(result.v)) and np.all(result.v_error == 0.0)


@pytest.mark.parametrize("method", [*METHODS, "yawlast-wls"])
def test_every_status_is_an_allocation_status_member(method):
    allocator = build(method, QUAD, np.ones(4))
    for v in (HOVER_QUAD, 10.0 * HOVER_QUAD, np.array([np.nan, 0.0, 0.0, 0.0])):
        status = allocator.allocate(v).status
        assert type(status) is AllocationStatus, (v, status)


@pytest.mark.parametrize("method", METHODS)
def test_invalid_input_without_history_holds_last_output_then_midpoint(method):
    allocator = build(method, OCTO, np.ones(8))
    first = allocator.allocate(np.array([np.nan, 0, 0, 0]))
    np.testing.assert_allclose(first.u, 0.5)
    good = allocator.allocate(HOVER_OCTO)
    held = allocator.allocate(np.array([np.nan, 0, 0, 0]))
    np.testing.assert_array_equal(held.u, good.u)


@pytest.mark.parametrize("method", METHODS)
def test_a_column_demand_is_accepted_and_other_wrong_shapes_raise(method):
    allocator = build(method, OCTO, np.ones(8))
    flat = allocator.allocate(HOVER_OCTO)
    # numpy.array(casadi.DM) gives (k, 1).
    column = allocator.allocate(HOVER_OCTO.reshape(4, 1), u_prev=flat.u.reshape(8, 1))
    np.testing.assert_array_equal(column.u, allocator.allocate(HOVER_OCTO, flat.u).u)
    with pytest.raises(ValueError, match=r"v_d must have 4 entries.*got shape \(3,\)"):
        allocator.allocate(np.zeros(3))
    with pytest.raises(ValueError, match=r"u_prev must have 8 entries.*got shape \(7,\)"):
        allocator.allocate(HOVER_OCTO, u_prev=np.zeros(7))


@pytest.mark.parametrize("method", METHODS)
def test_unusable_previous_command_is_ignored(method):
    allocator = build(method, OCTO, np.ones(8))
    result = allocator.allocate(HOVER_OCTO, u_prev=np.full(8, np.nan))
    assert result.status == "optimal"


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"B": np.ones((4, 8)), "umin": np.zeros(7), "umax": 1.0}, "umin needs 8 values"),
    ({"B": np.ones((4, 8)), "umin": 1.0, "umax": 0.0}, "umin > umax for motor 1"),
    ({"B": np.ones(8), "umin": 0.0, "umax": 1.0}, "B must be a 2-D"),
    ({"B": np.full((4, 8), np.nan), "umin": 0.0, "umax": 1.0}, "B must be finite"),
    ({"B": np.ones((4, 8)), "umin": 0.0, "umax": 1.0, "health": np.full(8, 1.5)},
     r"health of motor 1 is 1.5, outside \[0, 1\]"),
    ({"B": np.ones((4, 8)), "umin": 0.0, "umax": 1.0, "health": np.ones(4)},
     "health needs 8 values"),
    ({"B": np.ones((4, 8)), "umin": 0.0, "umax": 1.0, "Wu": np.zeros((8, 8))},
     "Wu must be nonsingular"),
    ({"B": np.ones((4, 8)), "umin": 0.0, "umax": 1.0, "Wv": np.ones((3, 3))},
     r"Wv must be \(4, 4\)"),
    ({"B": np.ones((4, 8)), "umin": 0.0, "umax": 1.0, "rate_limit": 5.0},
     "rate_limit and dt go together"),
    ({"B": np.ones((4, 8)), "umin": 0.0, "umax": 1.0, "rate_limit": -1.0, "dt": 0.01},
     "rate_limit must be positive"),
])
def test_bad_construction_raises_value_error_naming_the_problem(kwargs, message):
    with pytest.raises(ValueError, match=message):
        AllocationProblem(**kwargs)


@pytest.mark.parametrize("method", METHODS)
def test_set_health_rejects_values_outside_unit_interval(method):
    allocator = build(method, OCTO, np.ones(8))
    with pytest.raises(ValueError, match="health of motor 3"):
        allocator.set_health([1, 1, np.nan, 1, 1, 1, 1, 1])


def test_unknown_method_is_rejected():
    with pytest.raises(ValueError, match="unknown allocation method 'lp'"):
        make_allocator("lp", AllocationProblem(OCTO, 0.0, 1.0))


@pytest.mark.parametrize("method", METHODS)
def test_rate_limit_keeps_commands_within_a_step_of_the_previous(method):
    problem = AllocationProblem(OCTO, 0.0, 1.0, rate_limit=10.0, dt=0.001)
    allocator = make_allocator(method, problem)
    u_prev = np.full(8, 0.2)
    result = allocator.allocate(HOVER_OCTO, u_prev=u_prev)
    assert np.all(np.abs(result.u - u_prev) <= 0.01 + 1e-12)


# Fault cases of the thesis.

@pytest.mark.parametrize("method", ["wpi", "rpi", "wls", "qp", "seqdesat"])
def test_quadrotor_with_20_percent_loss_on_motor_1_meets_hover(method):
    health = np.array([0.8, 1, 1, 1])
    result = build(method, QUAD, health).allocate(HOVER_QUAD)
    assert result.status == "optimal"
    # Pitch balance: the weakened rear motor 1 must give the thrust of the front motor 2.
    assert 0.8 * result.u[0] == pytest.approx(result.u[1], abs=1e-6)


@pytest.mark.parametrize("method", ["wls", "qp"])
def test_quadrotor_with_half_loss_on_motor_1_cannot_hover(method):
    """With one motor at most 6 N, hover needs motor 1 at 114 %: the demand is unattainable.

    Pitch balance needs T1 = T2, yaw and roll balance then force T2 = T3 = T4, so the weight
    13.72 N needs 3.43 N from motor 1, which at 50 % gives at most 3 N.
    """
    health = np.array([0.5, 1, 1, 1])
    result = build(method, QUAD, health).allocate(HOVER_QUAD)
    assert result.status == "infeasible_demand"
    assert result.u[0] == pytest.approx(1.0)
    assert result.saturated[0]


@pytest.mark.parametrize("method", ["wpi", "rpi", "seqdesat"])
def test_heuristics_flag_the_half_loss_quadrotor_hover_as_saturated(method):
    result = build(method, QUAD, np.array([0.5, 1, 1, 1])).allocate(HOVER_QUAD)
    assert result.status == "saturated"
    assert np.all((result.u >= 0) & (result.u <= 1))


@pytest.mark.parametrize("method", ["wpi", "rpi", "wls", "qp", "seqdesat"])
def test_octorotor_with_motor_1_failed_moves_its_load_to_motor_5(method):
    healthy = build(method, OCTO, np.ones(8)).allocate(HOVER_OCTO)
    health = np.array([0, 1, 1, 1, 1, 1, 1, 1.0])
    result = build(method, OCTO, health).allocate(HOVER_OCTO)
    assert result.status == "optimal"
    assert result.u[0] == 0.0
    assert result.u[4] > healthy.u[4] + 0.1


@pytest.mark.parametrize("method", ["wpi", "rpi", "wls", "qp", "seqdesat"])
def test_octorotor_case_2_motor_1_failed_and_motor_5_at_60_percent_meets_hover(method):
    health = np.array([0, 1, 1, 1, 0.6, 1, 1, 1.0])
    result = build(method, OCTO, health).allocate(HOVER_OCTO + np.array([0, 0, 0.05, 0]))
    assert result.status == "optimal"
    assert result.u[0] == 0.0


@pytest.mark.parametrize("method", ["wls", "qp"])
def test_octorotor_with_coaxial_pair_1_5_lost_cannot_make_positive_pitch(method):
    health = np.array([0, 1, 1, 1, 0, 1, 1, 1.0])
    result = build(method, OCTO, health).allocate(HOVER_OCTO + np.array([0, 0, 0.2, 0]))
    assert result.status == "infeasible_demand"
    assert result.v[2] <= 1e-6
    assert np.all((result.u >= 0) & (result.u <= 1))


@pytest.mark.parametrize("method", ["wpi", "rpi", "seqdesat"])
def test_heuristics_report_saturated_when_the_demand_is_out_of_reach(method):
    health = np.array([0, 1, 1, 1, 0, 1, 1, 1.0])
    result = build(method, OCTO, health).allocate(HOVER_OCTO + np.array([0, 0, 0.2, 0]))
    assert result.status == "saturated"


@pytest.mark.xfail(strict=True, reason="known: at gamma = 1e6 WLS trades 1.7e-6 of allocation "
                   "error for effort with 25 % motors and then reports infeasible_demand for an "
                   "attainable demand (found by the property above on 2026-12-24; open finding "
                   "for the hostile-input issue)")
def test_wls_meets_an_attainable_demand_with_motors_at_25_percent():
    health = np.array([1.0, 0.25, 0.25, 1.0, 1.0, 0.25, 0.25, 1.0])
    v = (OCTO * health) @ np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    result = build("wls", OCTO, health).allocate(v)
    assert np.max(np.abs(result.v_error)) <= 1e-6 * max(1.0, np.max(np.abs(v)))
    assert result.status == "optimal"


@pytest.mark.parametrize("method", [*METHODS, "yawlast-wls"])
def test_a_complex_demand_is_refused_not_truncated(method):
    allocator = build(method, OCTO, np.ones(8))
    with pytest.raises(ValueError, match="v_d must be real, got complex values"):
        allocator.allocate(HOVER_OCTO + 1j)
    with pytest.raises(ValueError, match="u_prev must be real"):
        allocator.allocate(HOVER_OCTO, np.full(8, 0.5) + 0j)
