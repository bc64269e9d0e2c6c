"""A study's runs on the execution layer of the campaigns (:mod:`studies.execution`): the same
bytes from one process and from a local Dask cluster of two workers, a resume that flies only
what is missing, and stored runs never reused when they were flown otherwise."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from studies import Plant, Scenario, Study
from studies.execution import open_executor
from studies.figures import CH6_FIGURES
from studies.metrics import AfterFaultRMSE
from studies.runner import ROW_FILE


def _study(figures: bool = True) -> Study:
    # Two scenarios, so that figures of one are drawn while the other's runs fly; a design that
    # fuses and one that does not (sls has no CasADi form). Drawing the 12 figures is most of
    # a run's time, so the tests of what is flown again and where leave them out
    # (``figures=False``); the byte comparisons of 1 and 2 workers and of a resume keep them.
    scenarios = tuple(Scenario(name, Plant("octorotor", bandwidth=100.0), reference="ch6",
                               duration=0.4, quick_duration=0.3, fault_time=0.1,
                               faults=(f"fail:motor={motor},start=0.1",))
                      for name, motor in (("one", 1), ("two", 2)))
    return Study("par", "Two designs, two scenarios, flown anywhere.", scenarios=scenarios,
                 designs=("ASMCA/wpi", "ASMCA/sls"), figures=CH6_FIGURES if figures else None,
                 columns=(AfterFaultRMSE("theta"),))


def _files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def in_process(tmp_path_factory):
    out = tmp_path_factory.mktemp("one")
    written = _study().run(out, quick=True, workers=1)
    return out / "par", written


def test_a_study_on_two_dask_workers_writes_the_bytes_of_the_in_process_run(in_process,
                                                                             tmp_path):
    folder, written = in_process
    files = _study().run(tmp_path, quick=True, workers=2)
    assert [p.relative_to(tmp_path) for p in files] == \
        [p.relative_to(folder.parent) for p in written]
    mine, theirs = _files(tmp_path / "par"), _files(folder)
    assert list(mine) == list(theirs)
    assert all(mine[name] == theirs[name] for name in mine), \
        [name for name in mine if mine[name] != theirs[name]]
    assert any(name.endswith(".png") for name in mine)


def test_a_rerun_flies_only_the_runs_that_are_missing(in_process, tmp_path):
    folder, _ = in_process
    study = _study()
    out = tmp_path / "par"
    shutil.copytree(folder, out)  # a finished run, as the in-process run left it
    kept = out / "one" / "ASMCA_wpi" / "timeseries.npz"
    lost = out / "two" / "ASMCA_sls"
    before = kept.stat().st_mtime_ns
    (lost / ROW_FILE).unlink()  # as if interrupted before its row was written
    (lost / "timeseries.npz").unlink()
    study.run(tmp_path, quick=True)
    assert kept.stat().st_mtime_ns == before  # found finished: not flown again
    assert (lost / ROW_FILE).is_file() and (lost / "timeseries.npz").is_file()
    mine, theirs = _files(out), _files(folder)
    assert mine.keys() == theirs.keys() and all(mine[k] == theirs[k] for k in mine)


def test_stored_runs_flown_otherwise_are_flown_again(tmp_path):
    """A stored run is reused only if it was flown with the same settings and code: another
    engine (or duration, readings, versions, sources) flies it again."""
    study = _study(figures=False)
    study.run(tmp_path, quick=True)
    row = tmp_path / "par" / "one" / "ASMCA_wpi" / ROW_FILE
    before = row.stat().st_mtime_ns
    study.run(tmp_path, quick=True, engine="stepwise")
    assert row.stat().st_mtime_ns != before
    record = json.loads(row.read_text())
    assert record["identity"]["engine"] == "stepwise"
    assert record["identity"]["source"] and record["identity"]["design"] == "ASMCA/wpi"


def test_an_executor_is_shared_by_studies_and_left_open(tmp_path):
    with open_executor(1) as executor:
        _study(figures=False).run(tmp_path / "a", quick=True, executor=executor)
        _study(figures=False).run(tmp_path / "b", quick=True, executor=executor)
        assert executor.in_process
    assert _files(tmp_path / "a" / "par") == _files(tmp_path / "b" / "par")


def test_bad_workers_are_refused_before_anything_runs(tmp_path):
    with pytest.raises(ValueError, match="workers must be a positive integer"):
        _study().run(tmp_path, quick=True, workers=0)
    assert not (tmp_path / "par").exists()


def test_every_registered_study_survives_the_pickle_round_trip_of_a_dask_task():
    import pickle

    import cloudpickle

    from studies.registry import STUDIES

    for study in STUDIES.values():
        copy = pickle.loads(cloudpickle.dumps(study))
        assert copy.name == study.name and copy.designs == study.designs
        assert [c.text for c in copy.claims] == [c.text for c in study.claims]


def test_with_workers_chosen_a_study_of_a_few_runs_flies_here_without_a_cluster(tmp_path):
    """``workers=None`` (the command line's default): four runs are fewer than
    PARALLEL_FROM_RUNS, so a local cluster handed over is not started for them."""
    from studies.runner import PARALLEL_FROM_RUNS

    assert len(_study().scenarios) * len(_study().designs) < PARALLEL_FROM_RUNS
    with open_executor(2) as executor:
        _study(figures=False).run(tmp_path, quick=True, executor=executor, workers=None)
        assert executor.workers == 0  # never started
    assert (tmp_path / "par" / "metrics.csv").is_file()


def test_a_cold_cache_compiles_each_designs_loop_once_before_the_runs(tmp_path, monkeypatch,
                                                                       capsys):
    """Two scenarios fly the same vehicle: the fusable design's loop is built once (by the
    compile task), its runs load it; the design that does not fuse builds nothing."""
    import codegen.loop
    from studies import runner

    monkeypatch.setenv("ROTORFTC_CACHE_DIR", str(tmp_path / "cache"))
    built: list[str] = []
    real = codegen.loop.build_library

    def counting(src, cmd, cflags, target):
        built.append(target.name)
        real(src, cmd, cflags, target)

    monkeypatch.setattr(codegen.loop, "build_library", counting)
    order: list[str] = []
    compile_design, fly_run = runner.compile_design, runner.fly_run
    monkeypatch.setattr(runner, "compile_design",
                        lambda *a: order.append("compile") or compile_design(*a))
    monkeypatch.setattr(runner, "fly_run", lambda *a: order.append("run") or fly_run(*a))
    _study(figures=False).run(tmp_path / "out", quick=True, workers=1)
    assert len(built) == 1 and built[0].startswith("loop_")
    assert order == ["compile", "compile", "run", "run", "run", "run"]
    assert "compiled 1 of 1 fused loops" in capsys.readouterr().err


def test_prepare_fused_reports_the_build_and_why_a_system_does_not_fuse(tmp_path,
                                                                         monkeypatch):
    from controllers.base import CasadiController
    from simulation import FlightControlSystem, SimulationConfig
    from simulation.fused import prepare_fused
    from studies.designs import parse_design

    monkeypatch.setenv("ROTORFTC_CACHE_DIR", str(tmp_path))
    vehicle = Plant("octorotor").build()
    config = SimulationConfig(duration=0.1, control_rate=1000.0)

    def system(method):
        design = parse_design(f"ASMCA/{method}")
        law = CasadiController(design.build_law(vehicle, readings={}), 1e-3)
        return FlightControlSystem(law, design.build_allocator(vehicle))

    first = prepare_fused(vehicle, system("wpi"), config)
    again = prepare_fused(vehicle, system("wpi"), config)
    assert first.fusable and first.build_seconds > 0
    assert again.fusable and again.build_seconds == 0.0  # from the cache
    stepwise = prepare_fused(vehicle, system("sls"), config)
    assert not stepwise.fusable and "sls" in stepwise.reason
