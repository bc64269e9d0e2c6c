"""The thesis' scenario timelines (:mod:`studies.timelines`): the Chapter 3 pitch reference and
circle, the Chapter 6 lift before the pitch steps, the Chapter 4 mission with its fault inside
the trajectory phase, and the named references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models.disturbances import ParameterSchedule
from models.references import CHANNELS, PrefilteredSteps
from studies.timelines import (
    CH3_CIRCLE_TIMELINE,
    CH4_MISSION_TIMELINE,
    REFERENCES,
    ch3_circle_reference,
    ch3_pitch_reference,
    ch4_payload_mission,
    ch6_reference,
    reference_named,
)

THETA = CHANNELS.index("theta")
Z = CHANNELS.index("z")


def test_ch3_pitch_reference_is_attitude_only() -> None:
    table = ch3_pitch_reference().sample(np.linspace(0.0, 30.0, 301))
    assert np.max(np.abs(table[:, THETA, 0])) == pytest.approx(math.radians(5.0), rel=0.05)
    np.testing.assert_array_equal(np.delete(table, THETA, axis=1), 0.0)


def test_ch6_reference_lifts_to_half_a_metre_before_the_pitch_steps() -> None:
    table = ch6_reference().sample(np.array([0.0, 5.0, 14.0, 30.0]))
    assert table[0, Z, 0] == 0.0
    np.testing.assert_allclose(table[1:, Z, 0], 0.5, atol=1e-3)
    assert table[1, THETA, 0] == 0.0


def test_ch3_circle_faults_at_50_and_70_s_fall_during_the_circle() -> None:
    ref = ch3_circle_reference()
    timeline = CH3_CIRCLE_TIMELINE
    assert timeline["full_speed"] < 50.0 < 70.0 < timeline["end"]
    t = np.linspace(timeline["circle_start"] + 10.0, timeline["end"], 2001)
    table = ref.sample(t)
    np.testing.assert_allclose(np.hypot(table[:, 0, 0], table[:, 1, 0]), 0.5, atol=1e-6)
    np.testing.assert_allclose(table[:, Z, 0], 0.7, atol=1e-12)
    # Before the circle: lifted, then at the +y tip.
    before = ref.sample(np.array([timeline["circle_start"] - 0.01]))[0]
    np.testing.assert_allclose([before[0, 0], before[1, 0], before[Z, 0]], [0, 0.5, 0.7], atol=1e-6)


def test_ch4_mission_places_the_50_s_fault_inside_the_trajectory_phase() -> None:
    ref, events = ch4_payload_mission()
    timeline = CH4_MISSION_TIMELINE
    assert timeline["trajectory_start"] < 50.0 < timeline["trajectory_end"]
    assert [(e.time, e.mass) for e in events] == [(10.0, 0.6), (70.0, -0.6)]
    table = ref.sample(np.array([timeline["pickup"], timeline["trajectory_start"], 50.0]))
    np.testing.assert_allclose(table[:, Z, 0], [0.8, 2.0, 2.0], atol=1e-3)
    theta = ref.theta
    assert isinstance(theta, PrefilteredSteps)
    assert theta.step_times[0] == timeline["trajectory_start"]
    assert theta.step_times[-1] <= timeline["trajectory_end"]
    mass = ParameterSchedule(1.4, (0.03, 0.03, 0.04), events).sample(np.array([5.0, 50.0, 75.0]))
    np.testing.assert_allclose(mass[:, 0], [1.4, 2.0, 1.4])


def test_named_references_are_the_timelines_at_their_defaults() -> None:
    t = np.linspace(0.0, 40.0, 401)
    for name, factory in REFERENCES.items():
        np.testing.assert_array_equal(reference_named(name).sample(t), factory().sample(t))
    with pytest.raises(ValueError, match="known: ch3-pitch"):
        reference_named("ch9")
