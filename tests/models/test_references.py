"""The reference profiles (:mod:`models.references`): the prefilter against a tight numerical ODE
solution, its step response, levels and derivatives, the circle and its entry blend, the
six-channel reference, its dictionary form and bad specifications."""

from __future__ import annotations

import json
import math
import re
from itertools import pairwise

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from models.references import (
    CHANNELS,
    Circle,
    Constant,
    PrefilteredSteps,
    Reference,
    circle_xy,
    hover_reference,
    pitch_prefilter_steps,
    prefilter_step_response,
)
from studies.timelines import ch3_circle_reference, ch3_pitch_reference, ch6_reference

THETA = CHANNELS.index("theta")
Z = CHANNELS.index("z")


def _simulate_prefilter(steps: PrefilteredSteps, t: np.ndarray) -> np.ndarray:
    """Reference solution: integrate (3-41) segment by segment with tight tolerances."""
    breaks = [t[0], *[s for s in steps.step_times if t[0] < s < t[-1]], t[-1]]
    state = np.array([steps.initial, 0.0])  # at rest before the first step (t[0] <= it)
    out = np.empty((t.size, 2))
    for lo, hi in pairwise(breaks):
        target = float(steps.target(np.array([lo]))[0])

        def rhs(_: float, s: np.ndarray, target: float = target) -> np.ndarray:
            return np.array([s[1], steps.a0 * (target - s[0]) - steps.a1 * s[1]])

        inside = (t >= lo) & ((t < hi) if hi < t[-1] else (t <= hi))
        sol = solve_ivp(
            rhs, (lo, hi), state, method="DOP853", rtol=1e-12, atol=1e-14, t_eval=t[inside]
        )
        out[inside] = sol.y.T
        state = solve_ivp(rhs, (lo, hi), state, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
    return out


def test_prefilter_matches_a_tight_numerical_ode_solution() -> None:
    steps = pitch_prefilter_steps()
    t = np.linspace(0.0, 30.0, 601)
    exact = steps.sample(t)
    numeric = _simulate_prefilter(steps, t)
    np.testing.assert_allclose(exact[:, :2], numeric, rtol=0, atol=1e-8)


@pytest.mark.parametrize(("a1", "a0"), [(3.0, 4.0), (4.0, 4.0), (5.0, 4.0), (4.0 + 1e-9, 4.0)])
def test_step_response_solves_the_filter_for_any_damping(a1: float, a0: float) -> None:
    steps = PrefilteredSteps((1.0, 4.0), (2.0, -1.0), a1=a1, a0=a0, initial=0.5)
    t = np.linspace(0.0, 12.0, 241)
    numeric = _simulate_prefilter(steps, t)
    np.testing.assert_allclose(steps.sample(t)[:, :2], numeric, rtol=0, atol=1e-8)


def test_prefilter_output_settles_on_each_level() -> None:
    steps = PrefilteredSteps((0.0, 20.0), (0.7, -0.3), initial=0.0)
    table = steps.sample(np.array([19.99, 60.0]))
    np.testing.assert_allclose(table[:, 0], [0.7, -0.3], atol=1e-10)
    np.testing.assert_allclose(table[:, 1:], 0.0, atol=1e-10)


def test_prefilter_derivatives_are_consistent() -> None:
    steps = pitch_prefilter_steps()
    t = np.linspace(0.0, 30.0, 300_001)
    table = steps.sample(t)
    dt = t[1] - t[0]
    away = np.all(np.abs(t[1:-1, None] - np.asarray(steps.step_times)) > 2 * dt, axis=1)
    rate_fd = (table[2:, 0] - table[:-2, 0]) / (2 * dt)
    accel_fd = (table[2:, 1] - table[:-2, 1]) / (2 * dt)
    np.testing.assert_allclose(rate_fd[away], table[1:-1, 1][away], rtol=0, atol=1e-8)
    np.testing.assert_allclose(accel_fd[away], table[1:-1, 2][away], rtol=0, atol=1e-7)
    residual = table[:, 2] + steps.a1 * table[:, 1] + steps.a0 * table[:, 0]
    np.testing.assert_allclose(residual, steps.a0 * steps.target(t), rtol=0, atol=1e-12)


def test_prefilter_starts_at_rest_and_is_zero_before_first_step() -> None:
    table = pitch_prefilter_steps().sample(np.array([0.0, 4.99, 5.0]))
    np.testing.assert_array_equal(table[:2], 0.0)
    # At the step itself the value and rate are continuous, the acceleration jumps.
    assert table[2, 0] == 0.0 and table[2, 1] == 0.0
    assert table[2, 2] == pytest.approx(4.0 * math.radians(5.0))


def test_pitch_sequence_matches_the_thesis() -> None:
    steps = pitch_prefilter_steps()
    assert steps.step_times == (5.0, 10.0, 15.0, 20.0)
    target = steps.target(np.array([0.0, 5.0, 9.9, 10.0, 15.0, 20.0, 30.0]))
    a = math.radians(5.0)
    np.testing.assert_allclose(target, [0.0, a, a, 0.0, -a, 0.0, 0.0])


def test_prefilter_offset_shifts_in_time() -> None:
    base = pitch_prefilter_steps()
    shifted = pitch_prefilter_steps(offset=7.5)
    t = np.linspace(0.0, 30.0, 61)
    np.testing.assert_allclose(shifted.sample(t + 7.5), base.sample(t), rtol=0, atol=1e-15)


def test_step_response_is_zero_before_the_step() -> None:
    value, rate, accel = prefilter_step_response(np.array([-5.0, -1e-12]))
    assert np.all(value == 0.0) and np.all(rate == 0.0) and np.all(accel == 0.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"times": (1.0, 1.0), "levels": (1.0, 2.0)}, "strictly increasing"),
        ({"times": (1.0,), "levels": (1.0, 2.0)}, "1 step times but 2 levels"),
        ({"times": (1.0,), "levels": (1.0,), "a0": 0.0}, "a0 0 must be positive"),
        ({"times": (math.nan,), "levels": (1.0,)}, "times[0] is not finite"),
    ],
)
def test_bad_prefilter_specs_raise(kwargs, message) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        PrefilteredSteps(**kwargs)


