"""The thesis' claims as data, checked on a typed metrics table.

A study's runs fill a :class:`MetricsTable` (one :class:`Row` per scenario and design). A
:class:`Claim` is a sentence of the thesis and the checks that must all hold for it:
:class:`Lower` ("A has a lower X than B and C in scenario S", with an optional margin),
:class:`Below` and :class:`Above` (X on the side of a threshold in every selected row),
:class:`IncreaseOver` (X grows by less than a threshold over a baseline scenario) and
:class:`Completed` (the runs finished without losing the vehicle). Quantities are shown, and
compared with thresholds, in the units of their :class:`Quantity` (degrees for angles), so a
claim reads like the thesis.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, ClassVar, Protocol

import numpy as np

from controllers.readings import Reading

from .readings import CHATTERING

__all__ = [
    "CHATTERING_AFTER_FAULT",
    "COMPARISON_MARGIN",
    "PITCH_RMSE",
    "PITCH_RMSE_AFTER_FAULT",
    "VIRTUAL_ERROR",
    "Above",
    "Below",
    "Check",
    "Claim",
    "Completed",
    "IncreaseOver",
    "Lower",
    "MetricsTable",
    "Quantity",
    "ReadingQuantity",
    "Row",
    "Verdict",
    "for_each",
]


# --------------------------------------------------------------------------------------------
# the table
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    """The metrics of one run: which scenario and design, and the metric columns."""

    scenario: str
    design: str
    controller: str
    allocator: str
    values: Mapping[str, Any]

    def __getitem__(self, column: str) -> Any:
        return self.values[column]

    def as_dict(self) -> dict[str, Any]:
        """The CSV row: ``scenario``, ``controller``, ``allocator``, then the metrics."""
        return {"scenario": self.scenario, "controller": self.controller,
                "allocator": self.allocator, **self.values}


@dataclass(frozen=True)
class MetricsTable:
    """The rows of a study, in run order (scenario by scenario, designs in declared order)."""

    rows: tuple[Row, ...] = ()

    def __iter__(self) -> Iterator[Row]:
        return iter(self.rows)

    def __len__(self) -> int:
        return len(self.rows)

    def scenarios(self) -> tuple[str, ...]:
        """Scenario names in first-seen order."""
        return tuple(dict.fromkeys(row.scenario for row in self.rows))

    def select(self, scenario: str | None = None,
               designs: Sequence[str] | None = None) -> tuple[Row, ...]:
        """The rows of ``scenario`` (all if None) whose design is one of ``designs`` (all if
        None), in table order; a design is named by its label or its controller."""
        return tuple(row for row in self.rows
                     if (scenario is None or row.scenario == scenario)
                     and (designs is None or row.design in designs or row.controller in designs))

    def row(self, scenario: str, design: str) -> Row:
        """The row of ``design`` (label ``"ASMCA/wpi"``, or controller ``"ASMCA"`` if only one
        design of the scenario has it) in ``scenario``.

        Raises
        ------
        KeyError
            If there is no such row, or the controller name is ambiguous.
        """
        rows = [r for r in self.rows if r.scenario == scenario]
        exact = [r for r in rows if r.design == design]
        if exact:
            return exact[0]
        by_controller = [r for r in rows if r.controller == design]
        if len(by_controller) == 1:
            return by_controller[0]
        problem = "ambiguous" if by_controller else "no"
        raise KeyError(f"{problem} row for design {design!r} in scenario {scenario!r}")

    def value(self, scenario: str, design: str, column: str) -> Any:
        """One cell: ``column`` of :meth:`row`."""
        return self.row(scenario, design)[column]

    def as_dicts(self) -> list[dict[str, Any]]:
        """The rows as dictionaries, for :func:`studies.output.write_table`."""
        return [row.as_dict() for row in self.rows]


# --------------------------------------------------------------------------------------------
# quantities and verdicts
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Quantity:
    """A metrics column as a claim shows it.

    Parameters
    ----------
    column
        Column of the metrics table (SI units: rad for angles).
    label
        How the claim's detail names it ("pitch RMSE after the fault").
    unit
        Unit of the shown values and of thresholds; ``"deg"`` converts from rad.
    fmt
        Format of the shown values.
    """

    column: str
    label: str
    unit: str = ""
    fmt: str = ".4g"

    def shown(self, value: float) -> float:
        """``value`` in the quantity's unit."""
        return float(np.degrees(value)) if self.unit == "deg" else float(value)

    def format(self, value: float) -> str:
        """The shown value, formatted."""
        return format(self.shown(value), self.fmt)

    @property
    def suffix(self) -> str:
        """`` deg``, or nothing for a unit-less quantity."""
        return f" {self.unit}" if self.unit else ""


