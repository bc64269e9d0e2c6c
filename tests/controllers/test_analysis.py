"""The boundary-layer stability analysis against closed forms and against the simulator.

Inside the boundary layer the roll/pitch loop with a first-order motor lag of bandwidth w is
``s^4 + w s^3 + w (K1 + k) s^2 + w (K2 + k K1) s + w k K2`` with ``k = Kc3 / Phi`` under the
``ratio`` reading of the boundary layer, which these tests fly. It is
stable iff ``w > (K2 + k K1)^2 / (K1 (K2 + k K1 + k^2))``, and at a fixed ``w < K1`` iff ``k``
is below the positive root of ``(w K1 - K1^2) k^2 + (w K1^2 - 2 K1 K2) k + w K1 K2 - K2^2``.
The formulas are typed here as an independent reference. ``controllers.analysis`` derives
the loop from the CasADi functions.

Tolerances:

- Continuous time on a drag-free plant (the design model plus the lag): the law's state rate
  ``(s_next - s) / dt`` is exact for its forward-Euler updates, so nothing is discretised. What
  is left is root-finding and round-off, hence a relative 1e-6.
- The plant's assumed rotational drag (``K5 L_d / I_yy = 0.08 1/s``) adds ``d s (1 + s / w)``
  to the loop. It is checked against the same closed form with that term.
- The discrete analysis (law step and RK4 plant step at the control period) moves the limits
  by about one control period of delay: +8.6 % on the bandwidth at 1 kHz, first order in dt.
- Describing function against simulation: the describing function keeps the first harmonic
  only. The loop filters the saturation's output by at least 1/s, so sigma is nearly
  sinusoidal. Frequency is checked to 2 %, the sigma amplitude to 5 % and the attitude
  amplitude to 8 % (measured: 0.3 %, 1.5 %, 2 % for Chapter 3).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from allocation import AllocationProblem, make_allocator
from controllers.analysis import (
    BOUNDARY_LAYER_LAWS,
    BoundaryLayerLaw,
    analysis_vehicle,
    boundary_layer_law,
    boundary_layer_stability,
    saturation_describing_function,
)
from controllers.base import CasadiController
from controllers.registry import LAWS, make_law
from controllers.smc import Ch3Gains, boundary_layer_poles, nsmc_law
from controllers.smc_allocation import nsmca_law
from models.trim import hover_trim
from models.vehicle import qball_x4
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.loss import LossCriteria
from simulation.simulator import simulate
from studies.timelines import ch3_pitch_reference, ch6_reference

#: Rate gain, position gain of the roll/pitch sliding surfaces (Ch3: Kc1, Kc2; Ch6: k2, k1).
K1, K2 = 20.0, 100.0
K_CH3, K_CH6 = 12.0 / 0.1, 10.0 / 0.1  # Kc3 / Phi of Section 3.4.1, kc / Phi of 6.4.1
CONTINUOUS = 1e-6  # relative tolerance of the continuous-time figures (module docstring)


def critical_bandwidth(k1: float, k2: float, k: float) -> float:
    """The closed form: stable iff w > (K2 + k K1)^2 / (K1 (K2 + k K1 + k^2))."""
    return (k2 + k * k1) ** 2 / (k1 * (k2 + k * k1 + k * k))


def critical_gain(w: float, k1: float, k2: float) -> float:
    """The positive root in k of the Routh condition at bandwidth w (w < K1)."""
    a, b, c = w * k1 - k1 ** 2, w * k1 ** 2 - 2 * k1 * k2, w * k1 * k2 - k2 ** 2
    return max(np.roots([a, b, c]).real)


def routh_with_drag(w: float, k1: float, k2: float, k: float, d: float) -> float:
    """a3 a2 a1 - a1^2 - a3^2 a0 of the loop with rate damping d: > 0 iff stable."""
    a3, a2, a1, a0 = w + d, w * (k1 + k + d), w * (k2 + k * k1), w * k * k2
    return a3 * a2 * a1 - a1 ** 2 - a3 ** 2 * a0


def fundamental(x: np.ndarray, dt: float = 1e-3) -> tuple[float, float]:
    """Frequency (rad/s) and amplitude of the largest spectral line (Hann window, padded)."""
    x = x - x.mean()
    window = np.hanning(x.size)
    spectrum = np.fft.rfft(x * window, 16 * x.size)
    peak = int(np.argmax(np.abs(spectrum)))
    frequency = 2 * np.pi * np.fft.rfftfreq(16 * x.size, dt)[peak]
    return float(frequency), float(2 * np.abs(spectrum[peak]) / window.sum())


@pytest.fixture(scope="module")
def ideal_quad():
    return analysis_vehicle("qball_x4", drag=False)


@pytest.fixture(scope="module")
def ideal_octorotor():
    return analysis_vehicle("octorotor", drag=False)


#: These closed forms are those of the ``ratio`` reading of the boundary layer, ``k = Kc3 / Phi``
#: (the ``clip`` reading's ``k = Kc3`` is checked in tests/controllers/test_readings.py).
RATIO = "ratio"


def ratio_stability(*args, **kwargs):
    """:func:`boundary_layer_stability` under the ``ratio`` reading."""
    return boundary_layer_stability(*args, boundary_layer=RATIO, **kwargs)


@pytest.fixture(scope="module")
def quad():
    return qball_x4()


@pytest.fixture(scope="module")
def nsmc_discrete(quad):
    """NSMC on the study plant (with drag), sampled at 1 kHz: the simulator's loop."""
    return ratio_stability("nsmc", quad, 15.0, time_domain="discrete")


