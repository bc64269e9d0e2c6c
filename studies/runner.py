"""Runs a comparison study: every design on every scenario, then the table, claims and figures.

Each run is saved under ``out/<study>/<scenario>/<design>/`` (``timeseries.npz`` and
``run.json``); the study writes ``metrics.csv`` and ``metrics.md`` (with the thesis' claims
checked against the numbers), ``run.json`` and the figures of each scenario. :func:`fly` is the
one place in ``studies`` that calls the simulator.
"""

from __future__ import annotations

import json
import sys
import tempfile
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol
from uuid import uuid4

import numpy as np
from tqdm import tqdm

from codegen.files import atomic_write_bytes, atomic_write_text
from codegen.provenance import package_versions, source_fingerprint
from controllers.base import CasadiController
from models.vehicle import Vehicle
from simulation.flight import SimulationConfig
from simulation.flight_control import Controller, FlightControlSystem
from simulation.fused import LoopReady, prepare_fused
from simulation.results import SimulationResult
from simulation.simulator import Engine, simulate

from .claims import Claim, MetricsTable, Row
from .designs import Design
from .execution import Executor, open_executor, side_by_side, usable_cores
from .metrics import UNITS, Column, identical_runs, loss_columns, run_metrics
from .output import write_table
from .scenario import Scenario

if TYPE_CHECKING:
    from allocation import Allocator

    from .figures import FigureSet

__all__ = ["COMPILE_FIRST", "FIGURES_FIRST", "PARALLEL_FROM_RUNS", "ROW_FILE", "STUDY_ENGINE",
           "Comparison", "FlownRun", "ScenarioOutputs", "compile_design", "compile_loops",
           "compile_run",
           "engine_notes", "fly", "fly_run", "identical_notes", "loop_key", "metrics_row",
           "readings_line", "report_compiled", "run_comparison", "run_design", "run_folder",
           "run_identity", "run_priority", "scenario_outputs", "study_figures"]

#: The engine a study flies unless told otherwise: the whole loop as generated C, the fast
#: path a user meets first; a design that does not fuse flies stepwise, with the reason in its
#: run metadata. ``"stepwise"`` stays for comparison (the results are the same to round-off).
STUDY_ENGINE: Engine = "fused"
#: With ``workers=None`` (the command line's default), a study with fewer runs to fly than
#: this flies them in this process: a local cluster's start-up and each worker's first build
#: of the designs (about 3 s on 2 cores) cost more than a handful of runs gain.
PARALLEL_FROM_RUNS = 8
#: The file of a stored run written last: its metrics row and what it was flown with
#: (:func:`run_identity`); a run without it is flown again.
ROW_FILE = "row.json"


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
    vehicle, controller, allocator, config = _design_parts(scenario, design, quick,
                                                           control_rate, readings)
    readings = dict(readings or {})
    return fly(
        vehicle, controller, allocator, config,
        reference=scenario.build_reference(), faults=scenario.fault_schedule(vehicle.n_motors),
        information=scenario.information, loss=scenario.loss,
        disturbances=scenario.disturbance_set(), parameters=scenario.parameter_schedule(vehicle),
        metadata={"scenario": scenario.name, "design": design.label, "quick": quick,
                  "readings": readings},
        engine=engine,
    )


def _design_parts(scenario: Scenario, design: Design, quick: bool, control_rate: float,
                  readings: Mapping[str, str] | None
                  ) -> tuple[Vehicle, Controller, Allocator | None, SimulationConfig]:
    vehicle = scenario.vehicle.build()
    controller = CasadiController(design.build_law(vehicle, readings=dict(readings or {})),
                                  1.0 / control_rate)
    return (vehicle, controller, design.build_allocator(vehicle),
            SimulationConfig(duration=scenario.duration_for(quick), control_rate=control_rate))


def compile_design(study: Comparison, scenario: str, design: str, quick: bool,
                   readings: Mapping[str, str]) -> LoopReady:
    """Compile the fused loop of ``design`` (its label) as flown on ``scenario`` (its name),
    or find it in the compile cache, without flying (the compile task of a study; see
    :func:`simulation.fused.prepare_fused`)."""
    return compile_run(*_find(study, scenario, design), quick=quick,
                       control_rate=study.control_rate, readings=readings)


