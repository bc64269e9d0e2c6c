"""Yaw given up first (:class:`allocation.YawLast`): the Qball-X4 with half a motor lost, which WLS
cannot hover with yaw held, keeps thrust, roll and pitch; the yaw interval against two linear
programmes, the octorotor's interval from the linear programmes, and bad construction."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from allocation import AllocationProblem, YawLast, make_allocator
from models.vehicle import coaxial_octorotor_vehicle, qball_x4

QUAD = qball_x4()
HOVER = np.array([QUAD.body.mass * QUAD.body.gravity, 0.0, 0.0, 0.0])


def test_the_default_quad_cannot_hover_with_yaw_held_after_half_a_motor_is_lost():
    wls = make_allocator("wls", AllocationProblem(QUAD.effectiveness, 0.0, 1.0))
    wls.set_health([0.5, 1, 1, 1])
    result = wls.allocate(HOVER)
    assert result.status == "infeasible_demand"
    assert abs(result.v_error[0]) > 1e-3 or abs(result.v_error[2]) > 1e-3


@pytest.mark.parametrize("inner", ["wls", "rpi", "qp", "wpi"])
def test_giving_up_yaw_keeps_thrust_roll_and_pitch(inner):
    allocator = make_allocator(f"yawlast-{inner}", AllocationProblem(QUAD.effectiveness, 0., 1.))
    assert isinstance(allocator, YawLast)
    allocator.set_health([0.5, 1, 1, 1])
    result = allocator.allocate(HOVER)
    np.testing.assert_allclose(result.v[:3], HOVER[:3], atol=1e-6)
    assert abs(result.v[3]) > 1e-3  # yaw given up
    assert result.status in ("saturated", "infeasible_demand")


def test_with_yaw_free_the_damaged_quad_can_give_18_newtons_of_level_thrust():
    allocator = YawLast(AllocationProblem(QUAD.effectiveness, 0.0, 1.0))
    allocator.set_health([0.5, 1, 1, 1])
    low, high = allocator.yaw_interval(np.array([18.0, 0, 0, 0]), np.zeros(4), np.ones(4))
    assert low == pytest.approx(high, abs=1e-9)  # 18 N: the edge of the attainable set
    assert allocator.yaw_interval(np.array([18.01, 0, 0, 0]), np.zeros(4), np.ones(4)) is None


@settings(max_examples=60, deadline=None)
@given(thrust=st.floats(2.0, 30.0), roll=st.floats(-1.0, 1.0), pitch=st.floats(-1.0, 1.0),
       health=st.lists(st.floats(0.2, 1.0), min_size=4, max_size=4))
def test_the_yaw_interval_matches_two_linear_programmes(thrust, roll, pitch, health):
    """The closed form for a square effectiveness against scipy's LP (an independent
    reference)."""
    allocator = YawLast(AllocationProblem(QUAD.effectiveness, 0.0, 1.0))
    allocator.set_health(np.array(health))
    v = np.array([thrust, roll, pitch, 0.0])
    B = QUAD.effectiveness * np.array(health)
    ends = [linprog(sign * B[3], A_eq=B[:3], b_eq=v[:3], bounds=[(0, 1)] * 4, method="highs")
            for sign in (1.0, -1.0)]
    interval = allocator.yaw_interval(v, np.zeros(4), np.ones(4))
    if any(end.status != 0 for end in ends):
        assert interval is None or interval[1] - interval[0] < 1e-9
    else:
        assert interval == pytest.approx((ends[0].fun, -ends[1].fun), abs=1e-7)


def test_the_octorotor_interval_uses_the_linear_programmes():
    octo = coaxial_octorotor_vehicle()
    allocator = YawLast(AllocationProblem(octo.effectiveness, 0.0, 1.0))
    allocator.set_health([0, 1, 1, 1, 0, 1, 1, 1])
    low, high = allocator.yaw_interval(np.array([16.66, 0, 0, 0]), np.zeros(8), np.ones(8))
    assert low < 0.0 < high


def test_yaw_last_rejects_bad_construction():
    problem = AllocationProblem(QUAD.effectiveness, 0.0, 1.0)
    with pytest.raises(ValueError, match="needs a Python method inside"):
        make_allocator("yawlast-compiled", problem)
    # Its estimate would stand still: yaw-last calls the inner solve, not allocate().
    with pytest.raises(ValueError, match="cannot wrap 'lagaware'"):
        YawLast(problem, method="lagaware")
    with pytest.raises(ValueError, match="4 virtual axes"):
        YawLast(AllocationProblem(np.ones((3, 4)), 0.0, 1.0))


def test_an_unattainable_thrust_is_infeasible_not_a_solver_failure():
    """Thrust beyond the motors: the soft solve (yaw weighted 1e-4) answers as plain WLS
    does, "infeasible_demand" with the most thrust attainable (it failed to factor before and
    reported "solver_failed")."""
    from allocation import allocate
    from models.vehicle import coaxial_octorotor_vehicle

    B = coaxial_octorotor_vehicle().effectiveness
    yaw_last = allocate("yawlast-wls", B, [60.0, 0.0, 0.0, 0.0], 0.0, 1.0)
    plain = allocate("wls", B, [60.0, 0.0, 0.0, 0.0], 0.0, 1.0)
    assert yaw_last.status == plain.status == "infeasible_demand"
    np.testing.assert_allclose(yaw_last.v, plain.v, atol=1e-6)
