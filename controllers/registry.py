"""The control laws by name: the one mapping from a name to its factory, so that a study can
name a design as a string ("ASMCA/wls").

The laws: Chapter 3's "NSMC", "ASMC" and their virtual-output forms "NSMCv", "ASMCv"; Chapter
4's "cASMC", "ASMC4", "AFSMC" and the observer forms "ASMC4-DOB", "AFSMC-DOB"; Chapter 5's
"ASMC5", "CSMC5"; Chapter 6's "ASMCA", "NSMCA" and "LQRCA". Each entry knows whether its law
outputs motor commands or a virtual control, so a design that pairs a law with an allocator (or
forgets one) is rejected when it is declared, before any law is built; a sliding-mode law's
entry also says how its boundary layer is read
(:class:`~controllers.sliding_mode.BoundaryLayerInfo`), from which :mod:`controllers.analysis`
lists the laws it analyses.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from functools import partial
from types import MappingProxyType
from typing import Any, Literal

from models.vehicle import Vehicle

from .base import ControllerLaw
from .ch4_smc import Ch4Gains, afsmc_law, asmc4_law, casmc_law
from .ch5_smc import Ch5Gains, asmc5_law, csmc5_law
from .lqr import lqrca_law
from .quadrotor_channels import CHANNELS as QUADROTOR_CHANNELS
from .readings import LAW_READINGS, check_reading
from .sliding_mode import BoundaryLayerInfo
from .smc import DOF, Ch3Gains, asmc_law, nsmc_law
from .smc_allocation import SUBSYSTEM_CHANNELS, Ch6Gains, asmca_law, nsmca_law

__all__ = ["LAWS", "LawSpec", "get_law", "make_law"]


@dataclass(frozen=True)
class LawSpec:
    """A named control law.

    Attributes
    ----------
    name
        The name designs use ("ASMCA").
    factory
        ``factory(vehicle, **options) -> ControllerLaw``.
    output
        ``"motor"`` (the law commands the motors) or ``"virtual"`` (it needs an allocator).
    description
        One line: what the law is and where the thesis has it.
    boundary_layer
        For a sliding-mode law, how its boundary layer is read (None for the others).
    readings
        The keys of :data:`controllers.readings.LAW_READINGS` the law takes as options.
    """

    name: str
    factory: Callable[..., ControllerLaw]
    output: Literal["motor", "virtual"]
    description: str
    boundary_layer: BoundaryLayerInfo | None = None
    readings: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = sorted(set(self.readings) - set(LAW_READINGS))
        if unknown:
            raise ValueError(f"law {self.name}: unknown reading(s) {unknown}")

    def build(self, vehicle: Vehicle, *, readings: Mapping[str, str] | None = None,
              **options: Any) -> ControllerLaw:
        """The law for ``vehicle``; ``options`` go to the factory (e.g. ``position_loop``).

        ``readings`` (key to value) go to the factory too, those the law takes
        (:attr:`readings`): the value of each law reading
        (:data:`controllers.readings.LAW_READINGS`) is checked, and the other readings (a
        study's own) do not concern the law.
        """
        given = {key: check_reading(LAW_READINGS, key, value)
                 for key, value in (readings or {}).items() if key in LAW_READINGS}
        return self.factory(vehicle, **{k: v for k, v in given.items() if k in self.readings},
                            **options)


_CH3 = BoundaryLayerInfo(DOF, Ch3Gains, "qball_x4")
_CH4_LAYER = BoundaryLayerInfo(QUADROTOR_CHANNELS, Ch4Gains, "qball_x4")
#: AFSMC's fuzzy layer (4-34) adapts Phi; its surface is flat at (0, 0) (docs/theory.md).
_CH4_FUZZY_LAYER = replace(
    _CH4_LAYER, adaptive="the fuzzy boundary layer (4-34) adapts Phi in flight; its surface is "
    "flat at hover, so the linear analysis holds Phi frozen at Phi0 and describes small "
    "motions only")
_CH5 = BoundaryLayerInfo(QUADROTOR_CHANNELS, Ch5Gains, "qball_x4")
_CH6 = BoundaryLayerInfo(SUBSYSTEM_CHANNELS, Ch6Gains, "octorotor", layer="boundary_layer",
                         switching_gain="kc")
#: The readings each family of laws takes.
_SMC = ("boundary_layer",)
_CH4 = (*_SMC, "gain_pairing")
_PROPOSED = (*_CH4, "psi_adaptation")

#: The control laws by name (:class:`LawSpec`), in the order of the thesis' chapters.
LAWS: Mapping[str, LawSpec] = MappingProxyType({
    spec.name: spec
    for spec in (
        LawSpec("NSMC", nsmc_law, "motor",
                "integral sliding-mode control with a bounded-uncertainty gain, (3-27); "
                "option position_loop for x, y tracking (Section 3.4.3)", _CH3, _SMC),
        LawSpec("ASMC", asmc_law, "motor",
                "adaptive integral sliding-mode control, (3-29) to (3-31); options "
                "adaptation_gain, adapt_unactuated, position_loop", _CH3, _SMC),
        LawSpec("NSMCv", partial(nsmc_law, output="virtual"), "virtual",
                "NSMC emitting the virtual control nu = E u of its command, for an allocator "
                "(e.g. yawlast-wls: yaw given up when the demand is unattainable)", _CH3, _SMC),
        LawSpec("ASMCv", partial(asmc_law, output="virtual"), "virtual",
                "ASMC emitting the virtual control nu = E u of its command, for an allocator",
                _CH3, _SMC),
        LawSpec("ASMCA", asmca_law, "virtual",
                "adaptive sliding-mode virtual control for allocation, (6-33) to (6-35)", _CH6,
                _SMC),
        LawSpec("NSMCA", nsmca_law, "virtual",
                "sliding-mode virtual control for allocation without adaptation, (6-31)", _CH6,
                _SMC),
        LawSpec("LQRCA", lqrca_law, "virtual",
                "LQR with integral action for allocation (Section 6.4); options Q, R, "
                "bandwidth"),
        LawSpec("cASMC", casmc_law, "motor",
                "the compared adaptive SMC of [39] (Section 4.6): (4-27) with an adaptive "
                "switching gain only; options gains, casmc_adaptation, observer, "
                "observer_gains, position_loop", _CH4_LAYER, (*_CH4, "casmc_adaptation")),
        LawSpec("ASMC4", asmc4_law, "motor",
                "proposed adaptive integral SMC of Chapter 4, (4-30) to (4-33), fixed boundary "
                "layer; options gains, observer, observer_gains, position_loop", _CH4_LAYER,
                _PROPOSED),
        LawSpec("AFSMC", afsmc_law, "motor",
                "proposed adaptive fuzzy SMC: ASMC4 with the fuzzy boundary layer (4-34), "
                "Table 4.2; options gains, fuzzy, observer, observer_gains, position_loop",
                _CH4_FUZZY_LAYER, (*_PROPOSED, "fuzzy_rate")),
        LawSpec("ASMC4-DOB", partial(asmc4_law, observer=True), "motor",
                "ASMC4 with the nonlinear disturbance observer, (4-39) to (4-44)", _CH4_LAYER,
                _PROPOSED),
        LawSpec("AFSMC-DOB", partial(afsmc_law, observer=True), "motor",
                "AFSMC with the nonlinear disturbance observer, (4-39) to (4-44)",
                _CH4_FUZZY_LAYER,
                (*_PROPOSED, "fuzzy_rate")),
        LawSpec("ASMC5", asmc5_law, "motor",
                "adaptive integral SMC of Chapter 5, (5-5), (5-11) to (5-13); told the health "
                "(controllers.ch5_smc.Ch5Controller) it is the active FTC (5-20)", _CH5,
                (*_SMC, "psi_adaptation")),
        LawSpec("CSMC5", csmc5_law, "motor",
                "conventional model-based SMC of Chapter 5, (5-10): nominal parameters, no "
                "adaptation", _CH5, _SMC),
    )
})


def get_law(name: str) -> LawSpec:
    """The law called ``name``.

    Raises
    ------
    ValueError
        If ``name`` is not in :data:`LAWS`, listing the known names.
    """
    try:
        return LAWS[name]
    except KeyError:
        raise ValueError(f"unknown control law {name!r}; known: {', '.join(LAWS)}") from None


def make_law(name: str, vehicle: Vehicle, **options: Any) -> ControllerLaw:
    """Build the law called ``name`` for ``vehicle``.

    Parameters
    ----------
    name
        A key of :data:`LAWS`.
    vehicle
        The plant the law is designed for.
    **options
        Keyword options of the law's factory (``position_loop=PositionLoop()`` for the Ch3
        circle, ``gains=...``).

    Returns
    -------
    ControllerLaw
        The law; its ``output`` is the entry's.
    """
    return get_law(name).build(vehicle, **options)