# --------------------------------------------------------------------------------------------
# the closed forms
# --------------------------------------------------------------------------------------------


def test_the_closed_forms_give_the_corrected_figures():
    assert round(critical_bandwidth(K1, K2, K_CH3), 2) == 18.49  # not the 18.2 of Ch6
    assert round(critical_bandwidth(K1, K2, K_CH6), 2) == 18.22
    assert critical_gain(15.0, K1, K2) == pytest.approx(10.0 + math.sqrt(300.0))
    assert round(critical_gain(15.0, K1, K2), 2) == 27.32
    assert round(10.0 / critical_gain(15.0, K1, K2), 3) == 0.366  # Ch6 Phi, not 0.38
    assert round(12.0 / critical_gain(15.0, K1, K2), 3) == 0.439  # Ch3 Phi


@pytest.mark.parametrize("law", ["nsmc", "asmc", "nsmcv", "asmcv"])
def test_ch3_roll_pitch_need_18_49_rad_s_and_k_below_27_32_at_15_rad_s(ideal_quad, law):
    report = ratio_stability(law, ideal_quad, 15.0)
    assert [c.channel for c in report.channels] == ["z", "phi", "theta", "psi"]  # x, y: no path
    for name in ("phi", "theta"):
        c = report.channel(name)
        assert c.switching_gain == pytest.approx(K_CH3, rel=1e-12)
        assert c.min_bandwidth == pytest.approx(critical_bandwidth(K1, K2, K_CH3), rel=CONTINUOUS)
        assert round(c.min_bandwidth, 2) == 18.49
        assert not c.stable
        assert c.gain_range[0] == 0.0
        assert c.max_switching_gain == pytest.approx(10.0 + math.sqrt(300.0), rel=CONTINUOUS)
        assert c.min_boundary_layer == pytest.approx(12.0 / (10.0 + math.sqrt(300.0)),
                                                     rel=CONTINUOUS)


