"""The nonlinear disturbance observer of Chapter 4 (:mod:`controllers.disturbance_observer`,
(4-39) to (4-44)): its error decays as ``exp(-l t)`` for a constant disturbance in open loop and
at the designed rate in closed loop with ASMC4-DOB; the commanded-input form reshapes the motor
lag as derived; and fed the command, as (4-39) is printed, it destabilises a 15 rad/s loop that
is stable without it, while fed the controller's model of the motor lag (the default) it does
not."""

import math

import numpy as np
import pytest

from controllers.base import CasadiController
from controllers.ch4_smc import Ch4Gains, asmc4_law
from controllers.disturbance_observer import (
    ObserverGains,
    commanded_input_actuator_poles,
    initial_observer_state,
    observer_function,
)
from models.disturbances import DisturbanceSet, StepDisturbance
from models.trim import hover_trim
from simulation.flight import SimulationConfig
from simulation.loss import LossCriteria
from simulation.simulator import simulate
from studies.timelines import ch3_pitch_reference
from tests.controllers.ch4_plant import table44_vehicle


@pytest.fixture(scope="module")
def quad():
    return table44_vehicle()


@pytest.fixture(scope="module")
def fast_quad():
    return table44_vehicle(100.0)


def test_observer_error_decays_as_exp_minus_l_t_for_a_constant_disturbance_in_open_loop():
    # Drag-free, no rotor inertia: at the trim command the only body-rate acceleration is the
    # step d = 0.5 rad/s^2 on pitch (Section 4.5), so (4-42) holds exactly per period.
    vehicle = table44_vehicle(drag=False)
    gains = ObserverGains(gain=(10.0, 7.0, 4.0))
    observer = observer_function(vehicle, gains)
    step = vehicle.step(1)
    trim = hover_trim(vehicle)
    dt, onset = 1e-3, 0.2
    t = np.arange(0.0, 1.5, dt)
    disturbance = StepDisturbance("pitch", 0.5, onset).sample(t, vehicle.body.inertia)
    x = trim.state.copy()
    z = initial_observer_state(x[9:12], gains.gain)
    torque = vehicle.effectiveness[1:4] @ x[12:]  # the lagged commands, at steady state
    estimates = []
    for k in range(t.size):
        d_hat, z = (np.asarray(v).ravel() for v in observer(z, x[9:12], torque, dt))
        estimates.append(d_hat)
        x = np.asarray(step(x, trim.command, np.ones(4), disturbance[k], trim.uncertain, dt))
        x = x.ravel()
    estimates = np.array(estimates)
    after = t >= onset - 1e-12
    n = np.arange(after.sum())
    l_pitch = gains.gain[1]
    # Discrete (4-42): e(k+1) = (1 - l dt) e(k), to round-off.
    np.testing.assert_allclose(0.5 - estimates[after, 1], 0.5 * (1 - l_pitch * dt) ** n,
                               atol=1e-9)
    np.testing.assert_allclose(estimates[:, [0, 2]], 0.0, atol=1e-9)
    np.testing.assert_allclose(estimates[~after], 0.0, atol=1e-12)
    # ... which is exp(-l t) to first order in l dt.
    tau = t[after] - onset
    np.testing.assert_allclose(0.5 - estimates[after, 1], 0.5 * np.exp(-l_pitch * tau),
                               atol=0.5 * l_pitch * dt * np.exp(-1.0) + 1e-9)


