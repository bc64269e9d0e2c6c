"""What a study run writes (:mod:`studies.runner`): metrics.md with its units and the note that a
quick run is one, identical designs flagged (a tie is not a win), and uncompressed archives by
default."""

from __future__ import annotations

import zipfile

import pytest

from studies import Claim, Plant, Scenario, Study
from studies.claims import PITCH_RMSE_AFTER_FAULT, Lower
from studies.figures import CH6_FIGURES
from studies.metrics import AfterFaultRMSE


@pytest.fixture(scope="module")
def tiny_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    study = Study(
        "tiny", "Two identical designs on a short flight: a tie, flagged.",
        scenarios=(Scenario("s", Plant("octorotor", bandwidth=100.0), reference="ch6",
                            duration=0.6, quick_duration=0.5, fault_time=0.3,
                            faults=("fail:motor=1,start=0.3",)),),
        designs=("ASMCA/wpi", "ASMCA/compiled-wpi"), figures=CH6_FIGURES,
        columns=(AfterFaultRMSE("theta"),),
        claims=(Claim("ASMCA/wpi beats its own generated C",
                      Lower(PITCH_RMSE_AFTER_FAULT, "ASMCA/wpi", "ASMCA/compiled-wpi",
                            scenario="s")),))
    study.run(out, quick=True)
    return out / "tiny"


def test_metrics_md_gives_units_and_says_a_quick_run_is_one(tiny_study):
    text = (tiny_study / "metrics.md").read_text()
    assert text.startswith("> Quick run")
    lines = text.splitlines()
    header = lines[lines.index(next(line for line in lines if line.startswith("| scenario")))]
    units = lines[lines.index(header) + 2]
    assert header.split(" | ")[3] == "rmse_z" and units.split(" | ")[3] == "*m*"
    assert "lost_control_reason" in header


def test_identical_designs_are_flagged_and_a_tie_is_not_a_win(tiny_study):
    text = (tiny_study / "metrics.md").read_text()
    assert "## Identical designs" in text
    assert "ASMCA/compiled-wpi flew the same trajectory as ASMCA/wpi" in text
    assert "DOES NOT HOLD (a tie): ASMCA/wpi beats its own generated C" in text
    assert "a tie with ASMCA/compiled-wpi" in text


def test_study_archives_are_uncompressed_by_default(tiny_study):
    archive = next(tiny_study.rglob("timeseries.npz"))
    with zipfile.ZipFile(archive) as handle:
        assert {info.compress_type for info in handle.infolist()} == {zipfile.ZIP_STORED}


def test_a_study_flies_fused_by_default_and_lists_the_designs_that_fell_back(tmp_path):
    """The default engine is the fused one; a design that cannot fuse (PX4's sequential
    least squares has no CasADi form) flies stepwise without a warning per run, and the study
    says which and why in metrics.md and run.json."""
    import json
    import warnings

    from studies.runner import STUDY_ENGINE

    assert STUDY_ENGINE == "fused"
    study = Study(
        "engines", "One design that fuses and one that does not.",
        scenarios=(Scenario("s", Plant("octorotor", bandwidth=100.0), reference="ch6",
                            duration=0.3, quick_duration=0.2, fault_time=0.1,
                            faults=("fail:motor=1,start=0.1",)),),
        designs=("ASMCA/wpi", "ASMCA/sls"), columns=(AfterFaultRMSE("theta"),))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        study.run(tmp_path, quick=True)
    folder = tmp_path / "engines"
    engine = json.loads((folder / "run.json").read_text())["engine"]
    assert engine["asked"] == "fused" and list(engine["stepwise"]) == ["ASMCA/sls"]
    assert "no CasADi form" in engine["stepwise"]["ASMCA/sls"]
    text = (folder / "metrics.md").read_text()
    assert "## Engine" in text and "- ASMCA/sls: fused engine not possible" in text
    runs = {p.parent.name: json.loads(p.read_text()) for p in folder.rglob("run.json")
            if p.parent != folder}
    assert runs["ASMCA_wpi"]["engine"] == "fused"


def test_run_priority_puts_scenarios_in_order_and_stepwise_runs_first_within_one():
    from studies.runner import COMPILE_FIRST, FIGURES_FIRST, run_priority

    ranked = sorted(((s, fused) for s in range(3) for fused in (True, False)),
                    key=lambda job: -run_priority(job[0], 3, job[1]))
    assert ranked == [(0, False), (0, True), (1, False), (1, True), (2, False), (2, True)]
    assert FIGURES_FIRST > run_priority(0, 1000, False)
    assert COMPILE_FIRST > FIGURES_FIRST  # a loop's runs never wait behind other tasks


def test_compile_loops_builds_every_loop_side_by_side_and_reports_the_compiler_time(
        capsys, monkeypatch):
    import threading
    import time

    from simulation.fused import LoopReady
    from studies import execution
    from studies.runner import compile_loops

    monkeypatch.setattr(execution, "usable_cores", lambda: 2)

    threads, started = set(), threading.Barrier(2, timeout=10)

    def build(seconds: float):
        def run() -> LoopReady:
            threads.add(threading.get_ident())
            started.wait()  # both builds at once, or this times out
            time.sleep(0.01)
            return LoopReady(True, build_seconds=seconds)
        return run

    loops = compile_loops({"a": build(1.5), "b": build(0.0)}, name="tiny")
    assert sorted(r.build_seconds for r in loops) == [0.0, 1.5]
    assert len(threads) == 2
    err = capsys.readouterr().err
    assert "tiny: compiled 1 of 2 fused loops (1.5 s of compiler time" in err
    assert compile_loops({}, name="none") == []
