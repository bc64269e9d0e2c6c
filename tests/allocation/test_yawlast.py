"""Yaw given up first (:class:`allocation.YawLast`): the Qball-X4 with half a motor lost, which WLS
cannot hover with yaw held, keeps thrust, roll and pitch; the yaw interval from the facets of the
attainable set against two linear programmes (scipy's HiGHS, an independent reference) on the
Qball-X4 and the octorotor, the fused form call by call against the Python method, and bad
construction."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from allocation import AllocationProblem, YawLast, make_allocator
from allocation.direct import facet_normals
from allocation.yawlast import PARALLEL_TO_YAW, YawGeometry
from models.vehicle import coaxial_octorotor_vehicle, qball_x4
from simulation.fused import NotFusable

QUAD = qball_x4()
OCTO = coaxial_octorotor_vehicle()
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


def linear_programmes(B, v, lo, hi):
    """The yaw interval as two LPs (None if thrust, roll and pitch are unattainable)."""
    ends = [linprog(sign * B[3], A_eq=B[:3], b_eq=v[:3], bounds=list(zip(lo, hi, strict=True)),
                    method="highs") for sign in (1.0, -1.0)]
    if any(end.status != 0 for end in ends):
        return None
    return ends[0].fun, -ends[1].fun


@settings(max_examples=60, deadline=None)
@given(thrust=st.floats(2.0, 30.0), roll=st.floats(-1.0, 1.0), pitch=st.floats(-1.0, 1.0),
       health=st.lists(st.floats(0.2, 1.0), min_size=4, max_size=4))
def test_the_quad_yaw_interval_matches_two_linear_programmes(thrust, roll, pitch, health):
    allocator = YawLast(AllocationProblem(QUAD.effectiveness, 0.0, 1.0))
    allocator.set_health(np.array(health))
    v = np.array([thrust, roll, pitch, 0.0])
    expected = linear_programmes(QUAD.effectiveness * np.array(health), v, np.zeros(4),
                                 np.ones(4))
    interval = allocator.yaw_interval(v, np.zeros(4), np.ones(4))
    if expected is None:
        assert interval is None or interval[1] - interval[0] < 1e-9
    else:
        assert interval == pytest.approx(expected, abs=1e-12)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), failed=st.sampled_from([None, 0, 3, 6]),
       on_box=st.booleans(), narrowed=st.booleans())
def test_the_octorotor_yaw_interval_matches_two_linear_programmes(seed, failed, on_box,
                                                                  narrowed):
    """Random health (a failed motor pinned or not), limits narrowed as a rate limit narrows
    them, and demands on the box's image (inside it, on its boundary, on the boundary of the
    (T, L, M) set) or anywhere."""
    rng = np.random.default_rng(seed)
    health = rng.uniform(0.2, 1.0, 8)
    if failed is not None:
        health[failed] = 0.0
    allocator = YawLast(AllocationProblem(OCTO.effectiveness, 0.0, 1.0))
    allocator.set_health(health)
    lo, hi = (np.where(health > 0, 0.0, 0.5), np.where(health > 0, 1.0, 0.5))
    if narrowed:
        a, b = rng.uniform(0.0, 1.0, (2, 8))
        lo, hi = np.where(lo < hi, np.minimum(a, b), lo), np.where(lo < hi, np.maximum(a, b), hi)
    B = OCTO.effectiveness * health
    if on_box:
        # The box's image: a random point, or the boundary point of a random direction in
        # all four axes (yaw at an end of its interval) or in (T, L, M) alone (the interval
        # a point: the edge of the attainable set).
        u, kind = rng.uniform(lo, hi), rng.integers(3)
        if kind:
            d = rng.normal(size=4 if kind == 1 else 3)
            u = np.where(d @ B[:len(d)] > 0, hi, lo)
        v = B @ u
    else:
        v = np.array([rng.uniform(0.0, 48.0), *rng.uniform(-2.0, 2.0, 3)])
    expected = linear_programmes(B, v, lo, hi)
    interval = allocator.yaw_interval(v, lo, hi)
    if on_box:
        assert interval is not None
        if kind == 1:
            assert min(abs(v[3] - end) for end in interval) <= 1e-12
        if kind == 2:
            assert interval[1] - interval[0] <= 1e-9
    if expected is None:
        assert interval is None
    else:
        assert interval == pytest.approx(expected, abs=1e-12)


def test_the_octorotor_facets_leave_out_the_coaxial_pairs():
    """A coaxial pair's columns differ in yaw alone: the facets they span are parallel to the
    yaw axis and bound no yaw; the triples of motors on three different arms do."""
    geometry = YawGeometry.of(OCTO.effectiveness)
    every = facet_normals(geometry.B)
    parallel = every[np.abs(every[:, 3]) <= PARALLEL_TO_YAW]
    assert len(parallel) > 0  # the coaxial pairs' facets exist ...
    kept = {tuple(np.round(n, 9)) for n in geometry.yaw_normals}
    assert not kept & {tuple(np.round(n, 9)) for n in parallel}  # ... and bound no yaw
    # One of each sign pair of the other facets is kept, with its yaw component positive.
    assert len(geometry.yaw_normals) == (len(every) - len(parallel)) // 2
    assert len(geometry.spanning) == 32  # 3 of the 4 arms, either motor of each
    allocator = YawLast(AllocationProblem(OCTO.effectiveness, 0.0, 1.0))
    allocator.set_health([0, 1, 1, 1, 0, 1, 1, 1])
    low, high = allocator.yaw_interval(np.array([16.66, 0, 0, 0]), np.zeros(8), np.ones(8))
    assert low < 0.0 < high


def test_motors_that_cannot_move_thrust_roll_and_pitch_give_no_interval():
    """With two motors left moving no three move thrust, roll and pitch independently: the
    interval is not used ("not attainable"), and the soft problem answers."""
    allocator = YawLast(AllocationProblem(QUAD.effectiveness, 0.0, 1.0))
    allocator.set_health([0.0, 0.0, 1.0, 1.0])
    lo, hi = np.array([0.5, 0.5, 0.0, 0.0]), np.array([0.5, 0.5, 1.0, 1.0])
    v = np.array([6.0, 0.0, 0.0, 0.1])  # attainable but for yaw (motors 3 and 4 at 0.5)
    assert allocator.yaw_interval(v, lo, hi) is None
    result = allocator.allocate(v)
    assert result.status == "infeasible_demand"
    np.testing.assert_allclose(result.v[:3], v[:3], atol=1e-6)


def fused_call(form, v, health, u_prev):
    """One call of a fused form as the loop makes it (CasADi's virtual machine)."""
    segment = form.segment(health)
    lo, hi = segment.lower, segment.upper
    u, _, iterations, converged = form.function(
        v, health, lo, hi, np.clip(u_prev, lo, hi), form.health_stage(health))
    return np.array(u).ravel(), int(iterations), int(converged)


@pytest.mark.parametrize("vehicle", [QUAD, OCTO], ids=["qball_x4", "octorotor"])
def test_the_fused_form_equals_the_python_method_call_by_call(vehicle):
    """Demands met as given, met with yaw moved, and beyond thrust, roll and pitch (the soft
    solve), with and without a failed motor: the same command to round-off and the same
    iterations and status as :meth:`YawLast.allocate`."""
    rng = np.random.default_rng(7)
    B, m = vehicle.effectiveness, vehicle.effectiveness.shape[1]
    allocator = YawLast(AllocationProblem(B, 0.0, 1.0))
    form = allocator.fused_form()
    paths = set()
    for _ in range(150):
        health = rng.uniform(0.3, 1.0, m)
        if rng.random() < 0.4:
            health[rng.integers(m)] = 0.0
        allocator.set_health(health)
        v = np.array([rng.uniform(0.3, 1.1) * 0.6 * (B[0] * health).sum(),
                      *rng.uniform(-1.0, 1.0, 2), rng.uniform(-0.5, 0.5)])
        u_prev = rng.uniform(0.0, 1.0, m)
        expected = allocator.allocate(v, u_prev)
        u, iterations, converged = fused_call(form, v, health, u_prev)
        np.testing.assert_allclose(u, expected.u, rtol=0, atol=1e-8)
        assert iterations == expected.iterations and converged == 1
        segment = form.segment(health)
        paths.add("met" if expected.status == "optimal" else "soft" if allocator.yaw_interval(
            v, segment.lower, segment.upper) is None else "kept")
    assert paths == {"met", "kept", "soft"}


def test_yaw_last_flies_stepwise_around_any_inner_method_but_wls():
    problem = AllocationProblem(OCTO.effectiveness, 0.0, 1.0)
    with pytest.raises(NotFusable, match="rpi is a heuristic"):
        YawLast(problem, method="rpi").fused_form()
    with pytest.raises(NotFusable, match="sls has no CasADi form"):
        YawLast(problem, method="sls").fused_form()
    with pytest.raises(NotFusable, match="solves with osqp"):
        YawLast(problem, method="qp").fused_form()
    # dyn's generated form equals the Python dyn to ~1e-7: at the boundary, not enough.
    with pytest.raises(NotFusable, match="dyn has a generated form equal to the Python dyn to "
                                         "a tolerance"):
        YawLast(problem, method="dyn").fused_form()


def test_yaw_last_rejects_bad_construction():
    problem = AllocationProblem(QUAD.effectiveness, 0.0, 1.0)
    with pytest.raises(ValueError, match="needs a Python method inside"):
        make_allocator("yawlast-compiled", problem)
    # Its estimate would stand still: yaw-last calls the inner solve, not allocate().
    with pytest.raises(ValueError, match="cannot wrap 'lagaware'"):
        YawLast(problem, method="lagaware")
    with pytest.raises(ValueError, match="4 virtual axes"):
        YawLast(AllocationProblem(np.ones((3, 4)), 0.0, 1.0))
    wide = np.random.default_rng(0).uniform(-1.0, 1.0, (4, 60))
    with pytest.raises(ValueError, match="at most 20000 motor triples, got m = 60"):
        YawLast(AllocationProblem(wide, 0.0, 1.0))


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