@pytest.mark.parametrize("law", ["nsmca", "asmca"])
def test_ch6_roll_pitch_need_18_22_rad_s_and_phi_0_366_at_15_rad_s(ideal_octorotor, law):
    at_15 = ratio_stability(law, ideal_octorotor, 15.0)
    at_100 = ratio_stability(law, ideal_octorotor, 100.0)
    for name in ("phi", "theta"):
        c = at_15.channel(name)
        assert c.switching_gain == pytest.approx(K_CH6, rel=1e-12)
        assert c.min_bandwidth == pytest.approx(critical_bandwidth(K1, K2, K_CH6), rel=CONTINUOUS)
        assert round(c.min_bandwidth, 2) == 18.22
        assert not c.stable
        assert c.min_boundary_layer == pytest.approx(10.0 / critical_gain(15.0, K1, K2),
                                                     rel=CONTINUOUS)
        assert round(c.min_boundary_layer, 3) == 0.366
        # The studies' 100 rad/s motors: stable for every k (w > K1 makes the Routh term > 0).
        fast = at_100.channel(name)
        assert fast.stable and fast.limit_cycle is None
        assert fast.gain_range == (0.0, math.inf) and fast.min_boundary_layer == 0.0


@pytest.mark.parametrize(("law", "vehicle", "k1", "k2", "k"), [
    ("nsmc", "qball_x4", 10.0, 25.0, 100.0),  # Kc1, Kc2 = 10, 25, Kc3 / Phi = 10 / 0.1
    ("nsmca", "octorotor", 10.0, 25.0, 50.0),  # k2, k1 = 10, 25, kc / Phi = 5 / 0.1
])
def test_height_and_yaw_follow_the_same_closed_form_and_are_stable_at_15_rad_s(law, vehicle,
                                                                              k1, k2, k):
    report = ratio_stability(law, analysis_vehicle(vehicle, drag=False), 15.0)
    for name in ("z", "psi"):
        c = report.channel(name)
        assert c.switching_gain == pytest.approx(k, rel=1e-12)
        assert c.min_bandwidth == pytest.approx(critical_bandwidth(k1, k2, k), rel=CONTINUOUS)
        assert c.stable and c.max_switching_gain == math.inf and c.limit_cycle is None


def test_each_channel_has_the_four_poles_of_its_closed_form_polynomial(ideal_quad):
    report = ratio_stability("asmc", ideal_quad, 15.0)
    # controllers.smc, rows x..psi
    hand_typed = boundary_layer_poles(Ch3Gains(), 15.0, boundary_layer=RATIO)
    w = 15.0
    for row, (name, (k1, k2, k)) in enumerate({"phi": (K1, K2, K_CH3), "theta": (K1, K2, K_CH3),
                                               "psi": (10.0, 25.0, 100.0)}.items(), start=3):
        poles = np.sort_complex(np.array(report.channel(name).poles))
        expected = np.sort_complex(np.roots([1, w, w * (k1 + k), w * (k2 + k * k1),
                                             w * k * k2]))
        np.testing.assert_allclose(poles, expected, rtol=1e-9)
        np.testing.assert_allclose(poles, np.sort_complex(hand_typed[row]), rtol=1e-9)
    # 1.5 +- 42 j of the docstring of controllers.smc_allocation for Ch6 pitch
    ch6 = ratio_stability("nsmca", analysis_vehicle("octorotor", drag=False), 15.0)
    unstable = max(ch6.channel("theta").poles, key=lambda p: (p.real, p.imag))
    assert unstable.real == pytest.approx(1.5, abs=0.05)
    assert unstable.imag == pytest.approx(42.0, abs=0.5)


def test_the_crossing_at_the_largest_stable_gain_is_the_routh_crossing(ideal_quad):
    c = ratio_stability("nsmc", ideal_quad, 15.0).channel("theta")
    k_c = 10.0 + math.sqrt(300.0)
    # Nyquist (|L| at the phase crossover) agrees with the eigenvalue scan ...
    assert c.switching_gain / c.crossover_gain == pytest.approx(k_c, rel=1e-8)
    # ... and w_c is the imaginary-axis crossing of the Routh limit, sqrt(K2 + k_c K1).
    assert c.crossover_frequency == pytest.approx(math.sqrt(K2 + k_c * K1), rel=1e-8)
    at_limit = ratio_stability("nsmc", ideal_quad, 15.0,
                                        layer_scale=c.switching_gain / k_c).channel("theta")
    assert max(p.real for p in at_limit.poles) == pytest.approx(0.0, abs=1e-6)


