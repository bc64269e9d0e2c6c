"""Campaign throughput: 1,000 flights of 30 s at 1 kHz with ASMCA/wls, and how it scales.

Chapter 6 case 2 (a) (the octorotor, motor 1 failed at 14 s, the allocator told of motor 1
only) with a seeded random loss on motor 5 (0-100 %) and onset time (14-20 s): the campaign
of ``rotorftc campaign run``, measured end to end (spec check, Dask start-up, flights, chunk
files, results.csv, figures) with 1 worker (in this process) and 2 local Dask workers, in one
run. Also ``simulation.batch.simulate_batch`` alone on 32 of those flights with 1 and 2 threads
(the compiled loops of one process in parallel), and the peak memory of an in-process campaign
of 100 flights and then of all ``N`` (results streamed to disk per chunk: it should stay flat).
This process keeps freed memory as ``rotorftc`` does (:func:`studies.execution.keep_freed_memory`).
Prints flights per second and the ratios.
Run with ``make bench`` or ``python benchmarks/bench_campaign.py [N]``.
"""

from __future__ import annotations

import resource
import sys
import tempfile
import time
from pathlib import Path

from controllers.base import CasadiController
from models.faults import FaultSchedule
from simulation.batch import simulate_batch
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from studies.campaign import run_campaign
from studies.campaign_spec import parse_spec
from studies.designs import parse_design
from studies.execution import keep_freed_memory


def spec(n: int) -> dict:
    """The benchmark campaign of ``n`` flights."""
    return {"base": "ch6-case2/info", "designs": ["ASMCA/wls"], "duration": 30.0,
            "chunk_size": 25,
            "faults": ["fail:motor=1,start=14", "loe:motor=5,loss={loss5},start={t5}"],
            "random": {"n": n, "seed": 7, "loss5": {"uniform": [0.0, 1.0]},
                       "t5": {"uniform": [14.0, 20.0]}}}


def campaign(n: int, workers: int) -> float:
    """Wall time of the whole campaign, s."""
    with tempfile.TemporaryDirectory() as out:
        start = time.perf_counter()
        result = run_campaign(parse_spec(spec(n)), Path(out), workers=workers, progress=False)
        wall = time.perf_counter() - start
        assert result.flown == n
    return wall


def batch(threads: int, n: int = 32) -> float:
    """Wall time of ``n`` flights as one batch with ``threads`` threads, s."""
    checked = parse_spec(spec(n))
    scenario = checked.scenario()
    vehicle = scenario.vehicle.build()
    design = parse_design("ASMCA/wls")
    system = FlightControlSystem(CasadiController(design.build_law(vehicle), 1e-3),
                                 design.build_allocator(vehicle))
    reference = scenario.build_reference()
    flights = [{"reference": reference, "information": scenario.information,
                "loss": scenario.loss, "faults": FaultSchedule.from_text(p.faults, 8)}
               for p in checked.points()]
    config = SimulationConfig(duration=30.0)
    simulate_batch(vehicle, system, config, flights[:2], reduce=lambda r: None)  # warm-up
    start = time.perf_counter()
    simulate_batch(vehicle, system, config, flights, reduce=lambda r: None, threads=threads)
    return time.perf_counter() - start


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    keep_freed_memory()  # as the rotorftc command does: the in-process runs measure that
    campaign(4, 1)  # compiles and caches the loop
    b1, b2 = batch(1), batch(2)
    print(f"simulate_batch, 32 flights of 30 s: 1 thread {32 / b1:.1f} flights/s, 2 threads "
          f"{32 / b2:.1f} flights/s (x{b1 / b2:.2f})")
    campaign(min(100, n), 1)
    small = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    one = campaign(n, 1)
    large = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    two = campaign(n, 2)
    print(f"campaign of {n} flights of 30 s (ASMCA/wls, 1 kHz):")
    print(f"  1 worker (in-process): {one:.1f} s wall, {n / one:.1f} flights/s")
    print(f"  2 Dask workers:        {two:.1f} s wall, {n / two:.1f} flights/s "
          f"(x{one / two:.2f}; Dask start-up included)")
    print(f"  peak memory of this process: {small:.0f} MB after {min(100, n)} flights, "
          f"{large:.0f} MB after {n} more")
    per_1000 = two * 1000 / n
    # Issue 20's target.
    verdict = "met" if per_1000 <= 60 else "NOT met"
    print(f"  target: 1,000 flights in at most 60 s on 2 cores -> {verdict} ({per_1000:.0f} s "
          "per 1,000 flights with 2 workers)")


if __name__ == "__main__":
    main()
