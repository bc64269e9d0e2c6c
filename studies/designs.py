"""Designs as labels: a control law of :data:`controllers.registry.LAWS` and, for a law with a
virtual output, an allocator, written ``"ASMCA/wls"``, ``"ASMCA/qp-osqp"`` or ``"NSMC"``. The
allocator part is a label of :mod:`allocation.registry` (``<method>[-<variant>]``:
``qp-osqp`` is the QP allocator with the OSQP solver, ``compiled-wls`` the generated C of the
wls method), which parses and builds it; :meth:`Design.build_allocator` is the one place that
does so here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from allocation import AllocationProblem
from allocation.registry import make_allocator, parse_label
from controllers.base import ControllerLaw
from controllers.registry import get_law
from models.vehicle import Vehicle

if TYPE_CHECKING:
    from allocation import Allocator

__all__ = ["Design", "designs", "parse_design"]


@dataclass(frozen=True)
class Design:
    """A control law and, for a law with a virtual output, the allocator that feeds it.

    Parameters
    ----------
    law
        A name of :data:`controllers.registry.LAWS`.
    allocator
        Allocator label (``"wpi"``, ``"qp-osqp"``, ``"compiled-rpi"``) or ``None`` for a law
        that commands the motors.
    law_options
        Keyword options of the law's factory (``position_loop`` of the Ch3 circle).
    name
        The thesis' name of the design, shown in the ``controller`` column, the figure legends
        and usable in claims (``"compared-ASMC"`` for the law ``cASMC``); None: the law's name
        in the column and the label in the figures.
    """

    law: str
    allocator: str | None = None
    law_options: Mapping[str, Any] = field(default_factory=dict)
    name: str | None = None

    def __post_init__(self) -> None:
        output = get_law(self.law).output
        if output == "virtual" and self.allocator is None:
            raise ValueError(f"design {self.law}: the law outputs a virtual control; give an "
                             f"allocator, e.g. '{self.law}/wpi'")
        if output == "motor" and self.allocator is not None:
            raise ValueError(f"design {self.label}: {self.law} commands the motors and takes "
                             "no allocator")
        if self.allocator is not None:
            parse_label(self.allocator)  # an unknown method fails here, before any run

    @property
    def label(self) -> str:
        """``"ASMCA/wls"``, or the law's name for a motor-output law."""
        return self.law if self.allocator is None else f"{self.law}/{self.allocator}"

    @property
    def shown(self) -> str:
        """How figures name the design: its ``name``, else its label."""
        return self.name if self.name is not None else self.label

    @property
    def controller(self) -> str:
        """The ``controller`` column of the metrics table: its ``name``, else the law's."""
        return self.name if self.name is not None else self.law

    @property
    def allocator_label(self) -> str:
        """The ``allocator`` column of the metrics table: the label, or ``"none"``."""
        return self.allocator if self.allocator is not None else "none"

    def build_law(self, vehicle: Vehicle, *,
                  readings: Mapping[str, str] | None = None) -> ControllerLaw:
        """The control law for ``vehicle`` under ``readings`` (those the law takes,
        :meth:`controllers.registry.LawSpec.build`)."""
        return get_law(self.law).build(vehicle, readings=readings, **self.law_options)

    @property
    def reading_keys(self) -> tuple[str, ...]:
        """The readings of the design's law (:attr:`controllers.registry.LawSpec.readings`)."""
        return get_law(self.law).readings

    def build_allocator(self, vehicle: Vehicle) -> Allocator | None:
        """The allocator over ``vehicle``'s effectiveness and command limits (None without)."""
        if self.allocator is None:
            return None
        a = vehicle.actuators
        return make_allocator(self.allocator,
                              AllocationProblem(vehicle.effectiveness, a.u_min, a.u_max))


def parse_design(label: str, *, name: str | None = None, **law_options: Any) -> Design:
    """The design a label names: ``"ASMCA/wls"`` or ``"NSMC"``.

    Parameters
    ----------
    label
        ``law`` or ``law/allocator``.
    name
        The thesis' name of the design (:attr:`Design.name`), if it differs from the law's.
    **law_options
        Options of the law's factory.
    """
    law, slash, allocator = label.partition("/")
    if slash and not allocator:
        raise ValueError(f"design {label!r}: empty allocator after '/'")
    return Design(law, allocator if slash else None, dict(law_options), name)


def designs(*labels: str, **law_options: Any) -> tuple[Design, ...]:
    """Designs from labels, all with the same law options.

    Examples
    --------
    >>> [d.label for d in designs("ASMCA/wpi", "LQRCA/wpi")]
    ['ASMCA/wpi', 'LQRCA/wpi']
    """
    return tuple(parse_design(label, **law_options) for label in labels)
