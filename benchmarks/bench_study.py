"""Closed-loop speed: ch6-case2 (30 s at 1 kHz) with ASMCA and each Python allocator.

Prints the real-time factor (simulated seconds per wall-clock second) per allocator, measured
side by side in one run, after one warm-up run that builds and caches the compiled plant and
controller.

Usage::

    python benchmarks/bench_study.py [--duration 30]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

from studies.ch6 import allocator_designs, case2_scenarios
from studies.comparison import _run_one


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0)
    opts = parser.parse_args(argv)
    scenario = replace(case2_scenarios()[0], duration=opts.duration)
    designs = allocator_designs()
    _run_one(replace(scenario, duration=0.5), designs[0], False, 1000.0)
    print(f"ch6-case2 ({scenario.name}), {opts.duration:g} s at 1 kHz")
    print("| design | wall s | real-time factor |")
    print("|---|---|---|")
    for design in designs:
        t0 = time.perf_counter()
        _run_one(scenario, design, False, 1000.0)
        wall = time.perf_counter() - t0
        print(f"| {design.label} | {wall:.2f} | {opts.duration / wall:.1f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
