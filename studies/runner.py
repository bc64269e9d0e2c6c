"""Runs a comparison study: every design on every scenario, then the table, claims and figures.

Each run is saved under ``out/<study>/<scenario>/<design>/`` (``timeseries.npz`` and
``run.json``); the study writes ``metrics.csv`` and ``metrics.md`` (with the thesis' claims
checked against the numbers), ``run.json`` and the figures of each scenario. :func:`fly` is the
one place in ``studies`` that calls the simulator.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from tqdm import tqdm

from codegen.files import atomic_write_text
from codegen.provenance import package_versions
from controllers.base import CasadiController
from models.vehicle import Vehicle
from simulation.flight import SimulationConfig
from simulation.flight_control import Controller, FlightControlSystem
from simulation.results import SimulationResult
from simulation.simulator import Engine, simulate

from .claims import Claim, MetricsTable, Row
from .designs import Design
from .metrics import UNITS, Column, identical_runs, loss_columns, run_metrics
from .output import write_table
from .scenario import Scenario

if TYPE_CHECKING:
    from allocation import Allocator

    from .figures import FigureSet

__all__ = ["STUDY_ENGINE", "Comparison", "fly", "metrics_row", "readings_line", "run_comparison",
           "run_design"]

#: The engine a study flies unless told otherwise: the whole loop as generated C, the fast
#: path a user meets first; a design that does not fuse flies stepwise, with the reason in its
#: run metadata. ``"stepwise"`` stays for comparison (the results are the same to round-off).
STUDY_ENGINE: Engine = "fused"


class Comparison(Protocol):
    """What the runner reads of a comparison study: a :class:`studies.study.Study` is one.

    A structural type, so that the runner does not import the module of the studies it runs.
    """

    @property
    def name(self) -> str:
        """Identifier: the output folder."""
        ...

    @property
    def description(self) -> str:
        """What the study flies and compares (recorded in ``run.json``)."""
        ...

    @property
    def scenarios(self) -> Sequence[Scenario]:
        """The flights."""
        ...

    @property
    def designs(self) -> Sequence[Design]:
        """The designs; every design flies every scenario."""
        ...

    @property
    def claims(self) -> Sequence[Claim]:
        """The claims checked on the metrics table."""
        ...

    @property
    def figures(self) -> FigureSet | None:
        """The figure set drawn for every scenario (none if None)."""
        ...

    @property
    def columns(self) -> Sequence[Column]:
        """Extra metric columns after the common ones."""
        ...

    @property
    def control_rate(self) -> float:
        """Controller rate, Hz."""
        ...


def readings_line(readings: Mapping[str, str]) -> str:
    """The line under which ``metrics.md`` names the readings flown (empty without any)."""
    if not readings:
        return ""
    shown = ", ".join(f"`{key}={value}`" for key, value in readings.items())
    return f"Readings of the thesis (`docs/theory.md`, \"Readings\"): {shown}.\n\n"


def fly(vehicle: Vehicle, controller: Controller, allocator: Allocator | None,
        config: SimulationConfig, **conditions: Any) -> SimulationResult:
    """Simulate ``vehicle`` under ``controller`` (and ``allocator`` for a virtual-output law).

    The single call of :func:`simulation.simulate` in the studies.

    Parameters
    ----------
    vehicle, config
        Plant and time base.
    controller
        Discrete control law (``None`` allocator: it commands the motors).
    allocator
        Allocator of a virtual-output law, else None.
    **conditions
        ``reference``, ``faults``, ``information``, ``initial_state``, ``metadata``,
        ``engine`` ... of :func:`simulation.simulate`.

    A design that cannot fly the fused engine falls back to the stepwise one silently here: the
    reason is in the run's ``metadata["engine_note"]``, and the study lists it
    (:func:`engine_notes`) instead of a warning per run.
    """
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="engine='fused' is not possible",
                                category=RuntimeWarning)
        return simulate(vehicle, FlightControlSystem(controller, allocator), config,
                        **conditions)


def run_design(scenario: Scenario, design: Design, *, quick: bool = False,
               control_rate: float = 1000.0, engine: Engine = STUDY_ENGINE,
               readings: Mapping[str, str] | None = None) -> SimulationResult:
    """Fly ``design`` on ``scenario``.

    Parameters
    ----------
    scenario, design
        What to fly, and with what.
    quick
        Use the scenario's shortened duration.
    control_rate
        Controller rate, Hz.
    engine
        ``"stepwise"`` or ``"fused"`` (the loop as generated C; a design that is not made of
        CasADi functions is flown stepwise with a note), see
        :func:`simulation.simulate`.
    readings
        Readings of the thesis (:mod:`studies.readings`); the law takes those it has, and the
        run's metadata records them all.
    """
    vehicle = scenario.vehicle.build()
    readings = dict(readings or {})
    controller = CasadiController(design.build_law(vehicle, readings=readings),
                                  1.0 / control_rate)
    return fly(
        vehicle, controller, design.build_allocator(vehicle),
        SimulationConfig(duration=scenario.duration_for(quick), control_rate=control_rate),
        reference=scenario.build_reference(), faults=scenario.fault_schedule(vehicle.n_motors),
        information=scenario.information, loss=scenario.loss,
        disturbances=scenario.disturbance_set(), parameters=scenario.parameter_schedule(vehicle),
        metadata={"scenario": scenario.name, "design": design.label, "quick": quick,
                  "readings": readings},
        engine=engine,
    )


def metrics_row(study: Comparison, scenario: Scenario, design: Design,
                result: SimulationResult) -> Row:
    """The metrics of one run: the common columns, the study's columns, ``completed``."""
    values: dict[str, Any] = dict(run_metrics(
        result, fault_time=scenario.fault_time, recovery_channel=scenario.recovery_channel,
        recovery_band=scenario.recovery_band))
    for column in study.columns:
        values[column.name] = column(result, scenario)
    values.update(loss_columns(result))
    return Row(scenario.name, design.shown, design.controller, design.allocator_label, values)


