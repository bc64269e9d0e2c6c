"""The thesis' claims as data (:mod:`studies.claims`), checked on metrics tables without flying:
rows found by label or unique controller, comparisons in a scenario with a margin, ties, NaN,
thresholds over rows, increases over a baseline scenario, combined checks and quantities in
degrees."""

import math

import pytest

from studies import Claim, MetricsTable
from studies.claims import Above, Below, Completed, IncreaseOver, Lower, Quantity, Row, for_each

RMSE = Quantity("rmse", "RMSE", fmt=".2f")


def _table(values, completed=None):
    completed = completed or {}
    return MetricsTable(tuple(
        Row(scenario, design, design.split("/")[0], "wpi",
            {"rmse": value, "completed": completed.get((scenario, design), True),
             "lost_control_at_s": None if completed.get((scenario, design), True) else 3.0})
        for (scenario, design), value in values.items()))


TABLE = _table({("base", "A/wpi"): 1.0, ("base", "B/wpi"): 1.1,
                ("fault", "A/wpi"): 1.5, ("fault", "B/wpi"): 2.0})


def test_table_rows_are_found_by_label_or_unique_controller():
    assert TABLE.value("fault", "A/wpi", "rmse") == TABLE.value("fault", "A", "rmse") == 1.5
    with pytest.raises(KeyError, match="no row for design 'C'"):
        TABLE.row("fault", "C")
    assert [r.design for r in TABLE.select("base")] == ["A/wpi", "B/wpi"]


def test_lower_compares_in_a_scenario_with_a_margin():
    verdict = Lower(RMSE, "A", "B", scenario="fault").evaluate(TABLE)
    assert verdict.holds
    assert verdict.located() == "fault: RMSE A 1.50, B 2.00 (required lead 2 %)"
    assert not Lower(RMSE, "A", "B", scenario="fault", margin=0.3).evaluate(TABLE).holds
    assert Lower(RMSE, "A", "B", scenario="fault", margin=0.2).evaluate(TABLE).holds
    assert not Lower(RMSE, "B", "A", scenario="fault").evaluate(TABLE).holds


def test_a_tie_is_not_a_win():
    table = MetricsTable((Row("s", "A", "A", "none", {"rmse": 1.00}),
                          Row("s", "B", "B", "none", {"rmse": 1.01})))
    verdict = Lower(RMSE, "A", "B", scenario="s").evaluate(table)
    assert not verdict.holds
    assert "a tie with B" in verdict.located()
    assert Lower(RMSE, "A", "B", scenario="s", margin=0.0).evaluate(table).holds


def test_a_claim_is_a_tie_only_when_nothing_but_ties_fail_it():
    table = _table({("s", "A/wpi"): 1.00, ("s", "B/wpi"): 1.01, ("s", "C/wpi"): 0.5,
                    ("s", "D/wpi"): 1.00}, completed={("s", "D/wpi"): False})
    tie = Lower(RMSE, "A", "B", scenario="s").evaluate(table)
    assert tie.tie and tie.word == "tie"
    assert tie.line("A wins").startswith("- DOES NOT HOLD (a tie): A wins — s: RMSE A 1.00")
    assert tie.record("A wins") == {"text": "A wins", "holds": False, "tie": True,
                                    "detail": tie.located()}
    # Beaten by C, tied with B: a loss, not a tie.
    assert not Lower(RMSE, "A", ("B", "C"), scenario="s").evaluate(table).tie
    # A tie beside a lost run: the claim fails on the loss.
    lost = Claim("D completes and wins", Completed("s", "D"), Lower(RMSE, "D", "B", scenario="s"))
    assert not lost.evaluate(table).holds and not lost.evaluate(table).tie
    only_ties = Claim("A wins", Lower(RMSE, "A", "B", scenario="s"))
    assert only_ties.evaluate(table).tie
    held = Lower(RMSE, "C", "B", scenario="s").evaluate(table)
    assert held.holds and not held.tie and held.word == "HOLDS"


def test_a_lost_design_never_wins_a_comparison():
    """Its value covers the flight until the loss only: a lower RMSE of a vehicle that fell is
    not a win (ch6-case2, mechanism b, under the clip reading: ASMCA lost at 16.7 s with a
    lower pitch RMSE until then than NSMCA's over the whole flight)."""
    table = _table({("s", "A/wpi"): 0.5, ("s", "B/wpi"): 2.0}, completed={("s", "A/wpi"): False})
    verdict = Lower(RMSE, "A", "B", scenario="s").evaluate(table)
    assert not verdict.holds and not verdict.tie
    assert verdict.located() == ("s: RMSE A 0.50, B 2.00 (required lead 2 %); A lost control "
                                 "at 3.00 s")
    # A lost competitor does not stop a completed design from winning.
    assert Lower(RMSE, "B", "A", scenario="s", margin=0.0).evaluate(
        _table({("s", "A/wpi"): 3.0, ("s", "B/wpi"): 2.0},
               completed={("s", "A/wpi"): False})).holds


def test_a_nan_never_satisfies_a_claim():
    table = _table({("s", "A/wpi"): math.nan, ("s", "B/wpi"): 1.0})
    assert not Lower(RMSE, "A", "B", scenario="s").evaluate(table).holds
    assert not Below(RMSE, 10.0).evaluate(table).holds
    # Not hidden behind a finite maximum, whatever the row order.
    table = _table({("s", "B/wpi"): 1.0, ("s", "A/wpi"): math.nan})
    assert not Below(RMSE, 10.0).evaluate(table).holds


def test_thresholds_over_rows():
    assert Below(RMSE, 2.5).evaluate(TABLE).holds
    verdict = Below(RMSE, 1.8).evaluate(TABLE)
    assert not verdict.holds
    assert verdict.detail == "largest RMSE 2.00 (B/wpi, fault); threshold 1.8"
    assert Above(RMSE, 0.5).evaluate(TABLE).holds
    assert not Above(RMSE, 1.05, scenario="base").evaluate(TABLE).holds


def test_increase_over_a_baseline_scenario():
    assert IncreaseOver(RMSE, "base", 1.0).evaluate(TABLE).holds
    verdict = IncreaseOver(RMSE, "base", 0.6).evaluate(TABLE)
    assert not verdict.holds and "0.90 (B/wpi, fault)" in verdict.detail


def test_completed_and_claims_combine_checks_with_and():
    table = _table({("s", "A/wpi"): 1.0, ("s", "B/wpi"): 2.0}, completed={("s", "B/wpi"): False})
    assert Completed("s", "A").evaluate(table).holds
    verdict = Completed("s").evaluate(table)
    assert not verdict.holds and verdict.detail == "A/wpi completed, B/wpi lost control at 3.00 s"
    (claim,) = for_each(["s"], "{scenario}: A wins and survives", Lower(RMSE, "A", "B"),
                        Completed(designs="A"))
    assert claim.text == "s: A wins and survives"
    verdict = claim.evaluate(table)
    assert verdict.holds
    assert verdict.located() == "s: RMSE A 1.00, B 2.00 (required lead 2 %); A/wpi completed"
    assert not Claim("both", Lower(RMSE, "A", "B", scenario="s"), Completed("s")) \
        .evaluate(table).holds


def test_degree_quantities_show_and_threshold_in_degrees():
    table = _table({("s", "A/wpi"): math.radians(0.5)})
    pitch = Quantity("rmse", "pitch RMSE", unit="deg", fmt=".3f")
    verdict = Below(pitch, 1.0, scenario="s").evaluate(table)
    assert verdict.holds and verdict.detail == "largest pitch RMSE 0.500 deg; threshold 1 deg"
