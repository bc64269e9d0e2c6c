"""The augmented-state Kalman filter: its model is the plant's CasADi step, it estimates an
abrupt loss it was never told about within a few seconds while the healthy motors stay above
0.9, and a bad value in the loop is held, never a NaN."""

import casadi as ca
import numpy as np
import pytest

from controllers.base import CasadiController
from controllers.ch5_smc import Ch5Controller, asmc5_law
from estimation.kalman_estimator import (
    KalmanEstimator,
    KalmanSettings,
    kalman_parameters,
    kalman_step_function,
)
from estimation.metrics import estimation_metrics
from models.fault_information import NoInformation
from models.faults import FaultSchedule
from models.sensors import MeasurementNoise
from models.trim import hover_trim
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.loss import LossCriteria
from simulation.simulator import simulate
from studies.fdd_data import NOISE_STD, PLANT


@pytest.fixture(scope="module")
def vehicle():
    return PLANT.build()


@pytest.fixture(scope="module")
def estimator(vehicle):
    return KalmanEstimator(vehicle, KalmanSettings(measurement_std=NOISE_STD))


def test_settings_are_checked_and_default_to_the_study_noise():
    assert KalmanSettings().measurement_std == NOISE_STD
    assert KalmanSettings().process_density(4).shape == (20,)
    with pytest.raises(ValueError, match="measurement_std"):
        KalmanSettings(measurement_std=(0.0,) * 12)
    with pytest.raises(ValueError, match="health_bounds"):
        KalmanSettings(health_bounds=(0.0, 0.9))
    with pytest.raises(ValueError, match="health_rate"):
        KalmanSettings(health_rate=-1.0)


def test_the_prediction_is_the_plant_step_and_its_casadi_jacobian(vehicle):
    fn = kalman_step_function(vehicle)
    n = vehicle.n_states + 4
    trim = hover_trim(vehicle)
    x = np.concatenate([trim.state, np.array([0.8, 1.0, 1.0, 1.0])])
    u = trim.command + 0.01
    dt = 1e-3
    plant = vehicle.step(1)
    x_pred = np.asarray(plant(trim.state, u, x[16:], np.zeros(6), vehicle.nominal_uncertain,
                              dt)).reshape(-1)
    # With a huge measurement noise the update does (almost) nothing: X_next is the prediction.
    huge = kalman_parameters(vehicle, KalmanSettings(measurement_std=1e6))
    x_next, _, innovation = fn(x, 1e-6 * np.eye(n).reshape(-1), u, x_pred[:12], dt, huge)
    assert np.allclose(np.asarray(x_next).reshape(-1)[:16], x_pred, atol=1e-12)
    assert np.allclose(np.asarray(innovation), 0.0, atol=1e-12)
    assert fn.name() == f"{vehicle.name}_health_ekf"


def _flight(vehicle, estimator, faults, duration, active, seed=11):
    noise = MeasurementNoise(std=NOISE_STD, seed=seed)
    law = asmc5_law(vehicle)
    controller = Ch5Controller(law, 1e-3) if active else CasadiController(law, 1e-3)
    return simulate(vehicle, FlightControlSystem(controller, estimator=estimator),
                    SimulationConfig(duration=duration),
                    faults=FaultSchedule.from_text(faults, 4), information=NoInformation(),
                    noise=noise, loss=LossCriteria(ground=-1.0))


@pytest.mark.parametrize("active", [False, True])
def test_an_abrupt_loss_not_in_the_training_data_is_estimated_within_a_few_seconds(
        vehicle, estimator, active):
    # 37 % on motor 4 at 1.5 s: no training flight has it (the filter needs none anyway).
    result = _flight(vehicle, estimator, ("loe:motor=4,loss=0.37,start=1.5",), 5.0, active)
    metrics = estimation_metrics(result.t, result.health, result.signals["health_estimate"])
    assert result.metadata["completed"]
    assert metrics["4"]["settling_time_s"] < 1.0          # within 0.1 of the truth
    assert metrics["4"]["rmse_after_settle"] < 0.03
    for motor in "123":
        assert metrics[motor]["min_when_healthy"] > 0.9
        assert not metrics[motor]["false_alarm"]
    assert result.signals["kf_valid"].min() == 1.0
    assert np.all(result.signals["kf_std"][-1] < 0.1)  # its own (conservative) std


