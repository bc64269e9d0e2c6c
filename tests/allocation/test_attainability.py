"""Attainability of hover and moment margins for healthy and faulty multirotors."""

import itertools
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import null_space

from allocation.attainability import (
    HoverCheck,
    check_hover,
    check_vehicle_hover,
    max_along,
    moment_envelope,
)
from models.vehicle import coaxial_octorotor_vehicle, qball_x4

QUAD_WEIGHT = 1.4 * 9.8  # 13.72 N
OCTO_WEIGHT = 1.7 * 9.8  # 16.66 N


@pytest.fixture(scope="module")
def quad():
    return qball_x4()


@pytest.fixture(scope="module")
def octo():
    return coaxial_octorotor_vehicle()


def octo_health(**levels: float) -> np.ndarray:
    """Octorotor health with ``m<k>=level`` for the named 1-based motors."""
    health = np.ones(8)
    for key, level in levels.items():
        health[int(key[1:]) - 1] = level
    return health


def constraint_rows(axis: int) -> list[int]:
    """Rows held fixed when axis ``axis`` (1..3) is optimised: thrust and the other moments."""
    return [0, *[i for i in (1, 2, 3) if i != axis]]


def vertex_extremes(Beff: np.ndarray, rhs: np.ndarray, rows: list[int], axis: int,
                    lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
    """Exact min/max of row ``axis`` by enumerating the basic solutions (no LP solver).

    Every vertex of {A u = rhs, lo <= u <= hi} (A of full row rank k) has k basic commands
    and the rest at a limit; trying all of them gives the extremes of any linear function.
    """
    A = Beff[rows]
    k, m = A.shape
    assert np.linalg.matrix_rank(A) == k
    values = []
    for basic in itertools.combinations(range(m), k):
        Ab = A[:, basic]
        if abs(np.linalg.det(Ab)) < 1e-9:
            continue
        others = [j for j in range(m) if j not in basic]
        for corner in itertools.product((0, 1), repeat=len(others)):
            u = np.empty(m)
            u[others] = np.where(np.array(corner) == 1, hi[others], lo[others])
            u[list(basic)] = np.linalg.solve(Ab, rhs - A[:, others] @ u[others])
            if np.all(u >= lo - 1e-9) and np.all(u <= hi + 1e-9):
                values.append(Beff[axis] @ u)
    return min(values), max(values)


# ----------------------------------------------------------------------------- quadrotor


def test_healthy_quadrotor_can_hover_with_margin(quad):
    check = check_vehicle_hover(quad)
    assert check.possible and bool(check)
    assert check.reasons == ()
    assert check.weight == pytest.approx(QUAD_WEIGHT)


@pytest.mark.parametrize("motor", [1, 2, 3, 4])
def test_quadrotor_with_one_failed_motor_cannot_hover_with_zero_moments(quad, motor):
    health = np.ones(4)
    health[motor - 1] = 0.0
    check = check_vehicle_hover(quad, health=health)
    assert not check.possible and not bool(check)
    assert not check.envelope.feasible
    assert check.envelope.min is None and check.envelope.max is None
    # With one motor out, zero pitch/roll forces its partner to zero and zero yaw then
    # forces the other pair to zero: only U_z = 0 remains.
    assert check.envelope.thrust_range == pytest.approx((0.0, 0.0), abs=1e-9)
    (reason,) = check.reasons
    assert "hover thrust 13.72 N with zero moments is not attainable" in reason
    assert f"motor {motor} failed" in reason


def _quad_analytic(thrust: float) -> tuple[float, float]:
    """Roll (= pitch) and yaw maxima of the Qball-X4 at ``thrust`` with the others at zero.

    Zero pitch and yaw force u1 = u2 = a and u3 + u4 = 2a with 24 a = T (6 N per motor), so
    the roll 1.2 (u3 - u4) is largest with u3 - u4 = min(2a, 2 - 2a): 0.1 T below 12 N and
    2.4 - 0.1 T above. Yaw 0.4 (a - b) with u1 = u2 = a, u3 = u4 = b, 12 (a + b) = T peaks at
    0.4 min(s, 2 - s), s = T / 12.
    """
    s = thrust / 12.0
    return 1.2 * min(s, 2.0 - s), 0.4 * min(s, 2.0 - s)


@pytest.mark.parametrize("thrust", [0.0, 6.0, 12.0, QUAD_WEIGHT, 20.0, 24.0])
def test_healthy_quadrotor_envelope_is_symmetric_and_matches_analytic_values(quad, thrust):
    env = moment_envelope(quad.effectiveness, 0.0, 1.0, thrust=thrust)
    assert env.feasible
    np.testing.assert_allclose(env.min, -env.max, atol=1e-9)
    roll, yaw = _quad_analytic(thrust)
    np.testing.assert_allclose(env.max, [roll, roll, yaw], atol=1e-9)


def test_quadrotor_hover_roll_limit_is_motor_3_at_full_command(quad):
    env = moment_envelope(quad.effectiveness, 0.0, 1.0, thrust=QUAD_WEIGHT)
    assert env.max[0] == pytest.approx(2.4 - 0.1 * QUAD_WEIGHT)  # 1.028 N m
    np.testing.assert_allclose(env.argmax_u[0], [0.57167, 0.57167, 1.0, 0.14333], atol=1e-4)
    assert env.to_dict()["limiting_motors_max"][0] == [3]
    assert env.to_dict()["limiting_motors_min"][0] == [4]


def test_heavier_quadrotor_loses_yaw_margin_first_then_roll_and_pitch(quad):
    # 2.2 kg: T = 21.56 N; roll/pitch up to 2.4 - 2.156 = 0.244 N m, yaw 0.081 N m.
    assert check_vehicle_hover(quad, uncertain_mass=2.2).possible
    # 2.3 kg: T = 22.54 N; roll/pitch 0.146 N m still, yaw only 0.4 (2 - 22.54/12) = 0.049.
    check = check_vehicle_hover(quad, uncertain_mass=2.3)
    assert [r.split(":")[0] for r in check.reasons] == ["yaw", "yaw"]
    assert check.reasons[0] == ("yaw: at most +0.049 N m attainable, margin 0.050 N m "
                                "required (U_z = 22.54 N)")
    assert check.reasons[1].startswith("yaw: only down to -0.049 N m attainable")
    # 2.4 kg: T = 23.52 N; roll/pitch 0.048 N m, yaw 0.016 N m.
    check = check_vehicle_hover(quad, uncertain_mass=2.4)
    assert [r.split(":")[0] for r in check.reasons] == ["roll", "roll", "pitch", "pitch",
                                                        "yaw", "yaw"]
    # 2.5 kg: 24.5 N exceeds the 24 N of four motors at full command.
    assert "not attainable" in check_vehicle_hover(quad, uncertain_mass=2.5).reasons[0]


# ----------------------------------------------------------------------------- octorotor


def test_octorotor_with_motor_1_failed_can_hover_with_margin(octo):
    check = check_vehicle_hover(octo, health=octo_health(m1=0.0), margin=0.05)
    assert check.possible, check.reasons
    # Pitch up now relies on motor 5 alone: 1.2 N m (1.2 N m per unit command at L = 0.2 m).
    np.testing.assert_allclose(check.envelope.max, [2.4, 1.2, 0.4], atol=1e-9)
    # Yaw down: all thrust on the counter-clockwise motors 3-6, 0.2 N m per 6 N.
    np.testing.assert_allclose(check.envelope.min, [-2.4, -2.4, -0.2 * OCTO_WEIGHT / 6],
                               atol=1e-9)


def test_octorotor_with_coaxial_pair_1_5_failed_cannot_pitch_up(octo):
    check = check_vehicle_hover(octo, health=octo_health(m1=0.0, m5=0.0), margin=0.05)
    assert not check.possible
    assert check.envelope.feasible  # hover itself is attainable, only the margin is lost
    (reason,) = check.reasons
    assert reason.startswith("pitch: at most +0.000 N m attainable")
    assert "margin 0.050 N m required" in reason
    assert "U_z = 16.66 N" in reason
    assert "motors 1, 5 failed" in reason
    # Motors 1/5 are the rear pair (x = -L), the only ones producing positive pitch.
    assert check.envelope.max[1] == pytest.approx(0.0, abs=1e-9)
    assert check.envelope.min[1] == pytest.approx(-2.4)


def test_octorotor_with_motor_1_failed_and_motor_5_at_60_percent_is_recoverable(octo):
    # The thesis' Case 2 (Section 6.4.2): motor 1 failed, motor 5 losing 40 %. Pitch up comes
    # from motor 5 alone, at most 0.6 * 1.2 = 0.72 N m, well above the 0.05 N m margin; the
    # envelope at U_z = 16.66 N is roll +-2.4, pitch [-2.4, 0.72], yaw [-0.555, 0.4] N m.
    check = check_vehicle_hover(octo, health=octo_health(m1=0.0, m5=0.6), margin=0.05)
    assert check.possible, check.reasons
    np.testing.assert_allclose(check.envelope.max, [2.4, 0.72, 0.4], atol=1e-9)
    np.testing.assert_allclose(check.envelope.min, [-2.4, -2.4, -0.2 * OCTO_WEIGHT / 6],
                               atol=1e-9)


@pytest.mark.parametrize(("level", "possible"), [(0.04, False), (0.05, True)])
def test_octorotor_pitch_margin_is_lost_when_motor_5_falls_below_about_4_percent(
    octo, level, possible
):
    # With motor 1 failed the largest pitch is 1.2 l_5 N m: 0.05 N m needs l_5 >= 0.0417.
    check = check_vehicle_hover(octo, health=octo_health(m1=0.0, m5=level), margin=0.05)
    assert check.possible is possible
    if not possible:
        assert check.reasons[0].startswith("pitch: at most +0.048 N m attainable")
        assert "motor 1 failed, motor 5 at 4 %" in check.reasons[0]


def test_healthy_octorotor_envelope_agrees_with_vertex_enumeration(octo):
    B = octo.effectiveness
    env = moment_envelope(B, 0.0, 1.0, thrust=OCTO_WEIGHT)
    lo, hi = np.zeros(8), np.ones(8)
    for axis in (1, 2, 3):
        rows = constraint_rows(axis)
        rhs = np.array([OCTO_WEIGHT, 0.0, 0.0])
        vmin, vmax = vertex_extremes(B, rhs, rows, axis, lo, hi)
        assert env.min[axis - 1] == pytest.approx(vmin, abs=1e-9)
        assert env.max[axis - 1] == pytest.approx(vmax, abs=1e-9)


@pytest.mark.parametrize("levels", [{"m1": 0.0}, {"m1": 0.0, "m5": 0.6}, {"m2": 0.3}])
def test_faulty_octorotor_envelope_agrees_with_vertex_enumeration(octo, levels):
    health = octo_health(**levels)
    Beff = octo.effectiveness * health
    env = moment_envelope(octo.effectiveness, 0.0, 1.0, health=health, thrust=OCTO_WEIGHT)
    hi = np.where(health == 0.0, 0.0, 1.0)
    for axis in (1, 2, 3):
        vmin, vmax = vertex_extremes(Beff, np.array([OCTO_WEIGHT, 0.0, 0.0]),
                                     constraint_rows(axis), axis, np.zeros(8), hi)
        assert (env.min[axis - 1], env.max[axis - 1]) == pytest.approx((vmin, vmax), abs=1e-9)


def test_random_commands_on_the_hover_slice_never_exceed_the_envelope(octo):
    # Sample commands exactly on {U_z = T, other moments 0} (particular solution plus the
    # null space), keep those inside the box, and compare their moments with the LP range.
    B = octo.effectiveness
    env = moment_envelope(B, 0.0, 1.0, thrust=OCTO_WEIGHT)
    rng = np.random.default_rng(0)
    for axis in (1, 2, 3):
        A = B[constraint_rows(axis)]
        u0 = np.full(8, OCTO_WEIGHT / 48.0)  # equal share: zero moments
        N = null_space(A)
        u = u0 + rng.uniform(-1.0, 1.0, size=(200_000, N.shape[1])) @ N.T
        u = u[np.all((u >= 0.0) & (u <= 1.0), axis=1)]
        assert len(u) > 1000
        assert np.abs(u @ A.T - [OCTO_WEIGHT, 0.0, 0.0]).max() < 1e-9
        moments = u @ B[axis]
        assert moments.max() <= env.max[axis - 1] + 1e-9
        assert moments.min() >= env.min[axis - 1] - 1e-9
        assert moments.max() >= 0.5 * env.max[axis - 1]  # the samples do explore the slice


@pytest.mark.parametrize("levels", [{}, {"m1": 0.0}, {"m1": 0.0, "m5": 0.0},
                                    {"m1": 0.0, "m5": 0.6}])
def test_envelope_optimisers_are_within_limits_and_reproduce_the_virtual_control(octo, levels):
    health = octo_health(**levels)
    Beff = octo.effectiveness * health
    env = moment_envelope(octo.effectiveness, 0.0, 1.0, health=health, thrust=OCTO_WEIGHT)
    for args, values in ((env.argmax_u, env.max), (env.argmin_u, env.min)):
        assert args.shape == (3, 8)
        assert np.all(args >= 0.0) and np.all(args <= 1.0)
        for axis in (1, 2, 3):
            expected = np.zeros(4)
            expected[0], expected[axis] = OCTO_WEIGHT, values[axis - 1]
            np.testing.assert_allclose(Beff @ args[axis - 1], expected, atol=1e-7)
    assert np.all(env.argmax_u[:, health == 0.0] == 0.0)  # failed motors held at umin


def test_octorotor_diagonal_failure_1_7_leaves_no_positive_moment(octo):
    # Motors 1 (rear, upper) and 7 (left, lower) failed: zero moments force u4 = u6 = 0 and
    # each remaining positive moment comes only with an opposing one, so every axis is
    # limited to <= 0 at hover.
    check = check_vehicle_hover(octo, health=octo_health(m1=0.0, m7=0.0))
    assert not check.possible
    np.testing.assert_allclose(check.envelope.max, 0.0, atol=1e-9)
    assert [r.split(":")[0] for r in check.reasons] == ["roll", "pitch", "yaw"]


def test_check_results_serialise_with_1_based_motor_numbers(octo):
    check = check_vehicle_hover(octo, health=octo_health(m1=0.0, m5=0.0))
    data = json.loads(json.dumps(check.to_dict()))
    assert data["possible"] is False
    assert data["envelope"]["failed_motors"] == [1, 5]
    assert data["envelope"]["max"][1] == pytest.approx(0.0, abs=1e-9)
    assert isinstance(check, HoverCheck)
    infeasible = check_vehicle_hover(qball_x4(), health=[0, 1, 1, 1]).to_dict()
    assert json.loads(json.dumps(infeasible))["envelope"]["argmax_u"] is None


def test_per_axis_margin_checks_each_axis(octo):
    health = octo_health(m1=0.0, m5=0.6)
    assert check_vehicle_hover(octo, health=health, margin=(2.0, 0.7, 0.3)).possible
    check = check_vehicle_hover(octo, health=health, margin=(2.0, 0.8, 0.3))
    assert [r.split(":")[0] for r in check.reasons] == ["pitch"]


# ----------------------------------------------------------------------------- max_along


def test_reach_from_hover_along_thrust_is_the_remaining_thrust(quad):
    hover = np.array([QUAD_WEIGHT, 0.0, 0.0, 0.0])
    reach = max_along(quad.effectiveness, 0.0, 1.0, [1.0, 0.0, 0.0, 0.0], origin=hover)
    assert reach.origin_attainable
    assert float(reach) == pytest.approx(24.0 - QUAD_WEIGHT)
    np.testing.assert_allclose(quad.effectiveness @ reach.u, [24.0, 0, 0, 0], atol=1e-9)


def test_reach_from_an_unattainable_origin_is_flagged_not_raised(quad):
    hover = np.array([QUAD_WEIGHT, 0.0, 0.0, 0.0])
    # Moving down would reach U_z = 0, which is attainable, but hover itself is not.
    reach = max_along(quad.effectiveness, 0.0, 1.0, [-1.0, 0.0, 0.0, 0.0],
                      health=[1, 0, 1, 1], origin=hover)
    assert not reach.origin_attainable
    assert reach.alpha is None and reach.u is None
    with pytest.raises(ValueError, match="not attainable"):
        float(reach)


def test_reach_is_zero_when_the_origin_is_on_the_boundary(quad):
    # Full thrust: every motor at 1, nothing more to give upwards.
    reach = max_along(quad.effectiveness, 0.0, 1.0, [1.0, 0.0, 0.0, 0.0],
                      origin=[24.0, 0.0, 0.0, 0.0])
    assert reach.origin_attainable and float(reach) == pytest.approx(0.0, abs=1e-9)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.sampled_from([0.0, 0.3, 0.6, 1.0]), min_size=8, max_size=8),
       st.sampled_from([1, 2, 3]), st.sampled_from([1.0, -1.0]))
