"""The ``open-loop-faults`` study (:mod:`studies.open_loop`) run from Python: its tables, figure and
runs, written atomically."""

import csv

import studies


def test_open_loop_study_writes_tables_figure_and_runs(tmp_path):
    written = studies.run("open-loop-faults", tmp_path, quick=True)
    names = {p.name for p in written}
    assert {"metrics.csv", "metrics.md", "open_loop_faults.png", "run.json",
            "timeseries.npz"} <= names
    rows = list(csv.DictReader((tmp_path / "open-loop-faults" / "metrics.csv").open()))
    by_case = {(r["vehicle"], r["fault"]): r for r in rows}
    assert by_case[("qball_x4", "none")]["completed"] == "True"
    assert float(by_case[("qball_x4", "none")]["max_state_deviation"]) < 1e-9
    assert by_case[("qball_x4", "motor 1: 50 % loss")]["completed"] == "False"
    leftovers = [p for p in tmp_path.rglob(".*") if p.suffix in (".tmp", ".png")]
    assert leftovers == []
