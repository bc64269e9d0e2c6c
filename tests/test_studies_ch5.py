"""Chapter 5 studies, the training data and the estimation metrics: the data are seeded and
form exactly what the estimator sees in the loop, the metrics measure what they say, and both
studies write their tables, figures and checked claims (on one scenario each, shortened)."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

import studies
from estimation.metrics import EstimationCriteria, estimation_metrics
from estimation.rnn_estimator import RNNArchitecture, bank_inputs
from estimation.sampled import SampledEstimator
from models.fault_information import NoInformation
from models.faults import FaultSchedule, parse_fault
from models.sensors import MeasurementNoise
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.simulator import simulate
from studies.ch5 import (
    ACTIVE_CLAIMS,
    CH5_ACTIVE_FTC,
    CH5_ESTIMATION,
    ESTIMATION_CLAIMS,
    SCENARIOS,
    estimation_row_values,
)
from studies.fdd_data import (
    NOISE_STD,
    DataSettings,
    ImperfectInformation,
    episode_samples,
    plan_episodes,
    replay_estimator,
)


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


# ---- metrics ------------------------------------------------------------------------------

def _signals():
    t = np.arange(0, 10, 0.01)
    truth = np.ones((t.size, 2))
    truth[(t >= 2) & (t < 7), 0] = 0.7
    estimate = truth.copy()
    # Motor 1: follows 0.4 s late with a 0.05 bias; motor 2: a 0.2 s dip to 0.8 at 8 s.
    estimate[(t >= 2.0) & (t < 2.4), 0] = 1.0
    estimate[(t >= 2.4) & (t < 7.0), 0] = 0.75
    estimate[(t >= 8.0) & (t < 8.2), 1] = 0.8
    return t, truth, estimate


def test_estimation_metrics_measure_settling_delay_and_false_alarms():
    t, truth, estimate = _signals()
    m = estimation_metrics(t, truth, estimate)
    assert m["1"]["settling_time_s"] == pytest.approx(0.4)
    assert m["1"]["detection_delay_s"] == pytest.approx(0.4)
    assert not m["1"]["false_alarm"]
    assert math.isnan(m["2"]["settling_time_s"]) and math.isnan(m["2"]["detection_delay_s"])
    assert m["2"]["false_alarm"] and m["2"]["min_when_healthy"] == pytest.approx(0.8)
    # Outside 3 s after the onset (2 s) and the recovery (7 s): 2 s of bias 0.05 in 7 s.
    assert m["1"]["rmse_after_settle"] == pytest.approx(0.05 * math.sqrt(200 / 400))
    shorter = estimation_metrics(t, truth, estimate, EstimationCriteria(persistence=0.5))
    assert not shorter["2"]["false_alarm"]  # the 0.2 s dip is shorter than the persistence


def test_an_estimate_that_never_settles_has_no_settling_time():
    t, truth, estimate = _signals()
    estimate[(t >= 2.4) & (t < 7.0), 0] = 0.9  # 0.2 off
    m = estimation_metrics(t, truth, estimate)
    assert math.isnan(m["1"]["settling_time_s"])
    values, per_motor = estimation_row_values(t, truth, estimate)
    assert values["faulty_motors"] == "1" and math.isnan(values["est_settling_s"])
    assert values["false_alarms"] == 1 and per_motor["2"]["false_alarm"]


# ---- training data ------------------------------------------------------------------------

def test_episodes_are_drawn_from_the_seed_with_losses_up_to_0_8():
    settings = DataSettings(episodes=30)
    assert plan_episodes(settings) == plan_episodes(settings)
    assert plan_episodes(settings) != plan_episodes(replace(settings, seed=1))
    faults = [parse_fault(f) for e in plan_episodes(settings) for f in e.faults]
    assert all(0.0 <= f.loss <= 0.8 for f in faults)
    assert {f.profile for f in faults} == {"abrupt", "incipient"}
    assert any(f.end is not None for f in faults) and any(f.end is None for f in faults)
    told = [e.told for e in plan_episodes(settings) if e.told is not None]
    assert 0 < len(told) < 30 and any(t.spurious for t in told)
    with pytest.raises(ValueError, match="multiple"):
        DataSettings(sample_period=0.0025, control_rate=1000.0)
    with pytest.raises(ValueError, match="max_loss"):
        DataSettings(max_loss=1.0)


def test_imperfect_information_delays_scales_and_adds_spurious_losses():
    t = np.arange(0, 4, 0.01)
    health = np.ones((t.size, 4))
    health[t >= 1.0, 0] = 0.6
    told = ImperfectInformation(0.5, 1.5, ("loe:motor=3,loss=0.2,start=2,end=3",)).report(
        t, health)
    assert np.allclose(told[t < 1.5, 0], 1.0) and np.allclose(told[t >= 1.5, 0], 0.4)
    assert np.allclose(told[(t >= 2) & (t < 3), 2], 0.8) and np.allclose(told[:, 1], 1.0)


def test_the_data_are_what_the_sampled_estimator_sees_in_the_loop():
    """Fly with a recording estimator in the loop; the recorded means, formed into the bank's
    inputs, are the training inputs of the same flight, and replaying gives the same."""

    class Recorder:
        def reset(self, t0, measurement, reference, n_motors):
            self.rows = []

        def step(self, t, measurement, reference, u_prev):
            self.rows.append(bank_inputs(RNNArchitecture(), u_prev, measurement[6] -
                                         reference[3, 0], measurement[7] - reference[4, 0])[0])
            return np.ones(4), {}

    from controllers.base import CasadiController
    from controllers.ch5_smc import asmc5_law
    from studies.ch5 import ch5_reference
    from studies.fdd_data import PLANT

    vehicle = PLANT.build()
    noise = MeasurementNoise(std=NOISE_STD, seed=4)
    in_loop = SampledEstimator(Recorder(), 20)
    result = simulate(vehicle, FlightControlSystem(CasadiController(asmc5_law(vehicle), 1e-3),
                                                   estimator=in_loop),
                      SimulationConfig(duration=1.0), reference=ch5_reference(),
                      information=NoInformation(), noise=noise,
                      faults=FaultSchedule.from_text(("loe:motor=1,loss=0.3,start=0.4",), 4))
    inputs, targets, times = episode_samples(result, noise, 20)
    assert inputs.shape == (50, 4, 2) and np.allclose(times, np.arange(50) * 0.02 + 0.019)
    assert np.allclose(np.array(in_loop.inner.rows), inputs, rtol=0, atol=1e-12)
    assert np.allclose(targets[-1], [0.7, 1, 1, 1])
    replayed = SampledEstimator(Recorder(), 20)
    replay_estimator(replayed, result, noise)
    assert np.allclose(np.array(replayed.inner.rows), inputs, rtol=0, atol=1e-12)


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
