"""Chapter 3 studies: nominal (NSMC) against adaptive (ASMC) sliding-mode control of the
Qball-X4, each flown on two plants that differ only in motor bandwidth (``lag15``: Table 3.1's
15 rad/s; ``lag100``: 100 rad/s, close to the lag-free design model (3-1)): ``ch3-case1`` and
``ch3-case2`` hover through the pitch pre-filter steps (3-41) with a 20 % or 50 % loss on motor 1
at 14 s, ``ch3-case3`` flies the 3-D circle with 50 % losses on motors 1 (50 s) and 4 (70 s).

The motors give :data:`CALIBRATION`'s per-motor thrust, 8 N (``"table-4.4"``, the smallest round
limit consistent with the thesis' Table 4.4; ``docs/theory.md``, "Thrust margin"). The literal
6 N reading of Table 3.1 stays available as ``Plant(..., calibration="pwm-span")``, and the
study ``ch3-thrust-margin`` (:mod:`studies.design_questions`) flies cases 2 and 3 from 6 to 10 N.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from functools import partial
from types import MappingProxyType
from typing import Any

import numpy as np

from controllers.smc import PositionLoop
from simulation.loss import LossCriteria

from .claims import (
    CHATTERING_AFTER_FAULT,
    PITCH_RMSE_AFTER_FAULT,
    Below,
    Completed,
    Lower,
    for_each,
)
from .designs import designs
from .figures import CH3_FIGURES
from .metrics import AfterFaultChattering, AfterFaultHighFrequencyChattering, AfterFaultRMSE
from .scenario import Plant, Scenario
from .study import Study

__all__ = ["CALIBRATION", "CH3_STUDIES", "CIRCLE", "PITCH", "PLANTS", "on_plants",
           "plant_description"]

#: Per-motor thrust calibration of the Qball-X4 in the Chapter 3 (and Chapter 4) studies: 8 N,
#: the smallest round limit consistent with Table 4.4 (a 50 % loss on motor 1 flown at a peak
#: command of 0.8959 needs at least 7.66 N per motor). ``"pwm-span"`` (6 N) is the literal one.
CALIBRATION = "table-4.4"

# With 15 rad/s motors the thesis' gains (k = Kc3/Phi = 120 1/s on roll and pitch) make the loop
# inside the boundary layer unstable (it needs k < 27.32 1/s): NSMC settles into a limit cycle of
# about 1 degree at 24 rad/s and ASMC's estimate drifts. The studies report this rather than
# retune, and fly a 100 rad/s plant beside it. ASMC's adaptation gain is 1e-4, not the unit gain
# of (3-31), which oscillates at about 550 rad/s and diverges (controllers.smc, "Deviations").
#: The plants of the Chapter 3 studies by name: motor bandwidth, rad/s (Table 3.1's 15, and
#: 100).
PLANTS: Mapping[str, float] = MappingProxyType({"lag15": 15.0, "lag100": 100.0})

# The pitch cases hover at the origin with x and y free (attitude only, as in the thesis); the
# ground plane is put 1 m below the hover point (the model has no ground effect). The circle
# tracks x and y, so they are bounded too.
PITCH = Scenario("pitch", Plant("qball_x4", calibration=CALIBRATION), "ch3-pitch",
                 fault_time=14.0,
                 recovery_band=np.radians(0.5), channels=("theta",), motors=(1,),
                 loss=LossCriteria(ground=-1.0))
# x and y of the circle go through the PD outer loop of controllers.smc.PositionLoop.
CIRCLE = Scenario("circle", Plant("qball_x4", calibration=CALIBRATION), "ch3-circle",
                  faults=("loe:motor=1,loss=0.5,start=50", "loe:motor=4,loss=0.5,start=70"),
                  duration=100.0, quick_duration=55.0, fault_time=50.0, recovery_channel="z",
                  recovery_band=0.05, channels=("x", "y", "z", "theta"), motors=(1,),
                  description="circle, 50 % on motors 1 (50 s) and 4 (70 s)",
                  loss=LossCriteria(max_position_error=(5.0, 5.0, 5.0)))


def plant_description(plant: Plant) -> str:
    """How a scenario description names a Qball-X4 plant: ``"motors 100 rad/s, 8 N per motor
    (table-4.4)"``."""
    vehicle = plant.build()
    limit = plant.thrust_limit if plant.thrust_limit is not None \
        else vehicle.actuators.max_thrust
    which = f" ({plant.calibration})" if plant.calibration is not None else ""
    return f"motors {vehicle.actuators.bandwidth:g} rad/s, {limit:g} N per motor{which}"


