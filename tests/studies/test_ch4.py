"""The Chapter 4 studies (``studies.ch4``): declarations checked without flying, then quick runs
of the disturbance study and of one plant of the payload and Table 4.4 studies: their tables,
the thesis' columns, the claims evaluated (not their truth), the figures, and the rows equal to
the stored quick baselines (tests/data/baseline_quick/ch4-*)."""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace

import numpy as np
import pytest
from study_baseline import DATA, compare_rows, read_rows, skip_unless_same_environment

import studies
from controllers.registry import get_law, make_law
from models.disturbances import ParametricUncertainty, PayloadEvent, StepDisturbance
from models.fault_information import NoInformation
from studies import Plant, Study, get_study
from studies.ch4 import (
    DISTURBANCE,
    DOB_LAWS,
    FUZZY,
    FUZZY_SURFACE,
    LAWS,
    PHI_PITCH,
    PSI0_PITCH,
    TABLE44_PLANTS,
    TABLE44_SCENARIOS,
    TABLE_4_4,
    expected_offset,
)
from studies.claims import Claim, Completed
from studies.cli import main
from studies.designs import parse_design

CH4 = ("ch4-payload", "ch4-disturbance", "ch4-table44")

# --------------------------------------------------------------------------------------------
# declarations
# --------------------------------------------------------------------------------------------


def test_the_studies_are_registered_and_fly_the_chapter_4_laws():
    assert [n for n in studies.STUDIES if n.startswith("ch4-")] == list(CH4)
    for name, law in {**LAWS, **DOB_LAWS}.items():
        assert get_law(law).output == "motor", name
    table = get_study("ch4-table44")
    assert [(d.name, d.law, d.allocator) for d in table.designs] == [
        ("compared-ASMC", "cASMC", None), ("ASMC", "ASMC4", None), ("AFSMC", "AFSMC", None)]
    assert [d.law for d in get_study("ch4-disturbance").designs] == [
        "ASMC4", "ASMC4-DOB", "AFSMC", "AFSMC-DOB"]
    assert [d.label for d in get_study("ch4-payload").designs] == ["AFSMC", "LQRCA/wpi"]


def test_table44_scenarios_are_table_4_3_on_four_plants():
    study = get_study("ch4-table44")
    assert [s.name for s in study.scenarios] == [
        f"{fault}-{plant}" for plant in ("8N-lag15", "8N-lag100", "6N-lag15", "6N-lag100")
        for fault in ("loe30", "loe50")]
    limits = {name: (p.build().actuators.bandwidth, p.thrust_limit)
              for name, p in TABLE44_PLANTS.items()}
    assert limits == {"8N-lag15": (15.0, 8.0), "8N-lag100": (100.0, 8.0),
                      "6N-lag15": (15.0, 6.0), "6N-lag100": (100.0, 6.0)}
    scenario = TABLE44_SCENARIOS["loe50", "6N-lag100"]
    assert scenario.faults == ("loe:motor=1,loss=0.5,start=25,end=60",)
    assert scenario.uncertainty == ParametricUncertainty(inertia_scale=(1.1, 1.1, 1.1))
    assert (scenario.duration, scenario.fault_time) == (70.0, 25.0)
    health = scenario.fault_schedule(4).health(np.array([24.9, 25.0, 59.9, 60.0]))
    assert health[:, 0].tolist() == [1.0, 0.5, 0.5, 1.0]


def test_the_thesis_values_sit_beside_the_right_rows():
    columns = {c.name: c for c in get_study("ch4-table44").columns}
    e_rmse, max_u = columns["thesis_e_rmse"], columns["thesis_max_u"]
    for (fault, design), (rmse, peak) in TABLE_4_4.items():
        for plant in TABLE44_PLANTS:
            key = (TABLE44_SCENARIOS[fault, plant].name, parse_design(
                {**LAWS, **DOB_LAWS}[design]).label)
            assert (e_rmse.values[key], max_u.values[key]) == (rmse, peak)
    assert len(e_rmse.values) == 4 * len(TABLE44_PLANTS)


