"""The Chapter 5 estimator bank: the networks of (5-14), their C export, and the bank as the
fault estimator of a flight-control system."""

from __future__ import annotations

import re
import subprocess

import casadi as ca
import numpy as np
import pytest

from codegen import VirtualMachineFunction, compile_function, export_function
from controllers.base import CasadiController
from controllers.smc import asmc_law
from estimation.rnn_estimator import (
    RNNArchitecture,
    RNNBank,
    RNNEstimator,
    bank_inputs,
    estimator_step_function,
    flight_inputs,
)
from models.references import Constant, Reference
from models.vehicle import qball_x4
from simulation.flight import SimulationConfig
from simulation.flight_control import ESTIMATE_SIGNAL, FlightControlSystem
from simulation.simulator import simulate

ARCH = RNNArchitecture()


def random_bank(seed: int = 0, scale: float = 0.5, arch: RNNArchitecture = ARCH) -> RNNBank:
    rng = np.random.default_rng(seed)
    return RNNBank(arch, rng.normal(0.0, scale, (arch.n_networks, arch.n_weights)),
                   input_offset=rng.normal(0.0, 0.1, (arch.n_networks, 2)),
                   input_scale=rng.uniform(0.5, 2.0, (arch.n_networks, 2)))


def random_inputs(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u = rng.uniform(0.2, 0.9, (n, 4))
    return bank_inputs(ARCH, u, rng.normal(0, 0.05, n), rng.normal(0, 0.05, n))


def numpy_bank(bank: RNNBank, inputs: np.ndarray) -> np.ndarray:
    """(5-14) written out in numpy, the thesis' weight order (neuron after neuron)."""
    n1, n2 = ARCH.hidden
    out = np.empty(inputs.shape[:2])
    for j, w in enumerate(bank.weights):
        w_h1 = w[:n1 * 12].reshape(n1, 12)
        w_h2 = w[n1 * 12:n1 * 12 + n2 * n1].reshape(n2, n1)
        w_o = w[n1 * 12 + n2 * n1:].reshape(1, n2)
        context = np.zeros(n1)
        for k, raw in enumerate(inputs[:, j]):
            x = (raw - bank.input_offset[j]) / bank.input_scale[j]
            context = 1.0 / (1.0 + np.exp(-w_h1 @ np.concatenate([context, x])))
            out[k, j] = (w_o @ (1.0 / (1.0 + np.exp(-w_h2 @ context))))[0]
    return out


# --------------------------------------------------------------------------------------------
# architecture and bank
# --------------------------------------------------------------------------------------------


def test_the_thesis_network_has_230_weights_in_its_printed_shapes():
    assert ARCH.weight_shapes == ((10, 12), (10, 10), (1, 10))
    assert ARCH.n_weights == 230
    assert ARCH.error_channels == ("theta", "theta", "phi", "phi")
    with_bias = RNNArchitecture(bias=True)
    assert with_bias.weight_shapes == ((10, 13), (10, 11), (1, 11))
    assert with_bias.n_weights == 251
    assert RNNArchitecture.from_dict(with_bias.to_dict()) == with_bias


@pytest.mark.parametrize("changes", [
    {"hidden": (10,)}, {"hidden": (10, 0)}, {"n_inputs": 0}, {"bias": "no"},
    {"error_channels": ("theta", "theta", "phi")}, {"error_channels": ("x",) * 4},
])
def test_an_invalid_architecture_is_refused(changes):
    with pytest.raises(ValueError):
        RNNArchitecture(**changes)


def test_the_bank_refuses_weights_of_another_shape_and_bad_scales():
    with pytest.raises(ValueError, match="weights"):
        RNNBank(ARCH, np.zeros((4, 229)))
    with pytest.raises(ValueError, match="finite"):
        RNNBank(ARCH, np.full((4, 230), np.nan))
    with pytest.raises(ValueError, match="input_scale"):
        RNNBank(ARCH, np.zeros((4, 230)), input_scale=np.zeros((4, 2)))


def test_weights_are_stacked_neuron_by_neuron():
    w = np.arange(230.0)
    bank = RNNBank(ARCH, [w] * 4)
    mats = bank.matrices(0)
    assert mats["W_h1"][0, :3].tolist() == [0.0, 1.0, 2.0]      # neuron 1's weights first
    assert mats["W_h1"][1, 0] == 12.0
    assert mats["W_h2"][0, 0] == 120.0 and mats["W_O"][0, 0] == 220.0


def test_the_bank_computes_5_14_with_the_context_feeding_the_first_layer():
    bank = random_bank()
    inputs = random_inputs(60)
    np.testing.assert_allclose(bank.estimate(inputs), numpy_bank(bank, inputs),
                               rtol=1e-12, atol=1e-12)
    # The context matters: the same input gives different outputs at different times.
    same = np.repeat(inputs[:1], 5, axis=0)
    assert np.ptp(bank.estimate(same)[:, 0]) > 1e-6


def test_the_step_function_is_one_step_of_the_whole_bank():
    fn = random_bank().step_function()
    assert fn.name_in() == ["inputs", "context"] and fn.name_out() == ["l_hat", "context_next"]
    assert (fn.size_in(0), fn.size_in(1)) == ((4, 2), (4, 10))
    assert (fn.size_out(0), fn.size_out(1)) == ((4, 1), (4, 10))


def test_estimate_resets_the_context_at_each_episode_start():
    bank = random_bank()
    inputs = random_inputs(40)
    joined = bank.estimate(inputs, episode_starts=[0, 25])
    np.testing.assert_array_equal(joined[:25], bank.estimate(inputs[:25]))
    np.testing.assert_array_equal(joined[25:], bank.estimate(inputs[25:]))
    assert not np.array_equal(joined[25:], bank.estimate(inputs)[25:])


def test_compiled_and_virtual_machine_estimates_agree():
    bank = random_bank()
    inputs = random_inputs(50)
    np.testing.assert_allclose(bank.estimate(inputs), bank.estimate(inputs, compiled=False),
                               rtol=1e-13, atol=1e-13)


def test_bank_inputs_pair_each_motor_with_its_attitude_error():
    u = np.array([[0.1, 0.2, 0.3, 1.4]])
    inputs = bank_inputs(ARCH, u, phi_error=[0.07], theta_error=[-0.02])
    np.testing.assert_array_equal(inputs[0], [[0.1, -0.02], [0.2, -0.02], [0.3, 0.07],
                                              [1.0, 0.07]])  # the command clipped as the ESC


# --------------------------------------------------------------------------------------------
# C
# --------------------------------------------------------------------------------------------


def _recorded_sequence(fn: ca.Function, inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Run the bank through CasADi's virtual machine: per step the call's input nonzeros
    (inputs then context) and output nonzeros (l_hat then context_next)."""
    vm = VirtualMachineFunction(fn)
    context = np.zeros((4, 10))
    cases, outputs = [], []
    for x in inputs:
        l_hat, context_next = vm(x, context)
        cases.append(np.concatenate([x.ravel(order="F"), context.ravel(order="F")]))
        outputs.append(np.concatenate([l_hat, context_next.ravel(order="F")]))
        context = context_next
    return np.array(cases), np.array(outputs)


def test_exported_c_equals_python_over_a_recorded_sequence(tmp_path):
    fn = random_bank(seed=3).step_function()
    cases, expected = _recorded_sequence(fn, random_inputs(300, seed=4))
    export_function(fn, tmp_path, testset=cases, description="Chapter 5 estimator bank.")
    subprocess.run(["make", "-s", "-C", str(tmp_path)], check=True, capture_output=True)
    run = subprocess.run([str(tmp_path / f"{fn.name()}_test")], check=True,
                         capture_output=True, text=True)
    lines = [line for line in run.stdout.splitlines() if line.startswith("case ")]
    assert len(lines) == 300
    got = np.array([[float(v) for v in re.findall(r"-?\d[\d.e+-]*", line.split(":", 1)[1])]
                    for line in lines])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    # The compiled library (what the simulator runs) follows its own context to the same.
    compiled = compile_function(fn)
    context = np.zeros((4, 10))
    for case, out in zip(cases, expected, strict=True):
        l_hat, context = compiled(case[:8].reshape(4, 2, order="F"), context)
        np.testing.assert_allclose(np.concatenate([l_hat, context.ravel(order="F")]), out,
                                   rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# the estimator
# --------------------------------------------------------------------------------------------


def _measurement(phi: float, theta: float) -> np.ndarray:
    y = np.zeros(12)
    y[6], y[7] = phi, theta
    return y


def _reference(phi_d: float, theta_d: float) -> np.ndarray:
    r = np.zeros((6, 3))
    r[3, 0], r[4, 0] = phi_d, theta_d
    r[3, 1] = r[4, 1] = 9.0   # rates: not tracking errors of the value
    return r


def test_the_estimator_feeds_commands_and_pitch_and_roll_errors_to_the_bank():
    bank = random_bank(scale=0.3)
    est = RNNEstimator(bank, vehicle=qball_x4())
    rng = np.random.default_rng(5)
    n = 30
    u = rng.uniform(0.3, 0.8, (n, 4))
    phi, theta = rng.normal(0, 0.05, n), rng.normal(0, 0.05, n)
    phi_d, theta_d = rng.normal(0, 0.05, n), rng.normal(0, 0.05, n)
    est.reset(0.0, _measurement(phi[0], theta[0]), _reference(phi_d[0], theta_d[0]), 4)
    raw = []
    for k in range(n):
        l_hat, diag = est.step(0.01 * k, _measurement(phi[k], theta[k]),
                               _reference(phi_d[k], theta_d[k]), u[k])
        assert diag["rnn_invalid_input"] == 0.0
        np.testing.assert_array_equal(l_hat, np.clip(diag["rnn_raw"], 0.0, 1.0))
        raw.append(diag["rnn_raw"])
    expected = bank.estimate(bank_inputs(ARCH, u, phi - phi_d, theta - theta_d))
    np.testing.assert_allclose(np.array(raw), expected, rtol=1e-12, atol=1e-12)


def test_the_estimate_is_clipped_to_the_unit_interval():
    arch = ARCH
    w = np.zeros((4, arch.n_weights))
    # Zero hidden weights: every hidden unit is sigmoid(0) = 0.5, so the output is 5 W_O.
    w[:, -arch.hidden[1]:] = [[4.0], [-4.0], [1.0], [0.1]]
    est = RNNEstimator(RNNBank(arch, w))
    l_hat, diag = est.step(0.0, np.zeros(12), np.zeros((6, 3)), np.full(4, 0.5))
    np.testing.assert_allclose(diag["rnn_raw"], [20.0, -20.0, 5.0, 0.5])
    np.testing.assert_allclose(l_hat, [1.0, 0.0, 1.0, 0.5])


@pytest.mark.parametrize("bad", ["u", "measurement", "reference", "inf"])
def test_a_non_finite_input_holds_the_previous_estimate_and_is_flagged(bad):
    est = RNNEstimator(random_bank(scale=0.3))
    y, r, u = _measurement(0.01, -0.02), _reference(0.0, 0.0), np.full(4, 0.6)
    est.reset(0.0, y, r, 4)
    for k in range(3):
        before, diag_before = est.step(0.01 * k, y, r, u)
    y_bad, r_bad, u_bad = y.copy(), r.copy(), u.copy()
    if bad == "u":
        u_bad[2] = np.nan
    elif bad == "measurement":
        y_bad[7] = np.nan
    elif bad == "reference":
        r_bad[3, 0] = np.nan
    else:
        u_bad[0] = np.inf
    held, diag = est.step(0.03, y_bad, r_bad, u_bad)
    assert diag["rnn_invalid_input"] == 1.0
    assert np.all(np.isfinite(held)) and np.all(np.isfinite(diag["rnn_raw"]))
    np.testing.assert_array_equal(held, before)
    np.testing.assert_array_equal(diag["rnn_raw"], diag_before["rnn_raw"])
    # The context was held too: the next valid step is the step the bad one replaced.
    twin = RNNEstimator(est.bank)
    twin.reset(0.0, y, r, 4)
    for k in range(4):
        expected, _ = twin.step(0.01 * k, y, r, u)
    after, _ = est.step(0.04, y, r, u)
    np.testing.assert_array_equal(after, expected)


def test_reset_starts_from_zero_context_and_a_healthy_estimate():
    est = RNNEstimator(random_bank(scale=0.3))
    y, r, u = _measurement(0.01, -0.02), _reference(0.0, 0.0), np.full(4, 0.6)
    first = [est.step(0.01 * k, y, r, u)[0] for k in range(3)]
    est.reset(0.0, y, r, 4)
    again = [est.step(0.01 * k, y, r, u)[0] for k in range(3)]
    np.testing.assert_array_equal(first, again)
    est.reset(0.0, y, r, 4)
    held, _ = est.step(0.0, y, r, np.full(4, np.nan))
    np.testing.assert_array_equal(held, np.ones(4))


def test_the_estimator_refuses_another_number_of_motors():
    from models.vehicle import coaxial_octorotor_vehicle

    with pytest.raises(ValueError, match="4 networks"):
        RNNEstimator(random_bank(), vehicle=coaxial_octorotor_vehicle())
    est = RNNEstimator(random_bank())
    with pytest.raises(ValueError, match="motors"):
        est.reset(0.0, np.zeros(12), np.zeros((6, 3)), 8)


def test_estimator_step_function_holds_its_state_on_nan():
    fn = estimator_step_function(random_bank())
    state = np.arange(48.0)
    held, invalid = fn(np.full(4, np.nan), np.zeros(2), state)
    assert float(invalid) == 1.0
    np.testing.assert_array_equal(np.asarray(held).ravel(), state)


def test_the_estimator_flies_as_the_third_stage_of_a_flight_control_system():
    quad = qball_x4()
    bank = random_bank(scale=0.3)
    system = FlightControlSystem(CasadiController(asmc_law(quad), 1e-3),
                                 estimator=RNNEstimator(bank, vehicle=quad))
    reference = Reference(theta=Constant(0.02), phi=Constant(-0.01))
    result = simulate(quad, system, SimulationConfig(duration=0.05), reference=reference)
    raw = result.signals["rnn_raw"]
    assert raw.shape == (len(result.t), 4) and np.all(np.isfinite(raw))
    np.testing.assert_array_equal(result.signals[ESTIMATE_SIGNAL], np.clip(raw, 0.0, 1.0))
    assert np.all(result.signals["rnn_invalid_input"] == 0.0)
    # The log of the flight gives back the estimator's inputs (training data from flights).
    inputs = flight_inputs(ARCH, result.command, result.state[:, :12], result.reference,
                           u0=result.state[0, 12:])
    assert np.ptp(inputs[:, 0, 1]) > 0 and np.ptp(inputs[:, 2, 1]) > 0
    np.testing.assert_allclose(bank.estimate(inputs), raw, rtol=1e-12, atol=1e-12)
