"""Studies declared as data (:class:`~studies.study.Study`): designs normalised and claim names
validated, repeated or unknown design names refused, and a new study as a short declaration
that runs."""

from __future__ import annotations

import json

import pytest

from studies import Claim, Plant, Scenario, Study, get_study
from studies.claims import PITCH_RMSE, Above, Completed, Lower, Quantity
from studies.designs import Design, parse_design
from studies.figures import CH6_FIGURES
from studies.metrics import AfterFaultRMSE, CommandRise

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


def test_design_names_are_checked_and_usable_in_claims():
    base = get_study("ch4-table44").scenarios[0]
    with pytest.raises(ValueError, match="repeated design name"):
        Study("x", "d", scenarios=(base,), designs=(parse_design("ASMC4", name="A"),
                                                    parse_design("AFSMC", name="A")))
    with pytest.raises(ValueError, match=r"\['compared-ASMC'\]"):
        Study("x", "d", scenarios=(base,), designs=("ASMC4", "cASMC"),
              claims=(Claim("c", Completed(base.name, "compared-ASMC")),))
    quantity = Quantity("e_rmse", "e_RMSE")
    Study("x", "d", scenarios=(base,), designs=(parse_design("cASMC", name="compared-ASMC"),
                                                parse_design("ASMC4", name="ASMC")),
          claims=(Claim("c", Lower(quantity, "ASMC", "compared-ASMC", scenario=base.name)),))