@dataclass(frozen=True)
class ReadingQuantity:
    """A quantity that depends on a reading of the thesis: one :class:`Quantity` per value.

    Unresolved, it behaves as the quantity of the reading's default; :meth:`Claim.resolved`
    puts the quantity of the readings flown in its place.

    Parameters
    ----------
    reading
        The reading (:mod:`studies.readings`).
    choices
        The quantity of each of its values.
    """

    reading: Reading
    choices: Mapping[str, Quantity]

    def __post_init__(self) -> None:
        if set(self.choices) != set(self.reading.values):
            raise ValueError(f"quantity of reading {self.reading.key}: choices for "
                             f"{sorted(self.choices)}, values {sorted(self.reading.values)}")

    def resolve(self, readings: Mapping[str, str]) -> Quantity:
        """The quantity of ``readings`` (its reading's default if it is not there)."""
        return self.choices[readings.get(self.reading.key, self.reading.default)]

    @property
    def default(self) -> Quantity:
        """The quantity of the reading's default."""
        return self.choices[self.reading.default]

    def __getattr__(self, name: str) -> Any:
        # column, label, unit, shown, format, ...: those of the default. Not for the fields,
        # the default itself or special names, which an object being unpickled has not yet
        # (else the lookup would recurse).
        if name in ("reading", "choices", "default") or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.default, name)


@dataclass(frozen=True)
class Verdict:
    """Whether a check holds, the numbers that decided it, and the scenario they are from
    (None: several), which :meth:`Claim.evaluate` names once in front of the details.

    ``tie``: the check does not hold only because a comparison is within its margin (every
    failing comparison a tie, nothing else failing).
    """

    holds: bool
    detail: str
    scenario: str | None = None
    tie: bool = False

    def located(self) -> str:
        """The detail with its scenario in front (``"info: ..."``)."""
        return f"{self.scenario}: {self.detail}" if self.scenario is not None else self.detail

    @property
    def word(self) -> str:
        """``HOLDS``, ``tie`` or ``DOES NOT HOLD``."""
        return "HOLDS" if self.holds else "tie" if self.tie else "DOES NOT HOLD"

    def line(self, text: str) -> str:
        """The claim ``text`` with this verdict, as a Markdown list item."""
        word = "DOES NOT HOLD (a tie)" if self.tie and not self.holds else self.word
        return f"- {word}: {text} — {self.located()}"

    def record(self, text: str) -> dict[str, Any]:
        """The claim ``text`` with this verdict, as ``run.json`` stores it."""
        return {"text": text, "holds": self.holds, "tie": self.tie, "detail": self.located()}


