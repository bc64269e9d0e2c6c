"""The thesis' studies on shortened runs: files written, and the claims checked honestly."""

import json

import pytest

import studies


def claims_of(out, study):
    return {c["text"]: c for c in json.loads((out / study / "run.json").read_text())["claims"]}


@pytest.fixture(scope="module")
def ch6_case2(tmp_path_factory):
    out = tmp_path_factory.mktemp("ch6")
    return out, studies.run("ch6-case2", out, quick=True)


def test_ch6_case2_writes_tables_figures_and_runs(ch6_case2):
    out, written = ch6_case2
    names = {p.name for p in written}
    assert {"metrics.csv", "metrics.md", "run.json", "timeseries.npz", "tracking.png",
            "sliding.png", "adaptive.png", "virtual.png", "motors_1_5.png"} <= names
    assert (out / "ch6-case2" / "info" / "ASMCA_wpi" / "timeseries.npz").exists()


def test_ch6_case2_asmca_beats_nsmca_and_lqrca_when_the_allocator_lacks_fault_information(
        ch6_case2):
    out, _ = ch6_case2
    claims = claims_of(out, "ch6-case2")
    info = next(c for t, c in claims.items() if "information" in t)
    assert info["holds"], info["detail"]
    motor5 = next(c for t, c in claims.items() if "motor 5" in t)
    assert motor5["holds"], motor5["detail"]


def test_ch3_case1_fast_motors_track_and_thesis_gains_fail_with_table_3_1_motors(tmp_path):
    """The honest finding: with 15 rad/s motors the thesis' boundary layer is too thin."""
    studies.run("ch3-case1", tmp_path, quick=True)
    claims = claims_of(tmp_path, "ch3-case1")
    by_plant = {("lag15" if "lag15" in t else "lag100"): c for t, c in claims.items()}
    assert by_plant["lag100"]["holds"], by_plant["lag100"]["detail"]
    assert not by_plant["lag15"]["holds"]
