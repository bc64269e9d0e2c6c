"""The readings study (:mod:`studies.readings_study`): its variants, the verdicts read from the
studies' ``run.json``, Table 4.4's distances, the best-agreement combination, and a quick run
of one study under both boundary layers; the readings on the command line."""

from __future__ import annotations

import csv
import json
import math

import pytest

from studies import STUDIES
from studies.catalog import BASE_STUDIES
from studies.cli import main
from studies.readings import READINGS
from studies.readings_study import (
    READINGS_STUDIES,
    READINGS_STUDY,
    CellVerdict,
    Variant,
    best_combination,
    chapter_of,
    one_at_a_time,
    run_readings,
    study_verdicts,
    table44_distances,
    table44_score,
    verdict_word,
)


def test_variants_change_one_reading_at_a_time_from_the_defaults():
    variants = one_at_a_time()
    assert variants[0].name == "default" and not variants[0].changed
    changed = [dict(v.changed) for v in variants[1:]]
    assert all(len(c) == 1 for c in changed)
    expected = [{key: value} for key, reading in READINGS.items()
                for value in reading.values if value != reading.default]
    assert changed == expected
    assert [v.name for v in one_at_a_time(["boundary_layer"])] == [
        "default", f"boundary_layer={_other('boundary_layer')}"]
    with pytest.raises(ValueError, match=r"unknown reading\(s\) \['layer'\]"):
        one_at_a_time(["layer"])


def test_a_variant_flies_only_the_studies_that_take_its_reading():
    variant = Variant("casmc_adaptation=x", {"casmc_adaptation": "x"})
    assert variant.takes(BASE_STUDIES["ch4-table44"])
    assert not variant.takes(BASE_STUDIES["ch3-case1"])
    assert variant.readings_for(BASE_STUDIES["ch3-case1"]) == {}
    assert Variant("default").takes(BASE_STUDIES["ch3-case1"])
    assert Variant("a=b,c").folder == "a-b_c"


def test_the_judged_studies_are_chapter_studies_with_claims_or_their_own_verdicts():
    assert set(READINGS_STUDIES) <= set(BASE_STUDIES)
    assert {chapter_of(name) for name in READINGS_STUDIES} == {3, 4, 5, 6}
    assert STUDIES["readings"] is READINGS_STUDY
    with pytest.raises(ValueError, match="not named after a chapter"):
        chapter_of("open-loop-faults")


def test_verdict_words_come_from_the_recorded_tie():
    assert verdict_word({"holds": True, "tie": False}) == "HOLDS"
    assert verdict_word({"holds": False, "tie": True}) == "tie"
    assert verdict_word({"holds": False, "tie": False}) == "DOES NOT HOLD"
    assert verdict_word({"holds": False}) == "DOES NOT HOLD"


def test_study_verdicts_read_a_run_json_and_refuse_other_files(tmp_path):
    path = tmp_path / "run.json"
    path.write_text(json.dumps({"study": "ch3-case2", "readings": {"boundary_layer": "clip"},
                                "claims": [{"text": "c", "holds": False, "tie": True,
                                            "detail": "d"}]}))
    cell, = study_verdicts(path, "v")
    assert (cell.chapter, cell.study, cell.variant, cell.verdict) == (3, "ch3-case2", "v", "tie")
    assert cell.as_dict()["readings"] == "boundary_layer=clip"
    path.write_text(json.dumps({"study": "ch3-case2"}))
    with pytest.raises(ValueError, match=r"not a study's run\.json"):
        study_verdicts(path, "v")


def _table44_csv(path, rows):
    fields = ["scenario", "controller", "completed", "e_rmse", "thesis_e_rmse", "max_u",
              "thesis_max_u"]
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(dict(zip(fields, row, strict=True)) for row in rows)


def test_table44_distances_are_relative_and_skip_lost_runs_in_the_score(tmp_path):
    path = tmp_path / "metrics.csv"
    _table44_csv(path, [("loe30", "ASMC", "True", "0.6", "0.5", "0.8", "1.0"),
                        ("loe30", "AFSMC", "True", "0.3", "nan", "0.7", "nan"),
                        ("loe50", "ASMC", "False", "9.0", "0.5", "1.0", "1.0")])
    rows = table44_distances(path, "v")
    assert rows[0].e_rmse_distance == pytest.approx(0.2)
    assert rows[0].max_u_distance == pytest.approx(0.2)
    assert math.isnan(rows[1].e_rmse_distance)
    score = table44_score(rows, "v")
    assert (score.rows, score.lost) == (3, 1)
    assert score.e_rmse_distance == pytest.approx(0.2)   # the lost row is not averaged
    assert score.key == (1, pytest.approx(0.2))


def _other(key):
    reading = READINGS[key]
    return next(value for value in reading.values if value != reading.default)


def _cells(variant, verdicts):
    return [CellVerdict(int(study[2]), study, claim, variant, {}, verdict, "")
            for (study, claim), verdict in verdicts.items()]


