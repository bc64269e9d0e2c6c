"""Chapter 6 virtual controllers ASMCA and NSMCA (:mod:`controllers.smc_allocation`, (6-24) to
(6-35)): one step against an independent transcription, the projected adaptation, the reset
and the gains; and in the closed loop, against each other and LQRCA.

The one-step checks run under every reading of the boundary layer
(``controllers.readings.BOUNDARY_LAYER``). The closed-loop tests fly the coaxial octorotor with
motors of 100 rad/s bandwidth: the Chapter 6 design model (6-3), (6-4) has no actuator
dynamics, and with the 15 rad/s lag of Table 3.1 the printed gains read as a ratio
(kc/Phi = 100 1/s in roll and pitch) make the loop inside the boundary layer unstable (a slow
test below records this).

The comparisons of the designs, and where ASMCA adapts, are those of the ``ratio`` reading
(``kc sat(sigma / Phi)``: a switching level of kc = 10 rad/s^2 on pitch, in-layer gain
kc / Phi = 100 1/s) and fly it by name. Under the ``clip`` reading the same gains give a
switching level of kc Phi = 1 rad/s^2 and an in-layer gain of 10 1/s: sigma leaves the layer
after the motor 1 failure (ASMCA adapts), and in case 2 NSMCA tracks pitch worse than LQRCA.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from allocation import AllocationProblem, make_allocator
from controllers.base import CasadiController
from controllers.lqr import lqrca_law
from controllers.readings import BOUNDARY_LAYER
from controllers.smc_allocation import STATE_SLICES, Ch6Gains, asmca_law, nsmca_law
from models.fault_information import PartialInformation
from models.faults import Failure, FaultSchedule, LossOfEffectiveness
from models.parameters import ActuatorParams
from models.vehicle import Vehicle, coaxial_octorotor_vehicle
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.results import SimulationResult
from simulation.simulator import simulate
from studies.metrics import rmse, virtual_error_rms
from studies.timelines import ch6_reference

FAULT_TIME = 14.0
#: Every reading of the boundary layer, the default among them, each flown by name.
BOUNDARY_LAYERS = tuple(BOUNDARY_LAYER.values)
SHORT_RUN = 20.0


@pytest.fixture(scope="module")
def octorotor() -> Vehicle:
    return coaxial_octorotor_vehicle()


@pytest.fixture(scope="module")
def fast_octorotor() -> Vehicle:
    return coaxial_octorotor_vehicle(actuators=ActuatorParams(bandwidth=100.0))


# --------------------------------------------------------------------------------------------
# an independent transcription of (6-24), (6-33) to (6-35)
# --------------------------------------------------------------------------------------------


def _euler_rates(phi: float, theta: float, body_rates: np.ndarray) -> np.ndarray:
    """(2-3)."""
    sf, cf, tt, ct = math.sin(phi), math.cos(phi), math.tan(theta), math.cos(theta)
    T = np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])
    return T @ body_rates


def _switching_saturation(sigma: np.ndarray, Phi: np.ndarray, boundary_layer: str):
    """What kc multiplies in (6-30), (6-33), (6-35) under each reading of the boundary layer:
    the unit saturation ``sat(sigma / Phi)`` ("ratio") or ``clip(sigma, -Phi, Phi)`` ("clip")."""
    if boundary_layer == "ratio":
        return np.clip(sigma / Phi, -1.0, 1.0)
    if boundary_layer == "clip":
        return np.clip(sigma, -Phi, Phi)
    raise ValueError(f"no transcription of the boundary layer reading {boundary_layer!r}")


def _transcribed_step(vehicle: Vehicle, gains: Ch6Gains, y: np.ndarray, r: np.ndarray,
                      s: np.ndarray, dt: float, adaptive: bool, boundary_layer: str):
    m, ixx, iyy, izz = vehicle.nominal_uncertain
    g = vehicle.body.gravity
    phi, theta, psi = y[6:9]
    phi_d, theta_d, psi_d = _euler_rates(phi, theta, y[9:12])
    x_odd = np.array([y[2], phi, theta, psi])
    x_even = np.array([y[5], phi_d, theta_d, psi_d])
    ref = r.reshape(6, 3)[2:6]
    e1, e2, x2d_dot = x_odd - ref[:, 0], x_even - ref[:, 1], ref[:, 2]
    # f_i of (6-7) to (6-10); h_1 = cos(phi) cos(theta) / m
    f = np.array([-g, theta_d * psi_d * (iyy - izz) / ixx, phi_d * psi_d * (izz - ixx) / iyy,
                  phi_d * theta_d * (ixx - iyy) / izz])
    k1, k2, kc = (np.asarray(v) for v in (gains.k1, gains.k2, gains.kc))
    Phi, gamma = np.asarray(gains.boundary_layer), np.asarray(gains.adaptation_gain)
    integral, offset, upsilon = s[0:4], s[4:8], s[8:12]
    sigma = e2 + k2 * e1 + k1 * integral - offset                                   # (6-24)
    sat = _switching_saturation(sigma, Phi, boundary_layer)                         # (6-30)
    shape = np.array([math.cos(phi) * math.cos(theta), 1.0, 1.0, 1.0])
    nu = upsilon * (x2d_dot - k2 * e2 - k1 * e1 - f) / shape \
        - upsilon * kc * sat / shape                                                # (6-33)
    sigma_delta = sigma - np.clip(sigma, -Phi, Phi)                 # (6-34), either reading
    rate = gamma * (-x2d_dot + k2 * e2 + k1 * e1 + f + kc * sat) * sigma_delta      # (6-35)
    nominal = np.array([m, ixx, iyy, izz])
    lo, hi = gains.upsilon_bounds
    upsilon_next = (np.clip(upsilon + dt * rate, lo * nominal, hi * nominal) if adaptive
                    else upsilon)
    s_next = np.concatenate([integral + dt * e1, offset, upsilon_next])
    return nu, s_next, sigma


def _random_case(vehicle: Vehicle, gains: Ch6Gains, rng: np.random.Generator, inside: bool):
    y = np.concatenate([rng.uniform(-1, 1, 6), rng.uniform(-0.4, 0.4, 3), rng.uniform(-1, 1, 3)])
    r = rng.uniform(-0.3, 0.3, (6, 3))
    integral = rng.uniform(-0.05, 0.05, 4)
    upsilon = vehicle.nominal_uncertain * rng.uniform(0.5, 2.0, 4)
    offset = rng.uniform(-0.5, 0.5, 4)
    if inside:  # put sigma inside the boundary layer, where the adaptation must stop
        phi, theta = y[6:8]
        rates = _euler_rates(phi, theta, y[9:12])
        ref = r[2:6]
        e1 = np.array([y[2], *y[6:9]]) - ref[:, 0]
        e2 = np.array([y[5], *rates]) - ref[:, 1]
        target = rng.uniform(-0.9, 0.9, 4) * np.asarray(gains.boundary_layer)
        offset = e2 + np.asarray(gains.k2) * e1 + np.asarray(gains.k1) * integral - target
    return y, r, np.concatenate([integral, offset, upsilon])


@pytest.mark.parametrize("boundary_layer", BOUNDARY_LAYERS)
@pytest.mark.parametrize("adaptive", [True, False], ids=["asmca", "nsmca"])
@pytest.mark.parametrize("inside", [False, True], ids=["outside_layer", "inside_layer"])
def test_step_equals_numpy_transcription_of_6_24_6_33_6_35(octorotor, adaptive, inside,
                                                            boundary_layer):
    gains = Ch6Gains(adaptation_gain=(0.7, 1.3, 2.0, 0.4))
    law = asmca_law(octorotor, gains, adaptive=adaptive, boundary_layer=boundary_layer)
    rng = np.random.default_rng(6 + inside + 2 * adaptive)
    for _ in range(20):
        y, r, s = _random_case(octorotor, gains, rng, inside)
        dt = float(rng.uniform(1e-3, 5e-2))
        nu, s_next, diag = (np.asarray(v).ravel() for v in law.step(0.0, y, r.ravel(), s, dt))
        nu_ref, s_ref, sigma_ref = _transcribed_step(octorotor, gains, y, r, s, dt, adaptive,
                                                     boundary_layer)
        np.testing.assert_allclose(nu, nu_ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s_next, s_ref, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(diag[law.diagnostics["sigma"]], sigma_ref, rtol=1e-12,
                                   atol=1e-13)
        np.testing.assert_array_equal(diag[law.diagnostics["v_demand"]], nu)
        np.testing.assert_array_equal(diag[law.diagnostics["upsilon"]], s[8:12])
        np.testing.assert_array_equal(diag[law.diagnostics["boundary_layer"]],
                                      gains.boundary_layer)
        if inside or not adaptive:
            np.testing.assert_array_equal(s_next[STATE_SLICES["upsilon"]], s[8:12])


def test_adaptation_is_projected_onto_the_upsilon_bounds(octorotor):
    gains = Ch6Gains(adaptation_gain=(1e6,) * 4, upsilon_bounds=(0.5, 2.0))
    law = asmca_law(octorotor, gains)
    rng = np.random.default_rng(1)
    nominal = octorotor.nominal_uncertain
    for _ in range(20):
        y, r, s = _random_case(octorotor, gains, rng, inside=False)
        s_next = np.asarray(law.step(0.0, y, r.ravel(), s, 0.01)[1]).ravel()
        upsilon = s_next[STATE_SLICES["upsilon"]]
        assert np.all(upsilon >= 0.5 * nominal * (1 - 1e-15))
        assert np.all(upsilon <= 2.0 * nominal * (1 + 1e-15))


@pytest.mark.parametrize("factory", [asmca_law, nsmca_law], ids=["asmca", "nsmca"])
def test_sigma_is_zero_at_t0_after_reset(octorotor, factory):
    law = factory(octorotor)
    controller = CasadiController(law, 1e-3, compiled=False)
    rng = np.random.default_rng(3)
    for _ in range(5):
        y0 = np.concatenate([rng.uniform(-1, 1, 6), rng.uniform(-0.3, 0.3, 3),
                             rng.uniform(-1, 1, 3)])
        r0 = rng.uniform(-0.5, 0.5, (6, 3))
        controller.reset(2.5, y0, r0)
        np.testing.assert_array_equal(controller.state[STATE_SLICES["integral"]], 0.0)
        np.testing.assert_allclose(controller.state[STATE_SLICES["upsilon"]],
                                   octorotor.nominal_uncertain)
        _, diag = controller.step(2.5, y0, r0)
        np.testing.assert_allclose(diag["sigma"], 0.0, atol=1e-14)


def test_section_6_4_1_gains_are_critically_damped_on_the_sliding_surface():
    gains = Ch6Gains()
    np.testing.assert_allclose(gains.natural_frequency, [5.0, 10.0, 10.0, 5.0])
    np.testing.assert_allclose(gains.damping, 1.0)
    assert gains.kc == (5.0, 10.0, 10.0, 5.0)
    assert gains.boundary_layer == (0.1,) * 4


@pytest.mark.parametrize("kwargs", [{"k1": (1.0, 2.0, 3.0)}, {"kc": (5.0, -1.0, 1.0, 1.0)},
                                    {"upsilon_bounds": (1.5, 2.0)}, {"min_tilt_cosine": 0.0}])
def test_invalid_gains_are_rejected(kwargs):
    with pytest.raises(ValueError):
        Ch6Gains(**kwargs)


# --------------------------------------------------------------------------------------------
# closed loop on the octorotor, Section 6.4
# --------------------------------------------------------------------------------------------


#: The reading the comparisons of the designs were found under.
RATIO = "ratio"


def _law(vehicle: Vehicle, design: str, boundary_layer: str):
    if design == "lqrca":
        return lqrca_law(vehicle)  # no boundary layer
    return asmca_law(vehicle, adaptive=design == "asmca", boundary_layer=boundary_layer)


def _fly(vehicle: Vehicle, design: str, case: int, duration: float,
         boundary_layer: str) -> SimulationResult:
    """Section 6.4 with the WLS allocator, the sliding-mode designs under the reading
    ``boundary_layer``; case 1: motor 1 fails at 14 s; case 2: also 40 % loss on motor 5, of
    which the allocator is not told."""
    faults = [Failure(motor=1, start=FAULT_TIME)]
    information = None
    if case == 2:
        faults.append(LossOfEffectiveness(motor=5, loss=0.4, start=FAULT_TIME))
        information = PartialInformation(motors=(1,))
    allocator = make_allocator("wls", AllocationProblem(vehicle.effectiveness, 0.0, 1.0))
    law = _law(vehicle, design, boundary_layer)
    result = simulate(vehicle, FlightControlSystem(CasadiController(law, 1e-3), allocator),
                      SimulationConfig(duration=duration), reference=ch6_reference(),
                      faults=FaultSchedule(faults, vehicle.n_motors),
                      information=information, engine="fused")
    # The behaviour of the designs is the subject here, not the engine (fused = stepwise is
    # tests/simulation/test_fused.py): the loop as generated C flies these 20 s in a tenth of
    # the time.
    assert result.metadata["completed"] and result.metadata["engine"] == "fused"
    return result


@pytest.fixture(scope="module")
def flight(fast_octorotor) -> Callable[[str, int, str], SimulationResult]:
    """Runs of SHORT_RUN seconds under a reading of the boundary layer, each simulated once per
    module (LQRCA's once for all readings)."""
    cache: dict[tuple[str, int, str | None], SimulationResult] = {}

    def get(design: str, case: int, boundary_layer: str) -> SimulationResult:
        key = (design, case, None if design == "lqrca" else boundary_layer)
        if key not in cache:
            cache[key] = _fly(fast_octorotor, design, case, SHORT_RUN, boundary_layer)
        return cache[key]

    return get


DESIGNS = ("asmca", "nsmca", "lqrca")


@pytest.mark.parametrize("boundary_layer", BOUNDARY_LAYERS)
@pytest.mark.parametrize("design", DESIGNS)
def test_all_designs_track_height_and_pitch_before_the_fault(flight, design, boundary_layer):
    result = flight(design, 1, boundary_layer)
    assert math.degrees(rmse(result, "theta", 2.0, FAULT_TIME)) < 0.05
    assert rmse(result, "z", 2.0, FAULT_TIME) < 1e-3
    assert virtual_error_rms(result, 2.0, FAULT_TIME) < 0.1
    assert np.all(result.signals["alloc_status"][result.t < FAULT_TIME] == 0)


@pytest.mark.parametrize("boundary_layer", BOUNDARY_LAYERS)
@pytest.mark.parametrize("design", DESIGNS)
def test_motor_1_failure_is_absorbed_by_reallocation(flight, design, boundary_layer):
    result = flight(design, 1, boundary_layer)
    assert math.degrees(rmse(result, "theta", FAULT_TIME)) < 0.1
    assert rmse(result, "z", FAULT_TIME) < 1e-3
    # The allocator meets the demand once the motors have caught up with the re-allocation.
    assert virtual_error_rms(result, FAULT_TIME + 1.0) < 0.01
    after = result.t >= FAULT_TIME
    assert np.all(result.command[after, 0] == 0.0)  # the failed motor is not used
    assert result.command[after, 4].max() > 0.55  # its partner below takes over
    assert result.command.max() < 1.0


def test_asmca_does_not_adapt_when_reallocation_absorbs_the_failure(flight):
    """The ratio reading: its in-layer gain kc / Phi = 100 1/s keeps sigma inside the layer
    through the failure. (Under the clip reading, 10 1/s, pitch sigma peaks at 0.12 > Phi and
    the pitch estimate rises 2.5 %.)"""
    result = flight("asmca", 1, RATIO)
    np.testing.assert_array_equal(result.signals["upsilon"][-1], result.signals["upsilon"][0])
    assert np.abs(result.signals["sigma"]).max() < Ch6Gains().boundary_layer[0]


@pytest.mark.parametrize("boundary_layer", BOUNDARY_LAYERS)
def test_unreported_loss_on_motor_5_leaves_a_virtual_control_error(flight, boundary_layer):
    for design in DESIGNS:
        result = flight(design, 2, boundary_layer)
        late = result.t >= FAULT_TIME + 1.0
        error = result.signals["v_demand"][late] - result.signals["nu_achieved"][late]
        assert np.abs(error[:, 2]).mean() > 0.25  # pitch, N m
        assert np.abs(error[:, 0]).mean() > 1.0  # thrust, N


def test_asmca_raises_only_the_pitch_gain_under_simultaneous_faults(flight):
    """The ratio reading: only pitch sigma leaves the layer. (Under the clip reading, with a
    switching level of kc Phi, the height and yaw estimates adapt too.)"""
    upsilon, nominal = flight("asmca", 2, RATIO).signals["upsilon"][[-1, 0]]
    assert upsilon[2] > 1.5 * nominal[2]
    np.testing.assert_array_equal(upsilon[[0, 1, 3]], nominal[[0, 1, 3]])


def test_asmca_tracks_pitch_better_than_nsmca_and_lqrca_under_simultaneous_faults(flight):
    """The ratio reading. (Under the clip reading NSMCA's switching level kc Phi = 1 rad/s^2
    does not absorb the 9.6 rad/s^2 unreported pitch loss: NSMCA tracks worse than LQRCA.)"""
    post = {design: rmse(flight(design, 2, RATIO), "theta", FAULT_TIME) for design in DESIGNS}
    assert post["asmca"] < post["nsmca"] < post["lqrca"]
    assert math.degrees(post["asmca"]) < 0.05


# --------------------------------------------------------------------------------------------
# slow: full horizon and the printed gains on the 15 rad/s motors
# --------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_asmca_tracks_pitch_better_than_nsmca_and_lqrca_over_the_thesis_horizon(
        fast_octorotor):
    """The ratio reading, as the short-run comparison above."""
    post = {design: rmse(_fly(fast_octorotor, design, 2, 30.0, RATIO), "theta", FAULT_TIME)
            for design in DESIGNS}
    assert post["asmca"] < post["nsmca"] < post["lqrca"]


