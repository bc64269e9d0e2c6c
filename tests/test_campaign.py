"""Campaigns: the spec (grid, draws, every bad input found first), compiled batches equal to
single flights, results.csv and resume, the local Dask cluster and a real scheduler/worker on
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

from controllers.base import CasadiController
from models.faults import FaultSchedule
from simulation.batch import simulate_batch
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.simulator import simulate
from studies.campaign import METRIC_COLUMNS, run_campaign
from studies.campaign_spec import load_spec, parse_spec
from studies.ch6 import CASE2
from studies.cli import main
from studies.designs import parse_design

BIN = Path(sys.executable).parent

SPEC = {
    "base": "ch6-case2/info",
    "designs": ["ASMCA/wls", "NSMCA/wpi"],
    "faults": ["fail:motor=1,start=1", "loe:motor=5,loss={loss5},start={t5}"],
    "duration": 2.0,
    "chunk_size": 2,
    "axes": {"loss5": [0.0, 0.6], "t5": {"start": 1.0, "stop": 1.5, "num": 2}},
}
TOML = """
base = "ch6-case2/info"
designs = ["ASMCA/wls", "NSMCA/wpi"]
faults = ["fail:motor=1,start=1", "loe:motor=5,loss={loss5},start={t5}"]
duration = 2.0
chunk_size = 2
[axes]
loss5 = [0.0, 0.6]
t5 = { start = 1.0, stop = 1.5, num = 2 }
"""


def _system(label: str):
    vehicle = CASE2[0].vehicle.build()
    design = parse_design(label)
    return vehicle, FlightControlSystem(CasadiController(design.build_law(vehicle), 1e-3),
                                        design.build_allocator(vehicle))


# --- the spec ---------------------------------------------------------------------------------

def test_the_grid_runs_in_row_major_order_with_the_last_axis_fastest():
    spec = parse_spec(SPEC)
    points = spec.points()
    assert [p.values for p in points] == [
        {"loss5": 0.0, "t5": 1.0}, {"loss5": 0.0, "t5": 1.5},
        {"loss5": 0.6, "t5": 1.0}, {"loss5": 0.6, "t5": 1.5}]
    assert points[3].faults == ("fail:motor=1,start=1", "loe:motor=5,loss=0.6,start=1.5")
    assert spec.n_flights == 8


def test_random_draws_are_seeded_and_crossed_with_the_grid():
    source = {**SPEC, "axes": {"t5": [1.0, 1.5]},
              "random": {"n": 5, "seed": 7, "loss5": {"uniform": [0.0, 1.0]}}}
    first, again = parse_spec(source).points(), parse_spec(source).points()
    assert [p.values for p in first] == [p.values for p in again]
    draws = [p.values["loss5"] for p in first]
    assert draws[:5] == draws[5:]  # the same draws at each grid point
    assert draws[:5] == list(np.random.default_rng(7).uniform(0.0, 1.0, 5))
    other = parse_spec({**source, "random": {**source["random"], "seed": 8}}).points()
    assert [p.values["loss5"] for p in other] != draws


def test_the_base_scenarios_faults_are_flown_when_the_spec_gives_none():
    spec = parse_spec({"base": "ch6-case2/info", "designs": ["ASMCA/wpi"]})
    assert [p.faults for p in spec.points()] == [CASE2[0].faults]


def test_unordered_axes_fly_each_pair_once_with_the_diagonal():
    spec = parse_spec({"base": "ch6-case1/step-0", "designs": ["ASMCA/wpi"],
                       "faults": ["fail:motor={a},start=1", "fail:motor={b},start=1"],
                       "axes": {"a": [1, 2, 3], "b": [1, 2, 3]}, "unordered": [["a", "b"]]})
    pairs = [(p.values["a"], p.values["b"]) for p in spec.points()]
    assert pairs == [(1, 1), (1, 2), (1, 3), (2, 2), (2, 3), (3, 3)] and spec.n_points == 6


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


@pytest.mark.parametrize(("change", "message"), [
    ({"base": "ch9/x"}, "unknown study 'ch9'"),
    ({"base": "ch6-case2/nope"}, "no scenario 'nope'; its scenarios: info, limits"),
    ({"base": "ch6-case2"}, "base must be 'study/scenario'"),
    ({"designs": ["FOO/wls"]}, "design 'FOO/wls': unknown control law 'FOO'"),
    ({"designs": ["ASMCA/nosuch"]}, "design 'ASMCA/nosuch'"),
    ({"designs": []}, "designs must be a non-empty list"),
    ({"axes": {"loss5": [], "t5": [1.0]}}, "axis loss5 is empty"),
    ({"axes": {"loss5": [0.1], "t5": [1.0], "t6": [2.0]}}, "axis t6 is not used by any fault"),
    ({"faults": ["loe:motor=5,loss={loss6},start={t5}"]}, "placeholder {loss6} is not an axis"),
    ({"faults": ["loe:motor={m},loss={loss5},start={t5}"], "axes": {
        "loss5": [0.5], "t5": [1.0], "m": [8, 9]}}, "motor 9 out of range 1..8"),
    ({"axes": {"loss5": [0.5], "t5": {"start": 1.0, "stop": 2.0}}}, "start, stop and num"),
    ({"random": {"n": 3, "loss5": {"uniform": [0, 1]}}}, "[random] needs n (draws) and seed"),
    ({"chunk_size": 0}, "chunk_size must be a positive integer"),
    ({"duration": -1}, "duration must be a positive number"),
    ({"colour": "red"}, "unknown key(s) colour"),
])
def test_a_bad_spec_names_its_problem(change, message):
    with pytest.raises(ValueError) as info:
        parse_spec({**SPEC, **change})
    assert message in str(info.value)


def test_a_spec_file_that_is_missing_or_not_toml_is_named(tmp_path):
    with pytest.raises(ValueError, match="cannot read campaign spec"):
        load_spec(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("base = [\n")
    with pytest.raises(ValueError, match="is not valid TOML"):
        load_spec(bad)


# --- batches --------------------------------------------------------------------------------

@pytest.mark.parametrize("threads", [1, 2])
def test_a_batch_flies_each_flight_as_simulate_does_bit_for_bit(threads):
    vehicle, system = _system("ASMCA/wls")
    config = SimulationConfig(duration=2.0)
    scenario = CASE2[0]
    flights = [{"reference": scenario.build_reference(), "information": scenario.information,
                "faults": FaultSchedule.from_text(
                    ("fail:motor=1,start=0.5", f"loe:motor=5,loss={loss},start=1"), 8)}
               for loss in (0.0, 0.5, 1.0)]
    batch = simulate_batch(vehicle, system, config, flights, threads=threads)
    assert batch.engine == "fused" and batch.threads == threads and batch.engine_note is None
    for flight, got in zip(flights, batch.values, strict=True):
        want = simulate(vehicle, system, config, engine="fused", **flight)
        for name in ("state", "command", "applied"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), name
        assert got.metadata["completed"] == want.metadata["completed"]


def test_a_batch_that_cannot_be_fused_flies_stepwise_and_says_why():
    vehicle, system = _system("ASMCA/qp-osqp")
    with pytest.warns(RuntimeWarning, match="osqp"):
        batch = simulate_batch(vehicle, system, SimulationConfig(duration=0.05), [{}, {}],
                               reduce=lambda r: r.t.size)
    assert batch.engine == "stepwise" and "osqp" in batch.engine_note
    assert batch.values == [50, 50]


def test_a_batch_rejects_unknown_flight_keywords_before_flying():
    vehicle, system = _system("ASMCA/wpi")
    with pytest.raises(ValueError, match="flight 1: unknown keyword"):
        simulate_batch(vehicle, system, SimulationConfig(duration=1.0), [{}, {"fault": None}])
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        simulate_batch(vehicle, system, SimulationConfig(duration=1.0), [{}], threads=0)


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


@pytest.mark.parametrize(("args", "message"), [
    (["missing.toml"], "cannot read campaign spec"),
    (["spec.toml", "--workers", "0"], "--workers must be a positive integer, got '0'"),
    (["spec.toml", "--workers", "two"], "--workers must be a positive integer"),
    (["spec.toml", "--scheduler", "localhost"], "--scheduler must be an address like"),
    (["spec.toml", "--scheduler", "tcp://127.0.0.1:1", "--dashboard"], "cannot be used with"),
    (["bad.toml"], "placeholder {loss6} is not an axis"),
])
def test_campaign_command_errors_are_one_line_before_any_work(args, message, tmp_path, capsys,
                                                              monkeypatch):
    import studies.campaign as campaign

    monkeypatch.chdir(tmp_path)
    (tmp_path / "spec.toml").write_text(TOML)
    (tmp_path / "bad.toml").write_text(TOML.replace("{loss5}", "{loss6}"))

    def no_work(*a, **k):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(campaign, "run_campaign", no_work)
    assert main(["campaign", "run", *args, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rotorftc: ") and err.count("\n") == 1 and message in err


def test_an_unreachable_scheduler_is_one_line(tmp_path, capsys):
    (tmp_path / "spec.toml").write_text(TOML)
    code = main(["campaign", "run", str(tmp_path / "spec.toml"), "--out", str(tmp_path / "o"),
                 "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 2 and "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in err
    assert err.count("\n") == 1
