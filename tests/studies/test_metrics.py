"""Performance metrics of a closed-loop run (:mod:`studies.metrics`): ``max_u`` is the applied
command with the demand beside it, the after-fault metrics of a run lost before its fault are
NaN, identical runs are found to round-off and only then, and the amplitude and frequency of a
limit cycle are measured."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from controllers.open_loop import OpenLoop
from models import coaxial_octorotor_vehicle, hover_trim
from simulation import SimulationConfig, simulate
from simulation.loss import LossCriteria
from studies import Plant, Scenario
from studies.metrics import (
    CHATTERING_CUTOFF_HZ,
    AfterFaultChattering,
    chattering,
    high_frequency_chattering,
    identical_runs,
    run_metrics,
)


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


def _commands(u: np.ndarray, rate: float = 1000.0) -> SimpleNamespace:
    # The chattering measures read only the sample times and the motor commands.
    return SimpleNamespace(t=np.arange(len(u)) / rate, command=np.repeat(u[:, None], 4, axis=1))


def test_the_two_chattering_measures_rank_a_smooth_ramp_and_a_square_wave_oppositely():
    t = np.arange(2000) / 1000.0
    ramp = _commands(0.3 + 0.25 * t)                                  # 0.25 1/s, no switching
    square = _commands(0.5 + 0.001 * np.sign(np.sin(2 * np.pi * 25.0 * t + 0.1)))
    # Command motion: the ramp "chatters" more (0.25 against 50 jumps/s of 0.002 = 0.1 1/s).
    assert chattering(ramp) == pytest.approx(0.25, rel=1e-6)
    assert chattering(square) == pytest.approx(0.1, rel=0.03)
    assert chattering(ramp) > chattering(square)
    # High-frequency content (above 2 Hz): the square wave switches, the ramp does not.
    assert high_frequency_chattering(square) == pytest.approx(0.001, rel=0.05)
    assert high_frequency_chattering(ramp) < 1e-6
    assert high_frequency_chattering(square) > 1000 * high_frequency_chattering(ramp)


def test_high_frequency_chattering_passes_content_above_its_cutoff_only():
    t = np.arange(4000) / 1000.0
    slow = _commands(0.5 + 0.01 * np.sin(2 * np.pi * 0.5 * t))
    fast = _commands(0.5 + 0.01 * np.sin(2 * np.pi * 20.0 * t))
    assert high_frequency_chattering(slow, cutoff=CHATTERING_CUTOFF_HZ) < 1e-4
    assert high_frequency_chattering(fast) == pytest.approx(0.01 / math.sqrt(2), rel=0.02)


def test_chattering_of_a_window_too_short_is_nan():
    short = _commands(np.full(10, 0.5))
    assert math.isnan(chattering(short, t0=1.0))
    assert math.isnan(high_frequency_chattering(short))
