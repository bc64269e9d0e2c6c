"""Chapter 5 laws (CSMC5, ASMC5, the active FTC, :mod:`controllers.ch5_smc`), as written and in
closed loop.

One step of each law is checked against an independent numpy transcription of the consistent
forms of (5-5), (5-9), (5-11) to (5-13) and (5-20) (``docs/theory.md``, "Chapter 5"), for
random states, under every reading of the boundary layer (``controllers.readings``). The
closed-loop tests fly the Qball-X4 of the Chapter 5 studies (8 N motors, 15 rad/s) at 1 kHz:
the chosen gains hover it inside the layer on the Table 3.1 motors, and the active FTC told
the true health tracks better after a fault than the same law untold.
"""

import dataclasses
import math

import numpy as np
import pytest

from controllers.base import CasadiController
from controllers.ch5_smc import (
    STATE_LAYOUT,
    Ch5Controller,
    Ch5Gains,
    asmc5_law,
    csmc5_law,
    inside_layer_min_bandwidth,
    nominal_parameters,
)
from controllers.quadrotor_channels import CHANNELS
from controllers.readings import BOUNDARY_LAYER
from controllers.registry import LAWS
from models.fault_information import NoInformation, PerfectInformation
from models.faults import FaultSchedule
from models.references import Reference, pitch_prefilter_steps
from models.trim import hover_trim
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.loss import LossCriteria
from simulation.simulator import simulate
from studies.fdd_data import PLANT

SLICES = STATE_LAYOUT.slices
#: Every reading of the boundary layer, the default among them, each flown by name.
BOUNDARY_LAYERS = tuple(BOUNDARY_LAYER.values)


@pytest.fixture(scope="module")
def vehicle():
    return PLANT.build()


def test_nominal_parameters_are_the_coefficients_of_5_1(vehicle):
    nominal = nominal_parameters(vehicle)
    ixx, iyy, izz = vehicle.body.inertia
    k4, k5, k6 = vehicle.body.rotational_drag
    ld = vehicle.body.arm_length
    assert np.allclose(nominal.psi, [ixx, iyy, izz, vehicle.body.mass])
    assert np.allclose(nominal.gamma1, [iyy - izz, izz - ixx, ixx - iyy, 0.0])
    assert np.allclose(nominal.gamma2, [-k4 * ld, -k5 * ld, -k6,
                                        -vehicle.body.translational_drag[2]])