def test_a_bad_measurement_holds_the_estimate(vehicle, estimator):
    trim = hover_trim(vehicle)
    y = trim.state[:12]
    estimator.reset(0.0, y, np.zeros((6, 3)), 4)
    estimator.step(0.0, y, np.zeros((6, 3)), trim.command)
    before = estimator.health
    bad = y.copy()
    bad[3] = np.inf
    l_hat, diag = estimator.step(1e-3, bad, np.zeros((6, 3)), trim.command)
    assert np.allclose(estimator.health, before) and np.all(np.isfinite(l_hat))
    assert diag["kf_valid"] == 0.0
    l_hat, diag = estimator.step(2e-3, y, np.zeros((6, 3)), np.full(4, np.nan))
    assert diag["kf_valid"] == 0.0 and np.all(np.isfinite(l_hat))
    with pytest.raises(ValueError, match="motors"):
        estimator.reset(0.0, y, np.zeros((6, 3)), 8)
    assert estimator.describe()["type"] == "kalman"


def test_compiled_and_virtual_machine_agree(vehicle):
    trim = hover_trim(vehicle)
    runs = []
    for compiled in (True, False):
        est = KalmanEstimator(vehicle, compiled=compiled)
        est.reset(0.0, trim.state[:12], np.zeros((6, 3)), 4)
        out = [est.step(k * 1e-3, trim.state[:12] + 1e-4 * k, np.zeros((6, 3)),
                        trim.command * (1 + 0.01 * k))[0] for k in range(5)]
        runs.append(np.array(out))
    assert np.allclose(runs[0], runs[1], rtol=1e-12, atol=1e-14)


def test_the_model_can_be_another_mass_and_inertia(vehicle):
    trim = hover_trim(vehicle)
    x = np.concatenate([trim.state, np.ones(4)])
    n = x.size
    u = trim.command + 0.01
    heavier = np.asarray(vehicle.nominal_uncertain) * 1.1
    plant = vehicle.step(1)
    x_pred = np.asarray(plant(trim.state, u, np.ones(4), np.zeros(6), heavier, 1e-3)).reshape(-1)
    huge = kalman_parameters(vehicle, KalmanSettings(measurement_std=1e6),
                             model_uncertain=heavier)
    x_next = np.asarray(kalman_step_function(vehicle)(x, 1e-6 * np.eye(n).reshape(-1), u,
                                                      x_pred[:12], 1e-3, huge)[0])
    assert np.allclose(x_next.reshape(-1)[:16], x_pred, atol=1e-12)
    est = KalmanEstimator(vehicle, model_uncertain=heavier, compiled=False)
    assert est.describe()["model_uncertain"] == pytest.approx(heavier.tolist())
    with pytest.raises(ValueError, match="model_uncertain must be 4 positive"):
        KalmanEstimator(vehicle, model_uncertain=(1.0, 0.0, 1.0, 1.0))


def test_actuator_noise_adds_the_lag_s_share_to_the_lagged_commands(vehicle):
    trim = hover_trim(vehicle)
    x = np.concatenate([trim.state, np.ones(4)])
    n = x.size
    p0 = np.zeros((n, n)).reshape(-1)
    y = trim.state[:12]
    covariances = []
    fn = kalman_step_function(vehicle)
    for sigma in (0.0, 0.05):
        c = kalman_parameters(vehicle, KalmanSettings(command_noise_std=sigma,
                                                      measurement_std=1e6))
        covariances.append(np.asarray(fn(x, p0, trim.command, y, 1e-3, c)[1]).reshape(n, n))
    extra = covariances[1] - covariances[0]
    passed = (1.0 - np.exp(-vehicle.actuators.bandwidth * 1e-3)) * 0.05
    np.testing.assert_allclose(np.diag(extra)[12:16], passed ** 2, rtol=1e-6)
    assert np.allclose(np.delete(np.diag(extra), range(12, 16)), 0.0, atol=1e-15)
    assert KalmanSettings(command_noise_std=0.02).to_dict()["command_noise_std"] == 0.02
    with pytest.raises(ValueError, match="command_noise_std"):
        KalmanSettings(command_noise_std=-1.0)


