"""Campaigns (:mod:`studies.campaign`): a plant axis and the base scenario's disturbance and
payload flown, results.csv with one row per point and design and its resume, another
campaign's directory refused, and the local Dask cluster and a real scheduler/worker on
127.0.0.1 giving the same table as the run in this process."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from studies.campaign import METRIC_COLUMNS, run_campaign
from studies.campaign_spec import load_spec, parse_spec
from studies.cli import main
from studies.designs import parse_design
from tests.studies.campaign_inputs import SPEC, TOML

BIN = Path(sys.executable).parent


def test_a_plant_axis_changes_the_thrust_limit_per_point(tmp_path):
    source = {"base": "ch3-case2/lag100", "designs": ["ASMC"],
              "faults": ["loe:motor=1,loss={loss},start=0.5"], "duration": 1.0,
              "plant": {"max_thrust": "{thrust}"},
              "axes": {"loss": [0.5], "thrust": [6.0, 10.0]}}
    spec = parse_spec(source)
    assert [spec.plant_for(p.plant).thrust_limit for p in spec.points()] == [6.0, 10.0]
    result = run_campaign(spec, tmp_path, progress=False, figures=False)
    rows = result.results.read_text().splitlines()[1:]
    max_u = [float(r.split(",")[-3]) for r in rows]
    assert len(rows) == 2 and max_u[0] > max_u[1]  # less thrust per motor: higher commands
    with pytest.raises(ValueError, match="plant max_thrust=-1: max_thrust -1 must be positive"):
        parse_spec({**source, "axes": {"loss": [0.5], "thrust": [-1.0]}})
    with pytest.raises(ValueError, match=r"\[plant\]: unknown key\(s\) mass"):
        parse_spec({**source, "plant": {"mass": 2.0}})


def test_a_campaign_flies_the_base_scenarios_disturbance_and_payload(tmp_path):
    from studies.campaign import run_chunk
    from studies.campaign_spec import resolve_base
    from studies.runner import run_design

    base = "ch4-disturbance/lag100"
    scenario = resolve_base(base)
    assert scenario.disturbance_set() is not None
    source = {"base": base, "designs": ["ASMC4"], "duration": 12.0,
              "faults": ["loe:motor=1,loss={loss},start=11"], "axes": {"loss": [0.0]}}
    (row,) = run_chunk(source, "ASMC4", [0], "stepwise")
    alone = run_design(scenario.variant(scenario.name, duration=12.0,
                                        faults=("loe:motor=1,loss=0,start=11",)),
                       parse_design("ASMC4"))
    assert row["rmse_theta"] == pytest.approx(
        float(np.sqrt(np.mean(alone.tracking_error("theta") ** 2))), rel=1e-12)


# --- campaigns ------------------------------------------------------------------------------

def test_a_campaign_writes_one_row_per_point_and_design_and_resumes(tmp_path):
    spec = parse_spec(SPEC)
    first = run_campaign(spec, tmp_path, progress=False)
    text = first.results.read_text()
    header, *lines = text.splitlines()
    assert header.split(",")[:4] == ["point", "design", "loss5", "t5"]
    assert set(METRIC_COLUMNS) <= set(header.split(","))
    assert len(lines) == 8 and first.flown == 8
    summary = json.loads(first.summary.read_text())
    assert summary["flights"] == 8 and summary["engines_used"] == ["fused"]
    assert summary["spec"] == SPEC and [p.name for p in first.figures] == [
        "atlas_completed.png", "atlas_rmse_theta.png"]

    again = run_campaign(spec, tmp_path, progress=False)
    assert again.flown == 0 and again.results.read_text() == text
    # An interrupted run: a chunk lost (or left half-written) is flown again, the rest kept.
    chunk_files = sorted((tmp_path / "chunks").glob("d*.csv"))
    chunk_files[1].unlink()
    chunk_files[2].write_text(chunk_files[2].read_text().splitlines()[0] + "\n")
    resumed = run_campaign(spec, tmp_path, progress=False)
    assert resumed.flown == 4 and resumed.results.read_text() == text


def test_a_directory_of_another_campaign_is_refused_before_anything_runs(tmp_path):
    run_campaign(parse_spec({**SPEC, "designs": ["ASMCA/wpi"], "duration": 0.5}), tmp_path,
                 progress=False, figures=False)
    with pytest.raises(ValueError, match="holds the chunks of another campaign"):
        run_campaign(parse_spec(SPEC), tmp_path, progress=False)


def test_the_local_dask_cluster_gives_the_table_of_the_in_process_run(tmp_path):
    spec = parse_spec(SPEC)
    local = run_campaign(spec, tmp_path / "one", progress=False, figures=False)
    dask = run_campaign(spec, tmp_path / "two", workers=2, progress=False, figures=False)
    assert dask.results.read_text() == local.results.read_text()
    summary = json.loads(dask.summary.read_text())
    assert summary["where"].startswith("dask LocalCluster, 2 worker processes on 127.0.0.1")


def _start(args: list[str], log: Path) -> subprocess.Popen:
    return subprocess.Popen(args, stdout=log.open("w"), stderr=subprocess.STDOUT,
                            cwd=log.parent, env={**os.environ, "DASK_DISTRIBUTED__WORKER__"
                                                 "DAEMON": "False"})


def test_a_real_scheduler_and_worker_on_loopback_give_the_same_table(tmp_path):
    dask = shutil.which("dask", path=str(BIN)) or shutil.which("dask")
    assert dask, "the dask command comes with the dependencies"
    info = tmp_path / "scheduler.json"
    scheduler = _start([dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                        "--no-dashboard", "--scheduler-file", str(info)],
                       tmp_path / "scheduler.log")
    worker = None
    try:
        deadline = time.monotonic() + 60
        while not info.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert info.exists(), (tmp_path / "scheduler.log").read_text()
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = _start([dask, "worker", "--scheduler-file", str(info), "--nthreads", "1",
                         "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1"],
                        tmp_path / "worker.log")
        spec_file = tmp_path / "spec.toml"
        spec_file.write_text(TOML)
        assert main(["campaign", "run", str(spec_file), "--out", str(tmp_path / "remote"),
                     "--scheduler", address]) == 0
        local = run_campaign(load_spec(spec_file), tmp_path / "local", progress=False,
                             figures=False)
        assert (tmp_path / "remote" / "results.csv").read_text() == local.results.read_text()
        summary = json.loads((tmp_path / "remote" / "campaign.json").read_text())
        assert summary["where"] == f"dask scheduler {address}" and summary["workers"] == 1
    finally:
        for proc in (worker, scheduler):
            if proc is not None:
                proc.terminate()
                try:
                    proc.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    proc.kill()


def test_workers_beyond_the_chunks_to_fly_are_not_started(tmp_path, capsys):
    """One chunk: four workers would idle (and cost a cluster start-up); it flies here, and
    the cap is said in one line."""
    spec = parse_spec({**SPEC, "designs": ["ASMCA/wls"], "chunk_size": 1000})
    result = run_campaign(spec, tmp_path, workers=4, figures=False)
    summary = json.loads(result.summary.read_text())
    assert summary["where"] == "in-process"
    assert "campaign: 4 workers capped at the 1 chunk(s) to fly" in capsys.readouterr().err


def test_chunks_of_another_spec_are_flown_again_even_without_the_digest_file(tmp_path):
    """With chunks/DIGEST deleted, a different spec into the same folder must not take the
    first spec's chunks for its own: each chunk carries the identity it was flown with."""
    first = parse_spec(SPEC)
    run_campaign(first, tmp_path, progress=False, figures=False)
    (tmp_path / "chunks" / "DIGEST").unlink()
    other = parse_spec({**SPEC, "duration": 2.5})
    result = run_campaign(other, tmp_path, progress=False, figures=False)
    assert result.flown == other.n_flights  # none "found finished"
    fresh = run_campaign(other, tmp_path / "fresh", progress=False, figures=False)
    assert result.results.read_text() == fresh.results.read_text()


def test_a_rerun_that_finds_everything_finished_keeps_the_record_of_the_run_that_flew(tmp_path):
    spec = parse_spec(SPEC)
    first = json.loads(run_campaign(spec, tmp_path, progress=False,
                                    figures=False).summary.read_text())
    again = json.loads(run_campaign(spec, tmp_path, progress=False,
                                    figures=False).summary.read_text())
    for key in ("where", "workers", "flown_this_run", "wall_time_s", "flights_per_s"):
        assert again[key] == first[key], key
    assert [r["flown_this_run"] for r in again["runs"]] == [spec.n_flights, 0]
    assert again["runs"][1]["where"] == "nothing to run"
