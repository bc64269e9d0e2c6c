"""Campaign specifications: which base scenario, which designs, which faults over which axes.

A spec is a TOML file (read with the standard library's :mod:`tomllib`)::

    base = "ch6-case2/info"       # study/scenario: vehicle, reference, duration, information
    designs = ["ASMCA/wls", "ASMCA/wpi", "NSMCA/wls"]
    faults = ["fail:motor=1,start=14", "loe:motor=5,loss={loss5},start={t5}"]
    duration = 30.0               # optional override of the scenario's duration, s
    chunk_size = 16               # optional: flights per task (default 16)
    [axes]                        # full grid: every combination
    loss5 = [0.0, 0.25, 0.5]
    t5 = { start = 14.0, stop = 20.0, num = 4 }
    [random]                      # optional Monte-Carlo draws
    n = 1000
    seed = 7
    loss5 = { uniform = [0.0, 1.0] }

``faults`` are :func:`models.faults.parse_fault` strings whose ``{name}`` placeholders are
filled from the axes (motors 1-based, as everywhere a user writes them); without ``faults``
the base scenario's own faults are flown. Grid axes are lists of values or ``{start, stop,
num}`` ranges (``numpy.linspace``); random axes draw ``n`` values each from a
``numpy.random.Generator`` seeded with ``seed``: ``{uniform = [lo, hi]}``, ``{integers = [lo,
hi]}`` (both ends included) or ``{choice = [...]}``. With both, every grid point is flown with
each of the ``n`` draws (the same draws at every grid point: common random numbers, so grid
points differ only by their grid values). An axis may not be both.

Two optional keys go beyond faults:

- ``unordered = [["a", "b"]]``: grid axes whose order does not matter (the two motors of a
  double failure): only points with ``a <= b`` are flown (``a == b`` is then the single
  failure);
- ``[plant]``: the base scenario's plant with ``bandwidth``, ``u_max``, ``max_thrust`` or
  ``calibration`` changed, each a value or an ``"{axis}"`` placeholder (``max_thrust =
  "{thrust}"``: the per-motor thrust limit as an axis); ``vehicle = "my.toml"`` flies a
  vehicle file (:mod:`models.vehicle_file`) with its own motors instead of the base's
  vehicle;
- ``failure_policy = "remove-opposite"``: PX4's ``CA_FAILURE_MODE`` choice that also stops the
  motor opposite a failed one (default ``"remove"``: the failed motor only).

:func:`load_spec` checks everything a campaign could trip over later (the base, every design,
every axis, every placeholder, every plant, every design against each vehicle and every fault
string a point can fly, parsed against the vehicles' motor count) and raises one
``ValueError`` naming the problem, before anything runs. Counts come first (at most
:data:`MAX_POINTS` points, counted without listing them), and the checks try value
combinations, not points (:meth:`CampaignSpec.check_combinations`: a uniform draw at its ends
and middle; beyond :data:`FULL_CHECK` combinations, each value against the other axes' extremes
and its unordered partners' nearest values), so a 1,000,000-point spec is checked in a fraction
of a second. An axis belongs to at most one
``unordered`` group.
"""

from __future__ import annotations

import bisect
import hashlib
import itertools
import json
import math
import string
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from allocation.problem import AllocationProblem
from allocation.rules import FAILED_BELOW
from models.fault_information import FAILURE_POLICIES, StopOpposite, opposite_motors
from models.faults import FaultSchedule
from simulation.flight import SimulationConfig

from .catalog import base_study
from .designs import Design, parse_design
from .scenario import Scenario

__all__ = ["CONTROL_RATE", "DEFAULT_CHUNK_SIZE", "FULL_CHECK", "MAX_POINTS", "CampaignSpec",
           "Point", "chunks", "fill", "format_value", "load_spec", "parse_spec", "placeholders",
           "resolve_base"]

#: Flights per task when the spec does not say (a few seconds of compiled work per task).
DEFAULT_CHUNK_SIZE = 16
#: Largest number of points (grid x draws) a spec may ask for.
MAX_POINTS = 1_000_000
#: Value combinations a check tries one by one; beyond, each value against the extremes.
FULL_CHECK = 10_000

_KEYS = frozenset({"base", "designs", "faults", "duration", "chunk_size", "axes", "random",
                   "unordered", "plant", "failure_policy"})
