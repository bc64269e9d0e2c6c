"""Motor-lag-aware allocation on the 15 rad/s motors of Table 3.1 (``allocation.predictive``).

With 15 rad/s motors the thesis' sliding-mode gains are unstable inside the boundary layer
(``rotorftc analyse boundary-layer``): NSMC holds a limit cycle, ASMC and ASMCA are lost. The
lag-aware allocator plans the commands so that the lagged thrusts track the demand. Flown on
ch3-case1 (NSMC's virtual demand, ``NSMCv``) and ch6-case2 "info" (ASMCA, NSMCA), each against
the weighted pseudo-inverse and, for Chapter 3, NSMC as printed.

:data:`LIMIT_CYCLE_WINDOW` is where the Chapter 3 scenario's pitch limit cycle is measured
(:func:`studies.metrics.limit_cycle`; ``benchmarks/lag_aware_study.py`` reports it, with the
lag-aware model's bandwidth swept and the time per allocation call).
"""

from __future__ import annotations

from dataclasses import replace

from .ch3 import CALIBRATION, PITCH, plant_description
from .ch6 import CASE2, OCTOROTOR
from .claims import PITCH_RMSE_AFTER_FAULT, Claim, Completed, Lower
from .figures import CH3_FIGURES, CH6_FIGURES
from .metrics import AfterFaultChattering, AfterFaultRMSE
from .scenario import Plant
from .study import Study

__all__ = ["CH3_LAG_AWARE", "CH6_LAG_AWARE", "LAG_AWARE_STUDIES", "LIMIT_CYCLE_WINDOW"]

_QBALL_15 = Plant("qball_x4", bandwidth=15.0, calibration=CALIBRATION)
_OCTO_15 = replace(OCTOROTOR, bandwidth=15.0)

#: Where the pitch limit cycle of :data:`CH3_LAG_AWARE` is measured, s: after the last pitch
#: step (20 s) has settled.
LIMIT_CYCLE_WINDOW = (25.0, 30.0)

#: NSMCv on the 15 rad/s Qball-X4 of ch3-case1, its demand by wpi and by the lag-aware
#: allocator.
CH3_LAG_AWARE = Study(
    "ch3-case1-lag-aware", "Qball-X4 on 15 rad/s motors, 20 % loss on motor 1 at 14 s: NSMC as "
    "printed, its virtual demand by wpi and by the lag-aware allocator.",
    scenarios=(PITCH.variant("lag15", vehicle=_QBALL_15, faults=("loe:motor=1,loss=0.2,start=14",),
                             description=f"{plant_description(_QBALL_15)}, 20 % loss on motor 1 "
                                         "at 14 s"),),
    designs=("NSMC", "NSMCv/wpi", "NSMCv/lagaware"), figures=CH3_FIGURES,
    columns=(AfterFaultRMSE("theta"), AfterFaultChattering()),
    claims=(Claim("lag-aware allocation removes the limit cycle: lower pitch RMSE after the "
                  "fault than wpi", Lower(PITCH_RMSE_AFTER_FAULT, "NSMCv/lagaware", "NSMCv/wpi",
                                          scenario="lag15")),))
CH6_LAG_AWARE = Study(
    "ch6-case2-lag-aware", "Octorotor on 15 rad/s motors, motor 1 failed and motor 5 at 60 % "
    "from 14 s, allocator told of motor 1 only: ASMCA and NSMCA with wpi and with the lag-aware "
    "allocator.",
    scenarios=(CASE2[0].variant("info", vehicle=_OCTO_15,
                                description="15 rad/s motors, allocator told of motor 1's "
                                            "failure only"),),
    designs=("ASMCA/wpi", "ASMCA/lagaware", "NSMCA/wpi", "NSMCA/lagaware"),
    figures=CH6_FIGURES, columns=(AfterFaultRMSE("theta"),),
    claims=(Claim("with lag-aware allocation ASMCA completes the flight",
                  Completed(scenario="info", designs=("ASMCA/lagaware",))),))
LAG_AWARE_STUDIES = (CH3_LAG_AWARE, CH6_LAG_AWARE)
