"""Chapter 4 studies: the adaptive (fuzzy) sliding-mode laws with the nonlinear disturbance
observer, Sections 4.5 and 4.6, on the Qball-X4.

- ``ch4-payload`` (simulation 1 of Section 4.5): lift to 0.8 m, pick up 0.6 kg, climb to 2 m,
  pitch trajectory, a 30 % loss on motor 1 at 50 s, drop at 70 s; the proposed AFSMC against
  LQR (LQRCA through the pseudo-inverse, the toolkit's only LQR).
- ``ch4-disturbance`` (simulation 2): a step d = 0.5 rad/s^2 on the pitch channel of (4-12) at
  10 s, the proposed laws with and without the observer (4-39) to (4-44).
- ``ch4-table44`` (the flight tests of Section 4.6, in simulation): pitch tracking with +10 %
  inertia, a 30 % or 50 % loss on motor 1 from 25 s to 60 s (Table 4.3), the compared ASMC of
  [39] against the proposed ASMC and AFSMC, the (4-48) RMSE and actuator 1's peak command
  beside Table 4.4's, on 8 N and 6 N motors at 15 and 100 rad/s.

Every choice the thesis leaves open is in ``docs/theory.md`` ("Chapter 4 studies").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from functools import cache
from types import MappingProxyType

from controllers.fuzzy_boundary_layer import FuzzyBoundaryLayer
from controllers.readings import BOUNDARY_LAYER, GAIN_PAIRING
from models.disturbances import ParametricUncertainty, StepDisturbance
from models.fault_information import NoInformation
from simulation.loss import LossCriteria
from simulation.results import SimulationResult

from .ch3 import CALIBRATION, PLANTS, on_plants, plant_description
from .claims import (
    CHATTERING_AFTER_FAULT,
    Above,
    Below,
    Claim,
    Completed,
    Lower,
    Quantity,
    for_each,
)
from .designs import Design, parse_design
from .figures import CH4_FIGURES, SurfaceFigure
from .metrics import (
    AfterFaultChattering,
    AfterFaultHighFrequencyChattering,
    AfterFaultRMSE,
    MotorPeak,
    ObserverError,
    ParameterEstimateError,
    SignalMean,
    SteadyOffset,
    ThesisValue,
    TrackingRMSE,
    WindowPeakError,
)
from .scenario import Plant, Scenario
from .study import Study
from .timelines import CH4_FLIGHT_TIMELINE, CH4_MISSION_TIMELINE, ch4_payload_mission

__all__ = [
    "CH4_STUDIES",
    "DISTURBANCE",
    "DOB_LAWS",
    "FLIGHT",
    "LAWS",
    "PAYLOAD",
    "PITCH_ERROR_GAIN",
    "TABLE44_PLANTS",
    "TABLE44_SCENARIOS",
    "TABLE_4_4",
    "OffsetToExpected",
    "expected_offset",
]

#: The thesis' name of each design (Table 4.4) and the Chapter 4 law of
#: :data:`controllers.registry.LAWS` that flies it (motor-output laws, no allocator).
LAWS: Mapping[str, str] = MappingProxyType({
    "compared-ASMC": "cASMC",  # the adaptive SMC of [39]: adaptive switching gain only
    "ASMC": "ASMC4",           # proposed, (4-30) to (4-33), fixed boundary layer
    "AFSMC": "AFSMC",          # proposed, with the fuzzy boundary layer (4-34), Table 4.2
})
#: The same laws with the nonlinear disturbance observer (4-39) to (4-44).
DOB_LAWS: Mapping[str, str] = MappingProxyType({
    "ASMC-DOB": "ASMC4-DOB",
    "AFSMC-DOB": "AFSMC-DOB",
})


def _design(name: str) -> Design:
    """The design the thesis calls ``name``, flying its Chapter 4 law."""
    return parse_design({**LAWS, **DOB_LAWS}[name], name=name)


#: LQR of the payload comparison [21]: LQRCA (Section 6.4's LQR with integral action, poles at
#: 5, 10, 10, 5 rad/s) through the weighted pseudo-inverse, which on the Qball-X4's square
#: effectiveness is its inverse: the motor commands of an LQR.
LQR = parse_design("LQRCA/wpi", name="LQR")

# --------------------------------------------------------------------------------------------
# ch4-payload (Section 4.5, simulation 1)
# --------------------------------------------------------------------------------------------

#: Loss on motor 1 at 50 s: the thesis gives no magnitude. 30 % is the milder fault of the
#: chapter (Table 4.3, scenario 1). With the payload (2.0 kg) on 8 N motors motor 1 then hovers
#: at 0.875; a 50 % loss would need 1.225, beyond its range.
PAYLOAD_LOSS = 0.3
PAYLOAD_FAULT_TIME = 50.0

_MISSION = CH4_MISSION_TIMELINE
_PAYLOAD_WINDOWS: Mapping[str, tuple[float, float]] = MappingProxyType({
    "pickup": (_MISSION["pickup"], _MISSION["climb"]),
    "fault": (PAYLOAD_FAULT_TIME, _MISSION["drop"]),
    "drop": (_MISSION["drop"], _MISSION["end"]),
})

PAYLOAD = Scenario(
    "payload", Plant("qball_x4", calibration=CALIBRATION), "ch4-payload",
    faults=(f"loe:motor=1,loss={PAYLOAD_LOSS:g},start={PAYLOAD_FAULT_TIME:g}",),
    # Neither design is told of the fault or the payload (Section 4.5: "both unknown to the
    # onboard controller"): LQR's allocator keeps the healthy pseudo-inverse.
    information=NoInformation(),
    payload=tuple(ch4_payload_mission()[1]),
    duration=_MISSION["end"], quick_duration=56.0, fault_time=PAYLOAD_FAULT_TIME,
    recovery_channel="z", recovery_band=0.05, channels=("z", "theta"), motors=(1,),
    description=f"0.6 kg picked up at 10 s, {100 * PAYLOAD_LOSS:g} % loss on motor 1 at 50 s, "
                "drop at 70 s")

PEAK_Z = {event: Quantity(f"peak_z_error_{event}", f"peak height error ({event})", unit="m",
                          fmt=".4f") for event in _PAYLOAD_WINDOWS}
PITCH_RMSE_FAULT_PHASE = Quantity("rmse_theta_fault_phase",
                                  "pitch RMSE from the fault to the drop", unit="deg",
                                  fmt=".4f")
#: Windows of the mass estimate (Fig. 4.7): the last 10 s with the payload (2.0 kg), the last
#: 5 s after the drop (1.4 kg).
_MASS_WINDOWS: Mapping[str, tuple[float, float]] = MappingProxyType({
    "loaded": (_MISSION["drop"] - 10.0, _MISSION["drop"]),
    "unloaded": (_MISSION["end"] - 5.0, _MISSION["end"]),
})
MASS_ERROR = {which: Quantity(f"mass_error_{which}", f"relative error of the mass estimate "
                                                    f"({which})", fmt=".3f")
              for which in _MASS_WINDOWS}
#: "Accurately estimate the total mass": within 10 %.
MASS_TOLERANCE = 0.1
_PAYLOAD_PLANTS = tuple(PLANTS)

PAYLOAD_STUDY = Study(
    "ch4-payload",
    "Qball-X4 with 8 N motors (Table 4.4 calibration), Section 4.5 mission: lift to 0.8 m, "
    "pick up 0.6 kg at 10 s, climb to 2 m, pitch steps, 30 % loss on motor 1 at 50 s, drop at "
    "70 s, neither design told of payload or fault: the proposed AFSMC against LQR (LQRCA "
    "through the pseudo-inverse), motors at 15 and 100 rad/s.",
    scenarios=on_plants(PAYLOAD),
    designs=(_design("AFSMC"), LQR),
    figures=CH4_FIGURES,
    columns=(*(WindowPeakError(q.column, "z", *_PAYLOAD_WINDOWS[e]) for e, q in PEAK_Z.items()),
             TrackingRMSE(PITCH_RMSE_FAULT_PHASE.column, "theta", *_PAYLOAD_WINDOWS["fault"]),
             AfterFaultRMSE("z"),
             *(ParameterEstimateError(q.column, "Psi_hat", 3, "mass", *_MASS_WINDOWS[w])
               for w, q in MASS_ERROR.items())),
    claims=(
        for_each(_PAYLOAD_PLANTS, "{scenario}: the proposed AFSMC flies the whole mission",
                 Completed(designs="AFSMC"))
        + for_each(_PAYLOAD_PLANTS, "{scenario}: at the pick-up AFSMC holds altitude better "
                   "than LQR", Lower(PEAK_Z["pickup"], "AFSMC", "LQR"))
        + for_each(_PAYLOAD_PLANTS, "{scenario}: after the fault AFSMC holds altitude and "
                   "pitch better than LQR", Lower(PEAK_Z["fault"], "AFSMC", "LQR"),
                   Lower(PITCH_RMSE_FAULT_PHASE, "AFSMC", "LQR"))
        + for_each(_PAYLOAD_PLANTS, "{scenario}: at the drop AFSMC holds altitude better than "
                   "LQR", Lower(PEAK_Z["drop"], "AFSMC", "LQR"))
        + for_each(_PAYLOAD_PLANTS, "{scenario}: AFSMC estimates the total mass with and "
                   f"without the payload (Fig. 4.7; within {100 * MASS_TOLERANCE:g} %)",
                   *(Below(q, MASS_TOLERANCE, designs="AFSMC") for q in MASS_ERROR.values()))),
)

# --------------------------------------------------------------------------------------------
# ch4-disturbance (Section 4.5, simulation 2)
# --------------------------------------------------------------------------------------------

#: The step of Section 4.5: d = 0.5 on the pitch channel of (4-12), an angular acceleration
#: (rad/s^2, applied as the torque I_yy d), from 10 s on.
STEP = StepDisturbance("pitch", 0.5, 10.0)
#: Pitch boundary layer and switching gain of Section 4.6 (Phi = 0.2, k_c3 = 12). Without the
#: observer the constant d is held inside the layer by the switching term: sigma settles at
#: d Phi / k_c3 (rad/s; ``"ratio"`` reading) or d / k_c3 (``"clip"``), and a surface without
#: the integral, sigma = e' + lambda e, would keep a pitch offset sigma / lambda (rad), lambda
#: the error gain of sigma (k_c1 = 20 with the Chapter 3 pairing, k_c2 = 100 as printed).
PHI_PITCH, KC3_PITCH = 0.2, 12.0
#: The error gain lambda of the pitch sliding variable under each reading of the pairing.
PITCH_ERROR_GAIN: Mapping[str, float] = MappingProxyType({"ch3": 20.0, "printed": 100.0})
#: "Of the order of": within this factor of :func:`expected_offset`, either way.
ORDER_FACTOR = 3.0
#: "(Near) zero": below this fraction of :func:`expected_offset`.
NEAR_ZERO = 0.1


def expected_offset(readings: Mapping[str, str] | None = None) -> float:
    """The steady pitch offset, rad, that the thesis' "constant tracking error" (Figs. 4.8,
    4.9) is of the order of under ``readings``: ``sigma_ss / lambda`` with ``sigma_ss`` the
    sliding variable a constant ``d`` leaves inside the layer."""
    readings = dict(readings or {})
    reading = readings.get("boundary_layer", BOUNDARY_LAYER.default)
    pairing = readings.get("gain_pairing", GAIN_PAIRING.default)
    sigma = STEP.magnitude * (PHI_PITCH if reading == "ratio" else 1.0) / KC3_PITCH
    return sigma / PITCH_ERROR_GAIN[pairing]


@dataclass(frozen=True)
class OffsetToExpected:
    """``offset_to_expected``: the steady pitch offset (``theta_offset``, :class:`SteadyOffset`)
    over :func:`expected_offset` of the run's readings; NaN for a lost run."""

    window: float = 5.0

    @property
    def name(self) -> str:
        """Column header."""
        return "offset_to_expected"

    def __call__(self, result: SimulationResult, scenario: Scenario) -> float:
        """The ratio."""
        offset = SteadyOffset("theta_offset", "theta", self.window)(result, scenario)
        return offset / expected_offset(result.metadata.get("readings"))