def on_plants(base: Scenario, **changes: Any) -> tuple[Scenario, ...]:
    """``base`` with ``changes``, flown on each plant of :data:`PLANTS` (with ``base``'s thrust
    limit) and named after it."""
    base = replace(base, **changes)
    scenarios = []
    for name, bandwidth in PLANTS.items():
        plant = replace(base.vehicle, bandwidth=bandwidth)
        scenarios.append(base.variant(
            name, vehicle=plant, description=f"{base.description}, {plant_description(plant)}"))
    return tuple(scenarios)


chapter3 = partial(Study, designs=("NSMC", "ASMC"), figures=CH3_FIGURES,
                   columns=(AfterFaultRMSE("theta"), AfterFaultChattering(),
                            AfterFaultHighFrequencyChattering()))

CH3_STUDIES = (
    # Section 3.4.1: both designs compensate quickly; NSMC tracks better, with more effort.
    chapter3(
        "ch3-case1", "Qball-X4 with 8 N motors (Table 4.4 calibration), 20 % loss on motor 1 at "
        "14 s, pitch pre-filter steps (3-41): NSMC against ASMC, motors at 15 and 100 rad/s.",
        scenarios=on_plants(PITCH, faults=("loe:motor=1,loss=0.2,start=14",),
                            description="20 % loss on motor 1 at 14 s"),
        claims=for_each(PLANTS, "case 1 ({scenario}): both keep tracking (pitch RMSE < 1 deg) "
                        "and NSMC has the smaller error", Completed(),
                        Below(PITCH_RMSE_AFTER_FAULT, 1.0),
                        Lower(PITCH_RMSE_AFTER_FAULT, "NSMC", "ASMC"))),
    # Section 3.4.2. With 8 N motors hover stays attainable after a 50 % loss (motor 1 at
    # 0.86); with 6 N it is not (docs/theory.md, "Thrust margin"; study ch3-thrust-margin).
    chapter3(
        "ch3-case2", "Qball-X4 with 8 N motors (Table 4.4 calibration), 50 % loss on motor 1 at "
        "14 s, pitch pre-filter steps (3-41): NSMC against ASMC, motors at 15 and 100 rad/s.",
        scenarios=on_plants(PITCH, faults=("loe:motor=1,loss=0.5,start=14",),
                            description="50 % loss on motor 1 at 14 s"),
        claims=for_each(PLANTS, "case 2 ({scenario}): after the fault ASMC has a lower pitch "
                        "RMSE and less chattering than NSMC",
                        Lower(PITCH_RMSE_AFTER_FAULT, "ASMC", "NSMC"),
                        Lower(CHATTERING_AFTER_FAULT, "ASMC", "NSMC"), Completed())),
    # Section 3.4.3: after the faults ASMC keeps the attitude loop and so the circle.
    chapter3(
        "ch3-case3", "Qball-X4 with 8 N motors (Table 4.4 calibration), 3-D circle, 50 % losses "
        "on motor 1 at 50 s and motor 4 at 70 s: NSMC against ASMC with a PD position loop, "
        "motors at 15 and 100 rad/s.",
        scenarios=on_plants(CIRCLE), designs=designs("NSMC", "ASMC", position_loop=PositionLoop()),
        claims=for_each(PLANTS, "case 3 ({scenario}): ASMC keeps tracking the circle after the "
                        "faults on motors 1 and 4", Completed(designs="ASMC"))),
)
