"""Chapter 3 sliding mode controllers (:mod:`controllers.smc`): the laws as written, their
virtual-output form, and what they do in closed loop.

The one-step checks run under every reading of the boundary layer
(``controllers.readings.BOUNDARY_LAYER``). The closed-loop tests run the Qball-X4 at 1 kHz on
the pitch reference of (3-41). Findings that contradict the thesis are tested as findings (see
the module docstring of ``controllers.smc``); those of the ``ratio`` reading of the boundary
layer, ``Kc3 sat(sigma / Phi)`` with the in-layer gain ``Kc3 / Phi``, fly it by name:

- with the 15 rad/s motor lag of Table 3.1 the thesis' boundary layer read as a ratio
  (Kc3 / Phi = 120 1/s) makes the roll/pitch loop unstable inside the layer: a limit cycle at
  about 24 rad/s;
- in that limit cycle the ASMC estimate drifts without bound (sigma never re-enters the layer);
- a 50 % loss on motor 1 (case 2) makes hover unattainable with 6 N motors: both designs
  lose attitude within 2 s of the fault (under either reading). Under the ratio reading, until
  NSMC flips, ASMC has the lower pitch error the thesis reports but chatters more, the
  opposite of its claim.

Without the motor lag (1000 rad/s motors) the laws read as a ratio behave as the theory says.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from allocation import AllocationProblem, make_allocator
from controllers.base import CasadiController
from controllers.readings import BOUNDARY_LAYER
from controllers.smc import (
    Ch3Gains,
    PositionLoop,
    asmc_law,
    boundary_layer_poles,
    design_model,
    nsmc_law,
)
from models.faults import FaultSchedule, LossOfEffectiveness
from models.parameters import ActuatorParams
from models.trim import hover_trim
from models.vehicle import qball_x4
from simulation.flight import SimulationConfig
from simulation.loss import LossCriteria
from simulation.simulator import simulate
from studies.timelines import ch3_circle_reference, ch3_pitch_reference

FAULT_TIME = 14.0
#: Under the ratio reading (k = Kc3 / Phi): the option beyond the Routh limit Phi > 0.439
#: (k < 27.32). Under the clip reading Phi does not set the in-layer gain (k = Kc3).
WIDE_LAYER = Ch3Gains(boundary_layer=0.5)
#: The reading the limit-cycle findings, and the wide layer that removes them, are about.
RATIO = "ratio"
#: Every reading of the boundary layer, the default among them, each flown by name.
BOUNDARY_LAYERS = tuple(BOUNDARY_LAYER.values)


@pytest.fixture(scope="module")
def quad():
    return qball_x4()


@pytest.fixture(scope="module")
def fast_motor_quad():
    """The Qball-X4 with a 1000 rad/s motor lag: close to the lag-free design model (3-1)."""
    return qball_x4(actuators=ActuatorParams(bandwidth=1000.0))


# --------------------------------------------------------------------------------------------
# independent numpy transcription of the laws
# --------------------------------------------------------------------------------------------


def hand_model(vehicle):
    """A, B0, c of (2-20), (2-21) on x = (x, y, z, phi, theta, psi), written out by hand."""
    b, a = vehicle.body, vehicle.actuators
    g, m, (ixx, iyy, izz), arm = b.gravity, b.mass, b.inertia, b.arm_length
    thrust, torque = a.max_thrust, a.max_torque
    A = np.zeros((6, 6))
    A[0, 4], A[1, 3] = g, -g
    B0 = np.zeros((6, 4))
    B0[2] = thrust / m
    B0[3] = arm * thrust / ixx * np.array([0, 0, 1, -1])  # (2-15): L (T3 - T4)
    B0[4] = arm * thrust / iyy * np.array([1, -1, 0, 0])  # (2-16): L (T1 - T2)
    B0[5] = torque / izz * np.array([1, 1, -1, -1])  # (2-17)
    c = np.array([0.0, 0.0, -g, 0.0, 0.0, 0.0])
    return A, B0, c


def switching_saturation(sigma, width, boundary_layer):
    """The saturation the switching gain Kc3 multiplies in (3-27), under each reading of the
    boundary layer: ``sat(sigma / Phi)`` (unit saturation, "ratio") or ``clip(sigma, -Phi,
    Phi)`` ("clip")."""
    if boundary_layer == "ratio":
        return np.clip(sigma / width, -1.0, 1.0)
    if boundary_layer == "clip":
        return np.clip(sigma, -width, width)
    raise ValueError(f"no transcription of the boundary layer reading {boundary_layer!r}")


def numpy_step(vehicle, gains, y, r, s, dt, *, adaptive, boundary_layer, gamma=0.0, loop=None,
               adapt_unactuated=False):
    """(3-11)-(3-13), (3-27) and, if adaptive, (3-29), (3-31) fixed, (3-39) fixed, under the
    reading ``boundary_layer`` ("ratio" or "clip")."""
    A, B0, c = hand_model(vehicle)
    kc1, kc2, kc3 = (np.asarray(k) for k in (gains.kc1, gains.kc2, gains.kc3))
    width = gains.boundary_layer
    phi, theta = y[6], y[7]
    T = np.array([[1, np.sin(phi) * np.tan(theta), np.cos(phi) * np.tan(theta)],
                  [0, np.cos(phi), -np.sin(phi)],
                  [0, np.sin(phi) / np.cos(theta), np.cos(phi) / np.cos(theta)]])
    x = np.r_[y[0:3], y[6:9]]
    xd = np.r_[y[3:6], T @ y[9:12]]
    ref = r.reshape(6, 3).copy()
    if loop is not None:
        g = vehicle.body.gravity
        ax = ref[0, 2] - loop.kd[0] * (y[3] - ref[0, 1]) - loop.kp[0] * (y[0] - ref[0, 0])
        ay = ref[1, 2] - loop.kd[1] * (y[4] - ref[1, 1]) - loop.kp[1] * (y[1] - ref[1, 0])
        ref[4] = [ax / g, 0.0, 0.0]  # x'' = g theta
        ref[3] = [-ay / g, 0.0, 0.0]  # y'' = -g phi
    e, e_dot = x - ref[:, 0], xd - ref[:, 1]
    z = s[:6]
    sigma = e + e_dot + z
    sat = switching_saturation(sigma, width, boundary_layer)
    v = ref[:, 2] - kc1 * e_dot - kc2 * e - A @ x - c
    pinv = np.linalg.inv(B0.T @ B0) @ B0.T
    bhat = s[6:].reshape(4, 6) if adaptive else pinv
    u0, u1 = bhat @ v, -bhat @ (kc3 * sat)
    z_next = z + dt * (-e_dot + kc1 * e_dot + kc2 * e)
    # (3-28): the distance to the layer, the same under both readings.
    sigma_delta = sigma - np.clip(sigma, -width, width)
    if adaptive:
        w = v - kc3 * sat
        if not adapt_unactuated:
            w = w * np.array([0, 0, 1, 1, 1, 1])
        bhat_next = bhat - dt * gamma * np.outer(B0.T @ sigma_delta, w)
        s_next = np.r_[z_next, bhat_next.ravel()]
    else:
        s_next = z_next
    return u0 + u1, s_next, {"sigma": sigma, "sigma_delta": sigma_delta, "u0": u0, "u1": u1,
                             "reference": ref[:, 0]}


def random_inputs(rng, n_state, *, bhat=None):
    y = np.r_[rng.normal(0, 0.5, 6), rng.normal(0, 0.3, 3), rng.normal(0, 1.0, 3)]
    r = rng.normal(0, 0.3, (6, 3))
    s = rng.normal(0, 0.5, n_state)
    if bhat is not None:
        s[6:] = (bhat * (1 + 0.3 * rng.normal(size=bhat.shape))).ravel()
    return y, r, s


def call_step(law, y, r, s, dt):
    u, s_next, diag = law.step(0.0, y, r.reshape(-1), s, dt)
    diag = np.asarray(diag).ravel()
    return (np.asarray(u).ravel(), np.asarray(s_next).ravel(),
            {key: diag[sl] for key, sl in law.diagnostics.items()})


# --------------------------------------------------------------------------------------------
# design model and gains
# --------------------------------------------------------------------------------------------


def test_design_model_is_the_hover_linearisation_of_2_20_with_the_gravity_offset(quad):
    model = design_model(quad)
    A, B0, c = hand_model(quad)
    np.testing.assert_allclose(model.A, A, atol=1e-12)
    np.testing.assert_allclose(model.B0, B0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(model.offset, c, atol=1e-12)
    # B0^+ of (3-15) commands the hover trim for the gravity offset.
    np.testing.assert_allclose(model.B0_pinv @ -c, hover_trim(quad).command, rtol=1e-12)
    np.testing.assert_array_equal(model.actuated, [0, 0, 1, 1, 1, 1])


def test_thesis_gain_pairing_gives_critically_damped_sliding_motion():
    poles = Ch3Gains().sliding_poles()
    np.testing.assert_allclose(poles.real, [[-2, -2], [-2, -2], [-5, -5], [-10, -10],
                                            [-10, -10], [-5, -5]], atol=1e-6)
    np.testing.assert_allclose(poles.imag, 0.0, atol=1e-6)


def test_thesis_boundary_layer_read_as_a_ratio_is_unstable_with_the_15_rad_s_motor_lag():
    thesis = boundary_layer_poles(Ch3Gains(), 15.0, boundary_layer="ratio").real.max(axis=1)
    assert np.all(thesis[[3, 4]] > 1.0)  # phi, theta: k = 120 1/s > 27.32 1/s
    assert np.all(thesis[[2, 5]] < -2.0)  # z, psi stay stable
    # Routh limit k = 10 + sqrt(300): the imaginary-axis crossing at 25.4 rad/s.
    critical = Ch3Gains(boundary_layer=12.0 / (10.0 + math.sqrt(300.0)))
    crossing = boundary_layer_poles(critical, 15.0, boundary_layer="ratio")[4]
    on_axis = crossing[np.argmax(crossing.real)]
    assert abs(on_axis.real) < 1e-3
    assert abs(on_axis.imag) == pytest.approx(25.4, abs=0.1)
    assert np.all(boundary_layer_poles(WIDE_LAYER, 15.0, boundary_layer="ratio").real < 0)


def test_gains_reject_wrong_lengths_and_non_positive_values():
    with pytest.raises(ValueError, match="kc1 needs 6"):
        Ch3Gains(kc1=(1.0, 2.0))
    with pytest.raises(ValueError, match="boundary_layer"):
        Ch3Gains(boundary_layer=0.0)
    with pytest.raises(ValueError, match="adaptation_gain"):
        asmc_law(qball_x4(), adaptation_gain=-1.0)


# --------------------------------------------------------------------------------------------
# one step against the numpy transcription
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("boundary_layer", BOUNDARY_LAYERS)
@pytest.mark.parametrize("loop", [None, PositionLoop()], ids=["attitude", "position_loop"])
def test_nsmc_step_equals_numpy_transcription_for_random_states(quad, loop, boundary_layer):
    gains = Ch3Gains()
    law = nsmc_law(quad, gains, position_loop=loop, boundary_layer=boundary_layer)
    rng = np.random.default_rng(1)
    for _ in range(25):
        y, r, s = random_inputs(rng, 6)
        u, s_next, diag = call_step(law, y, r, s, 1e-3)
        u_ref, s_ref, d_ref = numpy_step(quad, gains, y, r, s, 1e-3, adaptive=False, loop=loop,
                                         boundary_layer=boundary_layer)
        np.testing.assert_allclose(u, u_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(s_next, s_ref, rtol=1e-10, atol=1e-12)
        for key, value in d_ref.items():
            np.testing.assert_allclose(diag[key], value, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(diag["Phi"], gains.boundary_layer)
        a = quad.actuators
        np.testing.assert_array_equal(diag["saturated"], (u < a.u_min) | (u > a.u_max))


@pytest.mark.parametrize("boundary_layer", BOUNDARY_LAYERS)
@pytest.mark.parametrize("adapt_unactuated", [False, True])
def test_asmc_step_equals_numpy_transcription_for_random_states(quad, adapt_unactuated,
                                                                boundary_layer):
    gains, gamma = Ch3Gains(), 0.37
    law = asmc_law(quad, gains, adaptation_gain=gamma, adapt_unactuated=adapt_unactuated,
                   boundary_layer=boundary_layer)
    pinv = design_model(quad).B0_pinv
    rng = np.random.default_rng(2)
    for _ in range(25):
        y, r, s = random_inputs(rng, 30, bhat=pinv)
        u, s_next, diag = call_step(law, y, r, s, 2e-3)
        u_ref, s_ref, d_ref = numpy_step(quad, gains, y, r, s, 2e-3, adaptive=True, gamma=gamma,
                                         adapt_unactuated=adapt_unactuated,
                                         boundary_layer=boundary_layer)
        np.testing.assert_allclose(u, u_ref, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(s_next, s_ref, rtol=1e-10, atol=1e-12)
        for key, value in d_ref.items():
            np.testing.assert_allclose(diag[key], value, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(diag["B_pinv_hat"], s[6:])
        np.testing.assert_allclose(diag["adaptive_parameter"], s[6:].reshape(4, 6)[0, 4])


def test_asmc_with_initial_estimate_is_nsmc_and_does_not_adapt_inside_the_layer(quad):
    nsmc, asmc = nsmc_law(quad), asmc_law(quad, adaptation_gain=1.0)
    rng = np.random.default_rng(3)
    pinv = design_model(quad).B0_pinv.ravel()
    for _ in range(10):
        y, r, _ = random_inputs(rng, 6)
        z0 = nsmc.initial_state(y, r)
        z = z0 + rng.uniform(-0.05, 0.05, 6)  # |sigma| < Phi on every channel
        u_n, z_next, _ = call_step(nsmc, y, r, z, 1e-3)
        u_a, s_next, diag = call_step(asmc, y, r, np.r_[z, pinv], 1e-3)
        np.testing.assert_allclose(u_a, u_n, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s_next[:6], z_next, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(diag["sigma_delta"], 0.0)
        np.testing.assert_array_equal(s_next[6:], pinv)


@pytest.mark.parametrize("make", ["nsmc", "asmc", "nsmc_loop", "asmc_loop"])
def test_sigma_is_zero_after_reset_and_estimate_starts_at_B0_pinv(quad, make):
    loop = PositionLoop() if make.endswith("loop") else None
    law = (nsmc_law if make.startswith("nsmc") else asmc_law)(quad, position_loop=loop)
    rng = np.random.default_rng(4)
    y0, r0, _ = random_inputs(rng, 6)
    controller = CasadiController(law, 1e-3, compiled=False)
    controller.reset(0.0, y0, r0)
    _, diag = controller.step(0.0, y0, r0)
    np.testing.assert_allclose(diag["sigma"], 0.0, atol=1e-12)
    if make.startswith("asmc"):
        np.testing.assert_allclose(controller.state[6:], design_model(quad).B0_pinv.ravel())


def test_position_loop_tilts_towards_the_reference_through_2_20(quad):
    law = nsmc_law(quad, position_loop=PositionLoop())
    y, r = np.zeros(12), np.zeros((6, 3))
    r[0, 0], r[1, 0] = 0.1, 0.1  # reference 10 cm ahead (+x) and to the left (+y)
    r[3:5] = 0.3  # ignored when the position loop is on
    _, _, diag = call_step(law, y, r, np.zeros(6), 1e-3)
    phi_d, theta_d = diag["reference"][3], diag["reference"][4]
    assert theta_d == pytest.approx(4.0 * 0.1 / 9.8)  # x'' = g theta > 0
    assert phi_d == pytest.approx(-4.0 * 0.1 / 9.8)  # y'' = -g phi > 0


# --------------------------------------------------------------------------------------------
# the virtual-output form
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("law", [nsmc_law, asmc_law])
def test_the_virtual_output_form_allocated_by_the_healthy_pseudo_inverse_is_the_law(law):
    vehicle = qball_x4(actuators=ActuatorParams(bandwidth=100.0))
    trim = hover_trim(vehicle, position=(0.0, 0.0, 1.0))
    motor = CasadiController(law(vehicle), 1e-3)
    virtual = CasadiController(law(vehicle, output="virtual"), 1e-3)
    assert virtual.output == "virtual"
    wpi = make_allocator("wpi", AllocationProblem(vehicle.effectiveness, -1e6, 1e6))
    y = trim.state[:12] + np.array([0, 0, 0.01, 0, 0, 0, 0.02, -0.03, 0.01, 0, 0, 0])
    r = np.zeros((6, 3))
    r[2, 0] = 1.0
    motor.reset(0.0, y, r)
    virtual.reset(0.0, y, r)
    u, _ = motor.step(0.0, y, r)
    nu, _ = virtual.step(0.0, y, r)
    np.testing.assert_allclose(wpi.allocate(nu).u, u, atol=1e-9)


# --------------------------------------------------------------------------------------------
# closed loop
# --------------------------------------------------------------------------------------------


#: The studies' pitch scenario: hovering at the origin, the ground 1 m below.
PITCH_CASE = LossCriteria(ground=-1.0)
#: Only a tilt past 89 degrees (or a NaN) ends a run: for studying how attitude is lost.
TILT_ONLY = LossCriteria(ground=None, max_position_error=(math.inf,) * 3,
                         max_attitude_error=(math.inf,) * 3)


def run(vehicle, law, *, loss=0.0, duration=30.0, reference=None, criteria=PITCH_CASE):
    faults = FaultSchedule([LossOfEffectiveness(1, loss, FAULT_TIME)] if loss else [], 4)
    return simulate(vehicle, CasadiController(law, 1e-3), SimulationConfig(duration),
                    reference=reference or ch3_pitch_reference(), faults=faults,
                    loss=criteria)


def window(result, t0, t1=math.inf):
    return (result.t >= t0) & (result.t < t1)


def pitch_rmse_deg(result, t0, t1=math.inf):
    error = result.tracking_error("theta")[window(result, t0, t1)]
    return math.degrees(float(np.sqrt(np.mean(error ** 2))))


def chattering(result, t0, t1=math.inf):
    """Mean |delta u| per second over the motors."""
    u = result.command[window(result, t0, t1)]
    return float(np.mean(np.abs(np.diff(u, axis=0)))) / 1e-3


@pytest.mark.parametrize("loss", [0.0, 0.2], ids=["fault_free", "case1"])
@pytest.mark.parametrize("make", [nsmc_law, asmc_law], ids=["nsmc", "asmc"])
def test_without_motor_lag_both_designs_track_pitch_fault_free_and_after_20_percent_loss(
    fast_motor_quad, make, loss
):
    """The ratio reading: its switching level Kc3 = 12 rad/s^2 outside the layer exceeds the
    4.6 rad/s^2 pitch disturbance of the 20 % loss. Under the clip reading the level is
    Kc3 Phi = 1.2 rad/s^2, below it: sigma leaves the layer for good and NSMC keeps a pitch
    error (2.5 degrees RMS after the fault, ASMC 0.4 while it adapts)."""
    result = run(fast_motor_quad, make(fast_motor_quad, boundary_layer=RATIO), loss=loss,
                 duration=20.0)
    assert result.metadata["completed"]
    assert pitch_rmse_deg(result, 0.0, FAULT_TIME) < 1e-3
    assert pitch_rmse_deg(result, FAULT_TIME) < (1e-3 if loss == 0 else 0.05)
    assert np.all(result.command <= 1.0) and np.all(result.command >= 0.0)


def test_nsmc_with_thesis_gains_limit_cycles_at_the_predicted_frequency_and_amplitude(quad):
    """The ratio reading (k = Kc3 / Phi = 120 1/s > 27.32 1/s): unstable inside the layer."""
    result = run(quad, nsmc_law(quad, boundary_layer=RATIO), duration=FAULT_TIME)
    assert result.metadata["completed"]
    settled = window(result, 8.0)
    sigma_theta = result.signals["sigma"][settled, 4]
    assert 0.45 < np.max(np.abs(sigma_theta)) < 0.75  # describing function: 0.56 > Phi
    error = result.tracking_error("theta")[settled]
    spectrum = np.abs(np.fft.rfft(error - error.mean()))
    frequency = 2 * np.pi * np.fft.rfftfreq(error.size, 1e-3)[np.argmax(spectrum)]
    assert 20.0 < frequency < 28.0  # Routh crossing 25.4 rad/s
    assert 0.3 < pitch_rmse_deg(result, 0.0) < 1.0
    assert np.all(result.command <= 1.0) and np.all(result.command >= 0.0)


def test_nsmc_with_thesis_gains_keeps_tracking_after_20_percent_loss(quad):
    """The ratio reading, in its limit cycle: the switching level Kc3 = 12 rad/s^2 absorbs the
    fault (under the clip reading Kc3 Phi = 1.2 rad/s^2 does not)."""
    result = run(quad, nsmc_law(quad, boundary_layer=RATIO), loss=0.2)
    assert result.metadata["completed"]
    assert pitch_rmse_deg(result, FAULT_TIME) < 1.0  # the limit cycle, not the fault
    assert np.max(result.command) < 1.1


def test_asmc_estimate_drifts_without_bound_in_the_thesis_limit_cycle(quad):
    """The ratio reading, whose limit cycle keeps sigma outside the layer."""
    result = run(quad, asmc_law(quad, boundary_layer=RATIO), duration=FAULT_TIME)
    p = result.signals["adaptive_parameter"][:, 0]
    assert p[0] == pytest.approx(0.0125)
    # No fault, yet sigma never re-enters the layer and the estimate grows 20-fold.
    assert p[-1] > 10 * p[0]
    assert np.max(np.abs(result.signals["sigma_delta"][window(result, 8.0), 4])) > 0.1
    assert np.max(result.command) > 2.0


@pytest.mark.parametrize("make", [nsmc_law, asmc_law], ids=["nsmc", "asmc"])
def test_wide_boundary_layer_option_removes_the_limit_cycle_and_both_keep_tracking(quad, make):
    """The ratio reading's limit cycle, removed by its wide-layer option (k = 24 < 27.32 1/s)."""
    fault_free = run(quad, make(quad, WIDE_LAYER, boundary_layer=RATIO), duration=FAULT_TIME)
    assert pitch_rmse_deg(fault_free, 0.0) < 0.05
    case1 = run(quad, make(quad, WIDE_LAYER, boundary_layer=RATIO), loss=0.2)
    assert case1.metadata["completed"]
    assert pitch_rmse_deg(case1, FAULT_TIME) < 0.3
    assert np.max(case1.command) < 1.0
    if make is asmc_law:
        assert case1.signals["adaptive_parameter"][-1, 0] > 0.0125