class Check(Protocol):
    """One condition of a claim, evaluated on the metrics table."""

    def evaluate(self, table: MetricsTable) -> Verdict:
        """Whether the condition holds on ``table``, and why."""
        ...

    def at(self, scenario: str) -> Check:
        """The same check on ``scenario`` (for checks that look at one scenario)."""
        ...

    def names(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The scenarios and designs the check refers to (for validation at declaration)."""
        ...


def _worst(items: Sequence[tuple[float, Any]]) -> tuple[float, Any]:
    """The largest item by its first element, or the first NaN one: a NaN never hides behind
    a finite maximum."""
    for item in items:
        if math.isnan(item[0]):
            return item
    return max(items, key=lambda item: item[0])


def _tuple(names: str | Sequence[str] | None) -> tuple[str, ...] | None:
    if names is None:
        return None
    return (names,) if isinstance(names, str) else tuple(names)


# --------------------------------------------------------------------------------------------
# checks
# --------------------------------------------------------------------------------------------


#: Relative lead a comparative claim needs by default: a tie is not a win.
COMPARISON_MARGIN = 0.02


@dataclass(frozen=True)
class Lower:
    """``best`` has a lower ``quantity`` than each design of ``than`` in ``scenario``.

    Holds when ``best`` completed its flight and ``best < (1 - margin) * other`` for every
    other design: ``margin`` is the relative lead required, :data:`COMPARISON_MARGIN` (2 %) by
    default, so that a tie (two designs that fly the same, or nearly) is not a win. A NaN never
    holds, and neither does a ``best`` that was lost (its value covers the flight until the
    loss only; a lost vehicle wins nothing).
    """

    quantity: Quantity
    best: str
    than: str | Sequence[str]
    scenario: str | None = None
    margin: float = COMPARISON_MARGIN

    def __post_init__(self) -> None:
        object.__setattr__(self, "than", _tuple(self.than))
        if not 0.0 <= self.margin < 1.0:
            raise ValueError(f"margin {self.margin} outside [0, 1)")

    def evaluate(self, table: MetricsTable) -> Verdict:
        """Compare ``best`` with every design of ``than``."""
        scenario = _require_scenario(self)
        column = self.quantity.column
        best = table.value(scenario, self.best, column)
        others = [(name, table.value(scenario, name, column)) for name in self.than]
        holds = all(best < (1.0 - self.margin) * other for _, other in others)
        shown = ", ".join(f"{name} {self.quantity.format(value)}"
                          for name, value in [(self.best, best), *others])
        margin = f" (required lead {100 * self.margin:g} %)" if self.margin else ""
        tied = [name for name, other in others
                if abs(best - other) <= self.margin * max(abs(best), abs(other))]
        if tied:
            margin += f"; a tie with {', '.join(tied)}"
        beaten_or_tied = all(best < (1.0 - self.margin) * other or name in tied
                             for name, other in others)
        lost = [row for row in table.select(scenario, (self.best,))
                if not bool(row.values.get("completed", True))]
        if lost:
            margin += f"; {self.best} {_lost(lost[0])}"
            holds = beaten_or_tied = False
        return Verdict(holds, f"{self.quantity.label} {shown}{self.quantity.suffix}{margin}",
                       scenario, tie=not holds and beaten_or_tied)

    def at(self, scenario: str) -> Lower:
        """This comparison in ``scenario``."""
        return replace(self, scenario=scenario)

    def names(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The scenario and the compared designs."""
        return _opt(self.scenario), (self.best, *self.than)


@dataclass(frozen=True)
class _Bound:
    """Every selected row has ``quantity`` (in its unit) strictly on one side of ``threshold``."""

    quantity: Quantity
    threshold: float
    scenario: str | None = None
    designs: str | Sequence[str] | None = None

    #: "below" or "above"; set by the subclasses.
    side: ClassVar[str] = "below"

    def __post_init__(self) -> None:
        object.__setattr__(self, "designs", _tuple(self.designs))

    def _ok(self, shown: float) -> bool:
        return shown < self.threshold if self.side == "below" else shown > self.threshold

    def evaluate(self, table: MetricsTable) -> Verdict:
        """Check every selected row; the detail gives the one nearest to failing."""
        rows = table.select(self.scenario, self.designs)
        if not rows:
            return Verdict(False, f"no rows for {self.quantity.label}", self.scenario)
        shown = [(self.quantity.shown(row[self.quantity.column]), row) for row in rows]
        holds = all(self._ok(value) for value, _ in shown)
        sign = 1.0 if self.side == "below" else -1.0
        worst_value, worst_row = _worst([(sign * value, row) for value, row in shown])
        which = "largest" if self.side == "below" else "smallest"
        where = "" if len(rows) == 1 else f" ({worst_row.design})" if self.scenario \
            else f" ({worst_row.design}, {worst_row.scenario})"
        value = format(sign * worst_value, self.quantity.fmt)
        return Verdict(holds, f"{which} {self.quantity.label} {value}{self.quantity.suffix}"
                              f"{where}; threshold {self.threshold:g}{self.quantity.suffix}",
                       self.scenario)

    def at(self, scenario: str) -> _Bound:
        """This bound on the rows of ``scenario``."""
        return replace(self, scenario=scenario)

    def names(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The scenario and designs selected (empty: all)."""
        return _opt(self.scenario), self.designs or ()


@dataclass(frozen=True)
class Below(_Bound):
    """``quantity < threshold`` (in the quantity's unit) in every selected row (all rows of
    ``scenario``, all scenarios if None, restricted to ``designs`` if given)."""

    side: ClassVar[str] = "below"


@dataclass(frozen=True)
class Above(_Bound):
    """``quantity > threshold`` (in the quantity's unit) in every selected row."""

    side: ClassVar[str] = "above"


@dataclass(frozen=True)
class IncreaseOver:
    """In every other scenario each design's ``quantity`` exceeds its value in ``baseline`` by
    less than ``threshold`` (both in the quantity's unit)."""

    quantity: Quantity
    baseline: str
    threshold: float

    def evaluate(self, table: MetricsTable) -> Verdict:
        """The increase of every (scenario, design) over the same design in the baseline."""
        column = self.quantity.column
        increases = [
            (self.quantity.shown(row[column])
             - self.quantity.shown(table.value(self.baseline, row.design, column)), row)
            for row in table if row.scenario != self.baseline
        ]
        if not increases:
            return Verdict(False, f"no scenario besides the baseline {self.baseline}")
        holds = all(delta < self.threshold for delta, _ in increases)
        delta, row = _worst(increases)
        return Verdict(holds, f"largest {self.quantity.label} increase over {self.baseline} "
                              f"{format(delta, self.quantity.fmt)}{self.quantity.suffix} "
                              f"({row.design}, {row.scenario}); threshold {self.threshold:g}"
                              f"{self.quantity.suffix}")

    def at(self, scenario: str) -> IncreaseOver:
        """Unchanged: the check spans the scenarios by construction."""
        return self

    def names(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The baseline scenario."""
        return (self.baseline,), ()


@dataclass(frozen=True)
class Completed:
    """The selected runs finished: no loss of control (all designs if ``designs`` is None)."""

    scenario: str | None = None
    designs: str | Sequence[str] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "designs", _tuple(self.designs))

    def evaluate(self, table: MetricsTable) -> Verdict:
        """Every selected row's ``completed``; the detail says when the others were lost."""
        rows = table.select(self.scenario, self.designs)
        if not rows:
            return Verdict(False, "no runs", self.scenario)
        holds = all(bool(row["completed"]) for row in rows)
        states = ", ".join(f"{row.design} " + ("completed" if row["completed"] else _lost(row))
                           for row in rows)
        return Verdict(holds, states, self.scenario)

    def at(self, scenario: str) -> Completed:
        """The runs of ``scenario``."""
        return replace(self, scenario=scenario)

    def names(self) -> tuple[tuple[str, ...], tuple[str, ...]]:
        """The scenario and designs selected."""
        return _opt(self.scenario), self.designs or ()


def _lost(row: Row) -> str:
    lost_at = row.values.get("lost_control_at_s")
    reason = row.values.get("lost_control_reason")
    why = f" ({reason})" if reason else ""
    return f"lost control at {lost_at:.2f} s{why}" if lost_at is not None \
        else "did not complete"


def _opt(name: str | None) -> tuple[str, ...]:
    return () if name is None else (name,)


def _require_scenario(check: Lower) -> str:
    if check.scenario is None:
        raise ValueError(f"{type(check).__name__} needs a scenario (give one, or use for_each)")
    return check.scenario


# --------------------------------------------------------------------------------------------
# claims
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, init=False)
class Claim:
    """A claim of the thesis: it holds when all its checks hold.

    Parameters
    ----------
    text
        The claim as the thesis makes it.
    checks
        The conditions, combined with AND; every one is evaluated, so the detail shows all
        the numbers.
    """

    text: str
    checks: tuple[Check, ...]

    def __init__(self, text: str, *checks: Check) -> None:
        if not checks:
            raise ValueError(f"claim {text!r} has no checks")
        object.__setattr__(self, "text", text)
        object.__setattr__(self, "checks", tuple(checks))

    def evaluate(self, table: MetricsTable) -> Verdict:
        """All checks on ``table``: holds if every one holds; details joined by ``"; "``, with
        the scenario named once when all checks look at the same one."""
        verdicts = [check.evaluate(table) for check in self.checks]
        holds = all(v.holds for v in verdicts)
        tie = not holds and all(v.holds or v.tie for v in verdicts)
        scenarios = {v.scenario for v in verdicts}
        if len(scenarios) == 1:
            return Verdict(holds, "; ".join(v.detail for v in verdicts), scenarios.pop(), tie)
        return Verdict(holds, "; ".join(v.located() for v in verdicts), tie=tie)

    def resolved(self, readings: Mapping[str, str]) -> Claim:
        """This claim with the quantities of ``readings`` (:class:`ReadingQuantity`)."""
        checks = []
        for check in self.checks:
            quantity = getattr(check, "quantity", None)
            if isinstance(quantity, ReadingQuantity):
                check = replace(check, quantity=quantity.resolve(readings))
            checks.append(check)
        return Claim(self.text, *checks)

    def reading_keys(self) -> tuple[str, ...]:
        """The readings the claim's quantities depend on."""
        return tuple(dict.fromkeys(
            check.quantity.reading.key for check in self.checks
            if isinstance(getattr(check, "quantity", None), ReadingQuantity)))

    def names(self) -> tuple[set[str], set[str]]:
        """Every scenario and design the checks refer to."""
        scenarios: set[str] = set()
        designs: set[str] = set()
        for check in self.checks:
            s, d = check.names()
            scenarios.update(s)
            designs.update(d)
        return scenarios, designs


def for_each(scenarios: Iterable[str], text: str, *checks: Check) -> tuple[Claim, ...]:
    """One claim per scenario: ``text`` with ``{scenario}`` filled in, checks moved there.

    Examples
    --------
    >>> rmse = Quantity("rmse_theta", "pitch RMSE", unit="deg")
    >>> [c.text for c in for_each(("lag15", "lag100"), "{scenario}: NSMC tracks better",
    ...                          Lower(rmse, "NSMC", "ASMC"))]
    ['lag15: NSMC tracks better', 'lag100: NSMC tracks better']
    """
    return tuple(Claim(text.format(scenario=scenario), *(check.at(scenario) for check in checks))
                 for scenario in scenarios)


# --------------------------------------------------------------------------------------------
# the quantities the thesis' claims are about
# --------------------------------------------------------------------------------------------

#: Pitch RMSE over the whole run, in degrees.
PITCH_RMSE = Quantity("rmse_theta", "pitch RMSE", unit="deg", fmt=".4f")
#: Pitch RMSE from the fault on (column of :class:`studies.metrics.AfterFaultRMSE`).
PITCH_RMSE_AFTER_FAULT = Quantity("rmse_theta_after_fault", "pitch RMSE after the fault",
                                  unit="deg", fmt=".4f")
#: Chattering from the fault on, as the reading ``chattering`` measures it: command motion
#: (:class:`studies.metrics.AfterFaultChattering`) or high-frequency content
#: (:class:`studies.metrics.AfterFaultHighFrequencyChattering`).
CHATTERING_AFTER_FAULT = ReadingQuantity(CHATTERING, {
    "motion": Quantity("chattering_after_fault", "chattering after the fault (command motion)",
                       unit="1/s", fmt=".3g"),
    "high_frequency": Quantity("chattering_hf_after_fault",
                               "chattering after the fault (RMS above 2 Hz)", fmt=".3g"),
})
#: RMS of the virtual-control error (6-14).
VIRTUAL_ERROR = Quantity("virtual_error_rms", "virtual_error_rms", unit="(N, N m)", fmt=".4f")
