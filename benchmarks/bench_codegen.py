"""Generated C allocators: time per call in C, from Python, and of the Python allocators.

For each method the generated code is written and built as ``rotorftc codegen allocation``
does; its test executable (``--bench``) reports the mean and the worst time per call over the
test set, each case timed as the best of three blocks of ``--reps`` calls. In the same run, on
the same cases, the Python allocator and the
:class:`~allocation.compiled_allocator.CompiledAllocator` are timed per ``allocate(v, u_prev)``
call (best of three blocks of 5) with the case's health applied beforehand (not timed; both
then use the problem's limits, not the rate-limit windows of some cases), and the generated
function alone from Python (``CompiledAllocator.evaluate``, one ctypes call plus the numpy
packing). "rpi-early" is the redistribution with ``early_exit=True`` (passes skipped once
done); "qp" compares with :class:`~allocation.qp.QPAllocator` (OSQP and its active-set
finish).

Usage::

    python benchmarks/bench_codegen.py [--vehicle octorotor] [--cases 1000] [--reps 100]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from allocation import AllocationProblem, make_allocator
from allocation.codegen import allocation_cases, generate_allocation_code
from allocation.compiled_allocator import CompiledAllocator
from allocation.methods import method_allocator
from codegen import export_function
from models.vehicle import coaxial_octorotor_vehicle, qball_x4

VEHICLES = {"octorotor": coaxial_octorotor_vehicle, "qball_x4": qball_x4}
ROWS = (("wpi", {}), ("rpi", {}), ("rpi-early", {"early_exit": True}), ("wls", {}),
        ("qp", {}))


def c_timing(vehicle, method: str, options: dict, directory: Path, cases: int,
             reps: int) -> tuple[float, float]:
    """``(mean, worst)`` ns per call of the generated code's test executable."""
    generate_allocation_code(vehicle, method, directory, cases=cases, **options)
    return c_bench(directory, reps)


def c_bench(directory: Path, reps: int) -> tuple[float, float]:
    """``(mean, worst)`` ns per call of the built test executable in ``directory``."""
    subprocess.run(["make", "-s", "-C", str(directory)], check=True, capture_output=True)
    exe = next(directory.glob("*_test"))
    out = subprocess.run([str(exe), "--bench", "--reps", str(reps)], check=True,
                         capture_output=True, text=True).stdout
    found = re.search(r"mean ([\d.]+) ns/call, worst ([\d.]+) ns/call", out)
    if found is None:
        raise RuntimeError(f"unexpected output of {exe}: {out!r}")
    return float(found.group(1)), float(found.group(2))


def wls_per_period(vehicle, problem: AllocationProblem, directory: Path, cases: int,
                   reps: int) -> list[tuple[str, float, float, float]]:
    """The generated WLS as flight software calls it: whole, split at the health (gamma
    once per health), and split with the warm start of a flight (``u_prev`` the command of the
    previous period, whose demand was 0.1 % away). Rows ``(label, mean ns, worst ns, mean
    iterations)``."""
    k, m = problem.B.shape
    rows = allocation_cases(problem, cases, seed=0, u_prev=True)
    allocator, _ = method_allocator("wls", problem)
    stage, call = allocator.casadi_stages(name="bench_wls")
    gammas = np.array([float(stage(x[k:k + m])) for x in rows])
    split = np.column_stack((rows, gammas))
    cold = float(np.mean([float(call(*np.split(y, np.cumsum([k, m, m, m, m])))[2])
                          for y in split]))
    flight, iterations = [], []
    for x, gamma in zip(rows, gammas, strict=True):
        previous = x[:k] / (1.0 + 1e-3)
        u = np.array(call(previous, *np.split(x[k:], [m, 2 * m, 3 * m]), gamma)[0]).ravel()
        y = np.concatenate((x[:k + 3 * m], u, [gamma]))
        iterations.append(float(call(*np.split(y, np.cumsum([k, m, m, m, m])))[2]))
        flight.append(y)
    out = []
    for label, test, its in (
            ("whole (generated as `rotorftc codegen allocation`)", None, cold),
            ("split at the health (`--health-stage`): the call alone", split, cold),
            ("split, flight warm start", np.array(flight), float(np.mean(iterations)))):
        folder = directory / f"wls-{len(out)}"
        if test is None:
            generate_allocation_code(vehicle, "wls", folder, cases=cases)
        else:
            export_function(call, folder, testset=test, companions=(stage,))
        mean, worst = c_bench(folder, reps)
        out.append((label, mean, worst, its))
    return out