def test_the_filter_compiles_its_stepwise_cycle_at_the_first_step_not_when_built(
        vehicle, monkeypatch):
    # Issue 20: a fused flight runs the filter's fused form; compiling the stepwise cycle in
    # the constructor cost a cold cache about 20 s per vehicle for nothing.
    from estimation import kalman_estimator

    built = []
    real = kalman_estimator.compile_function
    monkeypatch.setattr(kalman_estimator, "compile_function",
                        lambda fn: built.append(fn.name()) or real(fn))
    filter_ = KalmanEstimator(vehicle)
    assert built == []
    trim = hover_trim(vehicle)
    y = trim.state[:12]
    filter_.reset(0.0, y, np.zeros((6, 3)), vehicle.n_motors)
    filter_.step(0.0, y, np.zeros((6, 3)), trim.command)
    filter_.step(1e-3, y, np.zeros((6, 3)), trim.command)
    assert len(built) == 1 and filter_.prepare() is filter_.prepare()
    assert len(built) == 1


def test_the_estimation_study_prepares_the_one_cycle_its_filters_share(monkeypatch):
    from studies import ch5

    calls = []
    monkeypatch.setattr(ch5, "side_by_side",
                        lambda fns, desc, unit: calls.append((desc, len(fns))))
    vehicle = ch5.SCENARIOS["abrupt25"].vehicle.build()
    same = [ch5.kalman_estimator(vehicle, "oracle") for _ in range(3)]
    other = ch5.kalman_estimator(vehicle, "fair")
    ch5.prepare_filters("ch5-estimation", [*same, other, object()])
    # Oracle and fair filters differ in model and noise, inputs of one cycle per vehicle.
    assert calls == [("ch5-estimation: Kalman filters", 1)]


def test_the_model_and_noise_as_inputs_give_the_bits_of_them_as_constants(vehicle):
    # What the function computed when they were constants: the same function with them
    # substituted (CasADi folds constant operands as the old construction did).
    fn = kalman_step_function(vehicle)
    c = kalman_parameters(vehicle, KalmanSettings(command_noise_std=0.03),
                          model_uncertain=np.asarray(vehicle.nominal_uncertain) * 1.1)
    args = [ca.SX.sym(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in() - 1)]
    baked = ca.Function("baked", args, fn(*args, ca.DM(c)))
    rng = np.random.default_rng(5)
    trim = hover_trim(vehicle)
    n = vehicle.n_states + vehicle.n_motors
    for _ in range(3):
        x = np.concatenate([trim.state, np.ones(4)]) + 1e-3 * rng.standard_normal(n)
        root = rng.standard_normal((n, n))
        p = (1e-4 * (root @ root.T + np.eye(n))).reshape(-1, order="F")
        u, y = trim.command + 0.01 * rng.standard_normal(4), trim.state[:12]
        for got, want in zip(fn(x, p, u, y, 1e-3, c), baked(x, p, u, y, 1e-3), strict=True):
            assert np.array_equal(np.asarray(got), np.asarray(want))


def test_every_filter_of_a_vehicle_has_one_fused_form(vehicle):
    oracle = KalmanEstimator(vehicle, KalmanSettings(command_noise_std=0.02),
                             model_uncertain=np.asarray(vehicle.nominal_uncertain) * 1.2)
    fair = KalmanEstimator(vehicle)
    assert oracle.form_key() == fair.form_key()
    assert oracle.describe() != fair.describe()
    assert oracle.fused_form().step.serialize() == fair.fused_form().step.serialize()
    # The difference is in the state the loop carries.
    assert not np.array_equal(oracle.fused_state(), fair.fused_state())
