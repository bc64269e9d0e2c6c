"""The Chapter 5 studies (:mod:`studies.ch5`): registered with Table 5.2, and both the estimation
and the active-FTC study write their tables, figures and checked claims (on one scenario each,
shortened)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

import studies
from models.faults import parse_fault
from studies.ch5 import ACTIVE_CLAIMS, CH5_ACTIVE_FTC, CH5_ESTIMATION, ESTIMATION_CLAIMS, SCENARIOS


def test_the_studies_are_registered_with_table_5_2():
    assert {"ch5-estimation", "ch5-active-ftc"} <= set(studies.STUDIES)
    assert SCENARIOS["abrupt25"].faults == ("loe:motor=1,loss=0.25,start=5,end=20",)
    incipient = parse_fault(SCENARIOS["incipient25"].faults[0])
    assert incipient.profile == "incipient" and incipient.loss == 0.25
    assert (incipient.start, incipient.end) == (5.0, 20.0)
    first, second = (parse_fault(f) for f in SCENARIOS["multiple"].faults)
    assert (first.motor, first.loss, first.profile) == (1, 0.3, "abrupt")
    assert (second.motor, second.loss, second.profile) == (2, 0.4, "incipient")
    assert SCENARIOS["abrupt25-uncertain"].uncertainty is not None
    names = {c.names()[0].pop() for c in (*ESTIMATION_CLAIMS, *ACTIVE_CLAIMS)}
    assert names <= set(SCENARIOS)


# ---- the studies, on one shortened scenario each ------------------------------------------

@pytest.fixture(scope="module")
def one_scenario_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("ch5")
    scenario = replace(SCENARIOS["abrupt25"], quick_duration=7.0)
    written = {}
    for study in (CH5_ESTIMATION, CH5_ACTIVE_FTC):
        small = replace(study, scenarios=(scenario,))
        written[study.name] = small.run(out, quick=True)
    return out, written


def test_the_estimation_study_writes_tables_figures_and_claims(one_scenario_runs):
    out, written = one_scenario_runs
    folder = out / "ch5-estimation"
    names = {p.name for p in written["ch5-estimation"]}
    assert {"metrics.csv", "metrics.md", "run.json", "estimation_per_motor.csv",
            "health_estimates.png", "tracking.png"} <= names
    meta = json.loads((folder / "run.json").read_text())
    claims = {c["text"]: c for c in meta["claims"]}
    assert len(claims) == 2  # the two claims on abrupt25, one per estimator
    kalman = next(c for t, c in claims.items() if "Kalman" in t)
    assert kalman["holds"], kalman["detail"]
    text = (folder / "metrics.md").read_text()
    assert "## Thesis claims" in text and "| abrupt25 | RNN |" in text and "| abrupt25 | KF |" \
        in text
    assert meta["rnn_model"]["data_seed"] == 0


def test_the_active_study_compares_every_information_source(one_scenario_runs):
    out, written = one_scenario_runs
    folder = out / "ch5-active-ftc"
    rows = (folder / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[1] for r in rows[1:]] == ["SMC", "ASMC", "AFTC-RNN", "AFTC-KF",
                                                  "AFTC-perfect"]
    assert {"tracking.png", "motors_1_2.png", "health_told.png"} <= \
        {p.name for p in written["ch5-active-ftc"]}
    claims = json.loads((folder / "run.json").read_text())["claims"]
    assert len(claims) == 4
    kf = next(c for c in claims if "Kalman" in c["text"])
    assert kf["holds"], kf["detail"]  # told the KF's estimate, the FTC beats both SMCs
