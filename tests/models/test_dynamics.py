"""The CasADi vehicle model (:mod:`models.dynamics`, :mod:`models.vehicle`) against independent
numpy transcriptions of (2-1) and of (2-4), (2-8), (2-10), (2-12), (2-19): the rotation matrix
and the full model of the Qball-X4; and the model form checked."""

import numpy as np
import pytest

from models.vehicle import qball_x4
from tests.models.numpy_model import euler_rates_np, random_state


def rotation_np(phi, theta, psi):
    """(2-1) as the product of the three elementary rotations."""
    rz = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    ry = np.array([[np.cos(theta), 0, np.sin(theta)], [0, 1, 0],
                   [-np.sin(theta), 0, np.cos(theta)]])
    rx = np.array([[1, 0, 0], [0, np.cos(phi), -np.sin(phi)], [0, np.sin(phi), np.cos(phi)]])
    return rz @ ry @ rx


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


def test_model_form_is_validated():
    with pytest.raises(ValueError, match="form must be"):
        qball_x4(form="linear")