@pytest.fixture(scope="module")
def case2(quad):
    """Case 2 (50 % loss on motor 1 at 14 s) with the thesis gains, run to 18 s, ended by a
    tilt only (the flip itself is what these tests look at): the runs of both designs under a
    reading of the boundary layer, simulated once per module."""
    cache = {}

    def get(boundary_layer):
        if boundary_layer not in cache:
            cache[boundary_layer] = {
                name: run(quad, make(quad, boundary_layer=boundary_layer), loss=0.5,
                          duration=FAULT_TIME + 4.0, criteria=TILT_ONLY)
                for name, make in (("nsmc", nsmc_law), ("asmc", asmc_law))}
        return cache[boundary_layer]

    return get


@pytest.mark.parametrize("make", [nsmc_law, asmc_law], ids=["nsmc", "asmc"])
def test_case2_vehicle_is_lost_by_ground_or_envelope_before_it_tilts_over(quad, make):
    # With the studies' criteria the vehicle falls 1 m (ground) or its pitch error passes
    # 60 degrees (envelope) within about a second of the fault, before the 89-degree tilt.
    result = run(quad, make(quad), loss=0.5, duration=FAULT_TIME + 4.0)
    assert result.metadata["lost_control_reason"] in ("ground", "envelope")
    assert FAULT_TIME < result.metadata["lost_control_at"] < FAULT_TIME + 1.5