def engine_notes(results: Mapping[str, Mapping[str, SimulationResult]]) -> dict[str, str]:
    """Per design (its shown label) that flew the stepwise engine although the fused one was
    asked for, the reason (the first run's ``engine_note``)."""
    notes: dict[str, str] = {}
    for runs in results.values():
        for label, result in runs.items():
            note = result.metadata.get("engine_note")
            if note and result.metadata.get("engine") == "stepwise":
                notes.setdefault(label, note)
    return notes


def identical_notes(study: Comparison, results: Mapping[str, Mapping[str, SimulationResult]]
                    ) -> list[str]:
    """One line per design that flew the trajectory of another in a scenario (to round-off,
    :data:`studies.metrics.SAME_RUN_TOL`), and whether its adaptive estimate (the figure
    set's adaptive signal) never moved: such a pair is a tie, not a comparison."""
    key = study.figures.adaptive_key if study.figures is not None else None
    notes = []
    for scenario, runs in results.items():
        for label, earlier in identical_runs(runs).items():
            signal = runs[label].signals.get(key) if key else None
            inactive = signal is not None and bool(np.all(signal == signal[:1]))
            notes.append(f"- {scenario}: {label} flew the same trajectory as {earlier} "
                         f"(states and commands equal to round-off)"
                         + (f" ({label}'s adaptation inactive: its estimate never moved)"
                            if inactive else ""))
    return notes


def run_comparison(study: Comparison, out_dir: Path, *, quick: bool = False,
                   engine: Engine = STUDY_ENGINE,
                   readings: Mapping[str, str] | None = None) -> list[Path]:
    """Run every design of ``study`` on every scenario and write the study's files.

    ``engine`` and ``readings`` (the readings flown, checked: :meth:`studies.study.Study.run`)
    are those of :func:`run_design`; the claims are judged under the readings too.

    Returns
    -------
    list of pathlib.Path
        Every file written: the runs, the figures, ``metrics.csv``, ``metrics.md``,
        ``run.json``.
    """
    out = Path(out_dir) / study.name
    rows: list[Row] = []
    written: list[Path] = []
    results: dict[str, dict[str, SimulationResult]] = {s.name: {} for s in study.scenarios}
    jobs = [(s, d) for s in study.scenarios for d in study.designs]
    for scenario, design in tqdm(jobs, desc=study.name, unit="run"):
        result = run_design(scenario, design, quick=quick, control_rate=study.control_rate,
                            engine=engine, readings=readings)
        results[scenario.name][design.shown] = result
        written += list(result.save(out / scenario.name / design.label.replace("/", "_")))
        rows.append(metrics_row(study, scenario, design, result))
    table = MetricsTable(tuple(rows))
    if study.figures is not None:
        for scenario in study.scenarios:
            written += study.figures.draw(scenario, results[scenario.name], out / scenario.name)
        written += study.figures.draw_once(out)
    readings = dict(readings or {})
    verdicts = [(claim.text, claim.resolved(readings).evaluate(table))
                for claim in study.claims]
    notes = identical_notes(study, results)
    stepwise = engine_notes(results)
    lines = ["", "## Identical designs", "", *notes] if notes else []
    lines += ["", "## Engine", "", f"Asked for: {engine}. Flown stepwise:", "",
              *[f"- {label}: {note}" for label, note in stepwise.items()]] if stepwise else []
    lines += ["", "## Thesis claims", ""] if verdicts else []
    lines += [v.line(text)
              for text, v in verdicts]
    prefix = ("> Quick run (`--quick`): every flight shortened for checks; these are not the "
              "study's results.\n\n" if quick else "") + readings_line(readings)
    written += write_table(table.as_dicts(), out, "metrics", markdown_suffix="\n".join(lines),
                           markdown_prefix=prefix, units=UNITS)
    meta = {
        "study": study.name, "description": study.description, "quick": quick,
        "control_rate": study.control_rate,
        "scenarios": [s.name for s in study.scenarios],
        "designs": [d.label for d in study.designs],
        "readings": readings,
        "claims": [v.record(t) for t, v in verdicts],
        "identical": notes,
        "engine": {"asked": engine, "stepwise": stepwise},
        "setup": [s.describe() for s in study.scenarios],
        "versions": package_versions(),
    }
    written.append(atomic_write_text(out / "run.json", json.dumps(meta, indent=2) + "\n"))
    return written