def test_reach_along_a_moment_axis_from_hover_equals_the_envelope(health, axis, sign):
    B = coaxial_octorotor_vehicle().effectiveness
    env = moment_envelope(B, 0.0, 1.0, health=health, thrust=OCTO_WEIGHT)
    direction = np.zeros(4)
    direction[axis] = sign
    reach = max_along(B, 0.0, 1.0, direction, health=health,
                      origin=[OCTO_WEIGHT, 0.0, 0.0, 0.0])
    assert reach.origin_attainable is env.feasible
    if env.feasible:
        expected = env.max[axis - 1] if sign > 0 else -env.min[axis - 1]
        assert float(reach) == pytest.approx(expected, abs=1e-7)


# ----------------------------------------------------------------------------- bad input

B4 = qball_x4().effectiveness


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"B": np.ones(4)}, "B must be a \\(4, m\\) matrix"),
        ({"B": np.ones((3, 4))}, "B must be a \\(4, m\\) matrix"),
        ({"B": np.full((4, 4), np.nan)}, "B must be finite"),
        ({"umin": np.zeros(3)}, "umin needs 4 values"),
        ({"umax": [1.0, 1.0, np.inf, 1.0]}, "umax must be finite"),
        ({"umin": [0.0, 0.0, 0.5, 0.0], "umax": [1.0, 1.0, 0.4, 1.0]},
         "umin 0.5 above umax 0.4 for motor 3"),
        ({"health": [1.0, 1.2, 1.0, 1.0]}, "health of motor 2 is 1.2, outside \\[0, 1\\]"),
        ({"health": [1.0, 1.0, 1.0, -0.1]}, "health of motor 4"),
        ({"health": [1.0, 1.0]}, "health needs 4 values"),
        ({"health": 0.5}, "health needs 4 values"),
        ({"thrust": -1.0}, "thrust must be >= 0"),
        ({"thrust": np.inf}, "thrust is not finite"),
        ({"thrust": "heavy"}, "thrust must be a real number"),
    ],
)
def test_moment_envelope_rejects_bad_input(kwargs, match):
    args = {"B": B4, "umin": 0.0, "umax": 1.0, "health": None, "thrust": QUAD_WEIGHT} | kwargs
    with pytest.raises(ValueError, match=match):
        moment_envelope(args["B"], args["umin"], args["umax"], health=args["health"],
                        thrust=args["thrust"])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"weight": np.nan}, "weight is not finite"),
        ({"weight": -13.72}, "weight must be >= 0"),
        ({"margin": -0.01}, "margin must be >= 0"),
        ({"margin": (0.05, -0.05, 0.05)}, "margin\\[1\\] \\(pitch\\) must be >= 0"),
        ({"margin": (0.05, 0.05)}, "margin must be a scalar or 3 values"),
    ],
)
def test_check_hover_rejects_bad_input(kwargs, match):
    args = {"weight": QUAD_WEIGHT, "margin": 0.05} | kwargs
    with pytest.raises(ValueError, match=match):
        check_hover(B4, 0.0, 1.0, weight=args["weight"], margin=args["margin"])


@pytest.mark.parametrize(
    ("direction", "origin", "match"),
    [
        ([0.0, 0.0, 0.0, 0.0], None, "direction must be nonzero"),
        ([1.0, 0.0, 0.0], None, "direction must have 4 components"),
        ([1.0, 0.0, 0.0, np.nan], None, "direction must be finite"),
        ([1.0, 0.0, 0.0, 0.0], [1.0, 2.0], "origin must have 4 components"),
    ],
)
def test_max_along_rejects_bad_input(direction, origin, match):
    with pytest.raises(ValueError, match=match):
        max_along(B4, 0.0, 1.0, direction, origin=origin)


@pytest.mark.parametrize("mass", [0.0, -1.0, np.nan])
def test_check_vehicle_hover_rejects_bad_mass(quad, mass):
    with pytest.raises(ValueError, match="uncertain_mass"):
        check_vehicle_hover(quad, uncertain_mass=mass)
