"""Fault estimators in the fused loop: Chapter 5's active fault-tolerant control (a law told the
health, the RNN bank sampled and smoothed, the augmented-state Kalman filter, the true health)
flies the same flight, bit for bit, as the stepwise engine; what cannot fuse says why."""

from __future__ import annotations

import numpy as np
import pytest

from allocation import AllocationProblem, make_allocator
from controllers.base import CasadiController
from controllers.ch5_smc import Ch5Controller
from controllers.registry import make_law
from controllers.smc_allocation import asmca_law
from estimation.kalman_estimator import KalmanEstimator
from estimation.rnn_estimator import RNNArchitecture, RNNBank, RNNEstimator
from estimation.sampled import SampledEstimator
from models.fault_information import NoInformation, PerfectInformation
from models.faults import FaultSchedule
from models.references import Constant, Reference
from models.sensors import ActuatorNoise, MeasurementNoise
from models.vehicle import coaxial_octorotor_vehicle, qball_x4
from simulation.flight import SimulationConfig
from simulation.flight_control import ESTIMATE_SIGNAL, FlightControlSystem
from simulation.fused import NotFusable, fused_parts
from simulation.simulator import simulate
from studies.fdd_data import PLANT


def _bank(seed: int = 0) -> RNNBank:
    arch = RNNArchitecture()
    rng = np.random.default_rng(seed)
    return RNNBank(arch, rng.normal(0.0, 0.5, (arch.n_networks, arch.n_weights)),
                   input_offset=rng.normal(0.0, 0.1, (arch.n_networks, 2)),
                   input_scale=rng.uniform(0.5, 2.0, (arch.n_networks, 2)))


def _fly_both(system_of, *, information=None, duration: float = 1.5):
    """The same Qball-X4 flight (pitch steps, 30 % loss on motor 1 at 0.5 s, sensor and
    actuator noise) by both engines, each with a fresh system. The plant is the Chapter 5
    studies' (whose filter and loops other tests build too: one build each on a cold cache)."""
    vehicle = PLANT.build()
    conditions = {
        "reference": Reference(theta=Constant(0.05)),
        "faults": FaultSchedule.from_text(["loe:motor=1,loss=0.3,start=0.5"], 4),
        "information": information if information is not None else NoInformation(),
        "noise": MeasurementNoise(std=1e-3, seed=3),
        "actuator_noise": ActuatorNoise(std=0.01, seed=4),
    }
    config = SimulationConfig(duration=duration)
    systems = (system_of(vehicle), system_of(vehicle))
    stepwise = simulate(vehicle, systems[0], config, **conditions)
    fused = simulate(vehicle, systems[1], config, engine="fused", **conditions)
    return stepwise, fused, systems


def _assert_same_flight(stepwise, fused) -> None:
    assert fused.metadata["engine"] == "fused", fused.metadata.get("engine_note")
    np.testing.assert_array_equal(fused.state, stepwise.state)
    np.testing.assert_array_equal(fused.command, stepwise.command)
    np.testing.assert_array_equal(fused.applied, stepwise.applied)
    assert set(fused.signals) == set(stepwise.signals)
    for key, value in stepwise.signals.items():
        assert fused.signals[key].shape == value.shape, key
        np.testing.assert_array_equal(fused.signals[key], value, err_msg=key)


def _active(vehicle, estimator):
    return FlightControlSystem(Ch5Controller(make_law("ASMC5", vehicle), 1e-3),
                               estimator=estimator)


def test_the_active_ftc_with_the_sampled_smoothed_rnn_bank_flies_the_same_fused():
    stepwise, fused, _ = _fly_both(lambda v: _active(
        v, SampledEstimator(RNNEstimator(_bank(), vehicle=v), 20, warmup=2, smoothing=0.05)))
    _assert_same_flight(stepwise, fused)
    told = fused.signals[ESTIMATE_SIGNAL]
    assert np.any(told < 1.0)  # the estimate moved and was told
    # Before the first sample the bank's outputs are not logged (NaN), as stepwise.
    assert np.isnan(fused.signals["rnn_raw"][0]).all()
    # An untrained bank tells the law nonsense: the vehicle is lost, at the same step.
    assert not fused.metadata["completed"]
    assert fused.metadata["lost_control_at"] == stepwise.metadata["lost_control_at"]


def test_the_active_ftc_with_the_rnn_bank_every_period_flies_the_same_fused():
    stepwise, fused, _ = _fly_both(lambda v: _active(v, RNNEstimator(_bank(1), vehicle=v)),
                                   duration=0.8)
    _assert_same_flight(stepwise, fused)


def test_the_active_ftc_with_the_kalman_filter_flies_the_same_fused():
    stepwise, fused, systems = _fly_both(lambda v: _active(v, KalmanEstimator(v)),
                                         duration=0.8)
    _assert_same_flight(stepwise, fused)
    assert np.all(fused.signals["kf_valid"] == 1.0) and fused.metadata["completed"]
    # Left as the stepwise engine leaves it: same estimator and controller state.
    np.testing.assert_array_equal(systems[1].estimator.fused_state(),
                                  systems[0].estimator.fused_state())
    np.testing.assert_array_equal(systems[1].controller.state, systems[0].controller.state)


def test_a_law_told_the_reported_health_flies_the_same_fused():
    stepwise, fused, _ = _fly_both(
        lambda v: FlightControlSystem(Ch5Controller(make_law("ASMC5", v), 1e-3)),
        information=PerfectInformation())
    _assert_same_flight(stepwise, fused)
    # The fault was told: the law's pseudo-inverse divides by the reported health.
    assert not np.array_equal(fused.command[-1], _fly_both(
        lambda v: FlightControlSystem(Ch5Controller(make_law("ASMC5", v), 1e-3)))[1].command[-1])


def test_an_estimator_beside_an_allocator_flies_stepwise_and_says_why():
    octo = coaxial_octorotor_vehicle()
    system = FlightControlSystem(
        CasadiController(asmca_law(octo), 1e-3),
        make_allocator("wpi", AllocationProblem(octo.effectiveness, 0.0, 1.0)),
        estimator=KalmanEstimator(octo))
    with pytest.raises(NotFusable, match="estimator and an allocator"):
        fused_parts(system)


def test_an_estimator_without_a_fused_form_is_named():
    class Python:
        def reset(self, *args):
            pass

        def step(self, t, measurement, reference, u_prev):
            return np.ones(4), {}

    vehicle = qball_x4()
    with pytest.raises(NotFusable, match=r"fault estimator .*Python.* has no fused form"):
        fused_parts(_active(vehicle, Python()))
    with pytest.raises(NotFusable, match="inner one"):
        fused_parts(_active(vehicle, SampledEstimator(Python(), 10)))
