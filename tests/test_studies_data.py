"""Studies as data: scenarios, designs, claims and study declarations, checked without flying
(except one tiny study that shows a new study is a declaration of about ten lines)."""

import json
import math

import numpy as np
import pytest

from controllers.registry import LAWS, get_law, make_law
from controllers.smc import PositionLoop
from models.fault_information import PartialInformation
from models.faults import Failure, FaultSchedule, LossOfEffectiveness
from models.vehicle import coaxial_octorotor_vehicle, qball_x4
from studies import STUDIES, Claim, MetricsTable, Plant, Scenario, Study, get_study
from studies.claims import (
    PITCH_RMSE,
    Above,
    Below,
    Completed,
    IncreaseOver,
    Lower,
    Quantity,
    Row,
    for_each,
)
from studies.designs import Design, designs, parse_design
from studies.figures import CH6_FIGURES
from studies.metrics import AfterFaultRMSE, CommandRise

# --------------------------------------------------------------------------------------------
# designs and the law registry
# --------------------------------------------------------------------------------------------


def test_design_labels_name_a_law_and_an_allocator():
    design = parse_design("ASMCA/qp-osqp")
    assert (design.law, design.allocator, design.label) == ("ASMCA", "qp-osqp", "ASMCA/qp-osqp")
    assert design.allocator_label == "qp-osqp"
    assert parse_design("NSMC").allocator_label == "none"
    assert parse_design("ASMCA/compiled-wls").allocator == "compiled-wls"


@pytest.mark.parametrize("label, message", [
    ("ASMCA", "give an allocator"),
    ("NSMC/wls", "takes no allocator"),
    ("PID/wls", "unknown control law 'PID'"),
    ("ASMCA/wpi-fast", "has no variants"),
    ("ASMCA/lsq", "unknown allocation method 'lsq'"),
    ("ASMCA/", "empty allocator"),
])
def test_bad_design_labels_fail_at_declaration(label, message):
    with pytest.raises(ValueError, match=message):
        parse_design(label)


def test_design_options_reach_the_law_factory():
    (nsmc,) = designs("NSMC", position_loop=PositionLoop())
    law = nsmc.build_law(qball_x4())
    assert law.parameters["position_loop"] is not None
    assert parse_design("NSMC").build_law(qball_x4()).parameters["position_loop"] is None


def test_every_registered_law_has_the_output_it_declares():
    assert set(LAWS) == {"NSMC", "ASMC", "NSMCv", "ASMCv", "ASMCA", "NSMCA", "LQRCA", "cASMC",
                         "ASMC4", "AFSMC", "ASMC4-DOB", "AFSMC-DOB", "ASMC5", "CSMC5"}
    for name, spec in LAWS.items():
        # The laws of the Qball-X4 (Chapters 3 and 4); the Chapter 4 laws need a quadrotor.
        chapter3 = name in ("NSMC", "ASMC", "NSMCv", "ASMCv", "cASMC", "ASMC4", "AFSMC",
                            "ASMC4-DOB", "AFSMC-DOB", "ASMC5", "CSMC5")
        vehicle = qball_x4() if chapter3 else coaxial_octorotor_vehicle()
        assert make_law(name, vehicle).output == spec.output
    with pytest.raises(ValueError, match="known: NSMC, ASMC"):
        get_law("nsmc")


def test_allocator_of_a_design_uses_the_vehicle_limits():
    vehicle = Plant("octorotor", u_max=0.55).build()
    allocator = parse_design("ASMCA/wls").build_allocator(vehicle)
    demand = np.array([100.0, 0.0, 0.0, 0.0])  # far beyond what 0.55 commands can lift
    assert np.max(allocator.allocate(demand).u) == pytest.approx(0.55)
    assert parse_design("NSMC").build_allocator(qball_x4()) is None


# --------------------------------------------------------------------------------------------
# scenarios
# --------------------------------------------------------------------------------------------


def test_fault_strings_give_the_schedules_the_studies_flew_before():
    ch6 = {s.name: s for s in (*get_study("ch6-case1").scenarios,
                                *get_study("ch6-case2").scenarios)}
    ramp = [LossOfEffectiveness(motor=1, loss=1.0, start=14.0, profile="ramp", ramp_time=10.0)]
    assert ch6["ramp"].fault_schedule(8) == FaultSchedule(ramp, 8)
    assert ch6["step-0"].fault_schedule(8) == FaultSchedule([], 8)
    assert ch6["step-75"].fault_schedule(8) == FaultSchedule(
        [LossOfEffectiveness(motor=1, loss=0.75, start=14.0)], 8)
    case2 = FaultSchedule([Failure(motor=1, start=14.0),
                           LossOfEffectiveness(motor=5, loss=0.4, start=14.0)], 8)
    assert ch6["info"].fault_schedule(8) == case2 == ch6["limits"].fault_schedule(8)
    assert ch6["info"].information == PartialInformation(motors=(1,))
    assert ch6["limits"].vehicle.build().actuators.u_max == 0.55
    circle = get_study("ch3-case3").scenarios[0]
    assert circle.fault_schedule(4) == FaultSchedule(
        [LossOfEffectiveness(motor=1, loss=0.5, start=50.0),
         LossOfEffectiveness(motor=4, loss=0.5, start=70.0)], 4)
    assert [s.vehicle.build().actuators.bandwidth for s in get_study("ch3-case1").scenarios] \
        == [15.0, 100.0]


