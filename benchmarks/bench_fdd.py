"""Chapter 5 estimator bank: EKF training time and per-step inference cost.

Training runs :func:`estimation.ekf_training.train_bank` on synthetic flights (per motor a
first-order loop under PI control whose actuator loses effectiveness, as in
``tests/estimation/synthetic_task.py``): the quick setting, the thesis' setting (200 epochs x
8000 points x 4 networks), and the worst case of that setting, every sample updating
(``alpha_threshold = 0``), timed over a few epochs and extrapolated to 200. How much of the
training is updates depends on the data: the ``|alpha| > 0.05`` rule skips the samples the
network already fits.

The EKF update is then timed per sample four ways, every sample updating: the training loop
as built (a Python loop, one compiled CasADi call for output, truncated-BPTT Jacobian and
context, then BLAS ``dsymv``/``dsyr`` on the symmetric covariance), the same loop with the
Jacobian from CasADi's virtual machine, and the whole update as one CasADi function
(:func:`~estimation.ekf_training.ekf_update_function`: forward pass, Jacobian, gain,
covariance) compiled and on the virtual machine, each extrapolated to 6.4 million updates.

Inference: one bank step compiled (``call_flat``, and the ``__call__`` with arrays), the
estimator's whole period (:class:`~estimation.rnn_estimator.RNNEstimator.step`), the step on
CasADi's virtual machine, a numpy implementation of (5-14), and the exported C package's own
``--bench`` (ns per call, no Python).

Usage::

    python benchmarks/bench_fdd.py [--no-full] [--worst-epochs 3] [--samples 400]
"""

from __future__ import annotations

import argparse
import re
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.linalg import blas
from threadpoolctl import threadpool_limits

from codegen import VirtualMachineFunction, compile_function, export_function
from estimation.ekf_training import (
    TrainingData,
    TrainingSettings,
    ekf_forward_function,
    ekf_update_function,
    train_bank,
)
from estimation.rnn_estimator import RNNArchitecture, RNNBank, RNNEstimator

ARCH = RNNArchitecture()
FULL_UPDATES = 200 * 8000 * 4


def synthetic_data(n_episodes: int, length: int = 300, seed: int = 1,
                   dt: float = 0.02) -> TrainingData:
    """Four PI-controlled first-order loops per flight; loss of effectiveness (5-26) at a
    random time, abrupt or incipient, to a level in [0.3, 1]; the four motors at once."""
    rng = np.random.default_rng(seed)
    a, b, w, kp, ki = 1.0, 8.0, 0.25, 1.5, 4.0
    inputs = np.zeros((n_episodes * length, 4, 2))
    targets = np.ones((n_episodes * length, 4))
    t = np.arange(length) * dt
    for e in range(n_episodes):
        t_fault = rng.uniform(0.2, 0.6, 4) * length * dt
        level = rng.uniform(0.3, 1.0, 4)
        rate = np.where(rng.random(4) < 0.5, 50.0, rng.uniform(0.5, 2.0, 4))
        gamma = (1 - level) * (1 - np.exp(-rate * np.maximum(t[:, None] - t_fault, 0.0)))
        x, z, r = np.zeros(4), np.zeros(4), np.zeros(4)
        for k in range(length):
            if k % 75 == 0:
                r = rng.uniform(-0.05, 0.05, 4)
            error = x - r
            u = np.clip(w - kp * error + ki * z, 0.0, 1.0)
            z -= dt * error
            inputs[e * length + k, :, 0], inputs[e * length + k, :, 1] = u, error
            targets[e * length + k] = 1.0 - gamma[k]
            x = x + dt * (-a * x + b * ((1.0 - gamma[k]) * u - w)) + rng.normal(0, 1e-3, 4)
    return TrainingData(inputs, targets, np.arange(n_episodes) * length)


def best_of(fn, n: int, blocks: int = 3) -> float:
    """Seconds per call: the best of ``blocks`` blocks of ``n`` calls."""
    fn()
    best = np.inf
    for _ in range(blocks):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


# --------------------------------------------------------------------------------------------
# training
# --------------------------------------------------------------------------------------------


def bench_training(full: bool, worst_epochs: int) -> None:
    data = synthetic_data(n_episodes=27)   # 8100 samples
    print(f"training data: {data.n_samples} samples, {len(data.episode_starts)} flights")
    _, rep = train_bank(data, TrainingSettings.quick(), progress=False)
    print(f"  quick ({rep.epochs} epochs x {rep.points} points x 4): {rep.seconds:6.1f} s, "
          f"RMSE {np.round(rep.rmse, 3).tolist()} (untrained "
          f"{np.round(rep.initial_rmse, 3).tolist()})")
    if full:
        _, rep = train_bank(data, TrainingSettings(), progress=True)
        share = rep.updates.sum() / (rep.updates.sum() + rep.skipped.sum())
        print(f"  thesis (200 x 8000 x 4):            {rep.seconds:6.1f} s, "
              f"{100 * share:.1f} % of the samples updated, RMSE "
              f"{np.round(rep.rmse, 3).tolist()}")
    settings = TrainingSettings(epochs=worst_epochs, alpha_threshold=0.0)
    _, rep = train_bank(data, settings, progress=False)
    per_epoch = rep.seconds / worst_epochs
    print(f"  worst case, every sample updating:  {per_epoch:6.2f} s per epoch over "
          f"{worst_epochs} epochs -> {200 * per_epoch:6.1f} s for 200 epochs "
          f"({1e6 * rep.seconds / rep.updates.sum():.1f} us per update)")


