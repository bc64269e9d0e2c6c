"""The simulator with a real allocator: fault information reaches it and it redistributes."""

import numpy as np
import pytest
from doubles import FixedVirtual

from allocation import AllocationProblem, make_allocator
from models.fault_information import PerfectInformation
from models.faults import Failure, FaultSchedule
from models.simulator import SimulationConfig, simulate
from models.trim import hover_trim
from models.vehicle import coaxial_octorotor_vehicle


@pytest.mark.parametrize("method", ["wpi", "rpi", "wls", "qp", "seqdesat"])
def test_motor_1_failure_is_redistributed_and_the_octorotor_keeps_hover_thrust(method):
    octo = coaxial_octorotor_vehicle()
    trim = hover_trim(octo)
    allocator = make_allocator(method, AllocationProblem(octo.effectiveness, 0.0, 1.0))
    faults = FaultSchedule([Failure(motor=1, start=0.1)], 8)
    result = simulate(octo, FixedVirtual(trim.nu), SimulationConfig(0.6), allocator=allocator,
                      faults=faults, information=PerfectInformation(), initial_state=trim.state)
    late = result.t > 0.5
    assert np.all(result.command[late, 0] == 0.0)
    assert np.all(result.command[late, 4] > trim.command[4] + 0.1)
    # After the motor lag settles, the plant delivers what was demanded.
    np.testing.assert_allclose(result.signals["nu_achieved"][-1], trim.nu, atol=2e-3)
    assert result.signals["alloc_status"][late].max() == 0  # "optimal"
