"""Parameter dataclasses hold Table 3.1 and reject invalid values."""

import pytest

from models.parameters import ActuatorParams, RigidBodyParams, qball_x4_rigid_body


def test_qball_defaults_are_table_3_1():
    body = qball_x4_rigid_body()
    assert body.mass == 1.4
    assert body.inertia == (0.03, 0.03, 0.04)
    assert body.arm_length == 0.2
    assert body.gravity == 9.8
    act = ActuatorParams()
    assert (act.thrust_gain, act.torque_gain, act.bandwidth) == (120.0, 4.0, 15.0)


def test_hover_command_is_near_0_57():
    body, act = qball_x4_rigid_body(), ActuatorParams()
    assert body.mass * body.gravity / (4 * act.max_thrust) == pytest.approx(0.5717, abs=1e-4)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mass": 0.0}, "mass must be positive"),
        ({"mass": -1.4}, "mass must be positive"),
        ({"mass": float("nan")}, "mass must be positive"),
        ({"inertia": (0.03, 0.0, 0.04)}, r"inertia\[y\] must be positive"),
        ({"inertia": (0.03, 0.04)}, "inertia needs 3 values"),
        ({"translational_drag": (0.01, -0.01, 0.0)}, r"translational_drag\[y\] must be non-neg"),
        ({"rotational_drag": (0.0, 0.0, -1.0)}, r"rotational_drag\[z\] must be non-neg"),
        ({"rotor_inertia": -1e-5}, "rotor_inertia must be non-negative"),
        ({"arm_length": 0.0}, "arm_length must be positive"),
    ],
)
def test_invalid_rigid_body_values_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RigidBodyParams(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"thrust_gain": 0.0}, "thrust_gain"),
        ({"bandwidth": -15.0}, "bandwidth"),
        ({"pwm_span": float("inf")}, "pwm_span"),
        ({"u_min": 1.0, "u_max": 0.5}, "u_min 1.0 must be below u_max 0.5"),
    ],
)
def test_invalid_actuator_values_raise(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ActuatorParams(**kwargs)
