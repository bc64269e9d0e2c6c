"""The study ``ch3-thrust-margin`` (:mod:`studies.design_questions`): the arithmetic behind the
default calibration (``docs/theory.md``, "Thrust margin"), its declaration, its findings read
from the stored full-length baseline (which the slow baseline test reproduces), and the table
and figures of a quick run."""

import math

import numpy as np
import pytest
from study_baseline import DATA, read_rows

import studies
from allocation import check_vehicle_hover
from studies import Plant
from studies.claims import MetricsTable, Row
from studies.design_questions import (
    CASE2_SCENARIOS,
    CH3_THRUST_MARGIN,
    CIRCLE_SCENARIOS,
    LIMITS,
    MARGIN_CLAIMS,
    table_4_4_thrust,
    thrust_margin_rows,
)

WEIGHT = 1.4 * 9.8  # 13.72 N


# --------------------------------------------------------------------------------------------
# the arithmetic of docs/theory.md, "Thrust margin"
# --------------------------------------------------------------------------------------------


def test_the_numbers_behind_the_default_calibration():
    # K_u x span: 120 N x 0.05 = 6 N; hover at 13.72 / (4 x 6) = 0.572.
    assert WEIGHT / (4 * 6.0) == pytest.approx(0.5717, abs=1e-4)
    # Table 4.4, proposed ASMC, 30 % loss: steady hover on 6 N motors needs motor 1 at
    # 3.43 / (0.7 x 6) = 0.817, above the 0.7387 peak the flight reports.
    assert WEIGHT / 4 / (0.7 * 6.0) == pytest.approx(0.8167, abs=1e-4)
    assert WEIGHT / 4 / (0.7 * 0.7387) == pytest.approx(6.63, abs=0.01)
    # AFSMC, 50 % loss, peak 0.8959: at least 3.43 / (0.5 x 0.8959) = 7.66 N per motor.
    assert table_4_4_thrust(WEIGHT) == pytest.approx(7.657, abs=1e-3)
    assert 7.7 > table_4_4_thrust(WEIGHT) and 8.0 > table_4_4_thrust(WEIGHT)


@pytest.mark.parametrize(("limit", "attainable", "top"), [
    (6.0, False, 12.0), (7.0, True, 14.0), (7.7, True, 15.4), (8.0, True, 16.0)])
def test_zero_moment_thrust_after_half_a_motor_1_is_twice_the_limit(limit, attainable, top):
    vehicle = Plant("qball_x4", max_thrust=limit).build()
    check = check_vehicle_hover(vehicle, health=np.array([0.5, 1.0, 1.0, 1.0]), margin=0.0)
    assert check.possible is attainable
    assert check.envelope.thrust_range[1] == pytest.approx(top)


# --------------------------------------------------------------------------------------------
# the study's declaration
# --------------------------------------------------------------------------------------------


def test_the_study_is_registered_and_sweeps_the_limits_on_both_plants():
    assert studies.get_study("ch3-thrust-margin") is CH3_THRUST_MARGIN
    assert set(LIMITS) >= {6.0, 7.0, 7.7, 8.0, 9.0, 10.0}
    assert len(CH3_THRUST_MARGIN.scenarios) == 3 * len(LIMITS)
    assert [d.label for d in CH3_THRUST_MARGIN.designs] == ["NSMC", "ASMC"]
    for (limit, plant), scenario in CASE2_SCENARIOS.items():
        actuators = scenario.vehicle.build().actuators
        assert actuators.max_thrust == pytest.approx(limit)
        assert actuators.bandwidth == {"lag15": 15.0, "lag100": 100.0}[plant]
        assert scenario.faults == ("loe:motor=1,loss=0.5,start=14",)
        assert f"{limit:g} N per motor" in scenario.description
    assert {plant for _, plant in CIRCLE_SCENARIOS} == {"lag100"}
    assert len(MARGIN_CLAIMS) == 5 * len(LIMITS)


def _typed(text: str, column: str):
    if column == "completed":
        return text == "True"
    if column == "lost_control_reason":
        return text
    if column == "lost_control_at_s" and text == "":
        return None
    return float(text)