def python_timing(allocator, rows: np.ndarray, k: int, m: int, warm: bool,
                  reps: int = 5) -> tuple[float, float]:
    """``(mean, worst)`` seconds per ``allocate`` call, each case timed as the best of three
    blocks of ``reps`` calls (as the C harness does)."""
    per_case = np.empty(len(rows))
    for i, x in enumerate(rows):
        allocator.set_health(x[k:k + m])
        v = x[:k]
        u_prev = x[k + 3 * m:] if warm else None
        allocator.allocate(v, u_prev)  # warm-up after the health change
        blocks = []
        for _ in range(3):
            start = time.perf_counter()
            for _ in range(reps):
                allocator.allocate(v, u_prev)
            blocks.append((time.perf_counter() - start) / reps)
        per_case[i] = min(blocks)
    return float(per_case.mean()), float(per_case.max())


def evaluate_timing(allocator: CompiledAllocator, rows: np.ndarray, k: int, m: int,
                    warm: bool) -> float:
    """Mean seconds per ``CompiledAllocator.evaluate`` call."""
    start = time.perf_counter()
    for x in rows:
        allocator.evaluate(x[:k], x[k:k + m], x[k + m:k + 2 * m], x[k + 2 * m:k + 3 * m],
                           x[k + 3 * m:] if warm else None)
    return (time.perf_counter() - start) / len(rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle", choices=sorted(VEHICLES), default="octorotor")
    parser.add_argument("--cases", type=int, default=1000, help="test-set size")
    parser.add_argument("--reps", type=int, default=100, help="calls per case in C")
    opts = parser.parse_args(argv)
    if shutil.which("make") is None or (shutil.which("gcc") or shutil.which("cc")) is None:
        print("bench_codegen: needs make and a C compiler", file=sys.stderr)
        return 1
    vehicle = VEHICLES[opts.vehicle]()
    problem = AllocationProblem(vehicle.effectiveness, 0.0, 1.0)
    k, m = problem.B.shape
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, options in ROWS:
            method = label.split("-")[0]
            warm = method == "wls"
            rows = allocation_cases(problem, opts.cases, seed=0, u_prev=warm)
            c_mean, c_worst = c_timing(vehicle, method, options, Path(tmp, label), opts.cases,
                                       opts.reps)
            compiled = CompiledAllocator(problem, method=method, **options)
            python = make_allocator(method, AllocationProblem(problem.B, 0.0, 1.0))
            py_mean, py_worst = python_timing(python, rows, k, m, warm)
            comp_mean, _ = python_timing(compiled, rows, k, m, warm)
            raw = evaluate_timing(compiled, rows, k, m, warm)
            results.append((label, c_mean, c_worst, py_mean, py_worst, comp_mean, raw))
            print(f"{label}: done", file=sys.stderr)
        periods = wls_per_period(vehicle, problem, Path(tmp), opts.cases, opts.reps)
    print(f"\n### Generated C allocators, {opts.vehicle}, {opts.cases} cases "
          f"(C: {opts.reps} calls per case)\n")
    print("| method | C mean ns | C worst ns | Python us (mean / worst) | "
          "compiled allocate() us | compiled evaluate() us | Python / C | "
          "Python / compiled allocate() |")
    print("|---|---|---|---|---|---|---|---|")
    for label, c_mean, c_worst, py_mean, py_worst, comp_mean, raw in results:
        print(f"| {label} | {c_mean:.0f} | {c_worst:.0f} | {1e6 * py_mean:.1f} / "
              f"{1e6 * py_worst:.1f} | {1e6 * comp_mean:.1f} | {1e6 * raw:.1f} | "
              f"{1e9 * py_mean / c_mean:.0f} | {py_mean / comp_mean:.1f} |")
    print(f"\n### Generated WLS per control period, {opts.vehicle}, same cases\n")
    print("| form | C mean ns | C worst ns | mean iterations | / whole |")
    print("|---|---|---|---|---|")
    for label, mean, worst, its in periods:
        print(f"| {label} | {mean:.0f} | {worst:.0f} | "
              f"{its:.2f} | {mean / periods[0][1]:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