#: Steady values are means over the last seconds of the run.
STEADY_WINDOW = 5.0

DISTURBANCE = Scenario(
    "disturbance", Plant("qball_x4", calibration=CALIBRATION), "ch3-pitch",
    disturbances=(STEP,), duration=30.0, quick_duration=18.0, fault_time=STEP.start,
    recovery_band=math.radians(0.5), channels=("theta",), motors=(1,),
    loss=LossCriteria(ground=-1.0),
    description="step d = 0.5 rad/s^2 on pitch at 10 s")

OFFSET = Quantity("theta_offset", "steady pitch offset", unit="deg", fmt=".3g")
#: The disturbance's transient: the largest pitch error in the 5 s after its onset, deg.
_TRANSIENT = (STEP.start, STEP.start + 5.0)
D_HAT_ERROR = Quantity("d_hat_error", "observer error |d_hat - d|", unit="rad/s^2", fmt=".3g")
OFFSET_RATIO = Quantity("offset_to_expected", "steady pitch offset / (sigma_ss / lambda)",
                        fmt=".3g")
_EXPECTED_DEG = math.degrees(expected_offset())
#: sigma_ss / lambda under the default reading of the boundary layer, as a formula.
_EXPECTED_FORMULA = ("d Phi / (k_c3 lambda)" if BOUNDARY_LAYER.default == "ratio"
                     else "d / (k_c3 lambda)")
