"""The lag-aware studies (:mod:`studies.lag_aware`): motor-lag-aware allocation removes the
15 rad/s limit cycle of ch3-case1 (slow)."""

import math

import pytest


@pytest.mark.slow
def test_lag_aware_allocation_removes_the_15_rad_s_limit_cycle_of_ch3_case1():
    """ch3-case1 (pitch steps, 20 % loss on motor 1 at 14 s) on 15 rad/s motors, under the
    ratio reading of the boundary layer (unstable inside the layer on these motors): NSMCv/wpi
    holds the ~1 degree limit cycle, NSMCv/lagaware none. Under the default clip reading there
    is no limit cycle to remove, and the lag-aware allocator still tracks better (the
    ch3-case1-lag-aware study)."""
    from studies.lag_aware import CH3_LAG_AWARE, LIMIT_CYCLE_WINDOW
    from studies.metrics import limit_cycle, rmse
    from studies.runner import run_design

    scenario = CH3_LAG_AWARE.scenarios[0]
    designs = {d.label: d for d in CH3_LAG_AWARE.designs}
    ratio = {"boundary_layer": "ratio"}
    wpi, lag = (run_design(scenario, designs[label], readings=ratio)
                for label in ("NSMCv/wpi", "NSMCv/lagaware"))
    assert limit_cycle(wpi, "theta", *LIMIT_CYCLE_WINDOW)[0] > 0.5
    assert limit_cycle(lag, "theta", *LIMIT_CYCLE_WINDOW)[0] < 0.01
    assert lag.metadata["completed"]
    assert math.degrees(rmse(lag, "theta", t0=scenario.fault_time)) < 0.1
    wpi, lag = (run_design(scenario, designs[label]) for label in ("NSMCv/wpi", "NSMCv/lagaware"))
    assert limit_cycle(wpi, "theta", *LIMIT_CYCLE_WINDOW)[0] < 0.01
    assert wpi.metadata["completed"] and lag.metadata["completed"]
    assert rmse(lag, "theta", t0=scenario.fault_time) < 0.1 * rmse(wpi, "theta",
                                                                    t0=scenario.fault_time)


