"""Flying the plant: the flight-control system, both simulation engines, batches, results.

Above the parts it composes (``codegen`` <- ``models`` <- {``allocation``, ``controllers``,
``estimation``} <- ``simulation`` <- ``studies``): a
:class:`~simulation.flight_control.FlightControlSystem` (control law, allocator, fault
estimator) is flown on a :class:`models.vehicle.Vehicle` by :func:`simulate`, with the stepwise
engine (:mod:`simulation.stepwise`, one Python iteration per control period) or the fused
engine (:mod:`simulation.fused`, the whole loop as generated C, bit for bit the same), or many
flights at once by :func:`~simulation.batch.simulate_batch`. A flight that falls, tilts over or
leaves its envelope is lost (:mod:`simulation.loss`); every run is a
:class:`~simulation.results.SimulationResult`.
"""

from .batch import BatchResult, simulate_batch
from .flight import SimulationConfig
from .flight_control import ControlSystem, FlightControlSystem
from .loss import LossCriteria, LossReason
from .results import SimulationResult
from .simulator import ENGINES, simulate

__all__ = [
    "ENGINES",
    "BatchResult",
    "ControlSystem",
    "FlightControlSystem",
    "LossCriteria",
    "LossReason",
    "SimulationConfig",
    "SimulationResult",
    "simulate",
    "simulate_batch",
]
