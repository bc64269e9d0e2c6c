"""The CasADi model against independent numpy transcriptions of (2-1), (2-3), (2-8), (2-19)."""

import numpy as np
import pytest

from models.subsystems import attitude_affine_function, channel_affine_function
from models.vehicle import coaxial_octorotor_vehicle, qball_x4


def rotation_np(phi, theta, psi):
    """(2-1) as the product of the three elementary rotations."""
    rz = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    ry = np.array([[np.cos(theta), 0, np.sin(theta)], [0, 1, 0],
                   [-np.sin(theta), 0, np.cos(theta)]])
    rx = np.array([[1, 0, 0], [0, np.cos(phi), -np.sin(phi)], [0, np.sin(phi), np.cos(phi)]])
    return rz @ ry @ rx


def euler_rates_np(phi, theta):
    """(2-3)."""
    return np.array([
        [1, np.sin(phi) * np.tan(theta), np.cos(phi) * np.tan(theta)],
        [0, np.cos(phi), -np.sin(phi)],
        [0, np.sin(phi) / np.cos(theta), np.cos(phi) / np.cos(theta)],
    ])


def reference_rhs(vehicle, x, u, lc, d, theta):
    """Numpy transcription of (2-4), (2-8), (2-10), (2-12), (2-19) for the Qball-X4."""
    body, act = vehicle.body, vehicle.actuators
    m, ixx, iyy, izz = theta
    v, euler, (p, q, r), us = x[3:6], x[6:9], x[9:12], x[12:]
    phi, th = euler[:2]
    t = act.max_thrust * lc * us            # T_i = K_u span l_ci u*_i
    tau = act.max_torque * lc * us
    uz = t.sum()
    k1, k2, k3 = body.translational_drag
    k4, k5, k6 = body.rotational_drag
    ld, ir = body.arm_length, body.rotor_inertia
    acc = np.array([0, 0, -body.gravity]) + rotation_np(*euler)[:, 2] * uz / m \
        - np.array([k1, k2, k3]) * v / m + d[:3] / m
    omega_res = act.max_speed * np.dot([1, 1, -1, -1], lc * us)
    eul_dot = euler_rates_np(phi, th) @ np.array([p, q, r])
    pd = ((iyy - izz) * q * r + ld * (t[2] - t[3]) + ir * omega_res * q
          - k4 * ld * eul_dot[0] + d[3]) / ixx
    qd = ((izz - ixx) * p * r + ld * (t[0] - t[1]) - ir * omega_res * p
          - k5 * ld * eul_dot[1] + d[4]) / iyy
    rd = ((ixx - iyy) * p * q + (tau[0] + tau[1] - tau[2] - tau[3]) - k6 * eul_dot[2]
          + d[5]) / izz
    lag = act.bandwidth * (np.clip(u, 0, 1) - us)
    return np.concatenate([v, acc, eul_dot, [pd, qd, rd], lag])


def random_state(rng, n_motors):
    x = np.concatenate([
        rng.normal(size=3), rng.normal(size=3), rng.uniform(-0.6, 0.6, 3),
        rng.normal(scale=2.0, size=3), rng.uniform(0, 1, n_motors),
    ])
    return x


def test_full_model_matches_numpy_transcription_of_2_19():
    vehicle = qball_x4()
    rng = np.random.default_rng(1)
    for _ in range(200):
        x = random_state(rng, 4)
        u = rng.uniform(-0.2, 1.2, 4)
        lc = rng.uniform(0, 1, 4)
        d = rng.normal(size=6)
        theta = vehicle.nominal_uncertain * rng.uniform(0.8, 1.2, 4)
        got = np.asarray(vehicle.dynamics(x, u, lc, d, theta)).ravel()
        np.testing.assert_allclose(got, reference_rhs(vehicle, x, u, lc, d, theta),
                                   rtol=1e-12, atol=1e-12)


def test_rotation_matrix_is_orthonormal_with_unit_determinant():
    from models.dynamics import rotation_matrix

    rng = np.random.default_rng(2)
    for _ in range(20):
        e = rng.uniform(-np.pi, np.pi, 3)
        r = np.asarray(rotation_matrix(e))
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(r) == pytest.approx(1.0)
        np.testing.assert_allclose(r, rotation_np(*e), atol=1e-15)


def test_attitude_affine_form_4_11_reproduces_the_plant_attitude_acceleration():
    vehicle = qball_x4()
    fn = attitude_affine_function(vehicle)
    rng = np.random.default_rng(3)
    theta = vehicle.nominal_uncertain
    for _ in range(50):
        x = random_state(rng, 4)
        d = rng.normal(size=6)
        omega_res = rng.normal(scale=100.0)
        nu = np.concatenate([[15.0], rng.normal(size=3)])
        euler, rates = x[6:9], x[9:12]
        rate_dot = np.asarray(vehicle.rigid_body(x[:12], nu, omega_res, d, theta)).ravel()[9:]
        # x1'' by a central difference of T(x1(t)) x2(t) along the motion.
        h = 1e-5
        eul_dot = euler_rates_np(*euler[:2]) @ rates
        plus = euler_rates_np(*(euler + h * eul_dot)[:2]) @ (rates + h * rate_dot)
        minus = euler_rates_np(*(euler - h * eul_dot)[:2]) @ (rates - h * rate_dot)
        expected = (plus - minus) / (2 * h)
        F, H, dist = (np.asarray(a) for a in fn(euler, rates, omega_res, d[3:], theta))
        got = F.ravel() + H @ nu[1:] + dist.ravel()
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(H, euler_rates_np(*euler[:2]) / theta[1:], atol=1e-14)


def test_channel_affine_form_6_7_to_6_10_matches_small_angle_plant_and_print():
    vehicle = coaxial_octorotor_vehicle(form="small_angle")
    fn = channel_affine_function(vehicle)
    rng = np.random.default_rng(4)
    theta = vehicle.nominal_uncertain
    m, ixx, iyy, izz = theta
    for _ in range(50):
        x12 = random_state(rng, 8)[:12]
        d = rng.normal(size=6)
        omega_res = rng.normal(scale=100.0)
        nu = np.concatenate([[15.0], rng.normal(size=3)])
        xdot = np.asarray(vehicle.rigid_body(x12, nu, omega_res, d, theta)).ravel()
        xs = np.array([x12[2], x12[5], x12[6], x12[9], x12[7], x12[10], x12[8], x12[11]])
        f, h, dist = (np.asarray(a).ravel() for a in fn(xs, omega_res, d, theta))
        np.testing.assert_allclose(f + h * nu + dist, xdot[[5, 9, 10, 11]], rtol=1e-12,
                                   atol=1e-12)
        # f and h as printed in (6-7) to (6-10).
        phi, th = xs[2], xs[4]
        np.testing.assert_allclose(f, [-9.8, xs[5] * xs[7] * (iyy - izz) / ixx,
                                       xs[3] * xs[7] * (izz - ixx) / iyy,
                                       xs[3] * xs[5] * (ixx - iyy) / izz], atol=1e-12)
        np.testing.assert_allclose(h, [np.cos(phi) * np.cos(th) / m, 1 / ixx, 1 / iyy,
                                       1 / izz], rtol=1e-14)


def test_model_form_is_validated():
    with pytest.raises(ValueError, match="form must be"):
        qball_x4(form="linear")
