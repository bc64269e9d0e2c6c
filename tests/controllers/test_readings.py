"""Each reading of the thesis changes the laws as it says, and only where it says.

- ``boundary_layer``: inside the layer the switching path has the gain ``kc3 / Phi``
  (``"ratio"``) or ``kc3`` (``"clip"``), read from the CasADi linearisation of every family of
  laws (Chapters 3 to 6); outside it, the switching level is ``kc3`` or ``kc3 Phi``; the
  closed-form Routh limit of Chapter 3 moves from 18.49 to 11.84 rad/s.
- ``casmc_adaptation``: inside the layer cASMC's switching gain is frozen under
  ``"sigma_delta"`` and grows by ``dt gamma_K |sigma|`` under ``"sigma"``.
- ``psi_adaptation``: the ``Psi_hat`` rate scales by ``1 / psi_gain``.
- ``fuzzy_rate``: at a bound the fuzzy layer reads the rate asked for or the change made.
- ``gain_pairing``: the sliding variable (4-19) weights the error by ``kc1`` or ``kc2``.
- A default reading leaves the generated C of every law unchanged (tested against the stored
  hashes elsewhere: here, the defaults equal the laws built without readings).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from controllers.analysis import boundary_layer_stability
from controllers.ch4_smc import Ch4Gains, afsmc_law, asmc4_law, casmc_law
from controllers.readings import LAW_READINGS, check_readings
from controllers.registry import LAWS, get_law, make_law
from controllers.sliding_mode import SlidingModeBuilder
from controllers.smc import Ch3Gains, boundary_layer_poles
from models.vehicle import coaxial_octorotor_vehicle, qball_x4


@pytest.fixture(scope="module")
def quad():
    return qball_x4()


def _theta(report):
    return report.channel("theta")


@pytest.mark.parametrize(("law", "kc3", "phi"), [
    ("NSMC", 12.0, 0.1), ("ASMC", 12.0, 0.1),       # Chapter 3
    ("ASMC4", 12.0, 0.2), ("cASMC", 12.0, 0.2),     # Chapter 4
    ("ASMC5", 10.0, 0.2),                           # Chapter 5
    ("NSMCA", 10.0, 0.1),                           # Chapter 6
])
def test_the_in_layer_gain_is_kc3_over_phi_or_kc3(law, kc3, phi):
    ratio = _theta(boundary_layer_stability(law, None, 100.0, boundary_layer="ratio"))
    clip = _theta(boundary_layer_stability(law, None, 100.0, boundary_layer="clip"))
    assert ratio.switching_gain == pytest.approx(kc3 / phi, rel=1e-9)
    assert clip.switching_gain == pytest.approx(kc3, rel=1e-9)
    assert np.isnan(clip.min_boundary_layer)  # Phi does not set the gain under clip


def test_the_clip_reading_is_stable_on_the_15_rad_s_motors_of_table_3_1():
    report = boundary_layer_stability("ASMC", None, 15.0, boundary_layer="clip")
    for name in ("phi", "theta"):
        channel = report.channel(name)
        assert channel.stable and channel.min_bandwidth == pytest.approx(11.84, abs=0.01)
    # The drag-free closed form (3-16) with the lag, k = Kc3 instead of Kc3 / Phi.
    poles = boundary_layer_poles(Ch3Gains(), 15.0, boundary_layer="clip")
    assert np.all(poles[3].real < 0) and np.all(poles[4].real < 0)
    assert np.any(boundary_layer_poles(Ch3Gains(), 15.0, boundary_layer="ratio")[4].real > 0)


def test_the_switching_level_outside_the_layer_is_kc3_or_kc3_phi():
    sigma = ca.SX.sym("sigma")
    for reading, level in (("ratio", 1.0), ("clip", 0.2)):
        law = SlidingModeBuilder("probe", {}, boundary_layer=reading)
        fn = ca.Function("f", [sigma], [law.saturation(sigma, 0.2)])
        assert float(fn(2.0)) == pytest.approx(level) and float(fn(-2.0)) == pytest.approx(-level)
        assert float(fn(0.1)) == pytest.approx(0.5 if reading == "ratio" else 0.1)
    with pytest.raises(ValueError, match="boundary_layer: unknown value 'sat'; valid: ratio, clip"):
        SlidingModeBuilder("probe", {}, boundary_layer="sat")


def _step(law, y, r, s, dt=1e-3):
    out = law.step(0.0, y, r.reshape(-1), s, dt)
    return [np.asarray(v, dtype=float).reshape(-1) for v in out]


def test_casmc_adapts_inside_the_layer_on_sigma_and_not_on_sigma_delta(quad):
    gains = Ch4Gains()
    y0 = np.zeros(12)
    y0[2] = 1.0
    r0 = np.zeros((6, 3))
    r0[2, 0] = 1.0
    y = y0.copy()
    y[10] = 0.05  # a pitch rate error of 0.05 rad/s: sigma_theta = 0.05 < Phi = 0.2
    rates = {}
    for signal in ("sigma_delta", "sigma"):
        law = casmc_law(quad, gains, casmc_adaptation=signal)
        s0 = np.asarray(law.initial_state(y0, r0), dtype=float)
        _, s1, diag = _step(law, y, r0, s0)
        k = law.parameters["state_layout"]["K_hat"]
        sigma = diag[law.diagnostics["sigma"]]
        assert abs(sigma[1]) < gains.boundary_layer[1]
        rates[signal] = (s1[k[0]:k[1]] - s0[k[0]:k[1]]) / 1e-3
    np.testing.assert_array_equal(rates["sigma_delta"], 0.0)
    assert rates["sigma"][1] == pytest.approx(gains.switching_gain_rate[1] * 0.05, rel=1e-9)


def _hover_at_one_metre(pitch_rate):
    """Hover state and reference at 1 m, and the state with a ``pitch_rate`` (rad/s) that puts
    the pitch sliding variable far outside the layer."""
    y0, r0 = np.zeros(12), np.zeros((6, 3))
    y0[2] = 1.0
    r0[2, 0] = 1.0
    y = y0.copy()
    y[10] = pitch_rate
    return y0, r0, y


def test_the_printed_psi_gain_scales_the_psi_rate_by_one_over_psi_gain(quad):
    gains = Ch4Gains()
    y0, r0, y = _hover_at_one_metre(1.0)
    rates = {}
    for reading in ("tuned", "printed"):
        law = asmc4_law(quad, gains, psi_adaptation=reading)
        s0 = np.asarray(law.initial_state(y0, r0), dtype=float)
        rates[reading] = _step(law, y, r0, s0)[2][law.diagnostics["Psi_hat_rate"]]
    assert rates["tuned"][1] != 0.0
    np.testing.assert_allclose(rates["printed"], rates["tuned"] / np.asarray(gains.psi_gain),
                               rtol=1e-12)


def test_the_fuzzy_layer_reads_the_projected_or_the_unprojected_psi_rate(quad):
    gains = Ch4Gains()
    y0, r0, y = _hover_at_one_metre(2.0)
    rates = {}
    for reading in ("unprojected", "projected"):
        law = afsmc_law(quad, gains, fuzzy_rate=reading)
        s0 = np.asarray(law.initial_state(y0, r0), dtype=float)
        psi = law.parameters["state_layout"]["Psi_hat"]
        s0[psi[0]:psi[1]] *= gains.psi_bounds[1]  # every Psi_hat at its upper bound
        diag = _step(law, y, r0, s0)[2]
        rates[reading] = diag[law.diagnostics["Phi_rate"]]
        psi_rate = diag[law.diagnostics["Psi_hat_rate"]]
    # The rate pushes up against the bound on pitch: asked for, but not made.
    assert psi_rate[1] > 0.0
    assert rates["unprojected"][1] != rates["projected"][1]


def test_the_gain_pairing_weights_the_error_by_kc1_or_kc2(quad):
    gains = Ch4Gains()
    y0, r0 = np.zeros(12), np.zeros((6, 3))
    y0[2] = 1.0
    r0[2, 0] = 1.0
    y = y0.copy()
    y[7] = 0.01  # pitch error 0.01 rad, no rate error
    sigmas = {}
    for pairing in ("ch3", "printed"):
        law = asmc4_law(quad, gains, gain_pairing=pairing)
        s0 = np.asarray(law.initial_state(y0, r0), dtype=float)
        sigmas[pairing] = _step(law, y, r0, s0)[2][law.diagnostics["sigma"]][1]
    assert sigmas["ch3"] == pytest.approx(gains.kc1[1] * 0.01, rel=1e-9)      # 20 e
    assert sigmas["printed"] == pytest.approx(gains.kc2[1] * 0.01, rel=1e-9)  # 100 e
    np.testing.assert_allclose(np.sort(gains.sliding_poles("printed")[1].real),
                               np.sort(np.roots([1.0, 100.0, 20.0]).real), rtol=1e-12)


def test_default_readings_build_the_laws_built_without_readings(quad):
    octo = coaxial_octorotor_vehicle()
    for name, spec in LAWS.items():
        if not spec.readings:
            continue
        vehicle = octo if name in ("ASMCA", "NSMCA") else quad
        defaults = {key: LAW_READINGS[key].default for key in spec.readings}
        plain, read = spec.build(vehicle), spec.build(vehicle, readings=defaults)
        assert plain.step.serialize() == read.step.serialize(), name
        assert read.parameters["readings"] == defaults, name


def test_a_law_takes_only_its_readings_and_refuses_bad_values(quad):
    # gain_pairing concerns the Chapter 4 laws only; NSMC builds, and records only its own.
    nsmc = make_law("NSMC", quad, readings={"gain_pairing": "printed", "boundary_layer": "clip"})
    assert nsmc.parameters["readings"] == {"boundary_layer": "clip"}
    assert get_law("LQRCA").readings == ()
    with pytest.raises(ValueError, match="gain_pairing: unknown value 'swapped'; valid: ch3, "
                                         "printed"):
        make_law("ASMC4", quad, readings={"gain_pairing": "swapped"})
    with pytest.raises(ValueError, match="unknown reading 'layer'; valid: boundary_layer"):
        check_readings({"layer": "clip"}, LAW_READINGS, ("boundary_layer",))
