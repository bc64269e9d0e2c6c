"""The readings of the thesis a study can be flown and judged under.

The control laws' readings (:data:`controllers.readings.LAW_READINGS`: the boundary layer, the
compared ASMC's adaptation, the Psi gain, the fuzzy layer's input, the gain pairing) and the
studies' own: how a claim about chattering measures it (:data:`CHATTERING`), and whether the
Chapter 5 simulations add noise to the actuators (:data:`ACTUATOR_NOISE`). Every study takes
the readings of its laws and claims (:meth:`studies.study.Study.reading_keys`); ``rotorftc study
run NAME --reading KEY=VALUE`` changes one, and every ``run.json`` and ``metrics.md`` records
the readings flown. The study ``readings`` (:mod:`studies.readings_study`) flies the thesis'
claims under each.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from types import MappingProxyType

from controllers.readings import LAW_READINGS, Reading, check_reading, check_readings

__all__ = ["ACTUATOR_NOISE", "ACTUATOR_NOISE_STD", "CHATTERING", "READINGS", "STUDY_READINGS",
           "parse_readings", "resolve"]

#: How "chattering" is measured when a claim compares it.
CHATTERING = Reading(
    "chattering",
    {"motion": "mean |du/dt| of the motor commands (any motion of the commands counts)",
     "high_frequency": "RMS of the motor commands above 2 Hz (the high-frequency switching the "
                       "thesis' figures show)"},
    "high_frequency",
    "Figs. 3.9, 4.15: 'the control chattering appears'; the thesis gives no measure, and an "
    "adapting law that moves its commands smoothly moves them more",
    "the thesis' meaning (high-frequency switching); the verdicts are the same under both "
    "(study readings)")

#: Std of the actuator noise of the ``"thesis"`` reading, per 1 kHz control period, in units
#: of the normalised motor command: through the 15 rad/s motor lag a thrust ripple of 1 % of a
#: motor's hover thrust (``docs/theory.md``, "Chapter 5: controller, Kalman baseline, data and
#: studies").
ACTUATOR_NOISE_STD = 0.05

#: Section 5.4.1: noise on the actuators of the Chapter 5 simulations.
ACTUATOR_NOISE = Reading(
    "actuator_noise",
    {"thesis": f"white noise of std {ACTUATOR_NOISE_STD:g} (normalised command, per 1 kHz "
               "period) on the command each motor is applied, seeded per scenario; the "
               "control system and the estimators see only the command sent",
     "none": "the motors are applied exactly the command sent"},
    "thesis",
    "Section 5.4.1: 'beyond these faults, noises are added to actuators to make the diagnosis "
    "process more challenging and closer to practical cases'; their level is not given",
    "the thesis adds it; 57 claims hold against 54 under none (study readings)")

#: The studies' own readings, by key.
STUDY_READINGS: Mapping[str, Reading] = MappingProxyType({
    reading.key: reading for reading in (CHATTERING, ACTUATOR_NOISE)})

#: Every reading, by key: the laws', then the studies'.
READINGS: Mapping[str, Reading] = MappingProxyType({**LAW_READINGS, **STUDY_READINGS})


def resolve(given: Mapping[str, object] | None, keys: Sequence[str]) -> dict[str, str]:
    """The readings ``keys`` (of :data:`READINGS`): each one ``given`` if there, else its
    default, in the order of :data:`READINGS`.

    Raises
    ------
    ValueError
        For a key of ``given`` that is not among ``keys`` (naming them) or an unknown value.
    """
    ordered = [key for key in READINGS if key in set(keys)]
    return check_readings(given, READINGS, ordered)


def parse_readings(texts: Sequence[str]) -> dict[str, str]:
    """``KEY=VALUE`` texts (``--reading``) as a mapping; values are checked against
    :data:`READINGS`.

    Raises
    ------
    ValueError
        For a text without ``=``, a key given twice, an unknown key or value.
    """
    out: dict[str, str] = {}
    for text in texts:
        key, sep, value = str(text).partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not key or not value:
            raise ValueError(f"--reading must be KEY=VALUE, got {text!r}")
        if key in out:
            raise ValueError(f"--reading {key} given twice")
        out[key] = check_reading(READINGS, key, value)
    return out
