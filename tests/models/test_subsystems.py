"""The affine forms of the vehicle model (:mod:`models.subsystems`): the attitude form (4-11)
reproduces the plant's attitude acceleration, and the channel form (6-7) to (6-10) matches the
small-angle plant and the printed equations."""

import numpy as np

from models.subsystems import attitude_affine_function, channel_affine_function
from models.vehicle import coaxial_octorotor_vehicle, qball_x4
from tests.models.numpy_model import euler_rates_np, random_state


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
