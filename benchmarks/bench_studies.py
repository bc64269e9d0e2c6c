"""Wall time of each study as a user meets it: ``rotorftc study run NAME`` in a fresh process.

Runs every study (or those named) one after the other, each in its own process as the command
line would, into a temporary results directory, and prints a Markdown table of wall times,
start-up, cluster and figures included. ``--tree PATH`` times another checkout of the toolkit
with this environment (``PYTHONPATH=PATH``: e.g. the commit before a change, for a before/after
table measured in one session); ``--cold`` gives every run an empty compile cache (each study
then compiles everything it flies). ``--demo`` times ``rotorftc demo`` instead.

Usage::

    python benchmarks/bench_studies.py [--quick] [--cold] [--demo] [--tree PATH] [NAME ...]

The readings study (every claim under every reading, 17 GB) is left out unless named.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def studies(tree: Path) -> list[str]:
    """The studies of ``tree`` in the order of ``rotorftc study list``."""
    out = subprocess.run([sys.executable, "-m", "studies.cli", "study", "list"], check=True,
                         capture_output=True, text=True, env=_env(tree, None), cwd=tree).stdout
    return [line for line in out.splitlines() if line and not line.startswith(" ")]


def _env(tree: Path, cache: str | None) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(tree), "MPLBACKEND": "Agg"}
    if cache is not None:
        env["ROTORFTC_CACHE_DIR"] = cache
    return env


def timed(command: list[str], tree: Path, cold: bool) -> tuple[float, int]:
    """Wall time and exit status of ``python -m studies.cli COMMAND`` in ``tree``."""
    with tempfile.TemporaryDirectory(prefix="rotorftc-bench-") as tmp:
        cache = str(Path(tmp) / "cache") if cold else None
        start = time.perf_counter()
        # cwd: ``python -m`` puts the working directory first on the path, before PYTHONPATH.
        proc = subprocess.run([sys.executable, "-m", "studies.cli", *command, "--out",
                               str(Path(tmp) / "results")], env=_env(tree, cache), cwd=tree,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        elapsed = time.perf_counter() - start
    if proc.returncode:
        print(f"{' '.join(command)}: exit {proc.returncode}: {proc.stderr.strip()[-300:]}",
              file=sys.stderr)
    return elapsed, proc.returncode


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="studies (default: all but readings)")
    parser.add_argument("--quick", action="store_true", help="shortened runs")
    parser.add_argument("--cold", action="store_true", help="an empty compile cache per run")
    parser.add_argument("--demo", action="store_true", help="time 'rotorftc demo'")
    parser.add_argument("--tree", type=Path, default=ROOT, help="checkout to time")
    opts = parser.parse_args(argv)
    tree = opts.tree.resolve()
    cache = "cold" if opts.cold else "warm"
    print(f"tree {tree}, {cache} compile cache{', quick runs' if opts.quick else ''}")
    print("| study | wall time (s) |")
    print("| --- | --- |")
    if opts.demo:
        seconds, _ = timed(["demo"], tree, opts.cold)
        print(f"| demo | {seconds:.1f} |")
        return 0
    total = 0.0
    for name in opts.names or [s for s in studies(tree) if s != "readings"]:
        seconds, status = timed(["study", "run", name, *(["--quick"] if opts.quick else [])],
                                tree, opts.cold)
        total += seconds
        print(f"| {name} | {seconds:.1f}{'' if status == 0 else ' (failed)'} |", flush=True)
    print(f"| total | {total:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