#: Controller rate of campaign flights, Hz (that of the studies).
CONTROL_RATE = 1000.0
#: The plant settings a spec may change (fields of :class:`studies.scenario.Plant`).
PLANT_KEYS: tuple[str, ...] = ("vehicle", "bandwidth", "u_max", "max_thrust", "calibration")
_RANDOM_KINDS = ("uniform", "integers", "choice")


@dataclass(frozen=True)
class Point:
    """One point of a campaign: its index, its axis values, its fault strings and its plant
    changes (``{}``: the base scenario's plant)."""

    index: int
    values: Mapping[str, Any]
    faults: tuple[str, ...]
    plant: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class CampaignSpec:
    """A checked campaign specification (see the module docstring for the TOML form).

    Attributes
    ----------
    base
        ``"study/scenario"``.
    designs
        Design labels (``"ASMCA/wls"``).
    faults
        Fault templates (None: the base scenario's faults).
    duration
        Duration override, s (None: the scenario's).
    chunk_size
        Flights per task.
    axes
        Grid axes: name -> values.
    random
        Random axes: name -> ``{kind: arguments}``; ``n`` draws with ``seed``.
    n_random, seed
        Number of draws and their seed (``n_random`` 0: no random axes).
    unordered
        Groups of grid axes flown only in non-decreasing order.
    plant
        Plant changes: key -> value or ``"{axis}"`` placeholder.
    failure_policy
        What is done with a failed motor (:data:`models.fault_information.FAILURE_POLICIES`,
        PX4's ``CA_FAILURE_MODE``): ``"remove"`` (the default) or ``"remove-opposite"`` (its
        opposite motor is stopped too, :class:`models.fault_information.StopOpposite`).
    source
        The spec as read (a plain dict), kept for ``campaign.json`` and the workers.
    """

    base: str
    designs: tuple[str, ...]
    faults: tuple[str, ...] | None
    duration: float | None
    chunk_size: int
    axes: Mapping[str, tuple[Any, ...]]
    random: Mapping[str, Mapping[str, Any]]
    n_random: int
    seed: int | None
    source: Mapping[str, Any]
    unordered: tuple[tuple[str, ...], ...] = ()
    plant: Mapping[str, Any] = field(default_factory=dict)
    failure_policy: str = "remove"

    def information_for(self, vehicle: Any) -> Any:
        """The base scenario's fault information under the failure policy, for ``vehicle``
        (whose layout says which motor is opposite which)."""
        information = self.scenario().information
        if self.failure_policy == "remove":
            return information
        return StopOpposite(information, opposite_motors(vehicle.geometry.positions),
                            FAILED_BELOW)

    @property
    def axis_names(self) -> tuple[str, ...]:
        """Grid axes, then random axes: the axis columns of ``results.csv``."""
        return (*self.axes, *self.random)

    @property
    def n_points(self) -> int:
        """Grid points (in order where ``unordered`` says) times draws, counted without
        listing them."""
        grouped = {name for group in self.unordered for name in group}
        grid = math.prod(len(v) for name, v in self.axes.items() if name not in grouped)
        for group in self.unordered:
            grid *= _ordered_count([self.axes[name] for name in group])
        return grid * (self.n_random if self.random else 1)

    @property
    def n_flights(self) -> int:
        """Points times designs."""
        return self.n_points * len(self.designs)

    def _grid(self) -> Iterator[tuple[Any, ...]]:
        names = list(self.axes)
        groups = [[names.index(a) for a in group] for group in self.unordered]
        return (values for values in itertools.product(*(self.axes[n] for n in names))
                if _in_order(values, groups))

    def check_values(self, name: str) -> tuple[Any, ...]:
        """The values of axis ``name`` a check must try: a grid axis's values, a choice's
        options, a uniform draw's two ends and its middle (every rule of a fault or plant
        value is an interval, an ordering or a whole number, which a range meets everywhere
        if it meets the first two at its ends; the middle, like almost every draw, is not
        whole), an integer draw's values (its ends beyond :data:`FULL_CHECK`)."""
        if name in self.axes:
            return tuple(self.axes[name])
        (kind, args), = self.random[name].items()
        if kind == "uniform":
            # The middle too: a draw is almost never a whole number, which a motor must be.
            return tuple(dict.fromkeys([args[0], 0.5 * (args[0] + args[1]), args[1]]))
        if kind == "integers":
            low, high = args
            return tuple(range(low, high + 1)) if high - low < FULL_CHECK else (low, high)
        return tuple(dict.fromkeys(args))

    def check_combinations(self, names: Sequence[str]) -> Iterator[dict[str, Any]]:
        """Value combinations of the axes ``names`` that a check of something using them
        must try (unordered groups respected among them).

        Up to :data:`FULL_CHECK` combinations, every one; beyond, each value of each axis
        with every combination of the others' extremes (smallest and largest number, every
        text) and, for an axis of its unordered group, that axis's values nearest it: exact
        for interval and ordering rules, and a 1,000,000-point spec is checked in well
        under a second.
        """
        names = list(names)
        groups = [[names.index(a) for a in group if a in names] for group in self.unordered]
        groups = [g for g in groups if len(g) > 1]
        values = [self.check_values(name) for name in names]
        if math.prod(len(v) for v in values) <= FULL_CHECK:
            combinations: Iterator[tuple[Any, ...]] = itertools.product(*values)
        else:
            extremes = [_extremes(v) for v in values]
            partners = [{j for g in groups if i in g for j in g} - {i}
                        for i in range(len(names))]

            def around(i: int, value: Any) -> Iterator[tuple[Any, ...]]:
                # Each value with the others' extremes, and with the values of its unordered
                # partners nearest it on either side (an equal pair, a <= b at its tightest).
                options = [[value] if j == i else
                           list(dict.fromkeys([*extremes[j], *_nearest(values[j], value)]))
                           if j in partners[i] else extremes[j] for j in range(len(names))]
                return itertools.product(*options)

            combinations = itertools.chain.from_iterable(
                around(i, value) for i in range(len(names)) for value in values[i])
        seen = set()
        for combination in combinations:
            if combination not in seen and _in_order(combination, groups):
                seen.add(combination)
                yield dict(zip(names, combination, strict=True))

    def plant_for(self, changes: Mapping[str, Any]) -> Any:
        """The base scenario's :class:`~studies.scenario.Plant` with a point's ``plant``
        changes (:attr:`Point.plant`)."""
        base = resolve_base(self.base).vehicle
        changes = dict(changes)
        if not changes:
            return base
        if "vehicle" in changes:
            # Another vehicle brings its own motors: the base's settings do not carry over.
            changes["kind"] = changes.pop("vehicle")
            for key in ("bandwidth", "u_max", "max_thrust", "calibration"):
                changes.setdefault(key, None)
        if "max_thrust" in changes:
            changes.setdefault("calibration", None)
        elif "calibration" in changes:
            changes.setdefault("max_thrust", None)
        return replace(base, **changes)

    def digest(self) -> str:
        """SHA-256 of the spec's canonical JSON: a results directory belongs to one spec."""
        text = json.dumps(self.source, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def scenario(self) -> Scenario:
        """The base scenario (with the duration override)."""
        scenario = resolve_base(self.base)
        if self.duration is not None:
            scenario = scenario.variant(scenario.name, duration=self.duration)
        return scenario

    def design_objects(self) -> tuple[Design, ...]:
        """The designs, parsed."""
        return tuple(parse_design(label) for label in self.designs)

    def points(self) -> list[Point]:
        """Every point, in order: the grid in row-major order of the axes (the last axis
        fastest), each grid point with the draws in order."""
        grid_names = list(self.axes)
        draws = self._draws()
        templates = self.faults if self.faults is not None else self.scenario().faults
        points = []
        for values in self._grid():
            for draw in draws:
                merged = {**dict(zip(grid_names, values, strict=True)), **draw}
                points.append(Point(len(points), merged,
                                    tuple(fill(t, merged) for t in templates),
                                    self.plant_changes(merged)))
        return points

    def plant_changes(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """The ``[plant]`` changes at axis values ``values``: each ``"{axis}"`` placeholder
        replaced by its axis's value."""
        return {key: values[_plant_axis(v)] if _plant_axis(v) else v
                for key, v in self.plant.items()}

    def _draws(self) -> list[dict[str, Any]]:
        if not self.random:
            return [{}]
        rng = np.random.default_rng(self.seed)
        columns = {}
        for name, law in self.random.items():
            (kind, args), = law.items()
            if kind == "uniform":
                columns[name] = [float(v) for v in rng.uniform(args[0], args[1], self.n_random)]
            elif kind == "integers":
                columns[name] = [int(v) for v in
                                 rng.integers(args[0], args[1], self.n_random, endpoint=True)]
            else:
                picks = rng.integers(0, len(args), self.n_random)
                columns[name] = [args[int(i)] for i in picks]
        return [{name: columns[name][i] for name in self.random} for i in range(self.n_random)]


def _in_order(values: Sequence[Any], groups: Sequence[Sequence[int]]) -> bool:
    return all(all(values[g[i]] <= values[g[i + 1]] for i in range(len(g) - 1))
               for g in groups)


def _ordered_count(axes: Sequence[Sequence[Any]]) -> int:
    """How many tuples of ``axes`` (one value from each) are non-decreasing: counted from
    the last axis back, each value's count the sum over the next axis's values not below it
    (so a 1000 x 1000 group is counted in milliseconds, not listed)."""
    following = sorted(axes[-1])
    ways = [1] * len(following)
    for axis in reversed(axes[:-1]):
        suffix = [*reversed([*itertools.accumulate(reversed(ways))]), 0]
        counts = [suffix[bisect.bisect_left(following, v)] for v in axis]
        order = sorted(range(len(axis)), key=lambda i: axis[i])
        following, ways = [axis[i] for i in order], [counts[i] for i in order]
    return sum(ways)


def _nearest(values: Sequence[Any], value: Any) -> list[Any]:
    """The largest of ``values`` not above ``value`` and the smallest not below it."""
    below = [v for v in values if v <= value]
    above = [v for v in values if v >= value]
    return [*([max(below)] if below else []), *([min(above)] if above else [])]


def _extremes(values: Sequence[Any]) -> tuple[Any, ...]:
    numbers = [v for v in values if not isinstance(v, str)]
    texts = [v for v in values if isinstance(v, str)]
    return tuple(dict.fromkeys([*([min(numbers), max(numbers)] if numbers else []), *texts]))


def format_value(value: Any) -> str:
    """An axis value as it goes into a fault string (shortest exact form of a float)."""
    if isinstance(value, bool):
        raise ValueError(f"axis values must be numbers or strings, got {value!r}")
    if isinstance(value, float):
        return repr(value) if value != int(value) or abs(value) >= 1e15 else f"{value:g}"
    return str(value)


def placeholders(template: str) -> list[str]:
    """The ``{name}`` placeholders of a fault template, in order.

    Raises
    ------
    ValueError
        For a malformed template (an unmatched brace, a format spec or conversion).
    """
    try:
        parsed = list(string.Formatter().parse(template))
    except ValueError as exc:
        raise ValueError(f"fault {template!r}: {exc}") from None
    names = []
    for _, name, spec, conversion in parsed:
        if name is None:
            continue
        if not name.isidentifier() or spec or conversion:
            raise ValueError(f"fault {template!r}: placeholder {{{name}}} must be a plain axis "
                             "name")
        names.append(name)
    return names


def fill(template: str, values: Mapping[str, Any]) -> str:
    """``template`` with each ``{name}`` replaced by :func:`format_value` of its value."""
    return template.format_map({name: format_value(values[name])
                                for name in placeholders(template)})


def resolve_base(base: str) -> Scenario:
    """The scenario ``"study/scenario"`` names.

    Raises
    ------
    ValueError
        For a malformed base, an unknown study or a scenario the study does not have.
    """
    if not isinstance(base, str) or base.count("/") != 1:
        raise ValueError(f"base must be 'study/scenario', got {base!r}")
    study_name, scenario_name = base.split("/")
    try:
        study = base_study(study_name)
    except ValueError as exc:
        raise ValueError(f"base {base!r}: {exc}") from None
    for scenario in study.scenarios:
        if scenario.name == scenario_name:
            return scenario
    names = ", ".join(s.name for s in study.scenarios) or "none"
    raise ValueError(f"base {base!r}: study {study_name} has no scenario {scenario_name!r}; "
                     f"its scenarios: {names}")


def _grid_axis(name: str, value: Any) -> tuple[Any, ...]:
    if isinstance(value, Mapping):
        if set(value) != {"start", "stop", "num"}:
            raise ValueError(f"axis {name}: a range needs exactly start, stop and num, got "
                             f"{', '.join(value) or 'nothing'}")
        num = value["num"]
        if not isinstance(num, int) or isinstance(num, bool) or num < 1:
            raise ValueError(f"axis {name}: num must be a positive integer, got {num!r}")
        if num > MAX_POINTS:  # refused before numpy allocates the range
            raise ValueError(f"axis {name}: num = {num} is more than the {MAX_POINTS} points "
                             f"a campaign may have")
        start, stop = (_number(name, value[k]) for k in ("start", "stop"))
        return tuple(float(v) for v in np.linspace(start, stop, num))
    if not isinstance(value, list):
        raise ValueError(f"axis {name}: give a list of values or {{start, stop, num}}, got "
                         f"{value!r}")
    if not value:
        raise ValueError(f"axis {name} is empty")
    for item in value:
        if isinstance(item, bool) or not isinstance(item, int | float | str):
            raise ValueError(f"axis {name}: values must be numbers or strings, got {item!r}")
        if isinstance(item, float) and not math.isfinite(item):
            raise ValueError(f"axis {name}: values must be finite, got {item!r}")
    if len(set(value)) != len(value):
        raise ValueError(f"axis {name} repeats a value")
    return tuple(value)


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"axis {name}: expected a finite number, got {value!r}")
    return float(value)


def _random_axis(name: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, Mapping) or len(value) != 1 or next(iter(value)) not in _RANDOM_KINDS:
        raise ValueError(f"random axis {name}: give one of "
                         f"{', '.join(f'{{{k} = [...]}}' for k in _RANDOM_KINDS)}, got {value!r}")
    (kind, args), = value.items()
    if not isinstance(args, list) or not args:
        raise ValueError(f"random axis {name}: {kind} needs a non-empty list")
    if kind in ("uniform", "integers"):
        if len(args) != 2:
            raise ValueError(f"random axis {name}: {kind} needs [low, high], got {args!r}")
        low, high = (_number(name, a) for a in args)
        if kind == "integers" and not all(isinstance(a, int) for a in args):
            raise ValueError(f"random axis {name}: integers needs integer bounds, got {args!r}")
        if not low < high and not (kind == "integers" and low == high):
            raise ValueError(f"random axis {name}: low must be below high, got {args!r}")
        return {kind: [int(a) for a in args] if kind == "integers" else [low, high]}
    return {kind: list(_grid_axis(name, args))}


def _positive_int(key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{key} must be a positive integer, got {value!r}")
    return value


def parse_spec(source: Mapping[str, Any]) -> CampaignSpec:
    """A checked :class:`CampaignSpec` from the TOML table ``source``.

    Raises
    ------
    ValueError
        Naming the first problem: an unknown key, base, design, axis or placeholder, an empty
        axis, a bad range or draw, a fault string that does not parse at some point.
    """
    unknown = sorted(set(source) - _KEYS)
    if unknown:
        raise ValueError(f"unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(_KEYS))}")
    for key in ("base", "designs"):
        if key not in source:
            raise ValueError(f"the spec needs {key!r}")
    scenario = resolve_base(source["base"])
    designs = source["designs"]
    if isinstance(designs, str) or not isinstance(designs, list) or not designs:
        raise ValueError(f"designs must be a non-empty list of design labels, got {designs!r}")
    if len(set(designs)) != len(designs):
        raise ValueError("designs repeats a design")
    for label in designs:
        if not isinstance(label, str):
            raise ValueError(f"designs must be strings, got {label!r}")
        try:
            parse_design(label)
        except ValueError as exc:
            raise ValueError(f"design {label!r}: {exc}") from None
    faults = source.get("faults")
    if faults is not None and (isinstance(faults, str) or not isinstance(faults, list)
                               or not all(isinstance(f, str) for f in faults)):
        raise ValueError(f"faults must be a list of fault strings, got {faults!r}")
    duration = source.get("duration")
    if duration is not None:
        if isinstance(duration, bool) or not isinstance(duration, int | float) or \
                not math.isfinite(duration) or duration <= 0:
            raise ValueError(f"duration must be a positive number of seconds, got {duration!r}")
        duration = float(duration)
        SimulationConfig(duration=duration, control_rate=CONTROL_RATE)  # >= one period
    chunk_size = _positive_int("chunk_size", source.get("chunk_size", DEFAULT_CHUNK_SIZE))

    axes_table = source.get("axes", {})
    if not isinstance(axes_table, Mapping):
        raise ValueError("[axes] must be a table")
    axes = {name: _grid_axis(name, value) for name, value in axes_table.items()}
    random_table = dict(source.get("random", {}))
    if not isinstance(source.get("random", {}), Mapping):
        raise ValueError("[random] must be a table")
    n_random, seed = 0, None
    random: dict[str, dict[str, Any]] = {}
    if random_table:
        if "n" not in random_table or "seed" not in random_table:
            raise ValueError("[random] needs n (draws) and seed")
        n_random = _positive_int("random.n", random_table.pop("n"))
        if n_random > MAX_POINTS:
            raise ValueError(f"random.n = {n_random} is more than the {MAX_POINTS} points a "
                             f"campaign may have")
        seed = random_table.pop("seed")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"random.seed must be a non-negative integer, got {seed!r}")
        if not random_table:
            raise ValueError("[random] draws no axis")
        random = {name: _random_axis(name, value) for name, value in random_table.items()}
    both = sorted(set(axes) & set(random))
    if both:
        raise ValueError(f"axis {both[0]} is both a grid and a random axis")

    unordered = _unordered(source.get("unordered", []), axes)
    plant = _plant_table(source.get("plant", {}))
    policy = source.get("failure_policy", "remove")
    if policy not in FAILURE_POLICIES:
        raise ValueError(f"failure_policy must be one of {', '.join(FAILURE_POLICIES)}, got "
                         f"{policy!r}")

    templates = tuple(faults) if faults is not None else scenario.faults
    used = {name for t in templates for name in placeholders(t)}
    used |= {_plant_axis(v) for v in plant.values() if _plant_axis(v)}
    names = set(axes) | set(random)
    undefined = sorted(used - names)
    if undefined:
        raise ValueError(f"placeholder {{{undefined[0]}}} is not an axis; axes: "
                         f"{', '.join(sorted(names)) or 'none'}")
    unused = sorted(names - used)
    if unused:
        raise ValueError(f"axis {unused[0]} is not used by any fault")

    spec = CampaignSpec(base=source["base"], designs=tuple(designs),
                        faults=tuple(faults) if faults is not None else None,
                        duration=duration, chunk_size=chunk_size, axes=axes, random=random,
                        n_random=n_random, seed=seed, source=_plain(source),
                        unordered=unordered, plant=plant, failure_policy=policy)
    n_points = spec.n_points
    if n_points > MAX_POINTS:
        raise ValueError(f"the spec asks for {n_points} points, more than {MAX_POINTS}")
    if not n_points:
        raise ValueError("the spec has no point (unordered leaves none)")
    _check_plants_and_faults(spec, templates)
    return spec


def _check_plants_and_faults(spec: CampaignSpec, templates: Sequence[str]) -> None:
    """Build every plant a point may fly, build every design's law and allocator for each
    vehicle structure among them (name, motor count, rank of the effectiveness), and parse
    every fault string a point may fly against the smallest motor count among them (the
    axes of a grid vary independently, so each fault meets each plant), trying
    :meth:`CampaignSpec.check_combinations`, never the points themselves."""
    plant_axes = [_plant_axis(v) for v in spec.plant.values() if _plant_axis(v)]
    designs = spec.design_objects()
    allocated = any(d.allocator is not None for d in designs)
    n_motors = None
    structures: set[tuple[Any, ...]] = set()
    for values in spec.check_combinations(list(dict.fromkeys(plant_axes))):
        changes = spec.plant_changes(values)
        try:
            built = spec.plant_for(changes).build()
            if spec.failure_policy != "remove":
                spec.information_for(built)  # every motor has an opposite, or one line why
            if allocated:  # the scales an allocator accepts (allocation.problem.LIMIT_RANGE)
                AllocationProblem(built.effectiveness, built.actuators.u_min,
                                  built.actuators.u_max)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"plant {_shown(changes) or 'of the base'}: {exc}") from None
        n_motors = built.n_motors if n_motors is None else min(n_motors, built.n_motors)
        structure = (built.name, built.n_motors, int(np.linalg.matrix_rank(built.effectiveness)))
        if structure not in structures:  # what a law or allocator can refuse a vehicle for
            structures.add(structure)
            for design in designs:
                try:
                    design.build_law(built)
                    design.build_allocator(built)
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"design {design.label!r} cannot fly {built.name}: "
                                     f"{exc}") from None
    for template in templates:
        for values in spec.check_combinations(list(dict.fromkeys(placeholders(template)))):
            text = fill(template, values)
            try:
                FaultSchedule.from_text((text,), n_motors)
            except ValueError as exc:
                where = f" ({_shown(values)})" if values else ""
                raise ValueError(f"fault {text!r}{where}: {exc}") from None


