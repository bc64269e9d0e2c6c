"""Does motor-lag-aware allocation restore the sliding-mode designs on 15 rad/s motors?

The project's finding (docs/theory.md, "Chapter 3 controllers", "Chapter 6 controllers"): with
Table 3.1's 15 rad/s motor lag the thesis' gains are unstable inside the boundary layer (NSMC:
a ~1 degree limit cycle at ~24 rad/s, ASMC drifts; Ch6: NSMCA a limit cycle, ASMCA drifts).
The studies ``ch3-case1-lag-aware`` and ``ch6-case2-lag-aware`` (:mod:`studies.lag_aware`) fly
the designs; this script flies the scenarios and designs of those studies,

- ch3-case1's scenario (Qball-X4, 8 N motors, pitch pre-filter steps, 20 % loss on motor 1 at
  14 s) with NSMC (motor output), NSMCv/wpi and NSMCv/lagaware;
- ch6-case2's "info" scenario (octorotor, motor 1 fails and motor 5 loses 40 % at 14 s, the
  allocator told of motor 1 only) with ASMCA and NSMCA, each with wpi and lagaware;

and, beyond the studies, the same designs with wpi on 100 rad/s motors (the studies' second
plant) for context, a sweep of the lag-aware model's bandwidth against the true 15 rad/s (model
error), slower motors, and the time per allocation call on 1000 seeded octorotor demands
(Python; generated C where there is one).

Reported per flight: completed (or when control was lost), pitch RMSE after the fault, the
pitch limit cycle over 25-30 s (:data:`studies.lag_aware.LIMIT_CYCLE_WINDOW`,
:func:`studies.metrics.limit_cycle`: half the peak-to-peak of the pitch error after the last
step has settled, and the frequency of its largest spectral peak), the command chattering after
the fault and the mean allocation time in the loop.

Usage::

    python benchmarks/lag_aware_study.py [--duration 30] [--calls 1000] [--skip-timing]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Iterable
from dataclasses import replace
from typing import Any

import numpy as np

from allocation import AllocationProblem, CompiledAllocator, make_allocator
from allocation.registry import parse_label
from controllers.base import CasadiController
from models.vehicle import coaxial_octorotor_vehicle
from simulation.flight import SimulationConfig
from studies.designs import Design, parse_design
from studies.lag_aware import CH3_LAG_AWARE, CH6_LAG_AWARE, LIMIT_CYCLE_WINDOW
from studies.metrics import chattering, limit_cycle, rmse
from studies.runner import fly
from studies.scenario import Scenario

#: The studies' scenarios: ch3-case1 and ch6-case2 "info" on 15 rad/s motors (the latter
#: named "info-lag15" in the tables, beside its 100 rad/s twin "info-lag100").
CH3_CASE1 = CH3_LAG_AWARE.scenarios[0]
CH6_INFO = CH6_LAG_AWARE.scenarios[0].variant("info-lag15")


class _Timed:
    """An allocator that records the wall time of its calls."""

    def __init__(self, allocator: Any) -> None:
        self.allocator = allocator
        self.times: list[float] = []

    def allocate(self, v_d: np.ndarray, u_prev: np.ndarray | None = None) -> Any:
        t0 = time.perf_counter()
        result = self.allocator.allocate(v_d, u_prev)
        self.times.append(time.perf_counter() - t0)
        return result

    def set_health(self, l_c: np.ndarray) -> None:
        self.allocator.set_health(l_c)

    def describe(self) -> dict[str, Any]:
        return self.allocator.describe()


def fly_design(scenario: Scenario, design: Design | str, *, duration: float | None = None,
               **allocator_options: Any) -> dict[str, Any]:
    """Fly ``design`` (or its label, ``LAW`` or ``LAW/allocator``) on ``scenario``; the
    lag-aware allocator gets the plant's bandwidth unless ``allocator_options`` say
    otherwise."""
    vehicle = scenario.vehicle.build()
    if isinstance(design, str):
        design = parse_design(design)
    controller = CasadiController(design.build_law(vehicle), 1e-3)
    allocator = None
    if design.allocator is not None:
        a = vehicle.actuators
        problem = AllocationProblem(vehicle.effectiveness, a.u_min, a.u_max)
        name, _ = parse_label(design.allocator)
        if name == "lagaware" and "-" not in design.allocator:
            allocator_options = {"bandwidth": a.bandwidth, **allocator_options}
        allocator = _Timed(make_allocator(design.allocator, problem, **allocator_options))
    t0 = time.perf_counter()
    result = fly(vehicle, controller, allocator,
                 SimulationConfig(duration=duration or scenario.duration, control_rate=1000.0),
                 reference=scenario.build_reference(),
                 faults=scenario.fault_schedule(vehicle.n_motors),
                 information=scenario.information, loss=scenario.loss)
    wall = time.perf_counter() - t0
    amplitude, frequency = limit_cycle(result, "theta", *LIMIT_CYCLE_WINDOW)
    meta = result.metadata
    return {
        "scenario": scenario.name, "design": design.label,
        "options": ", ".join(f"{k}={v:g}" for k, v in allocator_options.items()) or "-",
        "completed": bool(meta["completed"]), "lost_at_s": meta["lost_control_at"],
        "pitch_rmse_after_fault_deg": math.degrees(rmse(result, "theta",
                                                        t0=scenario.fault_time)),
        "limit_cycle_deg": amplitude, "limit_cycle_rad_s": frequency,
        "chattering_after_fault": chattering(result, t0=scenario.fault_time),
        "alloc_us": (1e6 * float(np.mean(allocator.times))
                     if allocator is not None and allocator.times else math.nan),
        "wall_s": wall,
    }


def fly_ch3(designs: Iterable[Design | str] = CH3_LAG_AWARE.designs,
            **options: Any) -> list[dict[str, Any]]:
    """ch3-case1's scenario on 15 rad/s motors (the designs of ``ch3-case1-lag-aware`` by
    default)."""
    return [fly_design(CH3_CASE1, design, **options) for design in designs]


def fly_ch6(designs: Iterable[Design | str] = CH6_LAG_AWARE.designs,
            **options: Any) -> list[dict[str, Any]]:
    """ch6-case2's "info" scenario on 15 rad/s motors (the designs of ``ch6-case2-lag-aware``
    by default)."""
    return [fly_design(CH6_INFO, design, **options) for design in designs]


def table(rows: list[dict[str, Any]]) -> str:
    """The flight rows as a markdown table."""
    lines = ["| scenario | design | options | completed | pitch RMSE after fault, deg | "
             "limit cycle, deg | at, rad/s | chattering after fault, 1/s | alloc us/call |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        done = "yes" if r["completed"] else f"lost at {r['lost_at_s']:.2f} s"
        amplitude = r["limit_cycle_deg"]
        # Below 1e-3 degree there is no cycle to speak of: no frequency.
        frequency = f"{r['limit_cycle_rad_s']:.1f}" if amplitude >= 1e-3 else "-"
        alloc = "-" if math.isnan(r["alloc_us"]) else f"{r['alloc_us']:.0f}"
        lines.append(f"| {r['scenario']} | {r['design']} | {r['options']} | {done} | "
                     f"{r['pitch_rmse_after_fault_deg']:.4f} | {amplitude:.2g} | "
                     f"{frequency} | {r['chattering_after_fault']:.3f} | {alloc} |")
    return "\n".join(lines)


def demands(n: int, scale: float, rng: np.random.Generator) -> np.ndarray:
    """Hover plus random moments, as benchmarks/bench_alloc.py draws them."""
    hover = np.array([1.7 * 9.8, 0.0, 0.0, 0.0])
    spread = np.array([3.0, 0.4, 0.4, 0.08]) * np.array([1.0, scale, scale, scale])
    return hover + rng.uniform(-1.0, 1.0, (n, 4)) * spread


def time_calls(calls: int, seed: int) -> str:
    """Median and 99th-percentile time per call on ``calls`` seeded octorotor demands, each
    call given the previous command (the lag-aware allocator's estimate runs on)."""
    B = coaxial_octorotor_vehicle().effectiveness
    problem = AllocationProblem(B, 0.0, 1.0)
    vs = demands(calls, 1.0, np.random.default_rng(seed))
    rows: list[tuple[str, Any]] = [
        ("wls (reference)", lambda: make_allocator("wls", problem)),
        ("dyn (W2 = 10)", lambda: make_allocator("dyn", problem)),
        ("dyn, per-motor W2 (10 upper, 0.1 lower)",
         lambda: make_allocator("dyn", problem, W2=np.r_[np.full(4, 10.0), np.full(4, 0.1)])),
        ("compiled-dyn (generated C through CompiledAllocator.allocate)",
         lambda: CompiledAllocator(problem, method="dyn")),
    ]
    for horizon in (1, 3, 5):
        rows.append((f"lagaware N={horizon} active set",
                     lambda n=horizon: make_allocator("lagaware", problem, horizon=n)))
    rows.append(("lagaware N=3 daqp",
                 lambda: make_allocator("lagaware", problem, horizon=3, solver="daqp")))
    rows.append(("lagaware N=3 osqp",
                 lambda: make_allocator("lagaware", problem, horizon=3, solver="osqp")))
    lines = [f"Time per call, {calls} seeded octorotor demands (hover plus uniform moments), "
             "previous command passed. Each demand is a jump, so the lag-aware plans are "
             "bang-bang (about 9 active-set iterations a call); in flight they take one.", "",
             "| allocator | median us | p99 us |", "|---|---|---|"]
    for name, build in rows:
        allocator = build()
        allocator.allocate(vs[0])
        u_prev, times = None, np.empty(calls)
        for i, v in enumerate(vs):
            t0 = time.perf_counter()
            u_prev = allocator.allocate(v, u_prev).u
            times[i] = time.perf_counter() - t0
        lines.append(f"| {name} | {1e6 * np.median(times):.1f} | "
                     f"{1e6 * np.percentile(times, 99):.1f} |")
    lines += _time_generated_lag_aware(problem, vs)
    return "\n".join(lines)


def _time_generated_lag_aware(problem: AllocationProblem, vs: np.ndarray) -> list[str]:
    """The generated C of the lag-aware form, its estimate run in Python around it."""
    from codegen import compile_function

    lines = []
    for horizon in (1, 3, 5):
        lag = make_allocator("lagaware", problem, horizon=horizon)
        compiled = compile_function(lag.casadi_function())
        k, m = problem.k, problem.m
        flat = np.concatenate((np.zeros(k), np.ones(m), problem.umin, problem.umax,
                               np.full(m, 0.5), np.full(m, 0.5)))
        x = np.full(m, 0.5)
        u = x.copy()
        times = np.empty(len(vs))
        for i, v in enumerate(vs):
            x = x + (1.0 - lag.a) * (u - x)
            flat[:k], flat[k + 3 * m:k + 4 * m], flat[k + 4 * m:] = v, u, x
            t0 = time.perf_counter()
            u = np.array(compiled.call_flat(flat)[:m])
            times[i] = time.perf_counter() - t0
        lines.append(f"| lagaware N={horizon} generated C (stacked WLS active set), raw call | "
                     f"{1e6 * np.median(times):.1f} | {1e6 * np.percentile(times, 99):.1f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--calls", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-timing", action="store_true")
    opts = parser.parse_args(argv)
    d = opts.duration
    print("## Flights on 15 rad/s motors\n")
    rows = fly_ch3(duration=d) + fly_ch6(duration=d)
    print(table(rows))
    print("\n## Context: the same with wpi on 100 rad/s motors\n")
    fast3 = CH3_CASE1.variant("lag100", vehicle=replace(CH3_CASE1.vehicle, bandwidth=100.0))
    fast6 = CH6_INFO.variant("info-lag100", vehicle=replace(CH6_INFO.vehicle, bandwidth=100.0))
    print(table([fly_design(fast3, "NSMC", duration=d), fly_design(fast3, "NSMCv/wpi", duration=d),
                 fly_design(fast6, "ASMCA/wpi", duration=d),
                 fly_design(fast6, "NSMCA/wpi", duration=d)]))
    print("\n## Model error: the lag-aware model's bandwidth against the true 15 rad/s\n")
    sweep = [fly_design(CH3_CASE1, "NSMCv/lagaware", duration=d, bandwidth=w)
             for w in (7.5, 10.0, 12.0, 18.0, 22.5, 30.0, 60.0, 120.0, 240.0)]
    sweep += [fly_design(CH6_INFO, "ASMCA/lagaware", duration=d, bandwidth=w)
              for w in (10.0, 12.0, 18.0, 22.5)]
    sweep += [fly_design(CH3_CASE1, "NSMCv/lagaware", duration=d, horizon=1),
              fly_design(CH3_CASE1, "NSMCv/lagaware", duration=d, horizon=5)]
    print(table(sweep))
    print("\n## Margin: slower motors (ch3-case1, model bandwidth matched)\n")
    slow = []
    for w in (10.0, 7.5, 5.0):
        plant = CH3_CASE1.variant(f"lag{w:g}", vehicle=replace(CH3_CASE1.vehicle, bandwidth=w))
        slow += [fly_design(plant, "NSMCv/wpi", duration=d),
                 fly_design(plant, "NSMCv/lagaware", duration=d)]
    print(table(slow))
    if not opts.skip_timing:
        print("\n## Time per call\n")
        print(time_calls(opts.calls, opts.seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
