"""Simulation results on disk (:class:`~simulation.results.SimulationResult`): saved atomically
and loaded back with their metadata, and compressed on request."""

from __future__ import annotations

import json
import math
import zipfile

import numpy as np
import pytest
from doubles import NanController

from controllers.open_loop import OpenLoop
from models.faults import FaultSchedule, LossOfEffectiveness
from models.trim import hover_trim
from models.vehicle import coaxial_octorotor_vehicle, qball_x4
from simulation.flight import SimulationConfig
from simulation.loss import LossCriteria
from simulation.results import SimulationResult
from simulation.simulator import simulate


@pytest.fixture(scope="module")
def quad():
    return qball_x4()


def test_result_saves_atomically_and_loads_back(quad, tmp_path):
    trim = hover_trim(quad)
    faults = FaultSchedule([LossOfEffectiveness(motor=1, loss=0.3, start=0.02)], 4)
    result = simulate(quad, NanController(trim.command), SimulationConfig(0.05),
                      initial_state=trim.state, faults=faults, metadata={"seed": 3})
    _, meta = result.save(tmp_path / "run")
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["run.json", "timeseries.npz"]
    loaded = SimulationResult.load(tmp_path / "run")
    np.testing.assert_array_equal(loaded.state, result.state)
    np.testing.assert_array_equal(loaded.signals["k"], result.signals["k"])
    info = json.loads(meta.read_text())
    assert info["seed"] == 3
    assert info["faults"] == faults.to_dict()
    assert "casadi" in info["versions"]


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


def test_compressed_archives_on_request(falling, tmp_path):
    lost, _ = falling
    npz, _ = lost.save(tmp_path / "run", compress=True)
    with zipfile.ZipFile(npz) as handle:
        assert {info.compress_type for info in handle.infolist()} == {zipfile.ZIP_DEFLATED}
