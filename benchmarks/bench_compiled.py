"""Per-call overhead: plain CasADi call vs. models.compiled (``__call__`` and ``call_flat``).

The benchmarked function is a standalone 16-state quadrotor-like RK4 step built from SX
expressions (sin/cos attitude kinematics, motor first-order lag, rotor health scaling,
wind/force disturbances), with inputs ``x[16], u[4], health[4], dist[6], param[4], dt``.

Usage::

    PYTHONPATH=. python benchmarks/bench_compiled.py --calls 20000
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable

import casadi as ca
import numpy as np

from models.compiled import CompiledFunction, compile_function


def quad_rk4_step() -> ca.Function:
    """A 16-state quadrotor-like RK4 step (position, velocity, Euler angles, rates, motors)."""
    x = ca.SX.sym("x", 16)
    u = ca.SX.sym("u", 4)
    health = ca.SX.sym("health", 4)
    dist = ca.SX.sym("dist", 6)
    param = ca.SX.sym("param", 4)  # mass, arm length, thrust coeff, motor time constant
    dt = ca.SX.sym("dt")
    mass, arm, kf, tau = param[0], param[1], param[2], param[3]
    inertia = ca.vertcat(0.0082, 0.0082, 0.0149)

    def ode(s: ca.SX) -> ca.SX:
        vel, ang, rate, motor = s[3:6], s[6:9], s[9:12], s[12:16]
        phi, theta, psi = ang[0], ang[1], ang[2]
        cphi, sphi, cth, sth, cpsi, spsi = (
            ca.cos(phi), ca.sin(phi), ca.cos(theta), ca.sin(theta), ca.cos(psi), ca.sin(psi)
        )  # fmt: skip
        thrusts = kf * health * motor**2
        total = ca.sum1(thrusts)
        body_z = ca.vertcat(
            cpsi * sth * cphi + spsi * sphi, spsi * sth * cphi - cpsi * sphi, cth * cphi
        )
        acc = total / mass * body_z + dist[0:3] / mass - ca.vertcat(0, 0, 9.81) - 0.05 * vel
        torque = (
            ca.vertcat(
                arm * (thrusts[1] - thrusts[3]),
                arm * (thrusts[2] - thrusts[0]),
                0.016 * (thrusts[0] - thrusts[1] + thrusts[2] - thrusts[3]),
            )
            + dist[3:6]
        )
        gyro = ca.cross(rate, inertia * rate)
        rate_dot = (torque - gyro) / inertia
        ang_dot = ca.vertcat(
            rate[0] + (sphi * rate[1] + cphi * rate[2]) * sth / cth,
            cphi * rate[1] - sphi * rate[2],
            (sphi * rate[1] + cphi * rate[2]) / cth,
        )
        motor_dot = (u - motor) / tau
        return ca.vertcat(vel, acc, ang_dot, rate_dot, motor_dot)

    k1 = ode(x)
    k2 = ode(x + dt / 2 * k1)
    k3 = ode(x + dt / 2 * k2)
    k4 = ode(x + dt * k3)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function(
        "quad_rk4",
        [x, u, health, dist, param, dt],
        [x_next],
        ["x", "u", "health", "dist", "param", "dt"],
        ["x_next"],
    )


def per_call_us(fun: Callable[[], object], calls: int, repeats: int = 5) -> float:
    """Median over ``repeats`` runs of the mean time per call, in microseconds."""
    fun()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(calls):
            fun()
        times.append((time.perf_counter() - t0) / calls)
    return statistics.median(times) * 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000, help="calls per timing run")
    parser.add_argument("--cache-dir", default=None, help="library cache (default: temp dir)")
    opts = parser.parse_args(argv)

    fn = quad_rk4_step()
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0, 0.1, 12), np.full(4, 400.0)])
    args = (x, np.full(4, 420.0), np.array([1.0, 0.6, 1.0, 1.0]), rng.normal(0, 0.2, 6),
            np.array([1.2, 0.17, 1.8e-5, 0.03]), 0.002)  # fmt: skip
    flat = np.concatenate([np.ravel(a) for a in args])

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        cf = compile_function(fn, cache_dir=opts.cache_dir or tmp)
        t_build = time.perf_counter() - t0
        if not isinstance(cf, CompiledFunction):
            print("compilation failed; timing the VM fallback instead", file=sys.stderr)
        ref = np.asarray(fn(*args)).ravel()
        err = np.max(np.abs(cf(*args) - ref) / (1.0 + np.abs(ref)))

        n = opts.calls
        plain = per_call_us(lambda: fn(*args), max(n // 10, 100))  # ~10x slower: fewer calls
        wrapped = per_call_us(lambda: cf(*args), n)
        low = per_call_us(lambda: cf.call_flat(flat), n)

    print(f"function: {fn.name()}  nnz_in={fn.nnz_in()}  nnz_out={fn.nnz_out()}  "
          f"build+load: {t_build * 1e3:.0f} ms  max rel. diff vs VM: {err:.1e}")  # fmt: skip
    print(f"{'method':<32}{'us/call':>10}{'plain/this':>12}")
    for label, t in [
        ("casadi Function (numpy in)", plain),
        ("CompiledFunction.__call__", wrapped),
        ("CompiledFunction.call_flat", low),
    ]:
        print(f"{label:<32}{t:>10.2f}{plain / t:>11.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
