"""Compiled batches of flights (:func:`simulation.batch.simulate_batch`): each flight as
``simulate`` flies it, bit for bit, on one thread and on two; a batch that cannot be fused
flies stepwise and says why; unknown flight keywords are refused before anything flies."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.base import CasadiController
from models.faults import FaultSchedule
from simulation.batch import simulate_batch
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.simulator import simulate
from studies.ch6 import CASE2
from studies.designs import parse_design


def _system(label: str):
    vehicle = CASE2[0].vehicle.build()
    design = parse_design(label)
    return vehicle, FlightControlSystem(CasadiController(design.build_law(vehicle), 1e-3),
                                        design.build_allocator(vehicle))


@pytest.mark.parametrize("threads", [1, 2])
def test_a_batch_flies_each_flight_as_simulate_does_bit_for_bit(threads):
    vehicle, system = _system("ASMCA/wls")
    config = SimulationConfig(duration=2.0)
    scenario = CASE2[0]
    flights = [{"reference": scenario.build_reference(), "information": scenario.information,
                "faults": FaultSchedule.from_text(
                    ("fail:motor=1,start=0.5", f"loe:motor=5,loss={loss},start=1"), 8)}
               for loss in (0.0, 0.5, 1.0)]
    batch = simulate_batch(vehicle, system, config, flights, threads=threads)
    assert batch.engine == "fused" and batch.threads == threads and batch.engine_note is None
    for flight, got in zip(flights, batch.values, strict=True):
        want = simulate(vehicle, system, config, engine="fused", **flight)
        for name in ("state", "command", "applied"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), name
        assert got.metadata["completed"] == want.metadata["completed"]
        # The allocator as the flight left it (its last health told: motor 1 failed, the
        # only motor this scenario's information reports), as simulate reports it.
        assert got.metadata["allocator"] == want.metadata["allocator"]
        assert got.metadata["allocator"]["health"][0] == 0.0


def test_a_batch_that_cannot_be_fused_flies_stepwise_and_says_why():
    vehicle, system = _system("ASMCA/qp-osqp")
    with pytest.warns(RuntimeWarning, match="osqp"):
        batch = simulate_batch(vehicle, system, SimulationConfig(duration=0.05), [{}, {}],
                               reduce=lambda r: r.t.size)
    assert batch.engine == "stepwise" and "osqp" in batch.engine_note
    assert batch.values == [50, 50]


def test_a_batch_rejects_unknown_flight_keywords_before_flying():
    vehicle, system = _system("ASMCA/wpi")
    with pytest.raises(ValueError, match="flight 1: unknown keyword"):
        simulate_batch(vehicle, system, SimulationConfig(duration=1.0), [{}, {"fault": None}])
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        simulate_batch(vehicle, system, SimulationConfig(duration=1.0), [{}], threads=0)
