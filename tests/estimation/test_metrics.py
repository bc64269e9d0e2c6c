"""The estimation metrics (:mod:`estimation.metrics`): settling time, detection delay, false
alarms and the error after settling measure what they say, and an estimate that never settles
has no settling time (nor has its row of the Chapter 5 tables)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.metrics import EstimationCriteria, estimation_metrics
from studies.ch5 import estimation_row_values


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


def test_an_abrupt_change_of_level_is_a_change_of_the_fault_state():
    # Table 5.3's scenario 1 in small: 20 % from 2 s, 35 % from 6 s; the estimate follows each
    # change 0.5 s late.
    t = np.arange(0, 12, 0.01)
    truth = np.ones((t.size, 1))
    truth[(t >= 2) & (t < 6), 0] = 0.8
    truth[t >= 6, 0] = 0.65
    estimate = truth.copy()
    estimate[(t >= 2.0) & (t < 2.5), 0] = 1.0
    estimate[(t >= 6.0) & (t < 6.5), 0] = 0.8
    m = estimation_metrics(t, truth, estimate)["1"]
    # The 0.15 lag after 6 s is inside the settling window of the change of level.
    assert m["rmse_after_settle"] == 0.0 and m["max_error_after_settle"] == 0.0
    assert m["settling_time_s"] == pytest.approx(0.5)  # from each change, the worst
    assert m["detection_delay_s"] == pytest.approx(0.5)
    # An incipient fault is no change of level: its slow drift is followed, not excused.
    slow = np.ones((t.size, 1))
    slow[t >= 2, 0] = 1.0 - 0.35 * -np.expm1(-0.3 * (t[t >= 2] - 2.0))
    lagging = np.vstack([np.ones((50, 1)), slow[:-50]])
    drift = estimation_metrics(t, slow, lagging)["1"]
    assert drift["rmse_after_settle"] > 0.0
    assert EstimationCriteria().to_dict()["jump"] == 0.01