_OBSERVED = ("ASMC-DOB", "AFSMC-DOB")

DISTURBANCE_STUDY = Study(
    "ch4-disturbance",
    "Qball-X4 with 8 N motors (Table 4.4 calibration), pitch steps (3-41), a step disturbance "
    "d = 0.5 rad/s^2 on the pitch channel of (4-12) at 10 s: the proposed ASMC and AFSMC "
    "without and with the nonlinear disturbance observer (4-39)-(4-44), motors at 15 and "
    "100 rad/s; steady pitch offset against sigma_ss / lambda (d / (k_c3 lambda) under the "
    "clip reading of the boundary layer, d Phi / (k_c3 lambda) under ratio), observer "
    "estimate against d.",
    scenarios=on_plants(DISTURBANCE),
    designs=(_design("ASMC"), _design("ASMC-DOB"), _design("AFSMC"), _design("AFSMC-DOB")),
    figures=CH4_FIGURES,
    columns=(AfterFaultRMSE("theta"), SteadyOffset(OFFSET.column, "theta", STEADY_WINDOW),
             WindowPeakError("peak_theta_error_disturbance", "theta", *_TRANSIENT),
             OffsetToExpected(STEADY_WINDOW),
             SignalMean("d_hat_theta", "d_hat", 1, STEADY_WINDOW),
             ObserverError(D_HAT_ERROR.column, "d_hat", 1, STEADY_WINDOW)),
    claims=(
        for_each(_PAYLOAD_PLANTS, "{scenario}: with the observer the steady pitch error "
                 f"returns to (near) zero (below {NEAR_ZERO:g} sigma_ss / lambda; "
                 f"{NEAR_ZERO * _EXPECTED_DEG:.3g} deg with the default readings)",
                 Completed(designs=_OBSERVED),
                 Below(OFFSET_RATIO, NEAR_ZERO, designs=_OBSERVED))
        + for_each(_PAYLOAD_PLANTS, "{scenario}: without the observer a steady offset of the "
                   f"order of sigma_ss / lambda remains ({_EXPECTED_FORMULA} = "
                   f"{_EXPECTED_DEG:.3g} deg with the default readings; within a factor "
                   f"{ORDER_FACTOR:g}; proposed ASMC, fixed Phi)",
                   Completed(designs="ASMC"),
                   Above(OFFSET_RATIO, 1.0 / ORDER_FACTOR, designs="ASMC"),
                   Below(OFFSET_RATIO, ORDER_FACTOR, designs="ASMC"))
        + for_each(_PAYLOAD_PLANTS, "{scenario}: the observer estimates d to within 10 %",
                   Completed(designs=_OBSERVED),
                   Below(D_HAT_ERROR, 0.1 * STEP.magnitude, designs=_OBSERVED))),
)

