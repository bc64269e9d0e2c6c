"""The Chapter 5 studies (:mod:`studies.ch5`): registered with Table 5.2, and both the estimation
and the active-FTC study write their tables, figures and checked claims (on one scenario each,
shortened)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

import studies
from models.faults import FaultSchedule, parse_fault
from studies.ch5 import (
    ACTIVE_CLAIMS,
    ACTIVE_DESIGNS,
    CH5_ACTIVE_FTC,
    CH5_ESTIMATION,
    ESTIMATION_CLAIMS,
    RNN_SMOOTHING,
    SCENARIOS,
    TABLE_5_3,
    Ch5Design,
    fly,
)

DEFAULT_READINGS = {"boundary_layer": "clip", "psi_adaptation": "tuned",
                    "actuator_noise": "thesis"}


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
    assert len(claims) == 3  # the three claims on abrupt25, one per estimator
    kalman = next(c for t, c in claims.items() if "oracle Kalman" in t)
    assert kalman["holds"], kalman["detail"]
    text = (folder / "metrics.md").read_text()
    assert "## Thesis claims" in text and "| abrupt25 | RNN |" in text and \
        "| abrupt25 | KF-oracle |" in text
    assert isinstance(meta["rnn_model"]["data_seed"], int)
    assert [c["text"].split(":")[1].strip().split(" estimates")[0] for c in meta["claims"]] == [
        "the RNN bank", "the oracle Kalman filter (the plant's own model and noise; beyond the "
        "thesis)", "the fair Kalman filter (a model 10 % off, a guessed actuator noise; beyond "
        "the thesis)"]
    assert "| abrupt25 | KF-fair |" in text


def test_the_active_study_compares_every_information_source(one_scenario_runs):
    out, written = one_scenario_runs
    folder = out / "ch5-active-ftc"
    rows = (folder / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[1] for r in rows[1:]] == ["SMC", "ASMC", "AFTC-RNN", "AFTC-KF-oracle",
                                                  "AFTC-KF-fair", "AFTC-perfect"]
    assert {"tracking.png", "motors_1_2.png", "health_told.png"} <= \
        {p.name for p in written["ch5-active-ftc"]}
    claims = json.loads((folder / "run.json").read_text())["claims"]
    assert len(claims) == 5
    kf = next(c for c in claims if "oracle Kalman" in c["text"])
    assert kf["holds"], kf["detail"]  # told the KF's estimate, the FTC beats both SMCs


# ---- readings -------------------------------------------------------------------------------

def test_the_studies_take_the_laws_readings_and_the_actuator_noise():
    for study in (CH5_ESTIMATION, CH5_ACTIVE_FTC):
        assert study.reading_keys == ("boundary_layer", "psi_adaptation", "actuator_noise")
        assert study.resolve_readings() == DEFAULT_READINGS
        with pytest.raises(ValueError, match="reading actuator_noise: unknown value 'loud'; "
                                             "valid: thesis, none"):
            study.resolve_readings({"actuator_noise": "loud"})
        with pytest.raises(ValueError, match="the reading chattering does not apply"):
            study.resolve_readings({"chattering": "motion"})


def test_every_run_json_and_metrics_md_records_the_readings(one_scenario_runs):
    out, _ = one_scenario_runs
    for study, flight in (("ch5-estimation", "flight"), ("ch5-active-ftc", "AFTC-RNN")):
        folder = out / study
        assert json.loads((folder / "run.json").read_text())["readings"] == DEFAULT_READINGS
        flown = json.loads((folder / "abrupt25" / flight / "run.json").read_text())
        assert flown["readings"] == DEFAULT_READINGS
        assert flown["actuator_noise"]["std"] == 0.05
        header = (folder / "metrics.md").read_text().split("\n\n")[1]
        assert header == ("Readings of the thesis (`docs/theory.md`, \"Readings\"): "
                          "`boundary_layer=clip`, `psi_adaptation=tuned`, "
                          "`actuator_noise=thesis`.")


def test_the_readings_build_the_laws_and_the_actuator_noise():
    scenario = replace(SCENARIOS["abrupt25"], duration=0.3)
    design = Ch5Design("ASMC", "ASMC5")
    quiet = fly(scenario, design, readings={"actuator_noise": "none"})
    noisy = fly(scenario, design, readings={"actuator_noise": "thesis"})
    ratio = fly(scenario, design, readings={"actuator_noise": "none", "boundary_layer": "ratio"})
    np.testing.assert_array_equal(quiet.applied, quiet.command)
    assert quiet.metadata["actuator_noise"] is None
    assert np.std(noisy.applied - noisy.command) == pytest.approx(0.05, rel=0.1)
    assert not np.array_equal(ratio.command, quiet.command)   # the law took the reading
    assert ratio.metadata["readings"]["boundary_layer"] == "ratio"
    # The seeds are the scenario's: the same readings fly the same run.
    again = fly(scenario, design, readings={"actuator_noise": "thesis"})
    np.testing.assert_array_equal(again.state, noisy.state)


# ---- Table 5.3 ------------------------------------------------------------------------------

def test_table_5_3_is_flown_with_its_claims():
    assert TABLE_5_3 == ("abrupt20-35", "incipient20-abrupt35")
    t = np.array([4.9, 5.0, 14.9, 15.0, 29.9])
    abrupt = FaultSchedule.from_text(SCENARIOS["abrupt20-35"].faults, 4).health(t)[:, 0]
    np.testing.assert_allclose(abrupt, [1.0, 0.8, 0.8, 0.65, 0.65])
    incipient = FaultSchedule.from_text(SCENARIOS["incipient20-abrupt35"].faults, 4).health(t)
    assert incipient[1, 0] == 1.0 and 0.8 < incipient[2, 0] < 0.82
    np.testing.assert_allclose(incipient[3:, 0], 0.65)
    assert all(SCENARIOS[name].quick_duration > 15.0 for name in TABLE_5_3)
    for name in TABLE_5_3:
        texts = [c.text for c in ACTIVE_CLAIMS if c.names()[0] == {name}]
        rnn = next(t for t in texts if "RNN" in t)
        assert "Fig. 5.1" in rnn and "than the conventional and the adaptive SMC" in rnn
        lower = next(c for c in ACTIVE_CLAIMS if c.text == rnn).checks[0]
        assert (lower.best, lower.than, lower.margin) == ("AFTC-RNN", ("SMC", "ASMC"), 0.02)
        assert any(c.names()[0] == {name} and "RNN bank estimates" in c.text
                   for c in ESTIMATION_CLAIMS)


def test_the_rnn_claims_say_the_ftc_uses_the_smoothing_filter():
    rnn_ftc = [c.text for c in ACTIVE_CLAIMS if "with the RNN bank" in c.text]
    assert len(rnn_ftc) == 5
    assert all(f"its estimate through the {RNN_SMOOTHING:g} s smoothing filter" in t
               for t in rnn_ftc)
    assert [d.name for d in ACTIVE_DESIGNS if d.source in ("kalman-oracle", "kalman-fair")] == [
        "AFTC-KF-oracle", "AFTC-KF-fair"]


def test_the_rnn_bank_is_the_one_trained_under_the_studys_readings(monkeypatch):
    import studies.ch5 as ch5
    from estimation.fdd_model import DEFAULT_MODEL

    shipped = ch5.load_rnn(None)[1]
    under = shipped["data"]["settings"].get("law_readings", dict(ch5.LEGACY_LAW_READINGS))
    noise = "none" if shipped["data"]["settings"]["actuator_noise_std"] == 0 else "thesis"
    same = {**under, "actuator_noise": noise}
    _, meta = ch5.rnn_for_readings(same)
    assert meta["why"].startswith("the shipped model")
    asked = []

    def fake_cache(data, training, **kwargs):
        asked.append((data, training))
        return DEFAULT_MODEL, True

    monkeypatch.setattr(ch5, "cached_model", fake_cache)
    other = next(v for v in ("ratio", "clip") if v != under["boundary_layer"])
    _, meta = ch5.rnn_for_readings({**same, "boundary_layer": other}, quick=True)
    (data, training), = asked
    assert data.law_readings["boundary_layer"] == other
    assert data.seed == training.seed == shipped["data"]["seed"]
    assert meta["trained_for"]["law_readings"]["boundary_layer"] == other
    assert "trained under other readings" in meta["why"] and "quick" in meta["why"]
    # A model given explicitly is used as it is.
    assert "why" not in ch5.rnn_for_readings({**same, "boundary_layer": other},
                                             DEFAULT_MODEL)[1]


def test_the_active_study_compiles_each_loop_once_before_it_flies(monkeypatch):
    # Issue 20: a cold cache compiled the loops one after another as the runs flew (99 s cold
    # against 13 s warm); they are compiled first, side by side, each once.
    from studies import ch5

    seen = []
    monkeypatch.setattr(ch5, "compile_loops",
                        lambda builds, name: seen.append((name, list(builds))))
    jobs = [(s, d) for s in CH5_ACTIVE_FTC.scenarios for d in ACTIVE_DESIGNS]
    rnn = ch5.rnn_for_readings(DEFAULT_READINGS, None, quick=True)
    ch5.compile_active_loops(CH5_ACTIVE_FTC, jobs, quick=True, rnn=rnn,
                             readings=DEFAULT_READINGS)
    ((name, keys),) = seen
    assert name == "ch5-active-ftc"
    designs = [json.loads(key)[1] for key in keys]
    # One loop per design: the oracle told the plant of the uncertain scenario flies the
    # loop of the others, its model being in the filter's state (the KF designs' loops are
    # one source, built once under the cache's build lock).
    assert sorted(designs) == sorted(d.name for d in ACTIVE_DESIGNS)
    assert len(keys) < len(jobs)