def assert_flipped_after_the_fault(result):
    assert not result.metadata["completed"]
    assert result.metadata["lost_control_reason"] == "tilt"
    assert FAULT_TIME < result.metadata["lost_control_at"] < FAULT_TIME + 4.0
    after = window(result, FAULT_TIME)
    assert np.max(result.command[after, 0]) > 1.0  # motor 1 saturated
    assert np.min(result.rigid("theta")[after]) < np.radians(-20.0)  # nose up, then over
    assert pitch_rmse_deg(result, FAULT_TIME) > 5.0


@pytest.mark.parametrize("boundary_layer", BOUNDARY_LAYERS)
def test_case2_half_loss_on_motor_1_flips_both_designs_because_hover_is_unattainable(
    quad, case2, boundary_layer
):
    # 6 N per motor: with motor 1 at 50 % the zero-moment thrust is 12 N < m g = 13.7 N, and
    # the linear inverse B0^+ (or its estimate) lets the height integral wind the healthy
    # motors past motor 1's saturation, so attitude is lost rather than height alone.
    with pytest.raises(ValueError, match="not attainable"):
        hover_trim(quad, health=np.array([0.5, 1.0, 1.0, 1.0]))
    for result in case2(boundary_layer).values():
        assert_flipped_after_the_fault(result)


