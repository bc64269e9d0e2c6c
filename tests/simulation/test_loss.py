"""When a flight counts as lost (:mod:`simulation.loss`): by the ground, by leaving the error
envelope and by tilting over, each in a simulated flight, and loss criteria refusing bad
values."""

import math

import numpy as np
import pytest

from controllers.open_loop import OpenLoop
from models.references import Constant, Reference
from models.trim import hover_trim
from models.vehicle import coaxial_octorotor_vehicle, qball_x4
from simulation.flight import SimulationConfig
from simulation.loss import LossCriteria
from simulation.simulator import simulate


@pytest.fixture(scope="module")
def quad():
    return qball_x4()


def test_a_vehicle_that_falls_is_lost_by_the_ground():
    octo = coaxial_octorotor_vehicle()
    result = simulate(octo, OpenLoop(np.zeros(8)), SimulationConfig(duration=4.0),
                      initial_state=hover_trim(octo, position=(0, 0, 1.0)).state)
    assert not result.metadata["completed"]
    assert result.metadata["lost_control_reason"] == "ground"
    # Free fall from 1 m: about 0.45 s, plus the motors' lag.
    assert 0.4 < result.metadata["lost_control_at"] < 0.7
    assert result.t[-1] < result.metadata["lost_control_at"]


def test_a_vehicle_that_leaves_the_error_envelope_is_lost_by_the_envelope(quad):


    trim = hover_trim(quad, position=(0, 0, 1.0))
    # Held at trim, with the height reference 10 m up: the height error exceeds 5 m at once.
    reference = Reference(z=Constant(10.0))
    result = simulate(quad, OpenLoop(trim.command), SimulationConfig(0.5),
                      initial_state=trim.state, reference=reference)
    assert result.metadata["lost_control_reason"] == "envelope"
    relaxed = simulate(quad, OpenLoop(trim.command), SimulationConfig(0.5),
                       initial_state=trim.state, reference=reference,
                       loss=LossCriteria(max_position_error=(math.inf, math.inf, 20.0)))
    assert relaxed.metadata["completed"] and relaxed.metadata["lost_control_reason"] is None


def test_a_vehicle_that_tilts_over_is_lost_by_the_tilt(quad):


    trim = hover_trim(quad, position=(0, 0, 100.0))
    command = trim.command.copy()
    command[0] *= 0.5  # a strong pitching moment: the vehicle flips before it falls far
    criteria = LossCriteria(max_attitude_error=(math.inf,) * 3,
                            max_position_error=(math.inf,) * 3)
    result = simulate(quad, OpenLoop(command), SimulationConfig(3.0), initial_state=trim.state,
                      loss=criteria)
    assert result.metadata["lost_control_reason"] == "tilt"


def test_loss_criteria_reject_bad_values():


    with pytest.raises(ValueError, match="max_position_error needs 3 positive values"):
        LossCriteria(max_position_error=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="max_tilt"):
        LossCriteria(max_tilt=0.0)