def bench_update(samples: int) -> None:
    rng = np.random.default_rng(0)
    s = ARCH.n_weights
    w0 = rng.normal(0, 0.1, s)
    x = rng.normal(0, 1, (samples, 2))
    d = rng.uniform(0.2, 1.0, samples)
    forward = ekf_forward_function(ARCH)

    def python_loop(fn) -> float:
        p = np.asfortranarray(100.0 * np.eye(s))
        diag = p.reshape(-1, order="F")[::s + 1]
        buf = np.zeros(s + 10 + 5)
        buf[:s] = w0
        v = np.empty(s)
        t0 = time.perf_counter()
        for k in range(samples):
            buf[s + 10:s + 12] = x[k - 1] if k else 0.0
            buf[s + 12:s + 14] = x[k]
            out = fn.call_flat(buf)
            alpha = d[k] - out[0]
            f = out[1:1 + s]
            blas.dsymv(1.0, p, f, lower=1, y=v, overwrite_y=1)
            g = 1.0 / (f @ v + 100.0)
            buf[:s] += alpha * g * v
            blas.dsyr(-g, v, lower=1, a=p, overwrite_a=1)
            diag += 1e-2
            buf[s:s + 10] = out[1 + s:]
        return (time.perf_counter() - t0) / samples

    def casadi_update(fn) -> float:
        w, p, c2 = w0.copy(), 100.0 * np.eye(s), np.zeros(10)
        t0 = time.perf_counter()
        for k in range(samples):
            w, p, c2, *_ = fn(w, p, c2, x[k - 1] if k else np.zeros(2), x[k], 0.0, d[k], 1.0,
                              1.0, 1e-2, 100.0, 0.0)
        return (time.perf_counter() - t0) / samples

    print(f"EKF update per sample, every sample updating ({samples} samples), "
          f"extrapolated to {FULL_UPDATES / 1e6:.1f} M updates:")
    with threadpool_limits(limits=1, user_api="blas"):
        rows = [
            ("python loop, compiled CasADi Jacobian + BLAS (built)",
             python_loop(compile_function(forward))),
            ("python loop, CasADi VM Jacobian + BLAS",
             python_loop(VirtualMachineFunction(forward))),
            ("ekf_update_function compiled (one call per update)",
             casadi_update(compile_function(ekf_update_function(ARCH)))),
            ("ekf_update_function on CasADi's VM",
             casadi_update(VirtualMachineFunction(ekf_update_function(ARCH)))),
        ]
    for name, sec in rows:
        print(f"  {name:55s} {1e6 * sec:8.1f} us  -> {FULL_UPDATES * sec / 60:7.1f} min")


# --------------------------------------------------------------------------------------------
# inference
# --------------------------------------------------------------------------------------------


def numpy_step(bank: RNNBank):
    mats = [bank.matrices(j) for j in range(4)]
    context = np.zeros((4, 10))

    def step(inputs: np.ndarray) -> np.ndarray:
        out = np.empty(4)
        for j, m in enumerate(mats):
            xj = (inputs[j] - bank.input_offset[j]) / bank.input_scale[j]
            context[j] = 1.0 / (1.0 + np.exp(-m["W_h1"] @ np.concatenate([context[j], xj])))
            out[j] = (m["W_O"] @ (1.0 / (1.0 + np.exp(-m["W_h2"] @ context[j]))))[0]
        return out

    return step


def bench_inference(n: int) -> None:
    rng = np.random.default_rng(0)
    bank = RNNBank(ARCH, rng.normal(0, 0.3, (4, ARCH.n_weights)))
    fn = bank.step_function()
    compiled = bank.compiled_step()
    vm = VirtualMachineFunction(fn)
    est = RNNEstimator(bank)
    flat = rng.uniform(0, 1, compiled.nnz_in)
    inputs, context = rng.uniform(0, 1, (4, 2)), np.zeros((4, 10))
    y, r, u = np.zeros(12), np.zeros((6, 3)), np.full(4, 0.55)
    step = numpy_step(bank)
    print("bank inference per step (4 networks):")
    rows = [
        ("compiled step, call_flat", best_of(lambda: compiled.call_flat(flat), n)),
        ("compiled step, __call__(inputs, context)", best_of(lambda: compiled(inputs, context),
                                                             n)),
        ("RNNEstimator.step (whole period, compiled)", best_of(lambda: est.step(0.0, y, r, u),
                                                               n)),
        ("CasADi VM step", best_of(lambda: vm(inputs, context), max(n // 10, 1))),
        ("numpy (5-14)", best_of(lambda: step(inputs), max(n // 10, 1))),
    ]
    for name, sec in rows:
        print(f"  {name:45s} {1e6 * sec:8.2f} us")
    with tempfile.TemporaryDirectory() as tmp:
        export_function(fn, tmp, testset=rng.uniform(0, 1, (50, fn.nnz_in())))
        subprocess.run(["make", "-s", "-C", tmp], check=True, capture_output=True)
        out = subprocess.run([str(Path(tmp) / f"{fn.name()}_test"), "--bench", "--reps", "2000"],
                             check=True, capture_output=True, text=True).stdout
        mean = re.search(r"mean ([\d.]+) ns/call", out)
        print(f"  {'exported C (-O2), no Python':45s} {float(mean.group(1)) / 1e3:8.2f} us")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--no-full", action="store_true", help="skip the 200-epoch training")
    parser.add_argument("--worst-epochs", type=int, default=3)
    parser.add_argument("--samples", type=int, default=400, help="samples per update timing")
    parser.add_argument("--steps", type=int, default=20000, help="calls per inference timing")
    args = parser.parse_args()
    bench_inference(args.steps)
    bench_update(args.samples)
    bench_training(not args.no_full, args.worst_epochs)


if __name__ == "__main__":
    main()