def test_case2_asmc_flips_later_with_less_pitch_error_but_chatters_more_than_nsmc(case2):
    """The ratio reading. The thesis claims lower pitch RMSE and less chattering for ASMC
    after the fault. Up to the moment NSMC flips, the first half holds and the second does not
    (under the clip reading both halves hold: ASMC chatters less than NSMC there)."""
    nsmc, asmc = case2(RATIO)["nsmc"], case2(RATIO)["asmc"]
    lost = nsmc.metadata["lost_control_at"]
    assert asmc.metadata["lost_control_at"] > lost + 0.5
    t1 = lost - 2e-3
    assert pitch_rmse_deg(asmc, FAULT_TIME, t1) < 0.5 * pitch_rmse_deg(nsmc, FAULT_TIME, t1)
    assert chattering(asmc, FAULT_TIME, t1) > 2.0 * chattering(nsmc, FAULT_TIME, t1)


@pytest.mark.parametrize("make", [nsmc_law, asmc_law], ids=["nsmc", "asmc"])
def test_case2_with_wide_layer_option_still_flips_both_designs(quad, make):
    """The ratio reading's wide-layer option (stable inside the layer) does not save case 2.
    (Under the clip reading Phi = 0.5 is another law, k = Kc3 with a switching level of
    6 rad/s^2; its ASMC rolls over with a nose-up excursion of only 19 degrees.)"""
    assert_flipped_after_the_fault(run(quad, make(quad, WIDE_LAYER, boundary_layer=RATIO),
                                       loss=0.5, duration=FAULT_TIME + 4.0, criteria=TILT_ONLY))


