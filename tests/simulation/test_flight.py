"""The simulation settings (:class:`~simulation.flight.SimulationConfig`) refuse bad values."""

import pytest

from simulation.flight import SimulationConfig


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"duration": 0.0}, "duration must be positive"),
    ({"duration": 1.0, "control_rate": -5.0}, "control_rate must be positive"),
    ({"duration": 1.0, "substeps": 0}, "substeps must be >= 1"),
])
def test_bad_simulation_config_raises(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SimulationConfig(**kwargs)


def test_a_duration_shorter_than_one_control_period_is_one_line():
    with pytest.raises(ValueError, match=r"duration 0\.0005 s is shorter than one control "
                                         r"period \(0\.001 s at 1000 Hz\)"):
        SimulationConfig(duration=5e-4)
    assert SimulationConfig(duration=1e-3).n_steps == 1