def _plant_axis(value: Any) -> str | None:
    """The axis a ``[plant]`` value names (``"{thrust}"`` -> ``"thrust"``), else None."""
    return placeholders(value)[0] if isinstance(value, str) and placeholders(value) else None


def _shown(values: Mapping[str, Any]) -> str:
    """``key=value, ...`` as in a fault string."""
    return ", ".join(f"{k}={format_value(v)}" for k, v in values.items())


def _unordered(value: Any, axes: Mapping[str, tuple[Any, ...]]) -> tuple[tuple[str, ...], ...]:
    if not isinstance(value, list) or not all(isinstance(g, list) for g in value):
        raise ValueError(f"unordered must be a list of lists of grid axes, got {value!r}")
    groups: list[tuple[str, ...]] = []
    for group in value:
        if len(group) < 2:
            raise ValueError(f"unordered group {group!r} needs at least two axes")
        for name in group:
            if name not in axes:
                raise ValueError(f"unordered names {name!r}, which is not a grid axis")
            if any(name in g for g in groups) or group.count(name) > 1:
                raise ValueError(f"unordered names {name!r} twice: an axis belongs to one "
                                 f"group (a <= b <= c is one group [a, b, c])")
        kinds = {type(v) for name in group for v in axes[name]}
        if not (kinds <= {int, float} or kinds == {str}):
            raise ValueError(f"unordered group {group!r} mixes numbers and strings")
        groups.append(tuple(group))
    return tuple(groups)