def test_payload_and_disturbance_scenarios_carry_the_section_4_5_conditions():
    payload = get_study("ch4-payload").scenarios[0]
    assert payload.payload == (PayloadEvent(10.0, 0.6), PayloadEvent(70.0, -0.6))
    assert isinstance(payload.information, NoInformation)
    schedule = payload.parameter_schedule(payload.vehicle.build())
    assert schedule.mass(np.array([9.9, 10.0, 69.9, 70.0])).tolist() == [1.4, 2.0, 2.0, 1.4]
    assert DISTURBANCE.disturbances == (StepDisturbance("pitch", 0.5, 10.0),)
    assert DISTURBANCE.disturbance_set().sample(np.array([9.9, 10.0]), np.array(
        [0.03, 0.03, 0.04]))[:, 4].tolist() == [0.0, 0.015]
    # sigma_ss / lambda: d / k_c3 (the default clip reading; d Phi / k_c3 for ratio) over the
    # error gain of sigma (k_c2 = 100, the printed pairing; k_c1 = 20 for Chapter 3's).
    assert expected_offset() == pytest.approx(0.5 / 12.0 / 100.0)
    assert expected_offset({"boundary_layer": "ratio"}) == pytest.approx(0.5 * 0.2 / 12 / 100)
    assert expected_offset({"gain_pairing": "ch3"}) == pytest.approx(0.5 / 12.0 / 20.0)
    assert expected_offset({"boundary_layer": "ratio", "gain_pairing": "ch3"}) == \
        pytest.approx(0.5 * 0.2 / 12.0 / 20.0)


def test_the_study_constants_are_those_of_the_laws():
    """The offset bound and the fuzzy surface use the pitch channel of AFSMC as built."""
    law = make_law("AFSMC", Plant("qball_x4", calibration="table-4.4").build())
    gains = law.parameters["gains"]
    assert (gains["boundary_layer"][1], gains["kc3"][1]) == (PHI_PITCH, 12.0)
    assert law.parameters["psi_nominal"][1] == PSI0_PITCH
    assert law.parameters["fuzzy"] == FUZZY.to_dict()
    *_, z = replace(FUZZY_SURFACE, points=5).grid()
    assert z.shape == (5, 5) and np.all(np.isfinite(z))
    assert z[0, 0] == 0.0  # small |sigma|, no adaptation: rule "0" of Table 4.2
    assert z[-1, 0] > 0.0 > z[0, -1]  # fast adaptation thickens, a far sigma thins


def test_unknown_ch4_study_or_scenario_is_refused(capsys, tmp_path):
    assert main(["study", "run", "ch4-table", "--out", str(tmp_path)]) == 2
    assert "unknown study 'ch4-table'" in capsys.readouterr().err
    with pytest.raises(ValueError, match=r"unknown scenario\(s\) or design\(s\) \['loe40'\]"):
        replace(get_study("ch4-table44"),
                claims=(Claim("c", Completed("loe40", "ASMC")),))


# --------------------------------------------------------------------------------------------
# quick runs
# --------------------------------------------------------------------------------------------


def _subset(name: str, scenarios: tuple[str, ...], figures: bool = True) -> Study:
    """Study ``name`` on some of its scenarios, with the claims about them."""
    study = get_study(name)
    kept = tuple(s for s in study.scenarios if s.name in scenarios)
    claims = tuple(c for c in study.claims if c.names()[0] <= set(scenarios))
    return replace(study, scenarios=kept, claims=claims,
                   figures=study.figures if figures else None)


#: The fast subsets: the 100 rad/s plant (8 N) of the payload and Table 4.4 studies; the whole
#: disturbance study.
SUBSETS = {"ch4-payload": ("lag100",), "ch4-table44": ("loe30-8N-lag100", "loe50-8N-lag100"),
           "ch4-disturbance": ("lag15", "lag100")}


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """``quick(name) -> (folder, written files)`` of a quick run of the subset (run once).

    Drawing is most of a quick run's time and no row or claim depends on it, so a subset of
    more than one scenario flies without figures, and the files written are those of its
    first scenario flown again with them (the figures are drawn per scenario)."""
    out = tmp_path_factory.mktemp("ch4")
    done: dict[str, list] = {}

    def run(name: str):
        if name not in done:
            scenarios = SUBSETS[name]
            if len(scenarios) == 1:
                done[name] = _subset(name, scenarios).run(out, quick=True)
            else:
                _subset(name, scenarios, figures=False).run(out, quick=True)
                done[name] = _subset(name, scenarios[:1]).run(out / "drawn", quick=True)
        return out / name, done[name]

    return run


def _rows(folder):
    with (folder / "metrics.csv").open(newline="") as handle:
        return list(csv.DictReader(handle))


def _claims(folder):
    return json.loads((folder / "run.json").read_text())["claims"]


