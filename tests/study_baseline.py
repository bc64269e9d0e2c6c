"""Comparison of a study's output with the pre-change run stored in tests/data.

``tests/data/baseline_<kind>/<study>/`` holds, from a run made before the studies became data:
``metrics.csv`` (the study's own table, numbers at 4 significant digits), ``metrics_precise.csv``
(the same metrics at full precision, computed by the pre-change code from the pre-change
time series), ``claims.json`` (each claim's text and verdict) and ``versions.json`` (the Python
and package versions it was made with).

The runs are deterministic, so in the environment that made a baseline every number must match
to :data:`REL_TOL`. Another CasADi, numpy or SciPy changes the last digits of a trajectory
(generated code, BLAS, root finding), and in the boundary-layer limit cycles of the 15 rad/s
plants those differences grow to percents (ch3-case1's roll RMSE moved 2.2 % between casadi
releases): no tolerance separates that from a regression. So does another CPU with the same
versions: glibc's libm and numpy pick SIMD and FMA variants of ``sin``, ``exp`` and the like by
CPU, and OpenBLAS its kernels (seen here: on an AVX-512 machine ch3-case1's 15 rad/s height
RMSE moved by 1e-4 and the open loop's round-off tilt by 25 %). ``make venv`` installs the
locked versions (``requirements-lock.txt``) the baselines were made with, and every baseline
records those versions and a fingerprint of the floating-point environment
(:func:`floating_point_fingerprint`); in another environment the comparison is skipped, saying
what differs.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import math
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from codegen import compile_function
from codegen.provenance import package_versions
from simulation.results import SimulationResult
from studies import get_study
from studies.runner import metrics_row

DATA = Path(__file__).parent / "data"

#: Relative tolerance on every number (0 differences are expected: the runs are deterministic).
REL_TOL = 1e-12


def read_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a CSV file as dictionaries of strings."""
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


@functools.cache
def floating_point_fingerprint() -> str:
    """A hash of what the last bits of a trajectory depend on besides the package versions.

    The math functions the generated C calls (glibc's libm, through a compiled CasADi
    function), numpy's own, and a BLAS product and solve, each on a fixed grid: equal on two
    machines when their CPUs take the same variants of these kernels.
    """
    x = np.linspace(-20.0, 20.0, 2001)
    a = np.random.default_rng(0).standard_normal((64, 64))
    parts = [np.sin(x), np.cos(x), np.exp(x / 4.0), np.log1p(np.abs(x)), np.arctan2(x, 1.3),
             np.tanh(x), np.power(np.abs(x), 1.7), a @ a, np.linalg.solve(a, a[:, 0])]
    s = ca.SX.sym("x")
    probe = compile_function(ca.Function("fp_fingerprint", [s], [ca.vertcat(
        ca.sin(s), ca.cos(s), ca.exp(s / 4.0), ca.atan2(s, 1.3), ca.tanh(s),
        ca.sqrt(ca.fabs(s)), ca.fabs(s) ** 1.7)]))
    parts += [np.asarray(probe.call_flat(np.array([v])), dtype=float).copy() for v in x]
    digest = hashlib.sha256()
    for part in parts:
        digest.update(np.ascontiguousarray(part, dtype=np.float64).tobytes())
    return digest.hexdigest()[:16]


def environment() -> dict[str, str]:
    """What a study's numbers depend on: the versions of the run record (less rotorftc's) and
    the :func:`floating_point_fingerprint`."""
    return {**{k: v for k, v in package_versions().items() if k != "rotorftc"},
            "floating_point": floating_point_fingerprint()}


def stored_environment(stored: Path) -> dict[str, str] | None:
    """The versions a baseline was made with (None: not recorded)."""
    path = stored / "versions.json"
    return json.loads(path.read_text()) if path.exists() else None


def skip_unless_same_environment(stored: Path) -> None:
    """Skip the comparison (naming the differing versions) unless this environment is the one
    that made the baseline in ``stored``."""
    made, here = stored_environment(stored), environment()
    if made == here:
        return
    if made is None:
        pytest.skip(f"{stored.name}: the baseline records no versions; regenerate it")
    differ = ", ".join(f"{k} {made.get(k)} (here {here.get(k)})" for k in sorted(here)
                       if made.get(k) != here.get(k))
    note = ("`make venv` installs the locked versions" if any(
        made.get(k) != here.get(k) for k in here if k != "floating_point")
        else "another CPU's math kernels; the numbers are checked on the machine that made it")
    pytest.skip(f"{stored.name}: the baseline was made with {differ}; {note}")


def compare_rows(actual: list[dict[str, str]], expected: list[dict[str, str]]) -> float:
    """Assert same columns and rows, strings equal and numbers equal to :data:`REL_TOL`
    relative (NaN equal to NaN); return the largest relative difference seen."""
    assert len(actual) == len(expected), f"{len(actual)} rows, expected {len(expected)}"
    worst = 0.0
    for i, (got, want) in enumerate(zip(actual, expected, strict=True)):
        assert list(got) == list(want), f"row {i}: columns {list(got)}, expected {list(want)}"
        for key, text in want.items():
            a, b = _number(got[key]), _number(text)
            if a is None or b is None or text in ("True", "False"):
                assert got[key] == text, f"row {i} {key}: {got[key]!r}, expected {text!r}"
            elif math.isnan(b):
                assert math.isnan(a), f"row {i} {key}: {a!r}, expected nan"
            else:
                scale = max(abs(a), abs(b))
                diff = abs(a - b) / scale if scale else 0.0
                assert diff <= REL_TOL, f"row {i} {key}: {a!r}, expected {b!r} (rel {diff:.2e})"
                worst = max(worst, diff)
    return worst


def precise_rows(out: Path, name: str) -> list[dict[str, str]]:
    """Full-precision metrics of a comparison study's runs, recomputed from its saved runs."""
    study = get_study(name)
    rows = []
    for scenario in study.scenarios:
        for design in study.designs:
            result = SimulationResult.load(out / name / scenario.name
                                           / design.label.replace("/", "_"))
            values = metrics_row(study, scenario, design, result).values
            rows.append({"scenario": scenario.name, "design": design.label,
                         **{k: repr(float(v)) if isinstance(v, float) else
                            ("" if v is None else str(v)) for k, v in values.items()}})
    return rows


def assert_matches_baseline(out: Path, name: str, kind: str = "quick") -> float:
    """Assert that study ``name``, run into ``out``, reproduces the stored baseline; return the
    largest relative difference of any number."""
    stored = DATA / f"baseline_{kind}" / name
    skip_unless_same_environment(stored)
    worst = compare_rows(read_rows(out / name / "metrics.csv"), read_rows(stored / "metrics.csv"))
    if (stored / "metrics_precise.csv").exists():
        worst = max(worst, compare_rows(precise_rows(out, name),
                                        read_rows(stored / "metrics_precise.csv")))
    if (stored / "claims.json").exists():
        verdicts = [{"text": c["text"], "holds": c["holds"]}
                    for c in json.loads((out / name / "run.json").read_text())["claims"]]
        assert verdicts == json.loads((stored / "claims.json").read_text())
    return worst
