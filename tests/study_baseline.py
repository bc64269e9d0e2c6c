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
releases): no tolerance separates that from a regression. ``make venv`` installs the locked
versions (``requirements-lock.txt``) the baselines were made with; in another environment the
comparison is skipped, saying which versions differ.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from models.results import SimulationResult, package_versions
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


def environment() -> dict[str, str]:
    """The versions a study's numbers depend on (those of the run record, less rotorftc's)."""
    return {k: v for k, v in package_versions().items() if k != "rotorftc"}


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
    pytest.skip(f"{stored.name}: the baseline was made with {differ}; `make venv` installs "
                "the locked versions")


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