@pytest.mark.parametrize("name", CH4)
def test_quick_run_matches_the_stored_baseline_rows(quick, name):
    skip_unless_same_environment(DATA / "baseline_quick" / name)
    folder, _ = quick(name)
    stored = [row for row in read_rows(DATA / "baseline_quick" / name / "metrics.csv")
              if row["scenario"] in SUBSETS[name]]
    compare_rows(_rows(folder), stored)
    expected = {c["text"]: c["holds"] for c in json.loads(
        (DATA / "baseline_quick" / name / "claims.json").read_text())}
    assert {c["text"]: c["holds"] for c in _claims(folder)} == \
        {text: expected[text] for text in (c["text"] for c in _claims(folder))}


def test_table44_quick_writes_the_table_4_4_columns_and_figures(quick):
    folder, written = quick("ch4-table44")
    rows = _rows(folder)
    assert {"scenario", "controller", "e_rmse", "max_u", "completed", "thesis_e_rmse",
            "thesis_max_u"} <= set(rows[0])
    assert [(r["scenario"], r["controller"]) for r in rows] == [
        (s, d) for s in SUBSETS["ch4-table44"] for d in ("compared-ASMC", "ASMC", "AFSMC")]
    thesis = {(r["scenario"].split("-")[0], r["controller"]): (r["thesis_e_rmse"],
                                                              r["thesis_max_u"]) for r in rows}
    assert thesis["loe30", "ASMC"] == ("0.5139", "0.7387")
    assert thesis["loe50", "AFSMC"] == ("0.5628", "0.8959")
    assert thesis["loe30", "AFSMC"] == ("nan", "nan")
    for row in rows:  # e_rmse is (4-48) on pitch in degrees, max_u actuator 1's applied peak
        assert float(row["e_rmse"]) == pytest.approx(math.degrees(float(row["rmse_theta"])),
                                                     rel=1e-3)
        assert 0.0 < float(row["max_u"]) <= 1.0
    claims = _claims(folder)
    assert [c["text"].split(":")[0] for c in claims] == ["8N-lag100"] * 3
    tables, chattering = [c for c in claims if "chatters" not in c["text"]], \
        [c for c in claims if "chatters" in c["text"]]
    assert all("e_RMSE (4-48) in degrees ASMC" in c["detail"] or
               "e_RMSE (4-48) in degrees AFSMC" in c["detail"] for c in tables)
    # The chattering claim names its measure: the default high-frequency reading.
    assert len(chattering) == 1 and "(RMS above 2 Hz)" in chattering[0]["detail"]
    names = {p.name for p in written}
    assert {"tracking.png", "motor_1.png", "adaptive.png", "boundary_layer.png", "k_hat.png",
            "fuzzy_surface.png", "metrics.md"} <= names
    assert "d_hat.png" not in names  # no observer in this study
    assert (folder / "loe30-8N-lag100" / "cASMC" / "timeseries.npz").exists()


def test_disturbance_quick_reports_the_offset_and_the_observer_estimate(quick):
    folder, written = quick("ch4-disturbance")
    rows = {(r["scenario"], r["controller"]): r for r in _rows(folder)}
    assert set(rows) == {(s, d) for s in ("lag15", "lag100")
                         for d in ("ASMC", "ASMC-DOB", "AFSMC", "AFSMC-DOB")}
    for (_, design), row in rows.items():
        observer = design.endswith("-DOB")
        assert math.isnan(float(row["d_hat_theta"])) != observer or row["completed"] == "False"
    assert float(rows["lag100", "ASMC-DOB"]["d_hat_theta"]) == pytest.approx(0.5, abs=0.05)
    texts = [c["text"] for c in _claims(folder)]
    # sigma_ss / lambda under the default readings (clip, printed pairing): d / (k_c3 k_c2)
    assert len(texts) == 6 and any("d / (k_c3 lambda) = 0.0239 deg" in t for t in texts)
    assert "d_hat.png" in {p.name for p in written}


def test_payload_quick_measures_each_event(quick):
    folder, written = quick("ch4-payload")
    rows = {r["controller"]: r for r in _rows(folder)}
    assert set(rows) == {"AFSMC", "LQR"}
    assert rows["LQR"]["allocator"] == "wpi"
    for row in rows.values():
        assert float(row["peak_z_error_pickup"]) > 0.0
        assert math.isnan(float(row["peak_z_error_drop"]))  # the quick run ends at 56 s
    assert math.isnan(float(rows["LQR"]["mass_error_loaded"]))  # LQR estimates no mass
    assert len(_claims(folder)) == 5
    assert {"tracking.png", "adaptive.png", "gamma_hat.png"} <= {p.name for p in written}