def test_gains_are_checked_and_the_sliding_motion_is_critically_damped():
    gains = Ch5Gains()
    assert np.allclose(gains.sliding_poles(), -5.0)
    assert np.allclose(gains.switching_gain, [50.0, 50.0, 10.0, 10.0])
    assert np.allclose(gains.in_layer_gain("ratio"), gains.switching_gain)
    assert np.allclose(gains.in_layer_gain(), [10.0, 10.0, 3.0, 2.0])  # clip: kc3
    with pytest.raises(ValueError, match="kc3"):
        Ch5Gains(kc3=(1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="min_health"):
        Ch5Gains(min_health=1.5)
    with pytest.raises(ValueError, match="psi_bounds"):
        Ch5Gains(psi_bounds=(2.0, 3.0))


@pytest.mark.parametrize("reading", ["ratio", "clip"])
def test_inside_the_layer_the_rate_gain_below_the_motor_bandwidth_keeps_every_k_stable(reading):
    limit = inside_layer_min_bandwidth(Ch5Gains(), reading)
    assert np.all(limit < 15.0)  # Table 3.1's motors
    # A huge k: a thin layer under ratio, a huge kc3 under clip.
    huge = inside_layer_min_bandwidth(
        dataclasses.replace(Ch5Gains(), boundary_layer=(1e-4,) * 4) if reading == "ratio"
        else dataclasses.replace(Ch5Gains(), kc3=(1e4,) * 4), reading)
    assert np.all(huge < 10.0) and np.allclose(huge, 10.0, rtol=1e-2)  # tends to kc2
    # Chapter 3's roll/pitch surface (20 on the rate, 100 on the error) at the same k:
    # unstable with 15 rad/s motors.
    ch3 = inside_layer_min_bandwidth(dataclasses.replace(Ch5Gains(), kc2=(20.0,) * 4,
                                                         kc1=(100.0,) * 4), "ratio")
    assert np.all(ch3[:2] > 15.0)


def test_the_laws_are_registered_as_motor_output():
    assert LAWS["ASMC5"].output == "motor" and LAWS["CSMC5"].output == "motor"


def _switching_saturation(sigma, phi_l, boundary_layer):
    """What kc3 multiplies in (5-9) under each reading of the boundary layer: the unit
    saturation ``sat(sigma / Phi)`` ("ratio") or ``clip(sigma, -Phi, Phi)`` ("clip")."""
    if boundary_layer == "ratio":
        return np.clip(sigma / phi_l, -1, 1)
    if boundary_layer == "clip":
        return np.clip(sigma, -phi_l, phi_l)
    raise ValueError(f"no transcription of the boundary layer reading {boundary_layer!r}")


def _numpy_step(vehicle, gains, y, r, s, dt, adaptive, boundary_layer):
    """Independent transcription of the law (module docstring of controllers.ch5_smc), under
    the reading ``boundary_layer`` of (5-9)."""
    nominal = nominal_parameters(vehicle)
    ref = r.reshape(6, 3)
    rows = [3, 4, 5, 2]  # phi, theta, psi, z in models.references.CHANNELS
    value, rate, accel = ref[rows, 0], ref[rows, 1], ref[rows, 2]
    phi, theta = y[6], y[7]
    # Euler-angle rates from the body rates, (2-3).
    t_mat = np.array([[1, math.sin(phi) * math.tan(theta), math.cos(phi) * math.tan(theta)],
                      [0, math.cos(phi), -math.sin(phi)],
                      [0, math.sin(phi) / math.cos(theta), math.cos(phi) / math.cos(theta)]])
    ed = t_mat @ y[9:12]
    q = np.array([y[6], y[7], y[8], y[2]])
    qd = np.array([*ed, y[5]])
    e, e_dot = q - value, qd - rate
    kc1, kc2, kc3 = (np.asarray(getattr(gains, k)) for k in ("kc1", "kc2", "kc3"))
    phi_l = np.asarray(gains.boundary_layer)
    integral, offset = s[SLICES["integral"]], s[SLICES["offset"]]
    g1h, g2h, psi = s[SLICES["Gamma1_hat"]], s[SLICES["Gamma2_hat"]], s[SLICES["Psi_hat"]]
    health = s[SLICES["health"]]
    sigma = e_dot + kc2 * e + kc1 * integral - offset
    sat = _switching_saturation(sigma, phi_l, boundary_layer)
    w = accel - kc2 * e_dot - kc1 * e - kc3 * sat
    rho = w + np.array([0, 0, 0, vehicle.body.gravity])
    g1 = np.array([ed[1] * ed[2], ed[0] * ed[2], ed[0] * ed[1], 1.0])
    per = psi * rho - g1h * g1 - g2h * qd
    tilt = max(math.cos(phi) * math.cos(theta), gains.min_tilt_cosine)
    nu = np.array([per[3] / tilt, per[0], per[1], per[2]])
    e_mat = vehicle.effectiveness
    u = np.linalg.solve(e_mat, nu) / np.clip(health, gains.min_health, 1.0)
    delta = sigma - np.clip(sigma, -phi_l, phi_l)  # (5-13), the same under both readings
    nxt = s.copy()
    nxt[SLICES["integral"]] = integral + dt * e
    if adaptive:
        nxt[SLICES["Gamma1_hat"]] = np.clip(g1h + dt * g1 * delta, -np.asarray(gains.gamma1_bound),
                                            gains.gamma1_bound)
        nxt[SLICES["Gamma2_hat"]] = np.clip(g2h + dt * qd * delta, -np.asarray(gains.gamma2_bound),
                                            gains.gamma2_bound)
        lo, hi = gains.psi_bounds
        nxt[SLICES["Psi_hat"]] = np.clip(psi - dt * np.asarray(gains.psi_gain) * rho * delta,
                                         lo * nominal.psi, hi * nominal.psi)
    return u, nxt, sigma


@pytest.mark.parametrize("boundary_layer", BOUNDARY_LAYERS)
@pytest.mark.parametrize("adaptive", [True, False])
def test_one_step_equals_the_equations_for_random_states(vehicle, adaptive, boundary_layer):
    gains = Ch5Gains()
    law = (asmc5_law if adaptive else csmc5_law)(vehicle, gains, boundary_layer=boundary_layer)
    rng = np.random.default_rng(3)
    nominal = nominal_parameters(vehicle)
    for _ in range(5):
        y = rng.normal(0.0, 0.2, 12)
        r = rng.normal(0.0, 0.2, 18)
        s = np.concatenate([rng.normal(0, 0.3, 8), nominal.gamma1 + rng.normal(0, 0.01, 4),
                            nominal.gamma2 + rng.normal(0, 0.01, 4),
                            nominal.psi * rng.uniform(0.8, 1.5, 4), rng.uniform(0.1, 1.0, 4)])
        u, s_next, diag = (np.asarray(v, dtype=float).reshape(-1)
                           for v in law.step(0.0, y, r, s, 1e-3))
        u_ref, s_ref, sigma_ref = _numpy_step(vehicle, gains, y, r, s, 1e-3, adaptive,
                                              boundary_layer)
        assert np.allclose(u, u_ref, rtol=1e-10, atol=1e-12)
        assert np.allclose(s_next, s_ref, rtol=1e-10, atol=1e-12)
        assert np.allclose(diag[law.diagnostics["sigma"]], sigma_ref)


def test_the_law_holds_the_hover_trim_and_starts_on_the_surface(vehicle):
    law = asmc5_law(vehicle)
    trim = hover_trim(vehicle)
    r0 = np.zeros((6, 3))
    s0 = law.initial_state(trim.state[:12], r0)
    u, s1, diag = (np.asarray(v).reshape(-1)
                   for v in law.step(0.0, trim.state[:12], r0.reshape(-1), s0, 1e-3))
    assert np.allclose(u, trim.command, atol=1e-12)
    assert np.allclose(s1, s0) and np.allclose(diag[law.diagnostics["sigma"]], 0.0)
    assert list(CHANNELS) == ["phi", "theta", "psi", "z"]


def test_a_non_finite_input_gives_a_flagged_nan_command_and_keeps_the_state(vehicle):
    law = asmc5_law(vehicle)
    trim = hover_trim(vehicle)
    s0 = law.initial_state(trim.state[:12], np.zeros((6, 3)))
    y = trim.state[:12].copy()
    y[7] = np.nan
    u, s1, diag = (np.asarray(v).reshape(-1) for v in law.step(0.0, y, np.zeros(18), s0, 1e-3))
    assert np.all(np.isnan(u)) and np.array_equal(s1, s0)
    assert diag[law.diagnostics["valid"]][0] == 0.0


def test_the_told_health_divides_the_command_5_20(vehicle):
    controller = Ch5Controller(asmc5_law(vehicle), 1e-3)
    untold = CasadiController(asmc5_law(vehicle), 1e-3)
    y = hover_trim(vehicle).state[:12] + np.r_[np.zeros(7), 0.01, np.zeros(4)]
    r = np.zeros((6, 3))
    for c in (controller, untold):
        c.reset(0.0, y, r)
    controller.set_health(np.array([0.5, 1.0, 0.1, 1.0]))
    told, diag = controller.step(0.0, y, r)
    plain, _ = untold.step(0.0, y, r)
    # Clipped at min_health = 0.2 before the inversion.
    assert np.allclose(told, plain / np.array([0.5, 1.0, 0.2, 1.0]))
    assert np.allclose(diag["health_used"], [0.5, 1.0, 0.2, 1.0])
    controller.set_health(np.array([np.nan, 1.0, 1.0, 1.0]))  # not believed
    assert np.allclose(controller.health, [0.5, 1.0, 0.1, 1.0])
    controller.set_health(np.ones(3))
    assert np.allclose(controller.health, [0.5, 1.0, 0.1, 1.0])


def _fly(vehicle, controller, information, faults, duration=6.0):
    return simulate(vehicle, FlightControlSystem(controller),
                    SimulationConfig(duration=duration),
                    reference=Reference(theta=pitch_prefilter_steps(offset=-4.0)),
                    faults=FaultSchedule.from_text(faults, 4), information=information,
                    loss=LossCriteria(ground=-1.0))


def test_the_active_ftc_told_the_truth_tracks_better_than_untold(vehicle):
    fault = ("loe:motor=1,loss=0.3,start=2",)
    told = _fly(vehicle, Ch5Controller(asmc5_law(vehicle), 1e-3), PerfectInformation(), fault)
    untold = _fly(vehicle, Ch5Controller(asmc5_law(vehicle), 1e-3), NoInformation(), fault)
    after = told.t >= 2.0
    err = {name: np.sqrt(np.mean(r.tracking_error("theta")[after] ** 2))
           for name, r in (("told", told), ("untold", untold))}
    assert told.metadata["completed"] and untold.metadata["completed"]
    assert err["told"] < 0.5 * err["untold"]
    assert np.allclose(told.signals["health_used"][-1], [0.7, 1.0, 1.0, 1.0])
    # Steady state: the faulty motor's command is the hover share over its health.
    assert told.command[-1, 0] == pytest.approx(told.command[-1, 1] / 0.7, rel=0.02)


def test_the_conventional_law_adapts_nothing_and_the_adaptive_one_only_outside_the_layer(
        vehicle):
    # 11 rad/s^2 on pitch: beyond the switching level, kc3 Phi = 2 (the default clip reading)
    # or kc3 = 10 (ratio)
    fault = ("loe:motor=1,loss=0.5,start=2",)
    conventional = _fly(vehicle, CasadiController(csmc5_law(vehicle), 1e-3), NoInformation(),
                        fault, duration=4.0)
    adaptive = _fly(vehicle, CasadiController(asmc5_law(vehicle), 1e-3), NoInformation(),
                    fault, duration=4.0)
    psi0 = nominal_parameters(vehicle).psi
    assert np.allclose(conventional.signals["Psi_hat"], psi0)
    before = adaptive.t < 2.0
    assert np.allclose(adaptive.signals["Psi_hat"][before], psi0)  # inside the layer
    assert adaptive.signals["Psi_hat"][-1, 1] > 1.05 * psi0[1]   # pitch adapted after it