def test_observer_estimate_converges_in_closed_loop_at_the_designed_rate(fast_quad):
    # ASMC4-DOB on the drag-free 100 rad/s plant, the Section 4.5 step at 10 s, with Chapter
    # 3's gain pairing (kc1 = 20 on e', critically damped sliding motion), which the bound on
    # the estimate before the step was set for: what it sees then is the transient of the
    # 5 s pitch step, 1.6e-3 here and 2.05e-3 under the "printed" pairing (rate gain 100).
    vehicle = table44_vehicle(100.0, drag=False)
    l_ = 10.0
    law = asmc4_law(vehicle, observer=True, observer_gains=ObserverGains((l_, l_, l_)),
                    gain_pairing="ch3")
    result = simulate(vehicle, CasadiController(law, 1e-3), SimulationConfig(15.0),
                      reference=ch3_pitch_reference(),
                      disturbances=DisturbanceSet([StepDisturbance("pitch", 0.5, 10.0)]),
                      loss=LossCriteria(ground=-1.0), engine="fused")
    assert result.metadata["completed"]
    t, d_hat = result.t, result.signals["d_hat"]
    assert np.max(np.abs(d_hat[t < 10.0])) < 2e-3  # nothing to estimate before the step
    tau = t - 10.0
    first = (tau >= 0.0) & (tau < 1.0)
    error = 0.5 - d_hat[first, 1]
    assert np.max(np.abs(error - 0.5 * np.exp(-l_ * tau[first]))) < 0.01
    fit = (tau > 0.02) & (tau < 0.4)
    slope = np.polyfit(tau[fit], np.log(np.abs(0.5 - d_hat[fit, 1])), 1)[0]
    assert slope == pytest.approx(-l_, rel=0.03)
    assert d_hat[-1, 1] == pytest.approx(0.5, abs=1e-4)


def test_commanded_input_observer_reshapes_the_motor_lag_as_derived():
    # s^2 + w s + l w: poles summing to -w with product l w; complex above l = w / 4 with
    # natural frequency sqrt(l w) and damping sqrt(w / l) / 2.
    for w, l_ in ((15.0, 10.0), (15.0, 3.0), (100.0, 10.0), (15.0, 30.0)):
        poles = commanded_input_actuator_poles(w, l_)
        assert np.sum(poles).real == pytest.approx(-w, rel=1e-12)
        assert np.prod(poles).real == pytest.approx(l_ * w, rel=1e-12)
        if l_ > w / 4:
            np.testing.assert_allclose(np.abs(poles), math.sqrt(l_ * w), rtol=1e-12)
            np.testing.assert_allclose(-poles.real / np.abs(poles), math.sqrt(w / l_) / 2,
                                       rtol=1e-12)
        else:
            assert np.all(poles.imag == 0.0) and np.all(poles.real < 0.0)


@pytest.mark.parametrize("readings", [
    {"boundary_layer": "ratio", "gain_pairing": "ch3"},
    {},
], ids=["ratio-ch3", "defaults"])
def test_observer_fed_the_command_destabilises_a_15_rad_s_loop_the_lag_model_keeps_stable(
    quad, readings
):
    # A 3x boundary layer: stable without observer. Under the "ratio" reading (and Chapter 3's
    # gain pairing, which this was written for) it brings the in-layer gain kc3 / Phi down to
    # k = 20 1/s, inside the 15 rad/s limit (at the design layer's 60 1/s the pitch error reaches
    # 6.5 degrees); under the
    # defaults ("clip": in-layer gain kc3 = 12 whatever Phi) the design layer is stable too.
    wide = Ch4Gains(boundary_layer=(0.6, 0.6, 0.45, 0.3))
    runs = {}
    for label, obs in (("none", None), ("lag_model", ObserverGains()),
                       ("command", ObserverGains(torque_input="command"))):
        law = asmc4_law(quad, wide, observer=obs is not None, observer_gains=obs, **readings)
        runs[label] = simulate(quad, CasadiController(law, 1e-3), SimulationConfig(20.0),
                               reference=ch3_pitch_reference(), loss=LossCriteria(ground=-1.0),
                               engine="fused")
    for label in ("none", "lag_model"):
        result = runs[label]
        assert result.metadata["completed"], label
        assert np.max(np.abs(np.degrees(result.tracking_error("theta")))) < 0.1
    lost = runs["command"]
    assert not lost.metadata["completed"]
    assert lost.metadata["lost_control_at"] < 12.0
