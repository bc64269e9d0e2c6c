"""The Qball-X4 of the Chapter 4 tests: 8 N motors (calibration ``"table-4.4"``), a motor
bandwidth, with or without drag."""

import dataclasses

from models.parameters import qball_x4_actuators, qball_x4_rigid_body
from models.vehicle import qball_x4


def table44_vehicle(bandwidth: float = 15.0, *, drag: bool = True):
    """The Qball-X4 of the Chapter 4 studies: 8 N motors (calibration "table-4.4")."""
    body = qball_x4_rigid_body()
    if not drag:
        body = dataclasses.replace(body.without_drag(), rotor_inertia=0.0)
    return qball_x4(body=body, actuators=qball_x4_actuators("table-4.4", bandwidth=bandwidth))