def _stored_table(kind: str) -> MetricsTable:
    rows = read_rows(DATA / f"baseline_{kind}" / "ch3-thrust-margin" / "metrics.csv")
    return MetricsTable(tuple(
        Row(r["scenario"], r["controller"], r["controller"], r["allocator"],
            {k: _typed(v, k) for k, v in r.items()
             if k not in ("scenario", "controller", "allocator")})
        for r in rows))


@pytest.mark.parametrize("kind", ["quick", "full"])
def test_the_8_n_rows_of_the_sweep_are_the_chapter_3_studies_rows(kind):
    """The sweep at 8 N flies exactly what ch3-case2 and ch3-case3 (lag100) fly by default."""
    sweep = {r["scenario"] + "/" + r["controller"]: r
             for r in read_rows(DATA / f"baseline_{kind}" / "ch3-thrust-margin" / "metrics.csv")}
    for study, prefix in (("ch3-case2", "case2"), ("ch3-case3", "circle")):
        for row in read_rows(DATA / f"baseline_{kind}" / study / "metrics.csv"):
            if prefix == "circle" and row["scenario"] != "lag100":
                continue
            twin = sweep[f"{prefix}-{row['scenario']}-8N/{row['controller']}"]
            assert {k: v for k, v in twin.items() if k != "scenario"} \
                == {k: v for k, v in row.items() if k != "scenario"}


def test_which_claims_hold_at_which_limit_in_the_full_length_runs():
    """The findings of docs/theory.md, "Thrust margin", from the stored full-length runs."""
    table = {row["limit_N"]: row for row in thrust_margin_rows(_stored_table("full"))}
    assert sorted(table) == sorted(LIMITS)
    for limit, row in table.items():
        # 100 rad/s motors: both designs are kept from 7.7 N on (NSMC is lost at 7 N, where
        # the nose-up moment left at hover is 0.028 N m), and ASMC keeps the circle from 7.7 N.
        fly = limit >= 7.7
        assert (row["case2_lag100_both_complete"] == "HOLDS") is fly
        assert (row["case3_lag100_asmc_keeps_circle"] == "HOLDS") is fly
        # ASMC's after-fault commands move more than NSMC's wherever both fly: the comparison
        # never holds, for its chattering part alone once both complete.
        assert row["case2_lag100_asmc_better"].startswith("DOES NOT HOLD")
        if fly:
            assert row["case2_lag100_asmc_better"] == "DOES NOT HOLD (chattering)"
        # 15 rad/s motors, the default clip reading of the boundary layer (stable on them): both
        # are kept from 7.7 N, ASMC already from 7 N.
        assert (row["case2_lag15_both_complete"] == "HOLDS") is fly
        assert (row["case2_lag15_ASMC"] == "completed") is (limit >= 7.0)
        assert (row["case2_lag15_NSMC"] == "completed") is fly
        # Hover after the fault is attainable from 6.86 N: 2 x limit of zero-moment thrust.
        assert row["zero_moment_thrust_N"] == pytest.approx(2 * limit)
        assert math.isnan(row["pitch_up_margin_Nm"]) is (limit < WEIGHT / 2)
    assert table[7.0]["pitch_up_margin_Nm"] == pytest.approx(0.028)
    assert table[6.0]["case2_lag100_ASMC"] == "lost at 15.57 s (ground)"
    assert table[7.0]["case2_lag100_ASMC"] == "lost at 23.69 s (ground)"
    assert table[7.0]["circle_lag100_ASMC"].startswith("lost at 59.95 s")


@pytest.mark.slow
def test_a_quick_run_writes_the_summary_table_and_figures(tmp_path):
    written = studies.run("ch3-thrust-margin", tmp_path, quick=True)
    names = {p.name for p in written}
    assert {"metrics.csv", "metrics.md", "run.json", "thrust_margin.csv", "thrust_margin.md",
            "thrust_margin.png", "pitch_error_lag15.png", "pitch_error_lag100.png"} <= names
    text = (tmp_path / "ch3-thrust-margin" / "thrust_margin.md").read_text()
    assert text.startswith("> Quick run")
    assert "| 7.7 |" in text and "## Claim details" in text
