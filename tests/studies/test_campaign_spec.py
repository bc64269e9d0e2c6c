"""Campaign specifications (:mod:`studies.campaign_spec`): the grid in row-major order, seeded
random draws crossed with it, the base scenario's faults, unordered axes, and every bad spec
or spec file named before anything flies."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from studies.campaign_spec import CampaignSpec, load_spec, parse_spec
from studies.ch6 import CASE2
from tests.studies.campaign_inputs import SPEC


def test_the_grid_runs_in_row_major_order_with_the_last_axis_fastest():
    spec = parse_spec(SPEC)
    points = spec.points()
    assert [p.values for p in points] == [
        {"loss5": 0.0, "t5": 1.0}, {"loss5": 0.0, "t5": 1.5},
        {"loss5": 0.6, "t5": 1.0}, {"loss5": 0.6, "t5": 1.5}]
    assert points[3].faults == ("fail:motor=1,start=1", "loe:motor=5,loss=0.6,start=1.5")
    assert spec.n_flights == 8


def test_random_draws_are_seeded_and_crossed_with_the_grid():
    source = {**SPEC, "axes": {"t5": [1.0, 1.5]},
              "random": {"n": 5, "seed": 7, "loss5": {"uniform": [0.0, 1.0]}}}
    first, again = parse_spec(source).points(), parse_spec(source).points()
    assert [p.values for p in first] == [p.values for p in again]
    draws = [p.values["loss5"] for p in first]
    assert draws[:5] == draws[5:]  # the same draws at each grid point
    assert draws[:5] == list(np.random.default_rng(7).uniform(0.0, 1.0, 5))
    other = parse_spec({**source, "random": {**source["random"], "seed": 8}}).points()
    assert [p.values["loss5"] for p in other] != draws


def test_the_base_scenarios_faults_are_flown_when_the_spec_gives_none():
    spec = parse_spec({"base": "ch6-case2/info", "designs": ["ASMCA/wpi"]})
    assert [p.faults for p in spec.points()] == [CASE2[0].faults]


def test_unordered_axes_fly_each_pair_once_with_the_diagonal():
    spec = parse_spec({"base": "ch6-case1/step-0", "designs": ["ASMCA/wpi"],
                       "faults": ["fail:motor={a},start=1", "fail:motor={b},start=1"],
                       "axes": {"a": [1, 2, 3], "b": [1, 2, 3]}, "unordered": [["a", "b"]]})
    pairs = [(p.values["a"], p.values["b"]) for p in spec.points()]
    assert pairs == [(1, 1), (1, 2), (1, 3), (2, 2), (2, 3), (3, 3)] and spec.n_points == 6


@pytest.mark.parametrize(("change", "message"), [
    ({"base": "ch9/x"}, "unknown study 'ch9'"),
    ({"base": "ch6-case2/nope"}, "no scenario 'nope'; its scenarios: info, limits"),
    ({"base": "ch6-case2"}, "base must be 'study/scenario'"),
    ({"designs": ["FOO/wls"]}, "design 'FOO/wls': unknown control law 'FOO'"),
    ({"designs": ["ASMCA/nosuch"]}, "design 'ASMCA/nosuch'"),
    ({"designs": []}, "designs must be a non-empty list"),
    ({"axes": {"loss5": [], "t5": [1.0]}}, "axis loss5 is empty"),
    ({"axes": {"loss5": [0.1], "t5": [1.0], "t6": [2.0]}}, "axis t6 is not used by any fault"),
    ({"faults": ["loe:motor=5,loss={loss6},start={t5}"]}, "placeholder {loss6} is not an axis"),
    ({"faults": ["loe:motor={m},loss={loss5},start={t5}"], "axes": {
        "loss5": [0.5], "t5": [1.0], "m": [8, 9]}}, "motor 9 out of range 1..8"),
    ({"axes": {"loss5": [0.5], "t5": {"start": 1.0, "stop": 2.0}}}, "start, stop and num"),
    ({"random": {"n": 3, "loss5": {"uniform": [0, 1]}}}, "[random] needs n (draws) and seed"),
    ({"chunk_size": 0}, "chunk_size must be a positive integer"),
    ({"duration": -1}, "duration must be a positive number"),
    ({"colour": "red"}, "unknown key(s) colour"),
])
def test_a_bad_spec_names_its_problem(change, message):
    with pytest.raises(ValueError) as info:
        parse_spec({**SPEC, **change})
    assert message in str(info.value)


def test_a_spec_file_that_is_missing_or_not_toml_is_named(tmp_path):
    with pytest.raises(ValueError, match="cannot read campaign spec"):
        load_spec(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("base = [\n")
    with pytest.raises(ValueError, match="is not valid TOML"):
        load_spec(bad)


@pytest.mark.parametrize(("change", "message"), [
    ({"duration": 1e-9}, "shorter than one control period"),
    ({"plant": {"u_max": float("nan")}}, r"\[plant\] u_max: must be a positive finite number, "
                                         "got nan"),
    ({"plant": {"bandwidth": -3.0}}, r"\[plant\] bandwidth: must be a positive"),
    ({"plant": {"vehicle": 3}}, r"\[plant\] vehicle: expected text"),
])
def test_hostile_durations_and_plant_values_name_the_key(change, message):
    with pytest.raises(ValueError, match=message):
        parse_spec({"base": "ch6-case2/info", "designs": ["ASMCA/wls"], **change})


def test_a_range_beyond_the_point_cap_is_refused_before_it_is_built(monkeypatch):
    # Issue 22 item 1: num = 1e9 built the whole linspace (19.8 GB) before the cap was checked.
    monkeypatch.setattr(np, "linspace", lambda *a, **k: pytest.fail("linspace was built"))
    with pytest.raises(ValueError, match="num = 1000000000 is more than the 1000000 points"):
        parse_spec({**SPEC, "axes": {"loss5": {"start": 0.0, "stop": 1.0, "num": 10**9},
                                     "t5": [1.0]}})
    with pytest.raises(ValueError, match=r"random\.n = 2000000 is more than"):
        parse_spec({**SPEC, "axes": {"t5": [1.0]},
                    "random": {"n": 2 * 10**6, "seed": 1, "loss5": {"uniform": [0.0, 1.0]}}})


def test_a_million_point_spec_is_checked_without_listing_its_points(monkeypatch):
    # Checking a 1000 x 1000 grid listed and parsed every point (about 30 s); the check now
    # tries each value against the other axis's extremes.
    monkeypatch.setattr(CampaignSpec, "points", lambda self: pytest.fail("points listed"))
    grid = {"loss5": {"start": 0.0, "stop": 1.0, "num": 1000},
            "t5": {"start": 1.0, "stop": 20.0, "num": 1000}}
    assert parse_spec({**SPEC, "axes": grid}).n_points == 10**6
    with pytest.raises(ValueError, match=r"\(loss5=1\.0015\d*, t5=1\): loss 1\.0015 outside"):
        parse_spec({**SPEC, "axes": {**grid, "loss5": {"start": 0.0, "stop": 1.5,
                                                       "num": 1000}}})


def test_an_ordering_rule_is_checked_at_the_ends_of_a_random_range():
    spec = {**SPEC, "faults": ["loe:motor=5,loss=0.5,start={t5},end=4"], "axes": {},
            "random": {"n": 10**6, "seed": 1, "t5": {"uniform": [1.0, 5.0]}}}
    with pytest.raises(ValueError, match=r"\(t5=5\)"):
        parse_spec(spec)
    assert parse_spec({**spec, "random": {**spec["random"], "t5": {"uniform": [1.0, 3.0]}}}
                      ).n_points == 10**6


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.integers(0, 6), min_size=1, max_size=5, unique=True),
                min_size=2, max_size=3))
def test_unordered_points_are_counted_as_they_are_listed(axes):
    names = [f"m{i}" for i in range(len(axes))]
    spec = parse_spec({"base": "ch6-case1/step-0", "designs": ["ASMCA/wpi"],
                       "faults": [f"loe:motor=1,loss=0.1,start={{{n}}}" for n in names],
                       "axes": dict(zip(names, axes, strict=True)), "unordered": [names]}) \
        if _has_ordered_point(axes) else None
    if spec is not None:
        assert spec.n_points == len(CampaignSpec.points(spec))


def _has_ordered_point(axes):
    return any(all(v[i] <= v[i + 1] for i in range(len(v) - 1)) for v in itertools.product(*axes))


def test_an_axis_in_two_unordered_groups_is_refused():
    with pytest.raises(ValueError, match="unordered names 'b' twice"):
        parse_spec({"base": "ch6-case1/step-0", "designs": ["ASMCA/wpi"],
                    "faults": ["fail:motor={a},start=1", "fail:motor={b},start=1",
                               "fail:motor={c},start=1"],
                    "axes": {"a": [1, 2], "b": [1, 2], "c": [1, 2]},
                    "unordered": [["a", "b"], ["b", "c"]]})


def test_a_design_that_cannot_fly_the_vehicle_is_named_before_anything_runs():
    # Issue 22 item 10: NSMC on the octorotor failed at run time, after a worker traceback,
    # with "B0 of shape (6, 8) must have full column rank" and no design named.
    with pytest.raises(ValueError, match=r"design 'NSMC' cannot fly octorotor: B0 of shape"):
        parse_spec({"base": "ch6-case2/info", "designs": ["ASMCA/wls", "NSMC", "AFSMC"]})
    with pytest.raises(ValueError, match=r"design 'CSMC5' cannot fly octorotor: the Chapter 5"):
        parse_spec({"base": "ch6-case2/info", "designs": ["CSMC5"]})


def test_a_binary_spec_file_is_named(tmp_path):
    binary = tmp_path / "spec.toml"
    binary.write_bytes(b'base = "ch6-case2/info"\n\xff\xfe\x00')
    with pytest.raises(ValueError, match=r"campaign spec '.*spec\.toml' is not a text \(UTF-8\) "
                                         r"file: byte 24 is 0xff"):
        load_spec(binary)


def test_a_uniform_draw_of_a_motor_is_refused_although_its_ends_are_whole():
    # The ends 1 and 4 print as whole numbers; almost every draw between them is not.
    with pytest.raises(ValueError, match=r"\(m=2\.5\): field 'motor': '2\.5' is not an integer"):
        parse_spec({**SPEC, "faults": ["fail:motor={m},start=1"], "axes": {},
                    "random": {"n": 5, "seed": 1, "m": {"uniform": [1, 4]}}})


def test_an_equal_pair_of_an_unordered_group_is_checked_beyond_the_full_check():
    # s = e = 5 is flown (unordered keeps s <= e) and "end must be after start"; with more
    # than FULL_CHECK combinations each value was tried only against the other's extremes.
    starts = [round(0.1 * i, 1) for i in range(101)] + [25.0]
    ends = [4.95] + [round(5.0 + 0.1 * i, 1) for i in range(151)]
    with pytest.raises(ValueError, match=r"\(s=5, e=5\)"):
        parse_spec({**SPEC, "faults": ["loe:motor=1,loss=0.5,start={s},end={e}"],
                    "axes": {"s": starts, "e": ends}, "unordered": [["s", "e"]]})


def test_a_plant_whose_limits_an_allocator_refuses_is_named_before_anything_runs():
    with pytest.raises(ValueError, match=r"plant u_max=2e\+06: umax of motor 1 is 2e\+06"):
        parse_spec({**SPEC, "axes": {**SPEC["axes"], "um": [1.0, 2e6]},
                    "plant": {"u_max": "{um}"}})
