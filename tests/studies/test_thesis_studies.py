"""The thesis' studies on shortened runs: files written, the claims checked honestly, and the
metrics identical to the run made before the studies became data (tests/data/baseline_*)."""

import json
from dataclasses import replace
from pathlib import Path

import pytest
from study_baseline import DATA, assert_matches_baseline

import studies
from studies.readings_study import READINGS_STUDY

#: Studies compared with the baseline in the fast suite: one per chapter plus the open loop.
FAST_BASELINE = ("open-loop-faults", "ch3-case1", "ch6-case2")
#: The studies with a stored baseline: all but the readings study, which re-flies the others'
#: claims under each reading (its tables are checked in tests/studies/test_readings_study.py).
BASELINED = [name for name in studies.STUDIES if name != READINGS_STUDY.name]


def claims_of(out, study):
    return {c["text"]: c for c in json.loads((out / study / "run.json").read_text())["claims"]}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """``quick_run(name)``: the folder a quick run of ``name`` was written to (run once)."""
    out = tmp_path_factory.mktemp("studies")
    written: dict[str, list[Path]] = {}

    def run(name: str) -> tuple[Path, list[Path]]:
        if name not in written:
            written[name] = studies.run(name, out, quick=True)
        return out, written[name]

    return run


@pytest.fixture(scope="module")
def claims_run(tmp_path_factory):
    """``claims_run(name)``: the folder of a quick run of ``name`` without its figures (run
    once), for the tests of its claims: drawing is most of a quick run's time and no claim
    depends on it."""
    out = tmp_path_factory.mktemp("claims")
    done: set[str] = set()

    def run(name: str) -> Path:
        if name not in done:
            replace(studies.get_study(name), figures=None).run(out, quick=True)
            done.add(name)
        return out

    return run


def test_ch6_case2_writes_tables_figures_and_runs(quick_run):
    out, written = quick_run("ch6-case2")
    names = {p.name for p in written}
    assert {"metrics.csv", "metrics.md", "run.json", "timeseries.npz", "tracking.png",
            "sliding.png", "adaptive.png", "virtual.png", "motors_1_5.png"} <= names
    assert (out / "ch6-case2" / "info" / "ASMCA_wpi" / "timeseries.npz").exists()


def test_ch6_case2_asmca_wins_with_incomplete_information_and_is_lost_against_the_cap(
        quick_run):
    """Under the default clip reading ASMCA has the lowest pitch RMSE when the allocator lacks
    fault information (mechanism a); with the commands capped at 0.55 (b) its adaptation winds
    up against the saturated motors and it is lost, so neither "ASMCA has the lower RMSE" (a
    lost design wins nothing) nor "motor 5 rises" holds there (both hold under ratio)."""
    out, _ = quick_run("ch6-case2")
    claims = claims_of(out, "ch6-case2")
    info = next(c for t, c in claims.items() if "information" in t)
    assert info["holds"], info["detail"]
    limits = next(c for t, c in claims.items() if "limits" in t)
    assert not limits["holds"] and not limits["tie"]
    assert "ASMCA lost control at" in limits["detail"]
    motor5 = next(c for t, c in claims.items() if "motor 5" in t)
    assert not motor5["holds"] and "(ASMCA/wpi, limits)" in motor5["detail"]


def test_ch3_case1_under_the_clip_layer_both_fly_but_nsmc_keeps_the_larger_error(quick_run):
    """The default reading of the boundary layer (``clip``): both designs fly case 1 on both
    plants, but NSMC's switching level kc3 Phi does not reject the 20 % loss (a pitch error of
    about 2.5 degrees stays) while ASMC adapts: "NSMC has the smaller error" does not hold."""
    out, written = quick_run("ch3-case1")
    claims = claims_of(out, "ch3-case1")
    by_plant = {("lag15" if "lag15" in t else "lag100"): c for t, c in claims.items()}
    for plant in ("lag15", "lag100"):
        claim = by_plant[plant]
        assert not claim["holds"] and not claim["tie"]
        assert "NSMC completed, ASMC completed" in claim["detail"]
        rmse = claim["detail"].split("pitch RMSE after the fault ")[-1].split(" deg")[0]
        nsmc, asmc = (float(part.split()[1]) for part in rmse.split(", "))
        assert nsmc > 1.0 and asmc < 0.5 * nsmc
    assert "motor_1.png" in {p.name for p in written}


