"""Readings of the thesis: where its laws admit two defensible interpretations, a named option.

The seed prints some equations ambiguously (a saturation whose output range is not stated), some
without a value (an adaptation gain), and describes a compared law without giving it. Each such
choice is a :class:`Reading` with named values, a default chosen by agreement with the thesis'
numbers and narrative (study ``readings``, ``docs/theory.md``, "Readings"), and the laws it
applies to. A law factory takes its readings as keyword options; :func:`check_readings` validates
a mapping of them once, with a one-line error naming the valid keys or values, and the studies
record the readings every run was flown with.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

__all__ = [
    "BOUNDARY_LAYER",
    "CASMC_ADAPTATION",
    "FUZZY_RATE",
    "GAIN_PAIRING",
    "LAW_READINGS",
    "PSI_ADAPTATION",
    "Reading",
    "check_reading",
    "check_readings",
]


@dataclass(frozen=True)
class Reading:
    """A named choice between interpretations of the thesis.

    Attributes
    ----------
    key
        Its name (``rotorftc study run NAME --reading KEY=VALUE``).
    values
        Each value and what it means, in one line.
    default
        The value flown unless another is asked for.
    thesis
        Where the thesis leaves the choice open, in its words.
    why_default
        Why :attr:`default` is the default: the evidence of the readings study
        (``rotorftc study run readings``) or the thesis' words (``docs/theory.md``,
        "Readings").
    """

    key: str
    values: Mapping[str, str]
    default: str
    thesis: str
    why_default: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "values", MappingProxyType(dict(self.values)))
        if self.default not in self.values:
            raise ValueError(f"reading {self.key}: default {self.default!r} is not one of its "
                             f"values")

    def check(self, value: object) -> str:
        """``value`` if it is one of :attr:`values`.

        Raises
        ------
        ValueError
            Naming the valid values, otherwise.
        """
        if not isinstance(value, str) or value not in self.values:
            raise ValueError(f"reading {self.key}: unknown value {value!r}; valid: "
                             f"{', '.join(self.values)}")
        return value


#: (3-27), (3-28), (4-27), (4-28), (5-8), (5-9), (6-30): the boundary layer's saturation.
BOUNDARY_LAYER = Reading(
    "boundary_layer",
    {"ratio": "kc3 sat(sigma / Phi): the printed ratio, in-layer gain kc3 / Phi",
     "clip": "kc3 clip(sigma, -Phi, Phi): a saturation block with limits +-Phi, in-layer gain "
             "kc3, switching level kc3 Phi"},
    "clip",
    "(3-28) defines sat(sigma/Phi) = sigma/Phi inside the layer, but the laws were flown in "
    "Simulink, where a saturation block takes limits +-Phi; the thesis flew Kc3 = 12, Phi = 0.1 "
    "on Table 3.1's 15 rad/s motors, stable only with the clip reading",
    "57 of the thesis' 82 claims hold against 52 under ratio, and Table 4.4 loses 7 rows "
    "against 12 (study readings)")

#: Remark 4.1: what the compared ASMC of [39] (cASMC) adapts its switching gain on.
CASMC_ADAPTATION = Reading(
    "casmc_adaptation",
    {"sigma": "K_hat' = gamma_K |sigma|: the sliding variable itself, never quite stopping "
              "(Remark 4.1)",
     "sigma_delta": "K_hat' = gamma_K |sigma_Delta|: only outside the boundary layer, as the "
                    "proposed laws"},
    "sigma",
    "Remark 4.1: in [16, 39, 47] 'the adaptation is not easy to be stopped due to the use of "
    "sliding variable for constructing the adaptive scheme'; the thesis does not print [39]'s law",
    "Remark 4.1's words, and 57 claims hold against 55 under sigma_delta (study readings)")

#: (4-32), (5-12): the gain of the Psi_hat adaptation.
PSI_ADAPTATION = Reading(
    "psi_adaptation",
    {"tuned": "the gains' psi_gain (0.005, 0.005, 0.01 on the attitude, 0.1 on the height): an "
              "adaptation slower than the motors",
     "printed": "unit gain, as (4-32), (5-12) print it (no gain)"},
    "tuned",
    "(4-32) and (5-12) print no adaptation gain; with a unit one the Psi_hat loop closes at about "
    "70 rad/s, above Table 3.1's 15 rad/s motors",
    "57 claims hold against 43 under printed (study readings)")

#: (4-34), Table 4.2: which rate of Psi_hat the fuzzy boundary layer reads.
FUZZY_RATE = Reading(
    "fuzzy_rate",
    {"unprojected": "the rate (4-32) gives, before the projection onto the bounds",
     "projected": "the change of Psi_hat actually made, after the projection"},
    "unprojected",
    "(4-34) feeds the fuzzy system 'the rate of adaptation parameter'; with the projection the "
    "toolkit adds, the rate asked for and the change made differ at a bound",
    "the thesis' words; the verdicts are the same under both (study readings)")

#: (4-18), (4-19), (4-21), (4-30): which of kc1, kc2 multiplies the error and which its rate.
GAIN_PAIRING = Reading(
    "gain_pairing",
    {"ch3": "kc1 on e', kc2 on e: Chapter 3's pairing (3-13), (3-16); with Section 4.6's values "
            "sigma' = e'' + 20 e' + 100 e, critically damped at 10 rad/s",
     "printed": "kc2 on e', kc1 on e, as (4-19) prints it (and (5-5) reads): with Section 4.6's "
                "values sigma' = e'' + 100 e' + 20 e, poles at -0.2 and -99.8"},
    "printed",
    "(4-19) prints sigma = e' + kc2 e + kc1 int e, but gives kc1 = diag(20, 20, 10) and kc2 = "
    "diag(100, 100, 25), Chapter 3's rate and error gains",
    "as printed, and as (5-5) reads; 57 claims hold against 52 under ch3 (study readings)")

#: The readings of the control laws, by key.
LAW_READINGS: Mapping[str, Reading] = MappingProxyType({
    reading.key: reading
    for reading in (BOUNDARY_LAYER, CASMC_ADAPTATION, PSI_ADAPTATION, FUZZY_RATE, GAIN_PAIRING)
})


def check_reading(readings: Mapping[str, Reading], key: object, value: object) -> str:
    """``value`` of the reading ``key`` among ``readings``.

    Raises
    ------
    ValueError
        For an unknown key (naming the valid ones) or value (naming the reading's values).
    """
    reading = readings.get(key) if isinstance(key, str) else None
    if reading is None:
        raise ValueError(f"unknown reading {key!r}; valid: {', '.join(readings)}")
    return reading.check(value)


def check_readings(given: Mapping[str, object] | None, readings: Mapping[str, Reading],
                   keys: Iterable[str] | None = None) -> dict[str, str]:
    """The readings ``keys`` (all of ``readings`` by default): each one ``given`` if there,
    checked, else its default.

    Raises
    ------
    ValueError
        For a key of ``given`` that is not among ``keys``, or an unknown value.
    """
    keys = tuple(readings) if keys is None else tuple(keys)
    given = dict(given or {})
    for key in given:
        if key not in keys:
            raise ValueError(f"unknown reading {key!r}; valid: {', '.join(keys) or 'none'}")
    return {key: check_reading(readings, key, given[key]) if key in given
            else readings[key].default for key in keys}