def test_scenario_rejects_bad_declarations():
    plant = Plant("octorotor")
    with pytest.raises(ValueError, match="unknown field 'los'"):
        Scenario("s", plant, "ch6", faults=("loe:motor=1,los=0.5,start=14",))
    with pytest.raises(ValueError, match="single string"):
        Scenario("s", plant, "ch6", faults="fail:motor=1,start=14")
    with pytest.raises(ValueError, match="unknown reference 'ch9'"):
        Scenario("s", plant, "ch9")
    with pytest.raises(ValueError, match="unknown vehicle 'hexa'"):
        Plant("hexa")


# --------------------------------------------------------------------------------------------
# claims on a metrics table
# --------------------------------------------------------------------------------------------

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


# --------------------------------------------------------------------------------------------
# studies
# --------------------------------------------------------------------------------------------

OCTO = Scenario("base", Plant("octorotor", bandwidth=100.0), "ch6", fault_time=14.0)


def test_study_normalises_designs_and_validates_claim_names():
    study = Study("x", "d", scenarios=(OCTO,), designs=("ASMCA/wpi",))
    assert study.designs == (Design("ASMCA", "wpi"),)
    with pytest.raises(ValueError, match=r"unknown scenario\(s\) or design\(s\) \['nope'\]"):
        Study("x", "d", scenarios=(OCTO,), designs=("ASMCA/wpi",),
              claims=(Claim("c", Completed("nope")),))
    with pytest.raises(ValueError, match=r"\['LQRCA'\]"):
        Study("x", "d", scenarios=(OCTO,), designs=("ASMCA/wpi",),
              claims=(Claim("c", Lower(PITCH_RMSE, "ASMCA", "LQRCA", scenario="base")),))
    with pytest.raises(ValueError, match="repeated design"):
        Study("x", "d", scenarios=(OCTO,), designs=("ASMCA/wpi", "ASMCA/wpi"))
    with pytest.raises(ValueError, match="needs scenarios and designs"):
        Study("x", "d")


def test_registry_is_derived_from_the_declarations():
    assert list(STUDIES) == ["open-loop-faults", "ch3-case1", "ch3-case2", "ch3-case3",
                             "ch6-case1", "ch6-case2", "ch6-allocators",
                             "ch3-case2-yaw-last", "ch3-thrust-margin", "ch3-case1-lag-aware",
                             "ch6-case2-lag-aware", "ch4-payload", "ch4-disturbance",
                             "ch4-table44", "atlas-octorotor", "atlas-qball",
                             "ch5-estimation", "ch5-active-ftc"]
    assert all(study.name == name and study.description for name, study in STUDIES.items())
    assert [d.label for d in get_study("ch6-allocators").designs][-2:] == \
        ["ASMCA/compiled-rpi", "ASMCA/compiled-wls"]


def test_a_new_study_is_a_short_declaration(tmp_path):
    base = OCTO.variant("healthy", duration=1.0, quick_duration=0.3, fault_time=0.15)
    study = Study(
        "tiny", "ASMCA against LQRCA, motor 1 failing at 0.15 s.",
        scenarios=(base, base.variant("fail", faults=("fail:motor=1,start=0.15",))),
        designs=("ASMCA/wls", "LQRCA/wls"), figures=CH6_FIGURES,
        columns=(AfterFaultRMSE("theta"), CommandRise(motor=5, window=0.1, settle=0.05)),
        claims=(Claim("both designs survive", Completed()),
                Claim("motor 5 takes over", Above(Quantity("motor5_rise", "rise"), 0.0,
                                                  scenario="fail"))),
    )
    written = study.run(tmp_path, quick=True)
    assert (tmp_path / "tiny" / "fail" / "ASMCA_wls" / "timeseries.npz") in written
    assert "virtual.png" in {p.name for p in written}
    meta = json.loads((tmp_path / "tiny" / "run.json").read_text())
    assert meta["designs"] == ["ASMCA/wls", "LQRCA/wls"]
    assert meta["setup"][1]["faults"] == ["fail:motor=1,start=0.15"]
    assert [c["holds"] for c in meta["claims"]] == [True, True]
    header = (tmp_path / "tiny" / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["scenario", "controller", "allocator"]
    assert header[-5:] == ["rmse_theta_after_fault", "motor5_rise", "completed",
                           "lost_control_at_s", "lost_control_reason"]
