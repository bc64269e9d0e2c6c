"""Performance metrics of a closed-loop run (:mod:`studies.metrics`): ``max_u`` is the applied
command with the demand beside it, the after-fault metrics of a run lost before its fault are
NaN, identical runs are found to round-off and only then, and the amplitude and frequency of a
limit cycle are measured."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.open_loop import OpenLoop
from models import coaxial_octorotor_vehicle, hover_trim
from simulation import SimulationConfig, simulate
from simulation.loss import LossCriteria
from studies import Plant, Scenario
from studies.metrics import AfterFaultChattering, identical_runs, run_metrics


@pytest.fixture(scope="module")
def falling():
    """An octorotor with every motor at 2 (clipped to 1 by the ESC) then off: it climbs, then
    falls; and one with all motors off from 1 m, lost at about 0.5 s."""
    octo = coaxial_octorotor_vehicle()
    start = hover_trim(octo, position=(0, 0, 1.0)).state
    lost = simulate(octo, OpenLoop(np.zeros(8)), SimulationConfig(duration=2.0),
                    initial_state=start)
    over = simulate(octo, OpenLoop(np.full(8, 2.0)), SimulationConfig(duration=0.2),
                    initial_state=start, loss=LossCriteria(max_position_error=(math.inf,) * 3))
    return lost, over


def test_max_u_is_the_applied_command_and_the_demand_is_reported_beside_it(falling):
    _, over = falling
    metrics = run_metrics(over, fault_time=None, recovery_channel="z", recovery_band=0.1)
    assert metrics["max_u"] == 1.0
    assert metrics["max_u_demanded"] == 2.0


def test_after_fault_metrics_of_a_run_lost_before_its_fault_are_nan(falling):
    lost, _ = falling
    assert lost.metadata["lost_control_reason"] == "ground"
    scenario = Scenario("s", Plant("octorotor"), "ch6", fault_time=1.5)
    assert math.isnan(AfterFaultChattering()(lost, scenario))


def test_identical_runs_are_found_to_round_off_and_only_then(falling):
    lost, over = falling
    assert identical_runs({"a": lost, "b": lost}) == {"b": "a"}
    assert identical_runs({"a": lost, "b": over}) == {}


def test_limit_cycle_measures_the_amplitude_and_frequency_of_an_oscillation():
    """:func:`studies.metrics.limit_cycle` on a 1 degree, 24 rad/s pitch error around an offset
    (the cycle of ch3-case1 on 15 rad/s motors), and NaN for a run lost before the window."""
    from types import SimpleNamespace

    from studies.metrics import limit_cycle

    t = np.arange(0.0, 30.0, 1e-3)
    error = 0.01 + math.radians(1.0) * np.sin(24.0 * t)
    run = SimpleNamespace(t=t, tracking_error=lambda channel: error)
    amplitude, frequency = limit_cycle(run, "theta", 25.0, 30.0)
    assert amplitude == pytest.approx(1.0, rel=1e-3)
    assert abs(frequency - 24.0) < 2 * math.pi / 5.0  # the resolution of a 5 s window
    short = SimpleNamespace(t=t[:20_000], tracking_error=lambda channel: error[:20_000])
    assert all(math.isnan(v) for v in limit_cycle(short, "theta", 25.0, 30.0))
