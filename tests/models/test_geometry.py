"""The effectiveness builder reproduces the thesis' matrices (2-18) and (6-2)."""

import numpy as np
import pytest

from models.geometry import (
    RotorGeometry,
    coaxial_octorotor,
    effectiveness_matrix,
    flat_multirotor,
    qball_x4_cross,
)
from models.vehicle import coaxial_octorotor_vehicle, qball_x4

KU, KY, LD = 120.0, 4.0, 0.2


def test_qball_cross_layout_gives_equation_2_18_exactly():
    expected = np.array([
        [KU, KU, KU, KU],
        [0, 0, KU * LD, -KU * LD],
        [KU * LD, -KU * LD, 0, 0],
        [KY, KY, -KY, -KY],
    ])
    b = effectiveness_matrix(qball_x4_cross(LD), KU, KY)
    np.testing.assert_array_equal(b, expected)
    np.testing.assert_array_equal(qball_x4().effectiveness_pwm, expected)


def test_coaxial_octorotor_gives_equation_6_2_exactly():
    a = KU * LD
    expected = np.array([
        [KU] * 8,
        [0, 0, a, -a, 0, 0, a, -a],
        [a, -a, 0, 0, a, -a, 0, 0],
        [KY, KY, -KY, -KY, -KY, -KY, KY, KY],
    ])
    np.testing.assert_array_equal(effectiveness_matrix(coaxial_octorotor(LD), KU, KY), expected)
    np.testing.assert_array_equal(coaxial_octorotor_vehicle().effectiveness_pwm, expected)


def test_normalised_effectiveness_is_pwm_span_times_thesis_matrix():
    v = qball_x4()
    np.testing.assert_allclose(v.effectiveness, 0.05 * v.effectiveness_pwm, rtol=1e-15)
    assert v.actuators.max_thrust == pytest.approx(6.0)
    assert v.actuators.max_torque == pytest.approx(0.2)


def test_lower_coaxial_rotors_can_lose_thrust_efficiency():
    b = effectiveness_matrix(coaxial_octorotor(LD, lower_thrust_scale=0.8), KU, KY)
    np.testing.assert_allclose(b[0], [KU] * 4 + [0.8 * KU] * 4)
    np.testing.assert_array_equal(b[3], effectiveness_matrix(coaxial_octorotor(LD), KU, KY)[3])


@pytest.mark.parametrize("n", [4, 6, 8])
def test_flat_layouts_are_balanced_and_full_rank(n):
    b = effectiveness_matrix(flat_multirotor(n, 0.25), 6.0, 0.2)
    assert b.shape == (4, n)
    assert np.linalg.matrix_rank(b) == 4
    # Equal commands give pure thrust: no moment, no yaw.
    np.testing.assert_allclose(b @ np.ones(n), [6.0 * n, 0, 0, 0], atol=1e-12)


def test_flat_hexarotor_rotor_one_ahead_pitches_nose_up_when_pushed():
    b = effectiveness_matrix(flat_multirotor(6, 0.25), 1.0, 0.1)
    assert b[2, 0] == pytest.approx(-0.25)  # front rotor: -x T about y
    assert b[1, 0] == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"positions": [[0, 0, 0]] * 4, "spin": [1, 1, -1], "thrust_scale": [1] * 4},
         "spin needs 4"),
        ({"positions": [[0, 0]] * 4, "spin": [1, 1, -1, 2], "thrust_scale": [1] * 4},
         "spin values"),
        ({"positions": [[0, 0]] * 4, "spin": [1, 1, -1, -1], "thrust_scale": [1, 1, 1, 0]},
         "thrust_scale must be positive"),
        ({"positions": [[np.nan, 0]] * 4, "spin": [1, 1, -1, -1], "thrust_scale": [1] * 4},
         "finite"),
    ],
)
def test_bad_geometry_raises_value_error(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RotorGeometry(**kwargs)


def test_bad_layout_arguments_raise_value_error():
    with pytest.raises(ValueError, match="even number"):
        flat_multirotor(5, 0.2)
    with pytest.raises(ValueError, match="arm_length"):
        qball_x4_cross(-1.0)
    with pytest.raises(ValueError, match="thrust_coefficient"):
        effectiveness_matrix(qball_x4_cross(), 0.0, 1.0)
