"""EKF training of the estimator bank, Section 5.3.2, (5-15) to (5-19), (5-27) to (5-30) and
Algorithm 1, on a small synthetic task: four first-order closed loops whose actuator loses
effectiveness, so that the command and the tracking error tell the loss."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.linalg import blas
from threadpoolctl import threadpool_info

from codegen import VirtualMachineFunction, compile_function
from estimation.ekf_training import (
    TrainingData,
    TrainingSettings,
    annealed,
    ekf_forward_function,
    ekf_update_function,
    train_bank,
    update_mask,
)
from estimation.rnn_estimator import RNNArchitecture, RNNBank, network_output
from tests.estimation.synthetic_task import synthetic_data

ARCH = RNNArchitecture()


@pytest.fixture(scope="module")
def data() -> TrainingData:
    return synthetic_data()


def initial_bank(data: TrainingData, settings: TrainingSettings) -> RNNBank:
    """The bank train_bank starts from (weights from the seed, normalisation of the data)."""
    used = data.head(settings.points)
    scale = used.inputs.std(axis=0) if settings.normalise_inputs else np.ones((4, 2))
    offset = used.inputs.mean(axis=0) if settings.normalise_inputs else np.zeros((4, 2))
    weights = np.random.default_rng(settings.seed).normal(0.0, settings.init_std, (4, 230))
    return RNNBank(ARCH, weights, input_offset=offset, input_scale=scale)


# --------------------------------------------------------------------------------------------
# learning
# --------------------------------------------------------------------------------------------


def test_ekf_training_learns_the_loss_well_below_the_untrained_error(data):
    settings = TrainingSettings.quick()
    bank, report = train_bank(data, settings, progress=False)
    assert report.points == 1500 and report.epochs == settings.epochs
    assert np.all(report.initial_rmse > 0.5)
    assert np.all(report.rmse < 0.1)
    assert np.all(report.rmse < 0.2 * report.initial_rmse)
    # Better than the best constant guess, so the inputs were used.
    assert np.all(report.rmse < 0.5 * data.targets.std(axis=0))
    # The report's error is the bank's: a fresh forward pass, reset at each flight.
    out = bank.estimate(data.inputs, episode_starts=data.episode_starts)
    np.testing.assert_allclose(np.sqrt(np.mean((out - data.targets) ** 2, axis=0)),
                               report.rmse, rtol=1e-10)
    assert report.seconds < 60.0  # the quick setting's budget


def test_training_is_deterministic_for_a_seed(data):
    settings = TrainingSettings.quick(epochs=2, points=600)
    first, _ = train_bank(data, settings, progress=False)
    again, _ = train_bank(data, settings, progress=False)
    other, _ = train_bank(data, TrainingSettings.quick(epochs=2, points=600, seed=1),
                          progress=False)
    np.testing.assert_array_equal(first.weight_matrix, again.weight_matrix)
    assert not np.allclose(first.weight_matrix, other.weight_matrix)


def test_the_progress_bar_shows_the_innovation(data, capsys):
    train_bank(data, TrainingSettings.quick(epochs=1, points=300), progress=True)
    err = capsys.readouterr().err
    assert "EKF training" in err and "innovation=" in err


def _blas_threads() -> list[int]:
    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


def test_the_training_runs_blas_on_one_thread_and_restores_it(data, monkeypatch):
    seen: list[list[int]] = []
    dsyr = blas.dsyr

    def recording_dsyr(*args, **kwargs):
        if not seen:
            seen.append(_blas_threads())
        return dsyr(*args, **kwargs)

    before = _blas_threads()
    monkeypatch.setattr(blas, "dsyr", recording_dsyr)
    train_bank(data, TrainingSettings.quick(epochs=1, points=300), progress=False)
    assert seen and seen[0] and set(seen[0]) == {1}
    assert _blas_threads() == before


# --------------------------------------------------------------------------------------------
# the Jacobian: CasADi AD, BPTT truncated two steps back
# --------------------------------------------------------------------------------------------


def _random_case(seed: int = 0):
    rng = np.random.default_rng(seed)
    return (rng.normal(0, 0.5, ARCH.n_weights), rng.uniform(0, 1, 10), rng.normal(0, 1, 2),
            rng.normal(0, 1, 2))


@pytest.mark.parametrize("reset", [0.0, 1.0])
def test_the_jacobian_matches_finite_differences(reset):
    fwd = VirtualMachineFunction(ekf_forward_function(ARCH))
    w, context2, x_prev, x = _random_case()
    _, jac, _ = fwd(w, context2, x_prev, x, reset)
    h = 1e-6
    fd = np.empty(ARCH.n_weights)
    for i in range(ARCH.n_weights):
        dw = np.zeros(ARCH.n_weights)
        dw[i] = h
        fd[i] = (fwd(w + dw, context2, x_prev, x, reset)[0][0]
                 - fwd(w - dw, context2, x_prev, x, reset)[0][0]) / (2 * h)
    np.testing.assert_allclose(jac.ravel(), fd, rtol=1e-6, atol=1e-9)


def test_the_jacobian_goes_back_two_steps_and_no_further():
    import casadi as ca

    w_val, context3, x_a, x_b = _random_case(1)
    x_c = np.array([0.3, -0.7])
    fwd = VirtualMachineFunction(ekf_forward_function(ARCH))
    w = ca.SX.sym("w", ARCH.n_weights)
    # Full BPTT over three steps from X_h1(k-3), and a single step from a fixed X_h1(k-1).
    _, c2 = network_output(ARCH, w, ca.DM(context3), ca.DM(x_a))
    _, c1 = network_output(ARCH, w, c2, ca.DM(x_b))
    y3, _ = network_output(ARCH, w, c1, ca.DM(x_c))
    full = ca.Function("full", [w], [ca.jacobian(y3, w)])(w_val).full().ravel()
    c2_val = ca.Function("c2", [w], [c2])(w_val).full().ravel()
    c1_val = ca.Function("c1", [w], [c1])(w_val).full().ravel()
    y1, _ = network_output(ARCH, w, ca.DM(c1_val), ca.DM(x_c))
    one_step = ca.Function("one", [w], [ca.jacobian(y1, w)])(w_val).full().ravel()
    y, truncated, _ = fwd(w_val, c2_val, x_b, x_c, 0.0)
    assert abs(float(y[0]) - float(ca.Function("y3", [w], [y3])(w_val))) < 1e-14
    n_h1 = 10 * 12
    # W_h2 and W_O enter only the last step: all three agree there.
    np.testing.assert_allclose(truncated.ravel()[n_h1:], full[n_h1:], rtol=1e-12, atol=1e-14)
    # W_h1 enters every step: two steps back differs from one step back and from full BPTT.
    assert not np.allclose(truncated.ravel()[:n_h1], one_step[:n_h1], rtol=1e-6, atol=0)
    assert not np.allclose(truncated.ravel()[:n_h1], full[:n_h1], rtol=1e-6, atol=0)


# --------------------------------------------------------------------------------------------
# Algorithm 1
# --------------------------------------------------------------------------------------------


def _reference_training(data: TrainingData, settings: TrainingSettings) -> np.ndarray:
    """Algorithm 1 run with the all-CasADi update (ekf_update_function), compiled."""
    update = compile_function(ekf_update_function(ARCH))
    bank0 = initial_bank(data, settings)
    x = (data.inputs - bank0.input_offset) / bank0.input_scale
    allowed, resets = update_mask(data.n_samples, data.episode_starts, settings.warmup)
    out = []
    for j in range(4):
        w = bank0.weights[j].copy()
        p = settings.p0 * np.eye(ARCH.n_weights)
        for epoch in range(settings.epochs):
            eta, q_omega, q_nu = settings.schedule(epoch)
            if epoch > 0:
                p = settings.p0 * np.eye(ARCH.n_weights)
            context2, x_prev = np.zeros(10), np.zeros(2)
            for k in range(data.n_samples):
                w, p, context2, *_ = update(w, p, context2, x_prev, x[k, j], float(resets[k]),
                                            data.targets[k, j], float(allowed[k]), eta,
                                            q_omega, q_nu, settings.alpha_threshold)
                x_prev = x[k, j]
        out.append(w)
    return np.array(out)


def test_the_fast_training_loop_is_algorithm_1():
    small = synthetic_data(n_episodes=2, length=40, seed=3)
    settings = TrainingSettings(epochs=2, points=80, alpha_threshold=0.02)
    bank, report = train_bank(small, settings, progress=False)
    assert np.all(report.updates > 0) and np.all(report.skipped > 0)
    np.testing.assert_allclose(bank.weight_matrix, _reference_training(small, settings),
                               rtol=1e-9, atol=1e-11)


def test_the_gain_has_the_inverse_that_5_18_omits():
    # A network whose output is linear in W_O: one update with Q_nu -> 0, eta = 1 and a large
    # P moves the output onto the target (the Kalman gain of a noiseless scalar measurement),
    # which the printed gain P F' [F P F' + Q_nu] (no inverse) would overshoot.
    update = VirtualMachineFunction(ekf_update_function(ARCH))
    fwd = VirtualMachineFunction(ekf_forward_function(ARCH))
    w, context2, x_prev, x = _random_case(2)
    p = 100.0 * np.eye(ARCH.n_weights)
    y0 = float(fwd(w, context2, x_prev, x, 0.0)[0][0])
    d = y0 + 1e-4   # small: the linearisation holds
    w1, *_ = update(w, p, context2, x_prev, x, 0.0, d, 1.0, 1.0, 0.0, 1e-12, 0.0)
    y1 = float(fwd(w1, context2, x_prev, x, 0.0)[0][0])
    assert abs(y1 - d) < 1e-3 * abs(d - y0)


def test_the_alpha_rule_skips_small_innovations(data):
    settings = TrainingSettings.quick(epochs=2, points=600, alpha_threshold=1e9)
    bank, report = train_bank(data, settings, progress=False)
    allowed, _ = update_mask(600, data.head(600).episode_starts, 2)
    assert np.all(report.updates == 0)
    assert np.all(report.skipped == 2 * allowed.sum())
    np.testing.assert_array_equal(bank.weight_matrix, initial_bank(data, settings).weight_matrix)


def test_every_sample_after_the_warmup_updates_with_a_zero_threshold(data):
    settings = TrainingSettings.quick(epochs=2, points=600, alpha_threshold=0.0)
    _, report = train_bank(data, settings, progress=False)
    flights = len(data.head(600).episode_starts)   # 2 flights of 300 samples
    assert flights == 2
    # The network runs twice per flight before updating (Algorithm 1 line 7: k = 3).
    assert np.all(report.updates == 2 * (600 - 2 * flights))
    assert np.all(report.skipped == 0)


def test_an_overestimating_network_is_corrected(data):
    # |alpha| > 0.05, not alpha > 0.05: with targets 0.2 below the initial outputs every
    # innovation is negative, and the literal reading would never update.
    settings = TrainingSettings.quick(epochs=1, points=600)
    used = data.head(600)
    start = initial_bank(data, settings).estimate(used.inputs,
                                                  episode_starts=used.episode_starts)
    lower = TrainingData(used.inputs, start - 0.2, used.episode_starts)
    _, report = train_bank(lower, settings, progress=False)
    assert np.all(report.updates > 0)
    assert np.all(report.rmse < 0.5 * report.initial_rmse)


def test_update_mask_marks_the_warmup_of_every_flight():
    allowed, resets = update_mask(10, np.array([0, 4, 5]), 2)
    assert resets.tolist() == [1, 0, 0, 0, 1, 1, 0, 0, 0, 0]
    assert allowed.tolist() == [0, 0, 1, 1, 0, 0, 0, 1, 1, 1]


def test_the_annealing_is_geometric_between_the_thesis_endpoints():
    settings = TrainingSettings()
    assert settings.schedule(0) == (1.0, 1e-2, 100.0)
    np.testing.assert_allclose(settings.schedule(199), (1e-5, 1e-6, 5.0), rtol=1e-12)
    np.testing.assert_allclose(annealed((1.0, 1e-4), 2, 5), 1e-2, rtol=1e-12)
    ratios = [annealed((100.0, 5.0), e + 1, 200) / annealed((100.0, 5.0), e, 200)
              for e in range(199)]
    np.testing.assert_allclose(ratios, ratios[0], rtol=1e-10)   # one factor per epoch
    assert annealed((3.0, 1.0), 0, 1) == 3.0


def test_the_linear_annealing_runs_between_the_same_endpoints_linearly():
    settings = TrainingSettings(annealing="linear")
    assert settings.schedule(0) == (1.0, 1e-2, 100.0)
    np.testing.assert_allclose(settings.schedule(199), (1e-5, 1e-6, 5.0), rtol=1e-12)
    eta = [settings.schedule(e)[0] for e in range(200)]
    np.testing.assert_allclose(np.diff(eta), np.diff(eta)[0], rtol=1e-9)   # one step per epoch
    assert eta[99] > 0.5 and annealed((1.0, 1e-5), 99, 200) < 0.01        # vs geometric
    assert annealed((1.0, 1e-5), 40, 200) < 0.1 < annealed((1.0, 1e-5), 40, 200, "linear")
    assert TrainingSettings().to_dict()["schedule"] == "geometric"
    assert settings.to_dict()["schedule"] == "linear" and "annealing" not in settings.to_dict()
    with pytest.raises(ValueError, match="unknown annealing schedule 'cosine'; valid: "
                                         "geometric, linear"):
        annealed((1.0, 0.1), 1, 3, "cosine")


def test_the_schedule_and_the_dead_zone_change_the_training(data):
    base = TrainingSettings.quick(epochs=3, points=600)
    _, geometric = train_bank(data, base, progress=False)
    bank_linear, linear = train_bank(data, replace(base, annealing="linear"), progress=False)
    bank_wide, wide = train_bank(data, replace(base, alpha_threshold=0.2), progress=False)
    assert not np.array_equal(linear.rmse, geometric.rmse)
    assert np.all(wide.updates < geometric.updates)   # a wider dead zone skips more samples
    assert not np.array_equal(bank_wide.weight_matrix, bank_linear.weight_matrix)


def test_the_default_settings_are_the_thesis():
    s = TrainingSettings()
    assert (s.epochs, s.points, s.p0, s.alpha_threshold, s.warmup) == (200, 8000, 100.0, 0.05, 2)
    assert (s.learning_rate, s.q_omega, s.q_nu) == ((1.0, 1e-5), (1e-2, 1e-6), (100.0, 5.0))
    assert s.architecture.n_weights == 230


# --------------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("make", [
    lambda: TrainingData(np.zeros((10, 4)), np.zeros((10, 4))),
    lambda: TrainingData(np.zeros((10, 4, 2)), np.zeros((9, 4))),
    lambda: TrainingData(np.full((10, 4, 2), np.nan), np.zeros((10, 4))),
    lambda: TrainingData(np.zeros((10, 4, 2)), np.zeros((10, 4)), np.array([1, 5])),
    lambda: TrainingData(np.zeros((10, 4, 2)), np.zeros((10, 4)), np.array([0, 5, 5])),
    lambda: TrainingData(np.zeros((10, 4, 2)), np.zeros((10, 4)), np.array([0, 10])),
    lambda: TrainingData(np.zeros((10, 4, 2)), np.zeros((10, 4)), np.array([0.0, 5.0])),
])
def test_invalid_training_data_is_refused(make):
    with pytest.raises(ValueError):
        make()


@pytest.mark.parametrize("changes", [
    {"epochs": 0}, {"points": -1}, {"p0": 0.0}, {"learning_rate": (1.0, -1.0)},
    {"q_nu": (1.0,)}, {"alpha_threshold": float("nan")}, {"warmup": -1},
    {"alpha_threshold": -0.1}, {"alpha_threshold": "0.05"}, {"annealing": "cosine"},
])
def test_invalid_settings_are_refused(changes):
    with pytest.raises(ValueError):
        TrainingSettings(**changes)


def test_data_of_another_architecture_is_refused(data):
    with pytest.raises(ValueError, match="networks"):
        train_bank(TrainingData(np.zeros((10, 3, 2)), np.zeros((10, 3))),
                   TrainingSettings.quick(), progress=False)


@pytest.mark.slow
def test_the_thesis_setting_trains_within_ten_minutes():
    big = synthetic_data(n_episodes=27, seed=2)    # 8100 samples, 8000 used
    _, report = train_bank(big, TrainingSettings(), progress=False)
    assert report.points == 8000 and report.epochs == 200
    assert report.seconds < 600.0
    assert np.all(report.rmse < 0.08)
