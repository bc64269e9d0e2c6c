"""Parameter dataclasses hold Table 3.1 and reject invalid values."""

import pytest

from models.parameters import (
    QBALL_X4_CALIBRATIONS,
    ActuatorParams,
    RigidBodyParams,
    qball_x4_actuators,
    qball_x4_max_thrust,
    qball_x4_rigid_body,
)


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


def test_hover_command_with_the_table_4_4_calibration_is_near_0_43():
    body, act = qball_x4_rigid_body(), qball_x4_actuators("table-4.4")
    assert act.max_thrust == pytest.approx(8.0)
    assert body.mass * body.gravity / (4 * act.max_thrust) == pytest.approx(0.42875)


def test_max_thrust_sets_the_pwm_span_and_scales_the_yaw_torque_with_it():
    act = ActuatorParams.from_max_thrust(8.0, bandwidth=100.0, u_max=0.9)
    assert act.pwm_span == pytest.approx(8.0 / 120.0)
    assert act.max_thrust == pytest.approx(8.0)
    # (2-11) and (2-13) act on the same PWM input: the torque-to-thrust ratio K_y/K_u stays.
    assert act.max_torque / act.max_thrust == pytest.approx(4.0 / 120.0)
    assert (act.thrust_gain, act.torque_gain, act.bandwidth, act.u_max) == (120.0, 4.0, 100.0,
                                                                           0.9)
    other_gain = ActuatorParams.from_max_thrust(8.0, thrust_gain=160.0)
    assert other_gain.max_thrust == pytest.approx(8.0)
    assert other_gain.pwm_span == pytest.approx(0.05)


def test_named_calibrations_and_the_unchanged_default():
    assert dict(QBALL_X4_CALIBRATIONS) == {"pwm-span": 6.0, "table-4.4": 8.0}
    assert qball_x4_actuators() == ActuatorParams()
    assert qball_x4_actuators().max_thrust == pytest.approx(6.0)
    assert qball_x4_actuators("pwm-span") == ActuatorParams()
    assert qball_x4_actuators("table-4.4", bandwidth=100.0).bandwidth == 100.0
    assert qball_x4_max_thrust("table-4.4") == 8.0


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (0.0, "max_thrust 0 must be positive"),
        (-6.0, "max_thrust -6 must be positive"),
        (float("nan"), "max_thrust is not finite"),
        (float("inf"), "max_thrust is not finite"),
        ("8 N", "max_thrust must be a real number"),
    ],
)
def test_invalid_max_thrust_raises(value, message):
    with pytest.raises(ValueError, match=message):
        ActuatorParams.from_max_thrust(value)


def test_max_thrust_and_pwm_span_together_or_an_unknown_calibration_raise():
    with pytest.raises(ValueError, match="give max_thrust or pwm_span, not both"):
        ActuatorParams.from_max_thrust(8.0, pwm_span=0.05)
    with pytest.raises(ValueError, match="thrust_gain"):
        ActuatorParams.from_max_thrust(8.0, thrust_gain=0.0)
    with pytest.raises(ValueError, match=r"unknown Qball-X4 calibration 'table-4\.3'; known: "
                                         r"'pwm-span' \(6 N\), 'table-4\.4' \(8 N\)"):
        qball_x4_actuators("table-4.3")