def test_circle_has_constant_radius_and_goes_clockwise() -> None:
    x, y = circle_xy(diameter=1.0, center=(0.2, -0.1), start=20.0, period=20.0)
    t = np.linspace(20.0, 100.0, 8001)
    xs, ys = x.sample(t), y.sample(t)
    dx, dy = xs[:, 0] - 0.2, ys[:, 0] + 0.1
    np.testing.assert_allclose(np.hypot(dx, dy), 0.5, rtol=0, atol=1e-12)
    angle = np.unwrap(np.arctan2(dy, dx))
    assert np.all(np.diff(angle[1:]) < 0.0)  # decreasing angle seen from above, z up
    # Angular momentum about the centre (z component) is negative: clockwise.
    assert np.all((dx * ys[:, 1] - dy * xs[:, 1])[1:] < 0.0)


def test_circle_entry_blend_is_smooth_and_reaches_full_speed_after_a_quarter_turn() -> None:
    circle = Circle(diameter=1.0, start=20.0, period=20.0, axis="x")
    angle = circle.angle(np.array([0.0, 20.0, 30.0, 31.0, 50.0]))
    omega = 2.0 * math.pi / 20.0
    np.testing.assert_allclose(angle[:2], [[math.pi / 2, 0.0, 0.0]] * 2, atol=1e-15)
    np.testing.assert_allclose(angle[2], [0.0, -omega, 0.0], atol=1e-12)
    np.testing.assert_allclose(angle[3:, 1], -omega)
    np.testing.assert_allclose(angle[4, 0], -2.0 * math.pi, atol=1e-12)  # one more full turn


def test_circle_derivatives_are_consistent() -> None:
    t = np.linspace(0.0, 30.0, 300_001)
    dt = t[1] - t[0]
    # The jerk jumps where the entry blend starts (2 s) and ends (6 s); skip those points.
    smooth = np.all(np.abs(t[1:-1, None] - np.array([2.0, 6.0])) > 2 * dt, axis=1)
    for profile in circle_xy(start=2.0, period=8.0, clockwise=False):
        table = profile.sample(t)
        np.testing.assert_allclose(
            (table[2:, 0] - table[:-2, 0]) / (2 * dt), table[1:-1, 1], rtol=0, atol=1e-8
        )
        np.testing.assert_allclose(
            ((table[2:, 1] - table[:-2, 1]) / (2 * dt))[smooth],
            table[1:-1, 2][smooth],
            rtol=0,
            atol=1e-7,
        )
        # Velocity and acceleration are continuous at the start of the blend.
        np.testing.assert_allclose(profile.sample(np.array([2.0 + 1e-9]))[0, 1:], 0.0, atol=1e-8)


def test_reference_sample_has_six_channels_and_defaults_to_zero() -> None:
    ref = Reference(z=Constant(0.5), theta=pitch_prefilter_steps())
    t = np.linspace(0.0, 30.0, 31)
    table = ref.sample(t)
    assert table.shape == (31, 6, 3)
    np.testing.assert_array_equal(table[:, Z], [[0.5, 0.0, 0.0]] * 31)
    np.testing.assert_array_equal(table[:, THETA], pitch_prefilter_steps().sample(t))
    others = [CHANNELS.index(c) for c in ("x", "y", "phi", "psi")]
    np.testing.assert_array_equal(table[:, others], 0.0)
    assert ref.profile("z") == Constant(0.5)
    with pytest.raises(ValueError, match="channel 'w' unknown"):
        ref.profile("w")


def test_reference_rejects_non_profiles() -> None:
    with pytest.raises(ValueError, match="channel z"):
        Reference(z=0.5)  # type: ignore[arg-type]


def test_hover_reference() -> None:
    t = np.array([0.0, 10.0])
    np.testing.assert_array_equal(hover_reference(1.0).sample(t)[:, Z, 0], [1.0, 1.0])
    lifted = hover_reference(1.0, lift_at=0.0).sample(t)[:, Z, 0]
    np.testing.assert_allclose(lifted, [0.0, 1.0], atol=1e-6)


def test_reference_to_dict_is_json_able() -> None:
    for ref in (ch3_pitch_reference(), ch6_reference(), ch3_circle_reference()):
        data = json.loads(json.dumps(ref.to_dict()))
        assert set(CHANNELS) <= set(data)
        assert data["type"] == "reference"