def compile_run(scenario: Scenario, design: Design, *, quick: bool = False,
                control_rate: float = 1000.0,
                readings: Mapping[str, str] | None = None) -> LoopReady:
    """Compile (or find in the cache) the fused loop that :func:`run_design` flies for
    ``design`` on ``scenario``, without flying."""
    vehicle, controller, allocator, config = _design_parts(scenario, design, quick,
                                                           control_rate, readings)
    return prepare_fused(vehicle, FlightControlSystem(controller, allocator), config)


def compile_loops(builds: Mapping[str, Callable[[], LoopReady]], *, name: str,
                  progress: bool = True) -> list[LoopReady]:
    """Compile the fused loops of a study that flies in this process, side by side, before
    its runs.

    ``builds`` maps each loop's key (the runs of one key share a loop) to a call that builds
    it (:func:`compile_run`, :func:`simulation.fused.prepare_fused`). The builds run in
    threads, as many as the usable cores: the C compiler runs as a subprocess, so a cold cache
    compiles on every core while the Python parts (building the laws, generating the source)
    take turns. A progress bar counts the loops; a line after it gives the compiler time.
    A build's exception is raised here.
    """
    loops = side_by_side(list(builds.values()), desc=f"{name}: loops", unit="loop",
                         progress=progress,
                         postfix=lambda done: f"{sum(1 for r in done if r.build_seconds > 0)} "
                                              "compiled")
    report_compiled(name, loops, progress)
    return loops


def report_compiled(name: str, loops: Sequence[LoopReady], progress: bool = True) -> None:
    """The line after a study's compile phase: how many loops were compiled and the
    compiler time (nothing when every loop was in the cache)."""
    built = [ready.build_seconds for ready in loops if ready.build_seconds > 0]
    if progress and built:
        fused = sum(1 for ready in loops if ready.fusable)
        tqdm.write(f"{name}: compiled {len(built)} of {fused} fused loops "
                   f"({sum(built):.1f} s of compiler time; the others were in the cache)",
                   file=sys.stderr)


#: Priority of a scenario's figure task: drawn as soon as a worker is free, while later
#: scenarios fly, so that the study does not end on figures drawn one scenario after another.
FIGURES_FIRST = 1_000_000
#: Priority of a loop's compile task: before any run or figure, so that a loop's runs (queued
#: when it is ready) never wait for a compile queued behind other runs.
COMPILE_FIRST = 2 * FIGURES_FIRST


def run_priority(scenario: int, scenarios: int, fused: bool) -> int:
    """The cluster priority of a run: the scenarios in order (a scenario's figures can be
    drawn once its runs are flown), and within one the runs that fly stepwise (10-100 times
    longer per step) before the fused ones, so that the last runs to finish are short ones
    and the workers end together."""
    return 2 * (scenarios - scenario) + (0 if fused else 1)


def loop_key(scenario: Scenario, design: Design) -> str:
    """What the fused loop of a run depends on: the vehicle (kind and actuator settings) and
    the design; runs of one key share one compiled loop."""
    return json.dumps([scenario.describe()["vehicle"], design.label], sort_keys=True)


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


@dataclass(frozen=True)
class FlownRun:
    """What a run task returns (:func:`fly_run`): the result, as it reads back from disk, and
    its metrics row (plain JSON values)."""

    result: SimulationResult
    row: dict[str, Any]


@dataclass(frozen=True)
class ScenarioOutputs:
    """What a scenario task returns (:func:`scenario_outputs`): the figure files (path
    relative to the scenario's folder, PNG bytes) and the notes of the scenario."""

    files: dict[str, bytes]
    identical: list[str]
    stepwise: dict[str, str]


def _plain(value: Any) -> Any:
    # numpy scalars as Python ones: a row read back from row.json is the row that was flown.
    return value.item() if isinstance(value, np.generic) else value