@pytest.mark.slow
def test_printed_smc_gains_limit_cycle_in_pitch_with_the_15_rad_s_motor_lag(octorotor):
    """The ratio reading. Inside the boundary layer the loop of (6-31) with the lag (2-12) has
    the characteristic polynomial s^4 + w s^3 + w (k2 + b) s^2 + w (k1 + b k2) s + w b k1 with
    the in-layer gain b = kc / Phi = 100 of the ratio reading, w = 15: roots 1.5 +- 42j. The
    fault-free pitch steps excite a bounded limit cycle. (Under the clip reading b = kc = 10
    and the loop is stable.)"""
    k1, k2, b, w = 100.0, 20.0, 10.0 / 0.1, 15.0
    assert np.roots([1, w, w * (k2 + b), w * (k1 + b * k2), w * b * k1]).real.max() > 0
    nsmca = _fly(octorotor, "nsmca", 1, 12.0, RATIO)
    lqrca = _fly(octorotor, "lqrca", 1, 12.0, RATIO)
    assert math.degrees(rmse(nsmca, "theta", 7.0, 12.0)) > 0.3
    assert math.degrees(rmse(lqrca, "theta", 7.0, 12.0)) < 0.05


@pytest.mark.slow
def test_with_near_ideal_motors_sigma_stays_in_the_layer_and_asmca_equals_nsmca():
    """The ratio reading. At 1000 rad/s the pitch virtual-control error of case 2 (0.33 N m,
    9.6 rad/s^2) is absorbed by kc_3 sat(sigma / Phi) with kc_3 = 10 rad/s^2, sigma never
    leaves the boundary layer, and (6-35) never adapts: the ASMCA advantage needs the layer to
    be left. (Under the clip reading the switching level kc_3 Phi = 1 rad/s^2 does not absorb
    it: sigma leaves the layer and ASMCA adapts.)"""
    vehicle = coaxial_octorotor_vehicle(actuators=ActuatorParams(bandwidth=1000.0))
    asmca = _fly(vehicle, "asmca", 2, SHORT_RUN, RATIO)
    nsmca = _fly(vehicle, "nsmca", 2, SHORT_RUN, RATIO)
    np.testing.assert_array_equal(asmca.signals["upsilon"][-1], asmca.signals["upsilon"][0])
    np.testing.assert_array_equal(asmca.state, nsmca.state)