def test_describing_function_of_the_saturation():
    n = saturation_describing_function
    assert n(0.5) == n(1.0) == 1.0
    assert n(2.0) == pytest.approx((2 / math.pi) * (math.pi / 6 + 0.5 * math.sqrt(0.75)))
    big = np.geomspace(1.01, 1e3, 50)
    values = np.array([n(a) for a in big])
    assert np.all(np.diff(values) < 0)
    assert n(1e3) == pytest.approx(4 / (math.pi * 1e3), rel=1e-6)
    with pytest.raises(ValueError, match="ratio"):
        n(0.0)


def test_predicted_limit_cycle_solves_the_harmonic_balance(ideal_quad):
    c = ratio_stability("nsmc", ideal_quad, 15.0).channel("theta")
    cycle = c.limit_cycle
    assert cycle is not None
    assert cycle.frequency == c.crossover_frequency
    assert saturation_describing_function(cycle.sigma_amplitude / 0.1) * c.crossover_gain == \
        pytest.approx(1.0, rel=1e-9)
    # Large-amplitude form of the docs, 4 Kc3 / (pi k_c) = 0.56; the exact N gives 0.556.
    assert round(4 * 12.0 / (math.pi * (10 + math.sqrt(300.0))), 2) == 0.56
    assert cycle.sigma_amplitude == pytest.approx(0.556, abs=5e-4)
    # theta / sigma = s / (s^2 + Kc1 s + Kc2) of sigma = e + e' + z at w_c.
    s = 1j * cycle.frequency
    ratio = abs(s / (s * s + K1 * s + K2))
    assert cycle.value_amplitude == pytest.approx(cycle.sigma_amplitude * ratio, rel=1e-9)


# --------------------------------------------------------------------------------------------
# the study plant: drag and sampling
# --------------------------------------------------------------------------------------------


def test_the_plants_rotational_drag_lowers_the_limit_as_its_closed_form_says(quad):
    body = quad.body
    d = body.rotational_drag[1] * body.arm_length / body.inertia[1]  # (2-9): 0.08 1/s
    c = ratio_stability("nsmc", quad, 15.0).channel("theta")
    w_star = brentq(lambda w: routh_with_drag(w, K1, K2, K_CH3, d), 5.0, 50.0, xtol=1e-12)
    k_star = brentq(lambda k: routh_with_drag(15.0, K1, K2, k, d), 1.0, 100.0, xtol=1e-12)
    assert c.min_bandwidth == pytest.approx(w_star, rel=CONTINUOUS)
    assert c.max_switching_gain == pytest.approx(k_star, rel=CONTINUOUS)
    assert round(c.min_bandwidth, 2) == 18.40 and round(c.max_switching_gain, 2) == 28.14


def test_sampling_at_1_khz_raises_the_limit_by_about_one_period_of_delay(ideal_quad):
    closed_form = critical_bandwidth(K1, K2, K_CH3)
    limits = {dt: ratio_stability("nsmc", ideal_quad, 15.0, time_domain="discrete",
                                           control_period=dt).channel("theta")
              for dt in (1e-4, 1e-3)}
    assert round(limits[1e-3].min_bandwidth, 2) == 20.08  # +8.6 % on 18.49
    assert round(limits[1e-3].max_switching_gain, 2) == 24.12  # -11.7 % on 27.32
    # First order in dt: a tenth of the period, a tenth of the shift.
    shift = {dt: c.min_bandwidth / closed_form - 1.0 for dt, c in limits.items()}
    assert 0.0 < shift[1e-4] < 0.012 < 0.08 < shift[1e-3] < 0.09
    assert shift[1e-3] / shift[1e-4] == pytest.approx(10.0, rel=0.1)


