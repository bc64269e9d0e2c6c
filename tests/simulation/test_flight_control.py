"""The fault estimator as the third stage of a flight-control system: what the parts are told,
what is logged, and a bad estimate in the loop."""

from __future__ import annotations

import numpy as np
import pytest

from allocation import AllocationProblem, WeightedPseudoInverse
from models import FaultSchedule, NoInformation, parse_fault
from models.vehicle import coaxial_octorotor_vehicle
from simulation import SimulationConfig, simulate
from simulation.flight_control import ESTIMATE_SIGNAL, FlightControlSystem
from tests.doubles import FixedVirtual


class StepEstimator:
    """Estimates motor 1 at ``level`` from ``t_est`` on (a stand-in for a real diagnoser)."""

    def __init__(self, t_est: float, level: float) -> None:
        self.t_est, self.level = t_est, level
        self.calls = 0

    def reset(self, t0, measurement, reference, n_motors):
        self.m = n_motors

    def step(self, t, measurement, reference, u_prev):
        self.calls += 1
        l_hat = np.ones(self.m)
        if t >= self.t_est:
            l_hat[0] = self.level
        return l_hat, {"residual": np.array([t])}


class Spy(WeightedPseudoInverse):
    def __init__(self, problem):
        self.told = []
        super().__init__(problem)

    def set_health(self, l_c):
        self.told.append(np.asarray(l_c, dtype=float).copy())
        super().set_health(l_c)


def _fly(estimator, information=None, faults=()):
    octo = coaxial_octorotor_vehicle()
    allocator = Spy(AllocationProblem(octo.effectiveness, 0.0, 1.0))
    trim = octo.effectiveness @ np.full(8, 0.5)
    system = FlightControlSystem(FixedVirtual(trim), allocator, estimator)
    schedule = FaultSchedule([parse_fault(f) for f in faults], 8)
    result = simulate(octo, system, SimulationConfig(duration=0.05), faults=schedule,
                      information=information)
    return result, allocator


def test_the_parts_are_told_the_estimate_and_it_is_logged():
    result, allocator = _fly(StepEstimator(0.02, 0.4), information=NoInformation())
    told = result.signals[ESTIMATE_SIGNAL]
    assert told.shape == (50, 8)
    assert np.all(told[result.t < 0.02, 0] == 1.0) and np.all(told[result.t >= 0.02, 0] == 0.4)
    assert any(np.allclose(h, [0.4, *[1.0] * 7]) for h in allocator.told)
    assert np.array_equal(result.signals["residual"][:, 0], result.t)
    assert result.metadata["estimator"] == {"type": "StepEstimator"}


def test_reported_and_estimated_health_combine_by_the_minimum():
    result, allocator = _fly(StepEstimator(0.0, 0.7),
                             faults=("loe:motor=2,loss=0.5,start=0.01",))
    told = result.signals[ESTIMATE_SIGNAL]
    assert np.allclose(told[-1], [0.7, 0.5, *[1.0] * 6])
    assert np.allclose(allocator.told[-1], [0.7, 0.5, *[1.0] * 6])


def test_a_non_finite_estimate_is_not_believed():
    class Broken(StepEstimator):
        def step(self, t, measurement, reference, u_prev):
            l_hat, diag = super().step(t, measurement, reference, u_prev)
            if t >= 0.03:
                l_hat[:] = np.nan
            return l_hat, diag

    result, _ = _fly(Broken(0.01, 0.6), information=NoInformation())
    told = result.signals[ESTIMATE_SIGNAL]
    assert np.all(np.isfinite(told)) and np.all(told[result.t >= 0.03, 0] == 0.6)
    assert result.metadata["completed"]


def test_an_estimator_without_the_protocol_is_refused():
    octo = coaxial_octorotor_vehicle()
    with pytest.raises(ValueError, match="estimator needs reset"):
        FlightControlSystem(FixedVirtual(np.zeros(4)),
                            WeightedPseudoInverse(AllocationProblem(octo.effectiveness, 0, 1)),
                            object())


def test_a_system_with_an_estimator_without_a_fused_form_flies_stepwise_and_says_why():
    from controllers.base import CasadiController
    from controllers.registry import make_law
    from models.vehicle import qball_x4

    qball = qball_x4()
    system = FlightControlSystem(CasadiController(make_law("ASMC5", qball), 1e-3),
                                 estimator=StepEstimator(0.0, 0.9))
    with pytest.warns(RuntimeWarning, match=r"fault estimator .StepEstimator. has no fused"):
        result = simulate(qball, system, SimulationConfig(duration=0.01), engine="fused")
    assert result.metadata["engine"] == "stepwise"