def test_the_best_combination_keeps_a_reading_only_if_more_claims_hold():
    studies = {name: BASE_STUDIES[name] for name in ("ch3-case1", "ch4-table44")}
    layer = _other("boundary_layer")
    adaptation = _other("casmc_adaptation")
    variants = [Variant("default"), Variant("layer", {"boundary_layer": layer}),
                Variant("adaptation", {"casmc_adaptation": adaptation})]
    claims = [("ch3-case1", "a"), ("ch4-table44", "b")]
    cells = (_cells("default", dict.fromkeys(claims, "DOES NOT HOLD"))
             + _cells("layer", dict.fromkeys(claims, "HOLDS"))
             + _cells("adaptation", {claims[1]: "tie"}))
    chosen, reasons = best_combination(cells, {}, studies, variants)
    assert chosen == {"boundary_layer": layer}
    assert reasons[0].startswith(f"boundary_layer: {layer} (boundary_layer={layer}: 2 claims "
                                 "hold against 0")
    # A tie is not a claim held: the default stays.
    assert reasons[1].startswith(f"casmc_adaptation: {READINGS['casmc_adaptation'].default} ")


def test_a_reading_that_holds_as_many_claims_wins_by_table_4_4(tmp_path):
    studies = {"ch4-table44": BASE_STUDIES["ch4-table44"]}
    pairing = _other("gain_pairing")
    variants = [Variant("default"), Variant("gain_pairing=printed", {"gain_pairing": pairing})]
    cells = (_cells("default", {("ch4-table44", "b"): "HOLDS"})
             + _cells("gain_pairing=printed", {("ch4-table44", "b"): "HOLDS"}))
    near = tmp_path / "near.csv"
    far = tmp_path / "far.csv"
    _table44_csv(near, [("s", "ASMC", "True", "0.51", "0.5", "1.0", "1.0")])
    _table44_csv(far, [("s", "ASMC", "True", "0.9", "0.5", "1.0", "1.0")])
    scores = {"default": table44_score(table44_distances(far, "default"), "default"),
              "gain_pairing=printed": table44_score(
                  table44_distances(near, "gain_pairing=printed"), "gain_pairing=printed")}
    chosen, _ = best_combination(cells, scores, studies, variants)
    assert chosen == {"gain_pairing": pairing}
    scores["default"], scores["gain_pairing=printed"] = (scores["gain_pairing=printed"],
                                                          scores["default"])
    assert best_combination(cells, scores, studies, variants)[0] == {}


def test_bad_studies_or_readings_fail_before_anything_is_flown(tmp_path):
    with pytest.raises(ValueError, match=r"unknown stud\(y/ies\) \['ch9-x'\]"):
        run_readings(READINGS_STUDY, tmp_path, quick=True, studies=["ch9-x"])
    with pytest.raises(ValueError, match="unknown reading"):
        run_readings(READINGS_STUDY, tmp_path, quick=True, studies=["ch3-case1"],
                     keys=["nope"])
    with pytest.raises(ValueError, match="not named after a chapter"):
        run_readings(READINGS_STUDY, tmp_path, quick=True, studies=["open-loop-faults"])
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_a_quick_readings_run_writes_the_matrix_under_both_boundary_layers(tmp_path):
    written = run_readings(READINGS_STUDY, tmp_path, quick=True, studies=["ch3-case1"],
                           keys=["boundary_layer"])
    out = tmp_path / "readings"
    assert {out / "readings.md", out / "readings.csv", out / "run.json"} <= set(written)
    with open(out / "readings.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0])[:7] == ["chapter", "study", "claim", "variant", "readings", "verdict",
                                 "detail"]
    other = _other("boundary_layer")
    variants = {row["variant"] for row in rows}
    assert {"default", f"boundary_layer={other}"} <= variants
    claims = {row["claim"] for row in rows}
    assert len(claims) == len(BASE_STUDIES["ch3-case1"].claims)
    for row in rows:
        assert row["verdict"] in ("HOLDS", "DOES NOT HOLD", "tie")
        assert row["readings"].startswith("boundary_layer=")
    text = (out / "readings.md").read_text()
    assert "> Quick run" in text and "## Chapter 3" in text
    meta = json.loads((out / "run.json").read_text())
    assert meta["studies"] == ["ch3-case1"] and meta["quick"] is True
    assert (out / "flights" / "default" / "ch3-case1" / "run.json").is_file()


def test_the_readings_study_takes_no_reading_on_the_command_line(capsys):
    assert main(["study", "run", "readings", "--reading", "boundary_layer=clip"]) == 2
    err = capsys.readouterr().err
    assert "the reading boundary_layer does not apply" in err and err.count("\n") == 1


@pytest.mark.parametrize(("reading", "message"), [
    ("boundary_layer", "--reading must be KEY=VALUE"),
    ("layer=clip", "unknown reading"),
    ("boundary_layer=sharp", "boundary_layer"),
])
def test_a_bad_reading_is_one_line_on_stderr(reading, message, capsys):
    assert main(["study", "run", "ch3-case1", "--quick", "--reading", reading]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err


def test_a_reading_given_twice_or_foreign_to_the_study_is_refused(capsys):
    assert main(["study", "run", "ch3-case1", "--reading", "boundary_layer=clip",
                 "--reading", "boundary_layer=ratio"]) == 2
    assert "given twice" in capsys.readouterr().err
    assert main(["study", "run", "ch3-case1", "--reading", "gain_pairing=printed"]) == 2
    assert "does not apply" in capsys.readouterr().err


def test_study_readings_lists_every_reading_with_its_default(capsys):
    assert main(["study", "readings"]) == 0
    out = capsys.readouterr().out
    for key, reading in READINGS.items():
        assert f"{key} (default {reading.default})" in out
        for value in reading.values:
            assert f"    {value}: " in out


def test_every_reading_says_why_its_default_is_the_default():
    for reading in READINGS.values():
        assert reading.why_default, reading.key
        assert reading.default in reading.values
