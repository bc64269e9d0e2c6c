"""Tests of the actuator fault specifications and schedules (models/faults.py)."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from models.faults import (
    Failure,
    FaultSchedule,
    Intermittent,
    LossOfEffectiveness,
    StuckAt,
    fault_from_dict,
    format_fault,
    parse_fault,
    staged_loss,
)

T = np.linspace(0.0, 30.0, 3001)  # 0.01 s grid


def test_abrupt_loss_is_zero_before_onset_and_full_after() -> None:
    fault = LossOfEffectiveness(motor=1, loss=0.5, start=14.0)
    loss = fault.loss_at(T)
    assert np.all(loss[T < 14.0] == 0.0)
    assert np.all(loss[T >= 14.0] == 0.5)


def test_incipient_loss_follows_the_closed_form_of_5_26() -> None:
    fault = LossOfEffectiveness(1, 0.25, 5.0, profile="incipient", rate=0.5)
    expected = np.where(T >= 5.0, 0.25 * (1.0 - np.exp(-0.5 * (T - 5.0))), 0.0)
    np.testing.assert_allclose(fault.loss_at(T), expected, rtol=0, atol=1e-15)


def test_ramp_loss_rises_linearly_to_its_final_value() -> None:
    fault = LossOfEffectiveness(1, 1.0, 14.0, profile="ramp", ramp_time=10.0)
    loss = fault.loss_at(np.array([13.9, 14.0, 16.5, 19.0, 24.0, 30.0]))
    np.testing.assert_allclose(loss, [0.0, 0.0, 0.25, 0.5, 1.0, 1.0])


def test_loss_vanishes_after_recovery_time() -> None:
    fault = LossOfEffectiveness(1, 0.3, 5.0, end=20.0)
    loss = fault.loss_at(np.array([4.99, 5.0, 19.99, 20.0, 25.0]))
    np.testing.assert_array_equal(loss, [0.0, 0.3, 0.3, 0.0, 0.0])


def test_failure_is_complete_loss() -> None:
    schedule = FaultSchedule([Failure(motor=2, start=1.0)], n_motors=4)
    health = schedule.health(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_array_equal(health[:, 1], [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(health[:, [0, 2, 3]], np.ones((3, 3)))


def test_intermittent_loss_is_present_during_the_duty_fraction_of_each_period() -> None:
    fault = Intermittent(motor=3, loss=0.4, start=10.0, end=20.0, period=2.0, duty=0.25)
    t = np.array([9.9, 10.0, 10.49, 10.5, 11.9, 12.0, 12.2, 19.9, 20.0, 20.1])
    expected = [0.0, 0.4, 0.4, 0.0, 0.0, 0.4, 0.4, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(fault.loss_at(t), expected)


def test_stuck_motor_is_frozen_and_keeps_its_health() -> None:
    schedule = FaultSchedule([StuckAt(motor=2, value=0.3, start=5.0, end=10.0)], n_motors=4)
    t = np.array([4.0, 5.0, 9.0, 10.0])
    mask, values = schedule.stuck(t)
    np.testing.assert_array_equal(mask[:, 1], [False, True, True, False])
    np.testing.assert_array_equal(values[:, 1], [0.0, 0.3, 0.3, 0.0])
    assert not mask[:, [0, 2, 3]].any()
    np.testing.assert_array_equal(schedule.health(t), np.ones((4, 4)))


def test_overlapping_stuck_faults_last_declared_wins() -> None:
    schedule = FaultSchedule([StuckAt(1, 0.2, 0.0), StuckAt(1, 0.7, 5.0, end=8.0)], n_motors=4)
    _, values = schedule.stuck(np.array([1.0, 6.0, 9.0]))
    np.testing.assert_array_equal(values[:, 0], [0.2, 0.7, 0.2])


def test_healths_of_simultaneous_faults_on_one_motor_multiply() -> None:
    schedule = FaultSchedule(
        [LossOfEffectiveness(1, 0.5, 2.0), LossOfEffectiveness(1, 0.2, 4.0)], n_motors=8
    )
    health = schedule.health(np.array([0.0, 3.0, 5.0]))
    np.testing.assert_allclose(health[:, 0], [1.0, 0.5, 0.4])


def test_chapter_6_case_2_schedule() -> None:
    schedule = FaultSchedule([Failure(1, 14.0), LossOfEffectiveness(5, 0.4, 14.0)], n_motors=8)
    health = schedule.health(np.array([13.0, 14.0]))
    assert health.shape == (2, 8)
    np.testing.assert_allclose(health[1], [0.0, 1, 1, 1, 0.6, 1, 1, 1])
    np.testing.assert_allclose(schedule.loss(np.array([14.0]))[0, [0, 4]], [1.0, 0.4])


def test_health_stays_in_unit_interval_and_has_grid_shape() -> None:
    schedule = FaultSchedule(
        [
            LossOfEffectiveness(1, 1.0, 1.0, profile="ramp", ramp_time=3.0),
            Intermittent(2, 0.9, 0.0, 30.0, period=1.0, duty=0.5),
            LossOfEffectiveness(2, 0.7, 3.0, profile="incipient", rate=2.0),
        ],
        n_motors=6,
    )
    health = schedule.health(T)
    assert health.shape == (T.size, 6)
    assert np.all((health >= 0.0) & (health <= 1.0))


def test_fault_free_schedule() -> None:
    schedule = FaultSchedule.none(4)
    np.testing.assert_array_equal(schedule.health(T), np.ones((T.size, 4)))
    assert schedule.first_onset is None
    assert schedule.events() == []
    assert "fault-free" in schedule.summary()


def test_first_onset_is_the_earliest_start() -> None:
    schedule = FaultSchedule([LossOfEffectiveness(4, 0.5, 70.0), Failure(1, 50.0)], n_motors=4)
    assert schedule.first_onset == 50.0


def test_events_list_onsets_and_recoveries_in_time_order() -> None:
    schedule = FaultSchedule(
        [LossOfEffectiveness(4, 0.5, 70.0), LossOfEffectiveness(1, 0.5, 50.0, end=60.0)],
        n_motors=4,
    )
    assert schedule.events() == [
        (50.0, "motor 1: 50 % loss"),
        (60.0, "motor 1: recovered"),
        (70.0, "motor 4: 50 % loss"),
    ]
    assert "motor 4: 50 % loss" in schedule.summary()


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: LossOfEffectiveness(1, 1.5, 5.0), "loss 1.5 outside [0, 1]"),
        (lambda: LossOfEffectiveness(1, -0.1, 5.0), "loss -0.1 outside [0, 1]"),
        (lambda: LossOfEffectiveness(0, 0.5, 5.0), "motor 0 out of range"),
        (lambda: LossOfEffectiveness(1.5, 0.5, 5.0), "motor must be an integer"),
        (lambda: LossOfEffectiveness(1, 0.5, 5.0, end=3.0),
         "end must be after start (end 3, start 5)"),
        (lambda: LossOfEffectiveness(1, 0.5, math.nan), "start is not finite (nan)"),
        (lambda: LossOfEffectiveness(1, math.inf, 5.0), "loss is not finite (inf)"),
        (lambda: LossOfEffectiveness(1, 0.5, -1.0), "start -1 is negative"),
        (lambda: LossOfEffectiveness(1, 0.5, 5.0, profile="incipient"), "positive rate"),
        (
            lambda: LossOfEffectiveness(1, 0.5, 5.0, profile="incipient", rate=-1.0),
            "rate -1 must be positive",
        ),
        (lambda: LossOfEffectiveness(1, 0.5, 5.0, profile="ramp"), "positive ramp_time"),
        (lambda: LossOfEffectiveness(1, 0.5, 5.0, rate=1.0), "only used by the incipient"),
        (lambda: LossOfEffectiveness(1, 0.5, 5.0, profile="sudden"), "profile 'sudden'"),
        (lambda: Failure(1, 5.0, end=math.inf), "end is not finite (inf)"),
        (lambda: Intermittent(1, 0.5, 0.0, 10.0, period=0.0, duty=0.5), "period 0"),
        (lambda: Intermittent(1, 0.5, 0.0, 10.0, period=1.0, duty=0.0), "duty 0 outside"),
        (lambda: Intermittent(1, 0.5, 0.0, None, period=1.0, duty=0.5), "end is required"),
        (lambda: StuckAt(1, 1.2, 0.0), "value 1.2 outside [0, 1]"),
        (
            lambda: FaultSchedule([LossOfEffectiveness(9, 0.5, 1.0)], n_motors=8),
            "motor 9 out of range 1..8",
        ),
        (lambda: FaultSchedule([], n_motors=0), "n_motors must be a positive integer"),
    ],
)
def test_bad_specifications_raise_value_error_naming_the_problem(make, message) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        make()


def test_specs_are_frozen() -> None:
    fault = Failure(1, 2.0)
    with pytest.raises(AttributeError):
        fault.start = 3.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("loe:motor=1,loss=0.5,start=14", LossOfEffectiveness(1, 0.5, 14.0)),
        ("fail:motor=1,start=14", Failure(1, 14.0)),
        ("stuck:motor=2,value=0.3,start=5", StuckAt(2, 0.3, 5.0)),
        (
            "loe:motor=1,loss=0.25,start=5,end=20,profile=incipient,rate=0.5",
            LossOfEffectiveness(1, 0.25, 5.0, 20.0, "incipient", rate=0.5),
        ),
        (
            " intermittent: motor=3, loss=0.4, start=10, end=30, period=2, duty=0.25 ",
            Intermittent(3, 0.4, 10.0, 30.0, 2.0, 0.25),
        ),
        (
            "loe:motor=1,loss=1,start=14,profile=ramp,ramp_time=10",
            LossOfEffectiveness(1, 1.0, 14.0, profile="ramp", ramp_time=10.0),
        ),
    ],
)
def test_parse_fault_reads_cli_text_and_round_trips(text, expected) -> None:
    fault = parse_fault(text)
    assert fault == expected
    assert parse_fault(format_fault(fault)) == fault


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("boom:motor=1,start=2", "fault kind 'boom' unknown"),
        ("loe", "has no fields"),
        ("loe:motor=1,loss=0.5", "missing field(s) start"),
        ("loe:motor=one,loss=0.5,start=1", "field 'motor': 'one' is not an integer"),
        ("loe:motor=1,loss=half,start=1", "field 'loss': cannot read 'half'"),
        ("loe:motor=1,loss=0.5,start=1,colour=red", "unknown field 'colour'"),
        ("loe:motor=1,loss=0.5,start=1,start=2", "field 'start' given twice"),
        ("loe:motor=1,loss,start=1", "field 'loss' is not of the form key=value"),
        ("loe:motor=1,loss=2,start=1", "loss 2 outside [0, 1]"),
        ("fail:motor=1,start=nan", "start is not finite (nan)"),
        (None, "a fault specification must be text"),
        (14, "a fault specification must be text"),
        ("loe:motor=1,loss=0.5,start=14,end=14", "end must be after start (end 14, start 14)"),
    ],
)
def test_parse_fault_rejects_bad_text_naming_the_field(text, message) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        parse_fault(text)


def test_schedule_dict_round_trip_through_json() -> None:
    schedule = FaultSchedule(
        [
            Failure(1, 14.0),
            LossOfEffectiveness(5, 0.4, 14.0, end=25.0),
            LossOfEffectiveness(2, 0.25, 5.0, profile="incipient", rate=0.5),
            LossOfEffectiveness(3, 1.0, 5.0, profile="ramp", ramp_time=4.0),
            Intermittent(4, 0.3, 1.0, 9.0, period=2.0, duty=0.5),
            StuckAt(6, 0.3, 5.0),
        ],
        n_motors=8,
    )
    data = json.loads(json.dumps(schedule.to_dict()))
    assert data["type"] == "fault_schedule"
    assert {item["type"] for item in data["faults"]} == {"fail", "loe", "intermittent", "stuck"}
    rebuilt = FaultSchedule.from_dict(data)
    assert rebuilt == schedule
    np.testing.assert_array_equal(rebuilt.health(T), schedule.health(T))


def test_from_dict_rejects_unknown_type() -> None:
    with pytest.raises(ValueError, match="fault type 'meteor' unknown"):
        fault_from_dict({"type": "meteor", "motor": 1})


def test_from_text_builds_a_schedule() -> None:
    schedule = FaultSchedule.from_text(
        ["fail:motor=1,start=14", "loe:motor=5,loss=0.4,start=14"], 8
    )
    assert schedule.faults == (Failure(1, 14.0), LossOfEffectiveness(5, 0.4, 14.0))


def test_health_rejects_a_non_1d_grid() -> None:
    with pytest.raises(ValueError, match="1-D time grid"):
        FaultSchedule.none(4).health(np.zeros((2, 2)))


@given(
    loss=st.floats(0.0, 1.0),
    start=st.floats(0.0, 50.0),
    rate=st.floats(1e-3, 1e3),
)
def test_incipient_loss_is_monotone_and_bounded_by_its_final_value(loss, start, rate) -> None:
    fault = LossOfEffectiveness(1, loss, start, profile="incipient", rate=rate)
    t = np.linspace(0.0, 100.0, 501)
    values = fault.loss_at(t)
    assert np.all(np.diff(values) >= 0.0)
    assert np.all((values >= 0.0) & (values <= loss))


# ---- a fault that changes level (Table 5.3) ------------------------------------------------


def test_table_5_3_scenario_1_is_20_percent_from_5_s_then_35_from_15_s() -> None:
    stages = staged_loss(1, [(5.0, 0.2), (15.0, 0.35)], end=30.0)
    assert [(f.start, f.end, f.loss) for f in stages] == [(5.0, 15.0, 0.2), (15.0, 30.0, 0.35)]
    schedule = FaultSchedule(stages, n_motors=4)
    health = schedule.health(np.array([4.99, 5.0, 14.99, 15.0, 29.99, 30.0]))[:, 0]
    # The stages hand over: 0.65 from 15 s, not 0.8 x 0.65 (their windows do not overlap).
    np.testing.assert_allclose(health, [1.0, 0.8, 0.8, 0.65, 0.65, 1.0])
    assert schedule.events() == [(5.0, "motor 1: 20 % loss"),
                                 (15.0, "motor 1: loss changes to 35 % loss"),
                                 (30.0, "motor 1: recovered")]
    assert schedule.change_times(1) == (5.0, 15.0, 30.0)
    assert schedule.change_times(2) == ()
    assert all(parse_fault(format_fault(f)) == f for f in stages)


def test_table_5_3_scenario_2_is_an_incipient_stage_then_an_abrupt_one() -> None:
    stages = staged_loss(1, [(5.0, 0.2, "incipient", 0.3), (15.0, 0.35)], end=30.0)
    health = FaultSchedule(stages, 4).health(np.array([5.0, 10.0, 14.999, 15.0]))[:, 0]
    np.testing.assert_allclose(health[:3], 1.0 - 0.2 * -np.expm1(-0.3 * np.array(
        [0.0, 5.0, 9.999])))
    assert health[3] == pytest.approx(0.65)
    assert stages[1].base is None  # an abrupt stage is at its level at once


def test_a_gradual_stage_continues_from_the_level_reached() -> None:
    _, second = staged_loss(2, [(5.0, 0.2), (15.0, 0.35, "incipient", 0.5)])
    assert second.base == pytest.approx(0.2) and second.end is None
    loss = second.loss_at(np.array([15.0, 16.0, 100.0]))
    np.testing.assert_allclose(loss, [0.2, 0.2 + 0.15 * -math.expm1(-0.5), 0.35])
    # Without continuity the incipient stage would start again from no loss.
    _, fresh = staged_loss(2, [(5.0, 0.2), (15.0, 0.35, "incipient", 0.5)], continuous=False)
    assert fresh.base is None and fresh.loss_at(np.array([15.0]))[0] == 0.0
    ramp = LossOfEffectiveness(1, 0.6, 10.0, profile="ramp", ramp_time=2.0, base=0.2)
    np.testing.assert_allclose(ramp.loss_at(np.array([10.0, 11.0, 13.0])), [0.2, 0.4, 0.6])
    assert "from 20 %" in second.summary() and "ramping 20 % to 60 %" in ramp.summary()
    text = format_fault(second)
    assert "base=" in text and parse_fault(text) == second


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: staged_loss(1, []), "at least one stage"),
        (lambda: staged_loss(1, [(5.0,)]), "stage 1: expected (start, loss)"),
        (lambda: staged_loss(1, [(5.0, 0.2), (5.0, 0.3)]), "starts must increase strictly"),
        (lambda: staged_loss(1, [(5.0, 0.2), (15.0, 0.3)], end=10.0),
         "end 10 must come after the last stage's start 15"),
        (lambda: staged_loss(1, [(5.0, 0.2), (15.0, 1.3)]), "stage 2: loss 1.3 outside [0, 1]"),
        (lambda: LossOfEffectiveness(1, 0.5, 5.0, base=0.2), "base is only used by the "
         "incipient and ramp"),
        (lambda: LossOfEffectiveness(1, 0.5, 5.0, profile="incipient", rate=1.0, base=2.0),
         "base 2 outside [0, 1]"),
    ],
)
def test_bad_stages_raise_value_error_naming_the_problem(make, message) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        make()
