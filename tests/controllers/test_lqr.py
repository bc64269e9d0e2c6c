"""The LQR law of Chapter 6 (LQRCA, :mod:`controllers.lqr`): the LQR gain against the closed form
of a double integrator, refusing a non-stabilisable pair, invalid weights and weights that
leave a marginal mode undetectable, the triple-pole weights, LQRCA's poles near the sliding
dynamics of the SMC, and its hover command and acceleration feed-forward."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.lqr import (
    DESIGN_STATE_NAMES,
    hover_lqr_design,
    is_stabilisable,
    lqr_gain,
    lqrca_law,
    triple_pole_weights,
)
from models.vehicle import Vehicle, coaxial_octorotor_vehicle


@pytest.fixture(scope="module")
def octorotor() -> Vehicle:
    return coaxial_octorotor_vehicle()


def test_lqr_gain_of_a_double_integrator_matches_the_closed_form():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    K = lqr_gain(A, B, np.eye(2), np.eye(1))
    np.testing.assert_allclose(K, [[1.0, math.sqrt(3.0)]], rtol=1e-10)


def test_lqr_gain_rejects_a_non_stabilisable_pair():
    A = np.diag([1.0, -1.0])
    B = np.array([[0.0], [1.0]])
    assert not is_stabilisable(A, B)
    with pytest.raises(ValueError, match="not stabilisable"):
        lqr_gain(A, B, np.eye(2), np.eye(1))


@pytest.mark.parametrize("Q, R", [(np.eye(3), np.eye(1)), (np.eye(2), np.zeros((1, 1))),
                                  (np.array([[1.0, 1.0], [0.0, 1.0]]), np.eye(1))])
def test_lqr_gain_rejects_invalid_weights(Q, R):
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    with pytest.raises(ValueError):
        lqr_gain(A, np.array([[0.0], [1.0]]), Q, R)


def test_lqr_gain_rejects_weights_that_leave_a_marginal_mode_undetectable():
    # The second integrator is controllable but costs nothing: no stabilising solution.
    with pytest.raises(ValueError):
        lqr_gain(np.zeros((2, 2)), np.eye(2), np.diag([1.0, 0.0]), np.eye(2))


@pytest.mark.parametrize("b, omega", [(1 / 1.7, 5.0), (1 / 0.0348, 10.0)])
def test_triple_pole_weights_put_three_poles_at_minus_omega(b, omega):
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])  # (e, e', xi)
    B = np.array([[0.0], [b], [0.0]])
    Q, R = triple_pole_weights(b, omega)
    K = lqr_gain(A, B, Q, np.array([[R]]))
    poles = np.linalg.eigvals(A - B @ K)
    np.testing.assert_allclose(poles, -omega, atol=1e-3 * omega)


def test_lqrca_poles_are_near_the_sliding_dynamics_of_the_smc(octorotor):
    design = hover_lqr_design(octorotor)
    assert design.K.shape == (4, len(DESIGN_STATE_NAMES))
    closed = design.A - design.B @ design.K
    for i, omega in enumerate((5.0, 10.0, 10.0, 5.0)):
        channel = [2 * i, 2 * i + 1, 8 + i]
        others = [j for j in range(12) if j not in channel]
        assert np.abs(closed[np.ix_(channel, others)]).max() < 1e-9  # decoupled channels
        poles = np.linalg.eigvals(closed[np.ix_(channel, channel)])
        assert np.abs(poles + omega).max() < 0.1 * omega


def test_lqrca_holds_hover_with_the_hover_command_and_feeds_forward_the_acceleration(
        octorotor):
    law = lqrca_law(octorotor)
    r = np.zeros((6, 3))
    nu = np.asarray(law.step(0.0, np.zeros(12), r.ravel(), np.zeros(4), 1e-3)[0]).ravel()
    m, ixx, iyy, izz = octorotor.nominal_uncertain
    np.testing.assert_allclose(nu, [m * octorotor.body.gravity, 0, 0, 0], atol=1e-12)
    r[:, 2] = [0.0, 0.0, 0.3, 0.1, -0.2, 0.05]
    ref = r.copy()
    ref[:, 0] = 0.0
    nu_ff = np.asarray(law.step(0.0, np.zeros(12), ref.ravel(), np.zeros(4), 1e-3)[0]).ravel()
    np.testing.assert_allclose(nu_ff - nu, [m * 0.3, ixx * 0.1, iyy * -0.2, izz * 0.05],
                               rtol=1e-12, atol=1e-14)
