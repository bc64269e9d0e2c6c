"""Per-step cost of the closed loop, stepwise against fused, for each generated allocator.

Flies Chapter 6 case 2 (a) (ASMCA on the octorotor, motor 1 fails and motor 5 loses 40 % at
14 s, the allocator told of motor 1 only), 30 s at 1 kHz, with the compiled controller and the
generated allocator (``CompiledAllocator``: wpi, rpi, wls, qp), once with the stepwise engine
and once with the fused one (``simulate(..., engine="fused")``), in one process, after a
warm-up run of each (which compiles and caches). Reports, in µs per control step: the whole
``simulate`` call of each engine (tabulation, trim and packaging included), the fused engine's
C loop alone, the speed-ups, and whether the two runs are identical. Then Chapter 5's active
FTC (ASMC5 told the health, Qball-X4, the first scenario of ``ch5-active-ftc`` at its full
length) with its fault estimator in the loop: the shipped RNN bank (sampled and smoothed), the
Kalman filter (oracle), and the true health without an estimator. Run with ``make bench``.
"""

from __future__ import annotations

import time

import numpy as np

from allocation import AllocationProblem
from allocation.compiled_allocator import CompiledAllocator
from codegen.loop import LoopLibrary
from controllers.base import CasadiController
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.simulator import simulate
from studies.ch6 import CASE2
from studies.designs import parse_design

METHODS = ("wpi", "rpi", "wls", "qp")
DURATION = 30.0
REPEATS = 5

_loop_seconds = [0.0]
_run = LoopLibrary.run


def _timed_run(self, io):
    start = time.perf_counter()
    try:
        return _run(self, io)
    finally:
        _loop_seconds[0] += time.perf_counter() - start


LoopLibrary.run = _timed_run  # the C loop's own time, for this benchmark only


def _best(fly, repeats):
    best, best_loop, result = np.inf, np.inf, None
    for _ in range(repeats):
        _loop_seconds[0] = 0.0
        start = time.perf_counter()
        result = fly()
        elapsed = time.perf_counter() - start
        best, best_loop = min(best, elapsed), min(best_loop, _loop_seconds[0])
    return result, best, best_loop


def _identical(a, b) -> bool:
    same = all(np.array_equal(getattr(a, name), getattr(b, name))
               for name in ("state", "command", "applied", "invalid_command"))
    # NaN where a signal is not logged yet (an estimator before its first sample).
    return same and all(np.array_equal(a.signals[k], b.signals[k],
                                       equal_nan=a.signals[k].dtype.kind == "f")
                        for k in a.signals if k not in ("v_allocated", "v_demand"))


def main() -> None:
    scenario = CASE2[0]
    vehicle = scenario.vehicle.build()
    law = parse_design("ASMCA/wpi").build_law(vehicle)
    a = vehicle.actuators
    problem = AllocationProblem(vehicle.effectiveness, a.u_min, a.u_max)
    config = SimulationConfig(duration=DURATION)
    conditions = dict(reference=scenario.build_reference(),
                      faults=scenario.fault_schedule(vehicle.n_motors),
                      information=scenario.information, loss=scenario.loss)
    n = config.n_steps
    print(f"closed loop, ch6 case 2 (a) with ASMCA and the generated allocator, {DURATION:g} s "
          "at 1 kHz, µs per step (best of "
          f"{REPEATS} fused runs; stepwise once)")
    print("| allocator | stepwise | fused (whole call) | fused (C loop) | speed-up (whole) | "
          "speed-up (loop) | real time (loop) | identical |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for method in METHODS:
        system = FlightControlSystem(CasadiController(law, config.dt),
                                     CompiledAllocator(problem, method=method))

        def stepwise(system=system):
            return simulate(vehicle, system, config, **conditions)

        def fused(system=system):
            return simulate(vehicle, system, config, engine="fused", **conditions)

        stepwise()
        fused()  # warm-up: compiles and caches
        a_run, t_step, _ = _best(stepwise, 1)
        b_run, t_fused, t_loop = _best(fused, REPEATS)
        assert b_run.metadata["engine"] == "fused"
        us_step, us_fused, us_loop = (1e6 * t / n for t in (t_step, t_fused, t_loop))
        print(f"| {method} | {us_step:.2f} | {us_fused:.2f} | {us_loop:.2f} | "
              f"{us_step / us_fused:.1f}x | {us_step / us_loop:.1f}x | "
              f"{1e6 / (us_loop * config.control_rate):.0f}x | "
              f"{'yes' if _identical(a_run, b_run) else 'NO'} |")


def chapter5() -> None:
    from studies import ch5

    study = ch5.CH5_ACTIVE_FTC
    readings = study.resolve_readings(None)
    rnn = ch5.rnn_for_readings(readings, None)
    scenario = study.scenarios[0]
    designs = {d.source: d for d in ch5.ACTIVE_DESIGNS}
    print(f"\nChapter 5 active FTC ({scenario.name}, {scenario.duration:g} s at 1 kHz), µs per "
          f"step (best of {REPEATS} fused runs; stepwise once)")
    print("| health told | stepwise | fused (whole call) | fused (C loop) | speed-up (loop) | "
          "identical |")
    print("| --- | --- | --- | --- | --- | --- |")
    for source in ("rnn", "kalman-oracle", "perfect"):
        design = designs[source]

        def fly(engine, design=design):
            return ch5.fly(scenario, design, control_rate=study.control_rate, rnn=rnn,
                           readings=readings, engine=engine)

        fly("stepwise")
        fly("fused")  # warm-up
        a_run, t_step, _ = _best(lambda: fly("stepwise"), 1)
        b_run, t_fused, t_loop = _best(lambda: fly("fused"), REPEATS)
        assert b_run.metadata["engine"] == "fused", b_run.metadata.get("engine_note")
        n = a_run.t.size
        us_step, us_fused, us_loop = (1e6 * t / n for t in (t_step, t_fused, t_loop))
        print(f"| {design.name} ({source}) | {us_step:.2f} | {us_fused:.2f} | {us_loop:.2f} | "
              f"{us_step / us_loop:.1f}x | {'yes' if _identical(a_run, b_run) else 'NO'} |")


if __name__ == "__main__":
    main()
    chapter5()