def _plant_table(value: Any) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError("[plant] must be a table")
    unknown = sorted(set(value) - set(PLANT_KEYS))
    if unknown:
        raise ValueError(f"[plant]: unknown key(s) {', '.join(unknown)}; known: "
                         f"{', '.join(PLANT_KEYS)}")
    if "max_thrust" in value and "calibration" in value:
        raise ValueError("[plant]: give max_thrust or calibration, not both")
    for key, item in value.items():
        if isinstance(item, str) and placeholders(item) and item != f"{{{placeholders(item)[0]}}}":
            raise ValueError(f"[plant] {key}: a placeholder must be the whole value, got "
                             f"{item!r}")
        if isinstance(item, str) and placeholders(item):
            continue
        if key in ("vehicle", "calibration"):
            if not isinstance(item, str):
                raise ValueError(f"[plant] {key}: expected text, got {item!r}")
        elif isinstance(item, bool) or not isinstance(item, int | float) or \
                not math.isfinite(item) or item <= 0:
            raise ValueError(f"[plant] {key}: must be a positive finite number, got {item!r}")
    return dict(value)


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and check the TOML spec at ``path``.

    Raises
    ------
    ValueError
        For a missing or unreadable file, invalid TOML, or any problem :func:`parse_spec`
        finds.
    """
    path = Path(path).expanduser()
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"cannot read campaign spec {str(path)!r}: "
                         f"{exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"campaign spec {str(path)!r} is not a text (UTF-8) file: byte "
                         f"{exc.start} is {exc.object[exc.start]:#04x}") from None
    try:
        source = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"campaign spec {str(path)!r} is not valid TOML: {exc}") from None
    try:
        return parse_spec(source)
    except ValueError as exc:
        raise ValueError(f"campaign spec {str(path)!r}: {exc}") from None


def chunks(spec: CampaignSpec, points: Sequence[Point]) -> list[tuple[str, str, tuple[int, ...]]]:
    """The tasks of a campaign: ``(chunk id, design, point indices)``, deterministic in the
    spec alone (so a resumed run finds its finished chunks whatever the worker count)."""
    out = []
    size = spec.chunk_size
    for d, design in enumerate(spec.designs):
        for c, start in enumerate(range(0, len(points), size)):
            indices = tuple(p.index for p in points[start:start + size])
            out.append((f"d{d:02d}-c{c:05d}", design, indices))
    return out
