"""The simulator with a real allocator: fault information reaches it and it redistributes, a
non-finite demand and a solver error are contained, and the lag-aware allocator's estimate is
the plant's lagged state in flight."""

import numpy as np
import pytest
from doubles import FixedVirtual

from allocation import AllocationProblem, LagAwareAllocation, WLSActiveSet, make_allocator
from models.fault_information import PerfectInformation
from models.faults import Failure, FaultSchedule
from models.trim import hover_trim
from models.vehicle import coaxial_octorotor_vehicle
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.loss import LossCriteria
from simulation.simulator import simulate


@pytest.mark.parametrize("method", ["wpi", "rpi", "wls", "qp", "seqdesat"])
def test_motor_1_failure_is_redistributed_and_the_octorotor_keeps_hover_thrust(method):
    octo = coaxial_octorotor_vehicle()
    trim = hover_trim(octo)
    allocator = make_allocator(method, AllocationProblem(octo.effectiveness, 0.0, 1.0))
    faults = FaultSchedule([Failure(motor=1, start=0.1)], 8)
    result = simulate(octo, FlightControlSystem(FixedVirtual(trim.nu), allocator),
                      SimulationConfig(0.6), faults=faults, information=PerfectInformation(),
                      initial_state=trim.state, loss=LossCriteria(ground=None))
    late = result.t > 0.5
    assert np.all(result.command[late, 0] == 0.0)
    assert np.all(result.command[late, 4] > trim.command[4] + 0.1)
    # After the motor lag settles, the plant delivers what was demanded.
    np.testing.assert_allclose(result.signals["nu_achieved"][-1], trim.nu, atol=2e-3)
    assert result.signals["alloc_status"][late].max() == 0  # "optimal"


class SometimesNaN(FixedVirtual):
    """Demands NaN on every 10th step."""

    def __init__(self, v):
        super().__init__(v)
        self.k = 0

    def step(self, t, y, r):
        self.k += 1
        return (np.full(4, np.nan) if self.k % 10 == 0 else self.v), {}


def test_non_finite_virtual_demand_is_flagged_and_keeps_the_log_finite():
    from studies.metrics import virtual_error_rms

    octo = coaxial_octorotor_vehicle()
    trim = hover_trim(octo)
    allocator = make_allocator("wls", AllocationProblem(octo.effectiveness, 0.0, 1.0))
    result = simulate(octo, FlightControlSystem(SometimesNaN(trim.nu), allocator),
                      SimulationConfig(0.1), initial_state=trim.state)
    assert result.invalid_command.sum() == 10
    assert np.all(np.isfinite(result.signals["v_demand"]))
    assert np.isfinite(virtual_error_rms(result))


class Broken(WLSActiveSet):
    """A WLS allocator whose solver raises something unexpected."""

    def _solve(self, v, lo, hi, u0):
        raise RuntimeError("solver crashed")


def test_an_unexpected_solver_error_falls_back_instead_of_escaping():
    B = coaxial_octorotor_vehicle().effectiveness
    result = Broken(AllocationProblem(B, 0.0, 1.0)).allocate(np.array([16.66, 0, 0, 0]))
    assert result.status == "solver_failed"
    assert np.all((result.u >= 0) & (result.u <= 1))
    np.testing.assert_allclose(result.v, [16.66, 0, 0, 0], atol=1e-9)


def test_the_estimate_follows_the_plants_lagged_state_in_flight():
    """In a closed-loop run the allocator's estimate, the ZOH lag of its own commands, is the
    plant's lagged state (states 12..) to the RK4 error."""
    from controllers.base import CasadiController
    from controllers.smc import nsmc_law
    from models.references import Reference, pitch_prefilter_steps
    from models.vehicle import qball_x4
    from simulation.flight import SimulationConfig
    from simulation.flight_control import FlightControlSystem
    from simulation.simulator import simulate

    vehicle = qball_x4()
    a = vehicle.actuators
    lag = LagAwareAllocation(AllocationProblem(vehicle.effectiveness, a.u_min, a.u_max),
                             bandwidth=a.bandwidth)
    law = nsmc_law(vehicle, output="virtual")
    system = FlightControlSystem(CasadiController(law, 1e-3), lag)
    result = simulate(vehicle, system, SimulationConfig(duration=1.0),
                      reference=Reference(theta=pitch_prefilter_steps(2.0, offset=-4.8)))
    np.testing.assert_allclose(lag.lagged_estimate, result.state[-1, 12:], atol=1e-9)