# --------------------------------------------------------------------------------------------
# ch4-table44 (Section 4.6, the flight tests in simulation)
# --------------------------------------------------------------------------------------------

#: Section 4.6: the inertia uncertainties "are set as 10 % of the nominal values". Sign chosen
#: here: the true inertia is 10 % above the nominal one the laws are designed with, so the
#: commanded moments give 1/1.1 of the designed acceleration, in the same direction as the loss
#: of effectiveness (the harder case).
INERTIA_UNCERTAINTY = ParametricUncertainty(inertia_scale=(1.1, 1.1, 1.1))

#: The Table 4.3 faults by scenario name: loss on motor 1 from 25 s to 60 s.
TABLE_4_3: Mapping[str, float] = MappingProxyType({"loe30": 0.3, "loe50": 0.5})

#: Plants of the study: the 8 N (``table-4.4``) and 6 N (``pwm-span``) calibrations on the
#: Chapter 3 motor bandwidths.
TABLE44_PLANTS: Mapping[str, Plant] = MappingProxyType({
    f"{thrust}-{lag}": Plant("qball_x4", bandwidth=bandwidth, calibration=calibration)
    for thrust, calibration in (("8N", CALIBRATION), ("6N", "pwm-span"))
    for lag, bandwidth in PLANTS.items()
})

