"""Per-call cost of the plant's RK4 step: plain CasADi call vs. the compiled callable.

Times, side by side in one run, the real plant step functions of the toolkit (the Qball-X4 and
the coaxial octorotor, ``Vehicle.step``) called (a) as a plain ``casadi.Function`` with numpy
inputs, (b) through ``CompiledFunction.__call__`` and (c) through ``call_flat``; and the
open-loop simulation throughput as a real-time factor.

Usage::

    python benchmarks/bench_compiled.py [--calls 20000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np

from codegen import CompiledFunction, compile_function
from controllers.open_loop import OpenLoop
from models.trim import hover_trim
from models.vehicle import Vehicle, coaxial_octorotor_vehicle, qball_x4
from simulation.flight import SimulationConfig
from simulation.simulator import simulate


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


def bench_vehicle(vehicle: Vehicle, calls: int, cache_dir: str) -> list[tuple[str, float]]:
    """Rows (label, µs per call) for one vehicle's plant step."""
    fn = vehicle.step(1)
    trim = hover_trim(vehicle)
    rng = np.random.default_rng(0)
    x = trim.state + np.concatenate([rng.normal(0, 0.05, 12), np.zeros(vehicle.n_motors)])
    args = (x, trim.command, np.ones(vehicle.n_motors), rng.normal(0, 0.1, 6),
            vehicle.nominal_uncertain, 1e-3)
    flat = np.concatenate([np.ravel(a) for a in args])
    cf = compile_function(fn, cache_dir=cache_dir)
    if not isinstance(cf, CompiledFunction):
        print("compilation failed; timing the VM fallback instead", file=sys.stderr)
    ref = np.asarray(fn(*args)).ravel()
    err = np.max(np.abs(cf(*args) - ref))
    print(f"{vehicle.name}: {fn.name()} nnz_in={fn.nnz_in()} nnz_out={fn.nnz_out()} "
          f"max |compiled - VM| = {err:.1e}")
    return [
        ("casadi Function (numpy in)", per_call_us(lambda: fn(*args), max(calls // 10, 100))),
        ("CompiledFunction.__call__", per_call_us(lambda: cf(*args), calls)),
        ("CompiledFunction.call_flat", per_call_us(lambda: cf.call_flat(flat), calls)),
    ]


def realtime_factor(vehicle: Vehicle, compiled: bool, duration: float) -> float:
    """Simulated seconds per wall-clock second of an open-loop hover at 1 kHz."""
    trim = hover_trim(vehicle)
    config = SimulationConfig(duration=duration, compiled=compiled)
    simulate(vehicle, OpenLoop(trim.command), SimulationConfig(0.01, compiled=compiled))
    t0 = time.perf_counter()
    simulate(vehicle, OpenLoop(trim.command), config, initial_state=trim.state)
    return duration / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000, help="calls per timing run")
    parser.add_argument("--duration", type=float, default=5.0, help="simulated seconds")
    opts = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        for vehicle in (qball_x4(), coaxial_octorotor_vehicle()):
            rows = bench_vehicle(vehicle, opts.calls, tmp)
            plain = rows[0][1]
            print(f"  {'method':<30}{'us/call':>10}{'plain/this':>12}")
            for label, t in rows:
                print(f"  {label:<30}{t:>10.2f}{plain / t:>11.1f}x")
    print("open-loop simulation at 1 kHz (real-time factor = simulated s per wall s):")
    for vehicle in (qball_x4(), coaxial_octorotor_vehicle()):
        fast = realtime_factor(vehicle, True, opts.duration)
        slow = realtime_factor(vehicle, False, opts.duration / 5)
        print(f"  {vehicle.name:<12} compiled {fast:7.1f}x   casadi VM {slow:7.1f}x   "
              f"ratio {fast / slow:5.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
