"""The plant: CasADi models of the vehicles, their actuators, faults, disturbances, references,
sensors, trim and linearisation.

Above ``codegen`` only (``codegen`` <- ``models`` <- {``allocation``, ``controllers``,
``estimation``} <- ``simulation`` <- ``studies``): everything here describes the vehicle and
what happens to it; flying it is :mod:`simulation`'s business.
"""

from .fault_information import NoInformation, PartialInformation, PerfectInformation
from .faults import (
    Failure,
    FaultSchedule,
    Intermittent,
    LossOfEffectiveness,
    StuckAt,
    parse_fault,
)
from .geometry import (
    VIRTUAL_AXES,
    RotorGeometry,
    coaxial_octorotor,
    effectiveness_matrix,
    flat_multirotor,
    qball_x4_cross,
)
from .parameters import ActuatorParams, RigidBodyParams
from .references import CHANNELS, Reference
from .sensors import MeasurementNoise
from .trim import LinearModel, Trim, hover_trim, linearize, linearize_rigid_body
from .vehicle import Vehicle, coaxial_octorotor_vehicle, make_vehicle, qball_x4

__all__ = [
    "CHANNELS",
    "VIRTUAL_AXES",
    "ActuatorParams",
    "Failure",
    "FaultSchedule",
    "Intermittent",
    "LinearModel",
    "LossOfEffectiveness",
    "MeasurementNoise",
    "NoInformation",
    "PartialInformation",
    "PerfectInformation",
    "Reference",
    "RigidBodyParams",
    "RotorGeometry",
    "StuckAt",
    "Trim",
    "Vehicle",
    "coaxial_octorotor",
    "coaxial_octorotor_vehicle",
    "effectiveness_matrix",
    "flat_multirotor",
    "hover_trim",
    "linearize",
    "linearize_rigid_body",
    "make_vehicle",
    "parse_fault",
    "qball_x4",
    "qball_x4_cross",
]