FLIGHT = Scenario(
    "flight", Plant("qball_x4", calibration=CALIBRATION), "ch4-flight",
    uncertainty=INERTIA_UNCERTAINTY, duration=CH4_FLIGHT_TIMELINE["end"], quick_duration=30.0,
    fault_time=CH4_FLIGHT_TIMELINE["fault_start"], recovery_band=math.radians(0.5),
    channels=("theta",), motors=(1,), loss=LossCriteria(ground=-1.0))


def _table44_scenario(fault: str, plant: str) -> Scenario:
    loss = TABLE_4_3[fault]
    vehicle = TABLE44_PLANTS[plant]
    start, end = CH4_FLIGHT_TIMELINE["fault_start"], CH4_FLIGHT_TIMELINE["fault_end"]
    return FLIGHT.variant(
        f"{fault}-{plant}", vehicle=vehicle,
        faults=(f"loe:motor=1,loss={loss:g},start={start:g},end={end:g}",),
        description=f"{100 * loss:g} % loss on motor 1 from {start:g} to {end:g} s, inertia "
                    f"+10 %, {plant_description(vehicle)}")


#: ``(fault, plant) -> scenario``.
TABLE44_SCENARIOS: Mapping[tuple[str, str], Scenario] = MappingProxyType({
    (fault, plant): _table44_scenario(fault, plant)
    for plant in TABLE44_PLANTS for fault in TABLE_4_3})

#: Table 4.4: ``(fault, design) -> (e_RMSE, max control input)`` as printed (the e_RMSE unit is
#: not stated; read as radians it would be 29 to 45 degrees of RMS pitch error).
TABLE_4_4: Mapping[tuple[str, str], tuple[float, float]] = MappingProxyType({
    ("loe30", "compared-ASMC"): (0.7754, 0.9812),
    ("loe30", "ASMC"): (0.5139, 0.7387),
    ("loe50", "ASMC"): (0.7190, 1.0000),
    ("loe50", "AFSMC"): (0.5628, 0.8959),
})

_TABLE44_DESIGNS = (_design("compared-ASMC"), _design("ASMC"), _design("AFSMC"))
_LABEL = {d.name: d.label for d in _TABLE44_DESIGNS}


def _thesis(index: int) -> dict[tuple[str, str], float]:
    return {(scenario.name, _LABEL[design]): TABLE_4_4[fault, design][index]
            for (fault, _), scenario in TABLE44_SCENARIOS.items()
            for design in _LABEL if (fault, design) in TABLE_4_4}


E_RMSE = Quantity("e_rmse", "e_RMSE (4-48) in degrees", fmt=".4f")
MAX_U1 = Quantity("max_u", "max control input of actuator 1", fmt=".4f")