def _row_record(row: Row) -> dict[str, Any]:
    return {"scenario": row.scenario, "design": row.design, "controller": row.controller,
            "allocator": row.allocator,
            "values": {key: _plain(value) for key, value in row.values.items()}}


def _row(record: Mapping[str, Any]) -> Row:
    return Row(record["scenario"], record["design"], record["controller"], record["allocator"],
               dict(record["values"]))


def _find(study: Comparison, scenario: str, design: str) -> tuple[Scenario, Design]:
    return (next(s for s in study.scenarios if s.name == scenario),
            next(d for d in study.designs if d.label == design))


def fly_run(study: Comparison, scenario: str, design: str, quick: bool, engine: Engine,
            readings: Mapping[str, str]) -> FlownRun:
    """Fly one run of ``study`` (the task of a worker): ``design`` (its label) on ``scenario``
    (its name), and its metrics row."""
    chosen, designed = _find(study, scenario, design)
    result = run_design(chosen, designed, quick=quick, control_rate=study.control_rate,
                        engine=engine, readings=readings).as_stored()
    row = _row_record(metrics_row(study, chosen, designed, result))
    return FlownRun(result=result, row=json.loads(json.dumps(row)))


def scenario_outputs(study: Comparison, scenario: str, labels: Sequence[str],
                     runs: Sequence[FlownRun | SimulationResult],
                     part: int | None = None) -> ScenarioOutputs:
    """The figures of one scenario of ``study`` (drawn here, returned as bytes) and its notes
    (:func:`identical_notes`, :func:`engine_notes`), from its runs in design order (``labels``:
    the designs' shown names). With ``part``, only that part of the figures
    (:meth:`studies.figures.FigureSet.draw_part`; the notes with part 0): the parts of a
    scenario are tasks that run side by side."""
    results = {label: getattr(run, "result", run) for label, run in zip(labels, runs,
                                                                        strict=True)}
    files: dict[str, bytes] = {}
    if study.figures is not None:
        chosen = next(s for s in study.scenarios if s.name == scenario)
        with tempfile.TemporaryDirectory(prefix="rotorftc-figures-") as tmp:
            drawn = (study.figures.draw(chosen, results, Path(tmp)) if part is None else
                     study.figures.draw_part(part, chosen, results, Path(tmp)))
            for path in drawn:
                files[path.relative_to(tmp).as_posix()] = path.read_bytes()
    if part:
        return ScenarioOutputs(files=files, identical=[], stepwise={})
    return ScenarioOutputs(files=files, identical=identical_notes(study, {scenario: results}),
                           stepwise=engine_notes({scenario: results}))


def study_figures(study: Comparison) -> dict[str, bytes]:
    """The study-level figures of ``study`` (its figure set's ``draw_once``), as bytes."""
    if study.figures is None:
        return {}
    with tempfile.TemporaryDirectory(prefix="rotorftc-figures-") as tmp:
        return {path.relative_to(tmp).as_posix(): path.read_bytes()
                for path in study.figures.draw_once(Path(tmp))}


def run_identity(study: Comparison, scenario: Scenario, design: Design, *, quick: bool,
                 engine: Engine, readings: Mapping[str, str]) -> dict[str, Any]:
    """What a stored run must have been flown with to be reused by a resumed study: the
    study, scenario (its description), design, duration, engine, readings, control rate,
    package versions and the toolkit's code (:func:`codegen.provenance.source_fingerprint`)."""
    return {"study": study.name, "scenario": scenario.describe(), "design": design.label,
            "quick": quick, "engine": engine, "readings": dict(readings),
            "control_rate": study.control_rate, "versions": package_versions(),
            "source": source_fingerprint()}


