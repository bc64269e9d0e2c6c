"""Hover trim and CasADi linearisation against the thesis' linear model (2-20), (2-21)."""

import numpy as np
import pytest

from models.dynamics import RIGID_STATE_NAMES
from models.trim import hover_trim, linearize, linearize_rigid_body
from models.vehicle import coaxial_octorotor_vehicle, qball_x4

G, M, IXX, IYY, IZZ = 9.8, 1.4, 0.03, 0.03, 0.04
# The thesis' state order in (2-21).
SEED_ORDER = ("x", "vx", "y", "vy", "z", "vz", "phi", "p", "theta", "q", "psi", "r")


def seed_linear_model():
    """(2-21) as printed: x' = A x + B U + e g, in the thesis' state order."""
    i = {name: k for k, name in enumerate(SEED_ORDER)}
    a = np.zeros((12, 12))
    for pos, vel in (("x", "vx"), ("y", "vy"), ("z", "vz"), ("phi", "p"), ("theta", "q"),
                     ("psi", "r")):
        a[i[pos], i[vel]] = 1.0
    a[i["vx"], i["theta"]] = G
    a[i["vy"], i["phi"]] = -G
    b = np.zeros((12, 4))
    b[i["vz"], 0] = 1 / M
    b[i["p"], 1] = 1 / IXX
    b[i["q"], 2] = 1 / IYY
    b[i["r"], 3] = 1 / IZZ
    e = np.zeros(12)
    e[i["vz"]] = -1.0
    return a, b, e * G


def to_seed_order():
    return [RIGID_STATE_NAMES.index(name) for name in SEED_ORDER]


def test_rigid_body_linearisation_at_hover_equals_equation_2_21():
    vehicle = qball_x4(body=qball_x4().body.without_drag())
    trim = hover_trim(vehicle)
    lin = linearize_rigid_body(vehicle, trim.state, trim.nu)
    order = to_seed_order()
    a_seed, b_seed, offset_seed = seed_linear_model()
    np.testing.assert_allclose(lin.A[np.ix_(order, order)], a_seed, rtol=0, atol=1e-14)
    np.testing.assert_allclose(lin.B[order], b_seed, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(lin.affine_offset[order], offset_seed, rtol=1e-14, atol=1e-13)
    np.testing.assert_allclose(lin.c, 0.0, atol=1e-13)


def test_drag_adds_only_the_drag_terms_to_the_linearisation():
    vehicle = qball_x4()
    trim = hover_trim(vehicle)
    with_drag = linearize_rigid_body(vehicle, trim.state, trim.nu).A
    without = linearize_rigid_body(qball_x4(body=vehicle.body.without_drag()), trim.state,
                                   trim.nu).A
    body = vehicle.body
    diff = with_drag - without
    expected = np.zeros((12, 12))
    for axis in range(3):
        expected[3 + axis, 3 + axis] = -body.translational_drag[axis] / body.mass
    expected[9, 9] = -body.rotational_drag[0] * body.arm_length / body.inertia[0]
    expected[10, 10] = -body.rotational_drag[1] * body.arm_length / body.inertia[1]
    expected[11, 11] = -body.rotational_drag[2] / body.inertia[2]
    np.testing.assert_allclose(diff, expected, atol=1e-14)


def test_full_model_linearisation_chains_lag_and_effectiveness():
    vehicle = qball_x4(body=qball_x4().body.without_drag())
    trim = hover_trim(vehicle)
    lin = linearize(vehicle, trim.state, trim.command)
    rigid = linearize_rigid_body(vehicle, trim.state, trim.nu)
    bw = vehicle.actuators.bandwidth
    np.testing.assert_allclose(lin.A[:12, 12:], rigid.B @ vehicle.effectiveness, atol=1e-12)
    np.testing.assert_allclose(lin.A[12:, 12:], -bw * np.eye(4), atol=1e-14)
    np.testing.assert_allclose(lin.B[12:], bw * np.eye(4), atol=1e-14)
    np.testing.assert_allclose(lin.B[:12], 0.0, atol=1e-14)


@pytest.mark.parametrize("make", [qball_x4, coaxial_octorotor_vehicle])
def test_hover_trim_is_an_equilibrium(make):
    vehicle = make()
    trim = hover_trim(vehicle, position=(1.0, -2.0, 0.7), yaw=0.3)
    xdot = np.asarray(vehicle.dynamics(trim.state, trim.command, trim.health, np.zeros(6),
                                       trim.uncertain)).ravel()
    np.testing.assert_allclose(xdot, 0.0, atol=1e-12)
    m = vehicle.nominal_uncertain[0]
    np.testing.assert_allclose(trim.nu, [m * 9.8, 0, 0, 0], atol=1e-12)


def test_octorotor_trims_with_motor_1_failed_and_motor_5_at_60_percent():
    vehicle = coaxial_octorotor_vehicle()
    health = np.array([0, 1, 1, 1, 0.6, 1, 1, 1.0])
    trim = hover_trim(vehicle, health=health)
    assert trim.command[0] == pytest.approx(0.0, abs=1e-12)
    assert np.all(trim.command <= 1.0)
    np.testing.assert_allclose(vehicle.effectiveness @ (health * trim.command), trim.nu,
                               atol=1e-12)


def test_quadrotor_with_a_failed_motor_cannot_trim():
    with pytest.raises(ValueError, match="hover is not attainable"):
        hover_trim(qball_x4(), health=[0, 1, 1, 1])


def test_trim_rejects_bad_health():
    with pytest.raises(ValueError, match=r"health must lie in \[0, 1\]"):
        hover_trim(qball_x4(), health=[1.2, 1, 1, 1])
    with pytest.raises(ValueError, match="health needs 4 values"):
        hover_trim(qball_x4(), health=[1, 1, 1])