def _table44_claims(plant: str) -> tuple[Claim, ...]:
    loe30, loe50 = (TABLE44_SCENARIOS[f, plant].name for f in TABLE_4_3)
    return (
        Claim(f"{plant}: at 30 % the proposed ASMC beats the compared ASMC in e_RMSE and max "
              "control input", Completed(loe30, "ASMC"),
              Lower(E_RMSE, "ASMC", "compared-ASMC", scenario=loe30),
              Lower(MAX_U1, "ASMC", "compared-ASMC", scenario=loe30)),
        Claim(f"{plant}: at 30 % the compared ASMC chatters and the proposed ASMC does not "
              "(Figs. 4.14, 4.15: less chattering after the fault)", Completed(loe30, "ASMC"),
              Lower(CHATTERING_AFTER_FAULT, "ASMC", "compared-ASMC", scenario=loe30)),
        Claim(f"{plant}: at 50 % AFSMC beats the proposed ASMC in e_RMSE and max control input",
              Completed(loe50, "AFSMC"), Lower(E_RMSE, "AFSMC", "ASMC", scenario=loe50),
              Lower(MAX_U1, "AFSMC", "ASMC", scenario=loe50)),
    )


#: The fuzzy system of AFSMC (its defaults, as the registry builds the law) and the pitch
#: channel's design layer and nominal ``Psi`` (I_yy of the Qball-X4), for Fig. 4.11.
FUZZY = FuzzyBoundaryLayer()
PSI0_PITCH = Plant("qball_x4").build().body.inertia[1]


@cache
def _pitch_fuzzy_surface() -> Callable[[float, float], float]:
    return FUZZY.surface(PHI_PITCH, PSI0_PITCH)


def _fuzzy_surface(abs_sigma: float, abs_rate: float) -> float:
    """Fig. 4.11: the fuzzy output (4-34) of the pitch channel, the boundary layer's rate of
    change (rad/s per s), against ``|sigma|`` and ``|Psi_hat'|``."""
    return _pitch_fuzzy_surface()(abs_sigma, abs_rate)


FUZZY_SURFACE = SurfaceFigure(
    "fuzzy_surface", _fuzzy_surface,
    x=(0.0, 1.5 * FUZZY.sigma_big * PHI_PITCH), y=(0.0, 2.0 * FUZZY.rate_big * PSI0_PITCH),
    xlabel="|sigma| pitch (rad/s)", ylabel="|Psi_hat'| pitch (kg m^2/s)",
    zlabel="Phi' (rad/s per s)",
    title=f"Fuzzy boundary layer (4-34), Table 4.2, pitch channel: Phi0 = {PHI_PITCH:g} rad/s, "
          f"Psi0 = I_yy = {PSI0_PITCH:g} kg m^2")

TABLE44_STUDY = Study(
    "ch4-table44",
    "Qball-X4, Section 4.6 flight tests in simulation: pitch steps (3-41) over 70 s, inertia "
    "+10 %, 30 % (loe30) or 50 % (loe50) loss on motor 1 from 25 to 60 s (Table 4.3): the "
    "compared ASMC of [39] against the proposed ASMC (fixed Phi) and AFSMC (fuzzy Phi); e_rmse "
    "(4-48, pitch, whole test, degrees) and max_u (actuator 1's peak applied command) beside "
    "Table 4.4's; 8 N and 6 N motors at 15 and 100 rad/s.",
    scenarios=tuple(TABLE44_SCENARIOS.values()),
    designs=_TABLE44_DESIGNS,
    figures=replace(CH4_FIGURES, once=(FUZZY_SURFACE,)),
    columns=(TrackingRMSE(E_RMSE.column, "theta", degrees=True), MotorPeak(1, "max_u"),
             ThesisValue("thesis_e_rmse", _thesis(0)), ThesisValue("thesis_max_u", _thesis(1)),
             AfterFaultRMSE("theta"), AfterFaultChattering(),
             AfterFaultHighFrequencyChattering()),
    claims=tuple(claim for plant in TABLE44_PLANTS for claim in _table44_claims(plant)),
)

CH4_STUDIES = (PAYLOAD_STUDY, DISTURBANCE_STUDY, TABLE44_STUDY)