def _stored_row(folder: Path, identity: Mapping[str, Any]) -> dict[str, Any] | None:
    """The row of a run stored in ``folder`` if it is whole and was flown as ``identity``
    says, else None."""
    try:
        record = json.loads((folder / ROW_FILE).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("identity") != json.loads(
            json.dumps(identity)):
        return None
    if not ((folder / "timeseries.npz").is_file() and (folder / "run.json").is_file()):
        return None
    return record.get("row")


def run_folder(out: Path, scenario: Scenario, design: Design) -> Path:
    """Folder of one run of a study written into ``out`` (``<scenario>/<design label>``)."""
    return out / scenario.name / design.label.replace("/", "_")


def run_comparison(study: Comparison, out_dir: Path, *, quick: bool = False,
                   engine: Engine = STUDY_ENGINE,
                   readings: Mapping[str, str] | None = None, workers: int | None = 1,
                   scheduler: str | None = None, executor: Executor | None = None,
                   progress: bool = True) -> list[Path]:
    """Run every design of ``study`` on every scenario and write the study's files.

    ``engine`` and ``readings`` (the readings flown, checked: :meth:`studies.study.Study.run`)
    are those of :func:`run_design`; the claims are judged under the readings too.

    The runs (:func:`fly_run`) and each scenario's figures (:func:`scenario_outputs`, as soon
    as its runs are flown) are tasks of ``executor``, or of one opened here
    (:func:`studies.execution.open_executor` with ``workers``, capped at the runs to fly, and
    ``scheduler``). ``workers=None`` chooses: the usable cores, or this process for fewer
    than :data:`PARALLEL_FROM_RUNS` runs to fly (also in place of a local cluster given as
    ``executor``). This process writes every file, so the outputs are the same bytes
    wherever and in whatever order the tasks ran. Each run is written as it finishes, its
    ``row.json`` last: a rerun into the same folder flies only the runs that are missing or
    were flown otherwise (:func:`run_identity`), so an interrupted study resumes.

    Returns
    -------
    list of pathlib.Path
        Every file written: the runs, the figures, ``metrics.csv``, ``metrics.md``,
        ``run.json``.
    """
    out = Path(out_dir) / study.name
    readings = dict(readings or {})
    jobs = [(s, d) for s in study.scenarios for d in study.designs]
    identities = [run_identity(study, s, d, quick=quick, engine=engine, readings=readings)
                  for s, d in jobs]
    rows: list[dict[str, Any] | None] = [_stored_row(run_folder(out, s, d), identity)
                                         for (s, d), identity in zip(jobs, identities,
                                                                     strict=True)]
    todo = [i for i, row in enumerate(rows) if row is None]
    small = workers is None and len(todo) < PARALLEL_FROM_RUNS and scheduler is None
    if small and executor is not None and executor.local:
        executor = None  # a few runs: here, without starting (or using) the local cluster
    own = executor is None
    if executor is None:
        count = (1 if small else usable_cores()) if workers is None else workers
        executor = open_executor(min(count, len(todo)) if todo and scheduler is None else 1,
                                 scheduler if todo else None, tag=f"{study.name}-{uuid4().hex}")
    runs: dict[int, Any] = {}  # job -> handle of its run task, or its stored result
    pending = {s.name: sum(1 for i in todo if jobs[i][0] is s) for s in study.scenarios}
    figures: dict[str, ScenarioOutputs] = {}
    once: dict[str, bytes] = {}
    loops: list[LoopReady] = []  # the compile tasks' results

    # A scenario's figures are drawn in parts, one task each (the last scenario's figures
    # would otherwise keep one worker busy while the others wait at the end of the study).
    parts = 1 if study.figures is None else study.figures.parts()
    drawn: dict[str, dict[int, ScenarioOutputs]] = {s.name: {} for s in study.scenarios}

    def submit_scenario(scenario: Scenario) -> None:
        members = [i for i, (s, _) in enumerate(jobs) if s is scenario]
        for i in members:  # runs found finished: read back for the figures and notes
            if i not in runs:
                runs[i] = SimulationResult.load(run_folder(out, *jobs[i]))
        for part in range(parts):
            executor.submit(f"scenario-{part}-{scenario.name}", scenario_outputs, study,
                            scenario.name, [jobs[i][1].shown for i in members],
                            [runs[i] for i in members],
                            None if study.figures is None else part, priority=FIGURES_FIRST)

    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc=study.name, unit="run",
               disable=not progress)
    try:
        # Each design's loop is compiled (or found in the cache) once, the designs side by
        # side, and a loop's runs are submitted when it is ready: workers flying the same
        # design do not build it twice, and a design that flies stepwise (its "compile"
        # only finds it not fusable, at once) flies while the larger loops still compile.
        # The compile tasks go first whenever a worker is free (COMPILE_FIRST), so that no
        # loop waits behind runs.
        order = {s.name: j for j, s in enumerate(study.scenarios)}
        waiting: dict[str, list[int]] = {}  # loop key -> its runs to fly, until it is ready
        compiles = 0

        def submit_run(i: int, fused_loop: bool) -> None:
            scenario, design = jobs[i]
            runs[i] = executor.submit(f"run-{i}", fly_run, study, scenario.name, design.label,
                                      quick, engine, readings,
                                      priority=run_priority(order[scenario.name],
                                                            len(study.scenarios), fused_loop))

        if engine == "fused":
            for i in todo:
                key = loop_key(*jobs[i])
                if key not in waiting:
                    waiting[key] = []
                    compiles += 1
                    executor.submit(f"compile-{i}", compile_design, study, jobs[i][0].name,
                                    jobs[i][1].label, quick, readings, priority=COMPILE_FIRST)
                waiting[key].append(i)
        else:
            for i in todo:
                submit_run(i, False)
        if study.figures is not None:
            executor.submit("study-figures", study_figures, study)
        for scenario in study.scenarios:
            if not pending[scenario.name]:
                submit_scenario(scenario)
        for key, value in executor.completed():
            kind, _, name = key.partition("-")
            if kind == "compile":
                loops.append(value)
                for i in waiting.pop(loop_key(*jobs[int(name)])):
                    submit_run(i, value.fusable)
                built = sum(1 for done in loops if done.build_seconds > 0)
                bar.set_postfix_str(f"loops {len(loops)}/{compiles}, {built} compiled",
                                    refresh=True)
            elif kind == "run":
                i = int(name)
                folder = run_folder(out, *jobs[i])
                value.result.save(folder)
                record = {"identity": identities[i], "row": value.row}
                atomic_write_text(folder / ROW_FILE, json.dumps(record, indent=1) + "\n")
                rows[i] = value.row
                bar.update()
                scenario = jobs[i][0]
                pending[scenario.name] -= 1
                if not pending[scenario.name]:
                    submit_scenario(scenario)
            elif kind == "scenario":
                part, _, name = name.partition("-")
                drawn[name][int(part)] = value
                if len(drawn[name]) < parts:
                    continue
                # The parts in order, whatever order they finished in: the same files.
                first = drawn[name][0]
                figures[name] = ScenarioOutputs(
                    files={key: data for j in range(parts)
                           for key, data in drawn[name][j].files.items()},
                    identical=first.identical, stepwise=first.stepwise)
                for i, (s, _) in enumerate(jobs):  # the scenario's runs are no longer needed
                    if s.name == name and i in todo:
                        executor.release(runs[i])
            else:
                once = value
    finally:
        bar.close()
        if own:
            executor.close()
    report_compiled(study.name, loops, progress)

    written: list[Path] = []
    for (scenario, design) in jobs:
        folder = run_folder(out, scenario, design)
        written += [folder / "timeseries.npz", folder / "run.json"]
    for scenario in study.scenarios:
        for name, data in figures[scenario.name].files.items():
            written.append(atomic_write_bytes(out / scenario.name / name, data))
    for name, data in once.items():
        written.append(atomic_write_bytes(out / name, data))
    table = MetricsTable(tuple(_row(row) for row in rows if row is not None))
    verdicts = [(claim.text, claim.resolved(readings).evaluate(table))
                for claim in study.claims]
    notes = [line for s in study.scenarios for line in figures[s.name].identical]
    stepwise: dict[str, str] = {}
    for scenario in study.scenarios:
        for label, note in figures[scenario.name].stepwise.items():
            stepwise.setdefault(label, note)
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