def test_virtual_output_laws_close_through_the_allocation_like_their_motor_forms(ideal_quad):
    motor = ratio_stability("asmc", ideal_quad, 15.0)
    virtual = ratio_stability("asmcv", ideal_quad, 15.0)
    for a, b in zip(motor.channels, virtual.channels, strict=True):
        assert a.min_bandwidth == pytest.approx(b.min_bandwidth, rel=1e-9)
        np.testing.assert_allclose(a.poles, b.poles, rtol=1e-9)


# --------------------------------------------------------------------------------------------
# against the simulator
# --------------------------------------------------------------------------------------------


def test_nsmc_limit_cycle_in_the_pitch_case_is_the_describing_function_prediction(
        quad, nsmc_discrete):
    # The thesis' pitch case on 15 rad/s motors, flown as in tests/controllers/test_smc.py.
    law = nsmc_law(quad, boundary_layer=RATIO)
    result = simulate(quad, CasadiController(law, 1e-3), SimulationConfig(14.0),
                      reference=ch3_pitch_reference(), loss=LossCriteria(ground=-1.0))
    assert result.metadata["completed"]
    settled = result.t >= 11.0  # the 10 s step has settled; the cycle has grown to its size
    frequency, sigma = fundamental(result.signals["sigma"][settled, 4])
    _, theta = fundamental(result.state[settled, 7])
    predicted = nsmc_discrete.channel("theta").limit_cycle
    assert frequency == pytest.approx(predicted.frequency, rel=0.02)  # 24.5 against 24.6
    assert sigma == pytest.approx(predicted.sigma_amplitude, rel=0.05)  # 0.62 against 0.61
    assert theta == pytest.approx(predicted.value_amplitude, rel=0.08)  # 1.26 against 1.24 deg
    # The continuous-time prediction (25.7 rad/s, 0.54) is further off: the sampling matters.
    continuous = ratio_stability("nsmc", quad, 15.0).channel("theta").limit_cycle
    assert abs(continuous.frequency - frequency) > 2 * abs(predicted.frequency - frequency)
    assert abs(continuous.sigma_amplitude - sigma) > 2 * abs(predicted.sigma_amplitude - sigma)


def test_nsmca_limit_cycle_on_15_rad_s_motors_is_the_describing_function_prediction():
    octorotor = analysis_vehicle("octorotor")
    predicted = ratio_stability("nsmca", octorotor, 15.0,
                                         time_domain="discrete").channel("theta").limit_cycle
    allocator = make_allocator("wls", AllocationProblem(octorotor.effectiveness, 0.0, 1.0))
    law = nsmca_law(octorotor, boundary_layer=RATIO)
    # The allocator as generated C (fused): the limit cycle is the subject, not the engine.
    result = simulate(octorotor, FlightControlSystem(CasadiController(law, 1e-3), allocator),
                      SimulationConfig(14.0), reference=ch6_reference(), engine="fused")
    assert result.metadata["completed"] and result.metadata["engine"] == "fused"
    settled = result.t >= 11.0
    frequency, sigma = fundamental(result.signals["sigma"][settled, 2])
    _, theta = fundamental(result.state[settled, 7])
    assert frequency == pytest.approx(predicted.frequency, rel=0.02)  # 24.6 against 24.8
    assert sigma == pytest.approx(predicted.sigma_amplitude, rel=0.05)  # 0.508 against 0.501
    assert theta == pytest.approx(predicted.value_amplitude, rel=0.08)  # 1.02 against 1.00 deg