def test_compiled_step_runs_in_tens_of_microseconds(quad):
    for law in (nsmc_law(quad), asmc_law(quad)):
        controller = CasadiController(law, 1e-3)
        y0, r0 = hover_trim(quad).state[:12], np.zeros((6, 3))
        controller.reset(0.0, y0, r0)
        n = 2000
        start = time.perf_counter()
        for _ in range(n):
            controller.step(0.0, y0, r0)
        per_step = (time.perf_counter() - start) / n
        assert per_step < 200e-6


@pytest.mark.slow
def test_nsmc_with_position_loop_flies_the_circle_until_the_unattainable_50_percent_fault(quad):
    result = simulate(quad, CasadiController(nsmc_law(quad, position_loop=PositionLoop()), 1e-3),
                      SimulationConfig(100.0), reference=ch3_circle_reference(),
                      faults=FaultSchedule([LossOfEffectiveness(1, 0.5, 50.0),
                                            LossOfEffectiveness(4, 0.5, 70.0)], 4))
    before = window(result, 20.0, 50.0)
    for channel in ("x", "y", "z"):
        assert np.sqrt(np.mean(result.tracking_error(channel)[before] ** 2)) < 0.01
    assert not result.metadata["completed"]
    assert 50.0 < result.metadata["lost_control_at"] < 55.0


@pytest.mark.slow
@pytest.mark.parametrize("make", [nsmc_law, asmc_law], ids=["nsmc", "asmc"])
def test_with_wide_layer_the_position_loop_flies_the_fault_free_circle(quad, make):
    """The ratio reading's wide-layer option, stable inside the layer on 15 rad/s motors."""
    law = make(quad, WIDE_LAYER, position_loop=PositionLoop(), boundary_layer=RATIO)
    result = simulate(quad, CasadiController(law, 1e-3), SimulationConfig(50.0),
                      reference=ch3_circle_reference())
    assert result.metadata["completed"]
    flying = window(result, 20.0)
    for channel in ("x", "y", "z"):
        assert np.sqrt(np.mean(result.tracking_error(channel)[flying] ** 2)) < 0.01
    assert chattering(result, 20.0) < 1.0
