"""The atlas studies (quick mode, in this process): campaigns per part, the attainability
agreement table, and every disagreement explained."""

from __future__ import annotations

import csv

import pytest

from studies.atlas import ATLAS_PARTS, agreement_rows
from studies.campaign_spec import parse_spec
from studies.registry import get_study


@pytest.mark.parametrize("name", ["atlas-octorotor", "atlas-qball"])
def test_a_quick_atlas_writes_campaigns_and_an_agreement_table(name, tmp_path):
    written = get_study(name).run(tmp_path, quick=True)
    out = tmp_path / name
    for part in ATLAS_PARTS[name]:
        spec = part.spec(True)
        with (out / part.name / "results.csv").open() as handle:
            rows = list(csv.DictReader(handle))
        assert len(rows) == spec.n_flights
        with (out / part.name / "agreement.csv").open() as handle:
            table = list(csv.DictReader(handle))
        assert len(table) == spec.n_points
        for row in table:
            assert (row["reason"] == "") == (row["agrees"] == "True")
    text = (out / "metrics.md").read_text()
    assert "Quick run" in text and "Analysis against simulation: agrees on" in text
    assert out / "metrics.md" in written and any(p.suffix == ".png" for p in written)


def test_the_octorotor_atlas_covers_every_single_and_double_failure_once():
    failures = ATLAS_PARTS["atlas-octorotor"][0].spec(False)
    sets = {frozenset((p.values["motor_a"], p.values["motor_b"])) for p in failures.points()}
    assert len(sets) == failures.n_points == 8 + 28
    assert len(failures.designs) == 12


def test_the_prediction_uses_the_health_after_every_fault_of_the_set():
    spec = parse_spec({"base": "ch6-case1/step-0", "designs": ["ASMCA/wpi"],
                       "faults": ["fail:motor={motor_a},start=14",
                                  "fail:motor={motor_b},start=14"],
                       "axes": {"motor_a": [1], "motor_b": [5]}})
    # The coaxial pair 1 and 5 (one arm, both rotors): no pitch moment one way.
    row = {"point": "0", "design": "ASMCA/wpi", "motor_a": "1", "motor_b": "5",
           "completed": "False",
           "lost_control_reason": "tilt", "lost_control_at": "15.0", "rmse_psi": "0.1",
           "rmse_theta": "1.0", "rmse_z": "0.1", "max_u": "1.0", "faults": ""}
    (result,) = agreement_rows(spec, [row])
    assert result["health"].split()[0] == "0.00" and result["health"].split()[4] == "0.00"
    assert result["attainable"] is False and result["agrees"] is True and result["reason"] == ""
