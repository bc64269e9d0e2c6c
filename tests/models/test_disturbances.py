"""Tests of disturbances and parameter schedules (models/disturbances.py)."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from models.disturbances import (
    DisturbanceSet,
    ParameterSchedule,
    ParametricUncertainty,
    PayloadEvent,
    StepDisturbance,
    Wind,
)

T = np.linspace(0.0, 30.0, 301)
INERTIA = np.array([0.03, 0.03, 0.04])  # Table 3.1


def test_wind_velocity_is_static_plus_sinusoid_2_24_2_25() -> None:
    wind = Wind(
        w0=(1.0, -0.5, 0.0),
        amplitude=(0.3, 0.2, 0.1),
        frequency=(2.0, 1.0, 0.5),
        phase=(0.0, 0.5, 1.0),
        drag=(0.01, 0.01, 0.01),
    )
    expected = np.array([1.0, -0.5, 0.0]) + np.array([0.3, 0.2, 0.1]) * np.sin(
        np.outer(T, [2.0, 1.0, 0.5]) + np.array([0.0, 0.5, 1.0])
    )
    np.testing.assert_allclose(wind.velocity(T), expected, rtol=0, atol=1e-15)


def test_wind_force_is_drag_times_wind_velocity_without_torque() -> None:
    drag = (0.01, 0.02, 0.03)
    wind = Wind(w0=(2.0, 1.0, -1.0), amplitude=(0.5, 0.0, 0.2), frequency=(1.0, 0, 3.0), drag=drag)
    table = wind.sample(T, INERTIA)
    assert table.shape == (T.size, 6)
    np.testing.assert_allclose(table[:, :3], np.asarray(drag) * wind.velocity(T), rtol=1e-15)
    np.testing.assert_array_equal(table[:, 3:], 0.0)


def test_wind_requires_drag_and_valid_vectors() -> None:
    with pytest.raises(TypeError):
        Wind(w0=(1.0, 0.0, 0.0))  # type: ignore[call-arg]
    with pytest.raises(ValueError, match="drag must be non-negative"):
        Wind(drag=(-0.1, 0.0, 0.0))
    with pytest.raises(ValueError, match="w0 must have 3 components"):
        Wind(w0=(1.0, 0.0), drag=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=re.escape("amplitude[1] is not finite (nan)")):
        Wind(amplitude=(0.0, math.nan, 0.0), drag=(0.0, 0.0, 0.0))


def test_pitch_step_disturbance_is_iyy_times_acceleration_after_10_s() -> None:
    step = StepDisturbance("pitch", 0.5, start=10.0)  # Section 4.5
    table = step.sample(T, INERTIA)
    pitch = table[:, 4]
    np.testing.assert_array_equal(pitch[T < 10.0], 0.0)
    np.testing.assert_allclose(pitch[T >= 10.0], 0.03 * 0.5)
    np.testing.assert_array_equal(np.delete(table, 4, axis=1), 0.0)


def test_step_torque_unit_is_applied_directly() -> None:
    step = StepDisturbance("yaw", 0.02, start=1.0, end=2.0, unit="torque")
    table = step.sample(np.array([0.5, 1.0, 1.5, 2.0]), INERTIA)
    np.testing.assert_array_equal(table[:, 5], [0.0, 0.02, 0.02, 0.0])


def test_step_force_acts_on_its_inertial_axis() -> None:
    table = StepDisturbance("z", -1.5, start=3.0).sample(T, INERTIA)
    np.testing.assert_array_equal(table[T >= 3.0, 2], -1.5)
    np.testing.assert_array_equal(table[:, [0, 1, 3, 4, 5]], 0.0)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: StepDisturbance("q", 0.5, 10.0), "channel 'q' unknown (valid: x, y, z, roll"),
        (lambda: StepDisturbance("x", 0.5, 10.0, unit="torque"), "unit 'torque' not valid"),
        (lambda: StepDisturbance("roll", 0.5, 10.0, unit="force"), "unit 'force' not valid"),
        (lambda: StepDisturbance("roll", math.inf, 10.0), "magnitude is not finite (inf)"),
        (lambda: StepDisturbance("roll", 0.5, 10.0, end=5.0),
         "end must be after start (end 5, start 10)"),
    ],
)
def test_bad_step_disturbances_raise(make, message) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        make()


def test_disturbance_set_sums_its_items() -> None:
    wind = Wind(w0=(1.0, 0.0, 0.0), drag=(0.01, 0.01, 0.01))
    step = StepDisturbance("pitch", 0.5, 10.0)
    total = DisturbanceSet([wind, step]).sample(T, INERTIA)
    np.testing.assert_allclose(total, wind.sample(T, INERTIA) + step.sample(T, INERTIA))
    np.testing.assert_array_equal(DisturbanceSet().sample(T, INERTIA), np.zeros((T.size, 6)))


def test_disturbance_set_rejects_non_disturbances() -> None:
    with pytest.raises(ValueError, match="is not a disturbance"):
        DisturbanceSet([3.0])  # type: ignore[list-item]


def test_payload_schedule_steps_the_mass_and_keeps_the_inertia() -> None:
    schedule = ParameterSchedule(
        1.4, (0.03, 0.03, 0.04), events=[PayloadEvent(10.0, 0.6), PayloadEvent(70.0, -0.6)]
    )
    t = np.array([0.0, 9.99, 10.0, 50.0, 69.99, 70.0, 80.0])
    table = schedule.sample(t)
    assert table.shape == (t.size, 4)
    np.testing.assert_allclose(table[:, 0], [1.4, 1.4, 2.0, 2.0, 2.0, 1.4, 1.4])
    np.testing.assert_array_equal(table[:, 1:], np.tile([0.03, 0.03, 0.04], (t.size, 1)))


def test_uncertainty_scales_airframe_mass_and_inertia() -> None:
    schedule = ParameterSchedule(
        1.4,
        (0.03, 0.03, 0.04),
        events=[PayloadEvent(5.0, 0.6)],
        uncertainty=ParametricUncertainty(mass_scale=0.9, inertia_scale=(1.1, 1.1, 1.1)),
    )
    table = schedule.sample(np.array([0.0, 6.0]))
    np.testing.assert_allclose(table[:, 0], [1.26, 1.86])
    np.testing.assert_allclose(table[:, 1:], [[0.033, 0.033, 0.044]] * 2)


def test_mass_going_non_positive_raises_naming_the_time() -> None:
    with pytest.raises(ValueError, match=re.escape("mass drops to -0.2 kg at t = 30 s")):
        ParameterSchedule(
            1.4, (0.03, 0.03, 0.04), events=[PayloadEvent(20.0, 0.2), PayloadEvent(30.0, -1.8)]
        )


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: ParameterSchedule(0.0, (0.03, 0.03, 0.04)), "nominal_mass 0 must be positive"),
        (lambda: ParameterSchedule(1.4, (0.03, 0.0, 0.04)), "nominal_inertia must be positive"),
        (lambda: ParametricUncertainty(mass_scale=-1.0), "mass_scale -1 must be positive"),
        (lambda: ParametricUncertainty(inertia_scale=(1, 0, 1)), "inertia_scale must be positive"),
        (lambda: PayloadEvent(math.nan, 0.6), "time is not finite (nan)"),
    ],
)
def test_bad_parameter_specs_raise(make, message) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        make()


def test_to_dict_is_json_able_and_typed() -> None:
    items = [
        Wind(w0=(1.0, 0.0, 0.0), drag=(0.01, 0.01, 0.01)),
        StepDisturbance("pitch", 0.5, 10.0),
        DisturbanceSet([StepDisturbance("x", 1.0, 0.0)]),
        PayloadEvent(10.0, 0.6),
        ParametricUncertainty(inertia_scale=(1.1, 1.1, 1.1)),
        ParameterSchedule(
            1.4, (0.03, 0.03, 0.04), [PayloadEvent(1.0, 0.6)], ParametricUncertainty()
        ),
    ]
    for item in items:
        data = json.loads(json.dumps(item.to_dict()))
        assert "type" in data
    assert StepDisturbance("pitch", 0.5, 10.0).to_dict()["unit"] == "acceleration"