def test_ch3_case1_under_the_ratio_layer_the_designs_tie_and_asmc_is_lost_on_slow_motors(
        tmp_path):
    """The ``ratio`` reading: with 15 rad/s motors the layer is unstable and ASMC is lost;
    with 100 rad/s motors ASMC's adaptation never acts, so it ties with NSMC and "NSMC has the
    smaller error" does not hold (a tie is not a win)."""
    studies.run("ch3-case1", tmp_path, quick=True, readings={"boundary_layer": "ratio"})
    claims = claims_of(tmp_path, "ch3-case1")
    by_plant = {("lag15" if "lag15" in t else "lag100"): c for t, c in claims.items()}
    assert not by_plant["lag100"]["holds"] and by_plant["lag100"]["tie"]
    assert "a tie with ASMC" in by_plant["lag100"]["detail"]
    assert not by_plant["lag15"]["holds"]
    text = (tmp_path / "ch3-case1" / "metrics.md").read_text()
    assert "- lag100: ASMC flew the same trajectory as NSMC" in text
    assert "ASMC's adaptation inactive" in text
    assert "boundary_layer=ratio" in text


def test_ch3_case2_both_fly_and_asmc_tracks_far_better_but_its_commands_move_more(claims_run):
    """With the Table 4.4 calibration (8 N per motor) hover survives the 50 % loss. Under the
    default ``clip`` reading both designs complete on both plants and ASMC tracks far better,
    but its commands carry more high-frequency content after the fault than NSMC's, so the
    claim ("lower pitch RMSE and less chattering") does not hold."""
    out = claims_run("ch3-case2")
    claims = claims_of(out, "ch3-case2")
    for claim in claims.values():
        assert not claim["holds"]
        detail = claim["detail"]
        assert "NSMC completed, ASMC completed" in detail
        rmse = detail.split("pitch RMSE after the fault ")[1].split(" deg")[0]
        asmc, nsmc = (float(part.split()[1]) for part in rmse.split(", "))
        assert asmc < 0.2 * nsmc
        chattering = detail.split("chattering after the fault (RMS above 2 Hz) ")[1]
        asmc, nsmc = (float(part.split()[1]) for part in chattering.split(" (")[0].split(", "))
        assert asmc > nsmc


def test_ch3_case3_with_8_n_motors_asmc_keeps_the_circle_on_both_plants(claims_run):
    """8 N per motor, the default ``clip`` reading: ASMC keeps the circle through the faults on
    100 rad/s and on Table 3.1's 15 rad/s motors (under ``ratio`` it is lost on 15 rad/s motors
    before the first fault: the readings study shows both)."""
    out = claims_run("ch3-case3")
    claims = claims_of(out, "ch3-case3")
    for claim in claims.values():
        assert claim["holds"], claim["detail"]
        assert "ASMC completed" in claim["detail"]


def test_claims_are_listed_in_metrics_md_with_their_verdicts(quick_run):
    out, _ = quick_run("ch6-case2")
    text = (out / "ch6-case2" / "metrics.md").read_text()
    assert "## Thesis claims" in text
    assert "- HOLDS: ASMCA has a lower pitch RMSE than NSMCA and LQRCA (mechanism a: " \
           "information) — info: pitch RMSE after the fault ASMCA" in text
    assert "- DOES NOT HOLD: motor 5's command rises after motor 1 fails — " in text
    assert "- DOES NOT HOLD: ASMCA has a lower pitch RMSE than NSMCA and LQRCA (mechanism b: " \
           "limits) — limits: pitch RMSE after the fault ASMCA" in text


@pytest.mark.parametrize("name", FAST_BASELINE)
def test_quick_run_reproduces_the_pre_change_metrics(quick_run, name):
    out, _ = quick_run(name)
    assert_matches_baseline(out, name)


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in BASELINED if n not in FAST_BASELINE])
def test_every_study_reproduces_the_pre_change_metrics(quick_run, name):
    out, _ = quick_run(name)
    assert_matches_baseline(out, name)


@pytest.mark.slow
@pytest.mark.parametrize("name", BASELINED)
def test_full_length_run_reproduces_the_pre_change_metrics(tmp_path, name):
    if not (DATA / "baseline_full" / name).exists():
        pytest.skip(f"no full-length baseline stored for {name}")
    studies.run(name, tmp_path, quick=False)
    assert_matches_baseline(tmp_path, name, kind="full")


def test_every_registered_study_has_a_stored_baseline():
    assert sorted(p.name for p in (DATA / "baseline_quick").iterdir()) == sorted(BASELINED)
