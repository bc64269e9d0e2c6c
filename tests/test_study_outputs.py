"""What a study writes: units, quick-run note, applied commands, losses, ties, archives."""

from __future__ import annotations

import math
import zipfile

import numpy as np
import pytest

from controllers.open_loop import OpenLoop
from models import coaxial_octorotor_vehicle, hover_trim
from simulation import SimulationConfig, simulate
from simulation.loss import LossCriteria
from studies import Claim, Plant, Scenario, Study
from studies.claims import PITCH_RMSE_AFTER_FAULT, Lower
from studies.figures import CH6_FIGURES
from studies.metrics import AfterFaultChattering, AfterFaultRMSE, identical_runs, run_metrics


@pytest.fixture(scope="module")
def falling():
    """An octorotor with every motor at 2 (clipped to 1 by the ESC) then off: it climbs, then
    falls; and one with all motors off from 1 m, lost at about 0.5 s."""
    octo = coaxial_octorotor_vehicle()
    start = hover_trim(octo, position=(0, 0, 1.0)).state
    lost = simulate(octo, OpenLoop(np.zeros(8)), SimulationConfig(duration=2.0),
                    initial_state=start)
    over = simulate(octo, OpenLoop(np.full(8, 2.0)), SimulationConfig(duration=0.2),
                    initial_state=start, loss=LossCriteria(max_position_error=(math.inf,) * 3))
    return lost, over


def test_max_u_is_the_applied_command_and_the_demand_is_reported_beside_it(falling):
    _, over = falling
    metrics = run_metrics(over, fault_time=None, recovery_channel="z", recovery_band=0.1)
    assert metrics["max_u"] == 1.0
    assert metrics["max_u_demanded"] == 2.0


def test_after_fault_metrics_of_a_run_lost_before_its_fault_are_nan(falling):
    lost, _ = falling
    assert lost.metadata["lost_control_reason"] == "ground"
    scenario = Scenario("s", Plant("octorotor"), "ch6", fault_time=1.5)
    assert math.isnan(AfterFaultChattering()(lost, scenario))


def test_identical_runs_are_found_to_round_off_and_only_then(falling):
    lost, over = falling
    assert identical_runs({"a": lost, "b": lost}) == {"b": "a"}
    assert identical_runs({"a": lost, "b": over}) == {}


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
    assert "DOES NOT HOLD: ASMCA/wpi beats its own generated C" in text
    assert "a tie with ASMCA/compiled-wpi" in text


def test_study_archives_are_uncompressed_by_default(tiny_study):
    archive = next(tiny_study.rglob("timeseries.npz"))
    with zipfile.ZipFile(archive) as handle:
        assert {info.compress_type for info in handle.infolist()} == {zipfile.ZIP_STORED}


def test_compressed_archives_on_request(falling, tmp_path):
    lost, _ = falling
    npz, _ = lost.save(tmp_path / "run", compress=True)
    with zipfile.ZipFile(npz) as handle:
        assert {info.compress_type for info in handle.infolist()} == {zipfile.ZIP_DEFLATED}