@pytest.mark.parametrize("factor", [0.9, 1.1])
def test_growth_rate_near_the_limit_is_the_predicted_pole(quad, nsmc_discrete, factor):
    base = nsmc_discrete.channel("theta")
    scale = base.switching_gain / (factor * base.max_switching_gain)  # k = factor k_max
    pole = max(ratio_stability("nsmc", quad, 15.0, time_domain="discrete",
                                        layer_scale=scale).channel("theta").poles,
               key=lambda p: p.real)
    assert (pole.real > 0) == (factor > 1)
    start = hover_trim(quad).state.copy()
    start[7] = math.radians(0.5)
    law = nsmc_law(quad, Ch3Gains(boundary_layer=0.1 * scale), boundary_layer=RATIO)
    result = simulate(quad, CasadiController(law, 1e-3), SimulationConfig(5.0),
                      initial_state=start, loss=LossCriteria(ground=-1.0))
    sigma = np.abs(result.signals["sigma"][:, 4])
    assert sigma.max() < 0.1 * scale  # inside the layer all along: the linear loop
    # Envelope: the peak of |sigma| per half second (two periods), fitted in log.
    starts = np.arange(1.0, 4.5, 0.5)
    peaks = [sigma[(result.t >= a) & (result.t < a + 0.5)].max() for a in starts]
    rate = np.polyfit(starts + 0.25, np.log(peaks), 1)[0]
    assert rate == pytest.approx(pole.real, abs=0.01)  # about +-0.16 1/s


# --------------------------------------------------------------------------------------------
# names and bad input
# --------------------------------------------------------------------------------------------


def test_every_registry_law_with_a_boundary_layer_is_analysable():
    vehicle = qball_x4()
    for name in LAWS:
        law = make_law(name, vehicle)
        has_layer = any(key in law.diagnostics for key in ("Phi", "boundary_layer"))
        assert has_layer == (name.lower() in BOUNDARY_LAYER_LAWS), name
    assert boundary_layer_law("ASMCA") is boundary_layer_law("asmca")
    with pytest.raises(ValueError, match=r"not a law of controllers\.registry"):
        BoundaryLayerLaw("FSMC", lambda v, s, reading, halved: None, ("z",), (2,), "qball_x4")


@pytest.mark.parametrize(("name", "bandwidth", "message"), [
    ("fsmc", 15.0, "unknown controller 'fsmc'; the controllers with a boundary layer are "
                   "afsmc, afsmc-dob, asmc, asmc4, asmc4-dob, asmc5, asmca, asmcv, casmc, csmc5, "
                   "nsmc, nsmca, nsmcv"),
    ("lqrca", 15.0, "controller 'lqrca' has no boundary layer"),
    ("asmc", 0.0, "bandwidth 0 must be positive"),
    ("asmc", -15.0, "must be positive"),
    ("asmc", math.nan, "not finite"),
    ("asmc", math.inf, "not finite"),
])
def test_bad_law_or_bandwidth_is_a_value_error(name, bandwidth, message):
    with pytest.raises(ValueError, match=message):
        ratio_stability(name, None, bandwidth)


@pytest.mark.parametrize("bandwidth", [1e-9, 1e7, 1e9, 1e300])
def test_a_bandwidth_outside_the_answered_range_is_refused_naming_the_range(bandwidth):
    with pytest.raises(ValueError, match=r"outside the 0\.001 to 1e\+06 rad/s the analysis"):
        boundary_layer_stability("asmca", None, bandwidth, time_domain="discrete")


@pytest.mark.parametrize("vehicle", ["qball_x4", "octorotor"])
def test_the_plant_scaled_from_a_1_rad_s_lag_is_the_plant_linearised_at_each_bandwidth(vehicle):
    """The searches over the bandwidth scale the lag rows of one linearisation (2-11); the
    numbers are those of linearising the model with motors of that bandwidth, bit for bit."""
    from controllers.analysis import _plant, _plant_at, _with_bandwidth

    plant = analysis_vehicle(vehicle)
    trim = hover_trim(plant)
    unit = _plant(_with_bandwidth(plant, 1.0), trim, "continuous", 1e-3)
    rng = np.random.default_rng(7)
    for bandwidth in (15.0, 100.0, *np.exp(rng.uniform(np.log(0.1), np.log(2000.0), 6))):
        scaled = _plant_at(plant, trim, float(bandwidth), "continuous", 1e-3, unit)
        fresh = _plant(_with_bandwidth(plant, float(bandwidth)), trim, "continuous", 1e-3)
        assert all(np.array_equal(s, f) for s, f in zip(scaled, fresh, strict=True))
