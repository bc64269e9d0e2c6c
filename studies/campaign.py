"""Fault campaigns: thousands of flights of a spec (:mod:`studies.campaign_spec`), in compiled
batches, on Dask.

:func:`run_campaign` cuts the spec's flights into chunks (one design, ``chunk_size`` points:
:func:`studies.campaign_spec.chunks`), and runs each chunk as one task: the task builds the
vehicle and the design's control system once, and flies its points as one
:func:`simulation.batch.simulate_batch` (the whole loop as generated C) reducing each flight to
its row of ``results.csv`` at once, so a worker holds one flight's time series at a time. The
tasks go to (:func:`studies.execution.open_executor`, the execution layer of the studies too)

- the calling process, for ``workers=1`` (no cluster: nothing to start);
- a :class:`distributed.LocalCluster` of ``workers`` processes (one thread each) listening on
  127.0.0.1 only, with no dashboard unless asked;
- an existing Dask cluster, by its scheduler's address (``tcp://HOST:PORT``): what a user who
  outgrows one machine points the same campaign at. Dask ships the task arguments (plain data:
  the spec's TOML table, a design label, point indices) and the rows back by pickle, so the
  cluster must be a trusted one.

Every finished chunk is written atomically to ``DIR/chunks/<chunk>.csv``; a rerun of the same
spec (and engine) into the same ``DIR`` skips the chunks it finds, so an interrupted campaign
resumes, and the assembled ``results.csv`` is the same whatever the order or place the chunks
ran in. ``campaign.json`` records the spec, versions, engine, workers, wall time and flights
per second; the atlas figures show success and RMSE over the first axes.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import shutil
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from codegen.files import atomic_write_text
from codegen.provenance import package_versions
from controllers.base import CasadiController
from models.faults import FaultSchedule
from simulation.batch import simulate_batch
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.results import SimulationResult
from simulation.simulator import ENGINES

from .campaign_spec import CONTROL_RATE, CampaignSpec, chunks, parse_spec
from .execution import Executor, open_executor
from .metrics import loss_columns, run_metrics

__all__ = ["METRIC_COLUMNS", "CampaignPlan", "CampaignResult", "campaign_plan",
           "check_campaign_dir", "clear_campaign", "flight_row", "holds_campaign", "run_campaign",
           "run_chunk"]

#: The metric columns of ``results.csv`` after ``design`` and the axes.
METRIC_COLUMNS: tuple[str, ...] = (
    "completed", "lost_control_reason", "lost_control_at", "rmse_z", "rmse_phi", "rmse_theta",
    "rmse_psi", "max_u", "virtual_error_rms",
)
_DIGEST_FILE = "DIGEST"


@dataclass
class CampaignResult:
    """What :func:`run_campaign` did.

    Attributes
    ----------
    results
        ``results.csv``.
    summary
        ``campaign.json``.
    figures
        Atlas figures written.
    flights
        Flights in the campaign.
    flown
        Flights flown by this run (the rest were found finished).
    wall_s
        Wall time of this run, s (cluster start-up included).
    """

    results: Path
    summary: Path
    figures: list[Path] = field(default_factory=list)
    flights: int = 0
    flown: int = 0
    wall_s: float = 0.0


def flight_row(result: SimulationResult) -> dict[str, Any]:
    """The metric columns (:data:`METRIC_COLUMNS`) of one flight, as the studies' tables
    compute them (:func:`studies.metrics.run_metrics`, :func:`studies.metrics.loss_columns`).

    RMSEs are over the whole flight (what was flown of a lost one); ``max_u`` is the largest
    command the motors received (clipped to the actuator range); ``virtual_error_rms`` is NaN
    for a law that commands the motors.
    """
    metrics = run_metrics(result, fault_time=None, recovery_channel="theta", recovery_band=0.0)
    loss = loss_columns(result)
    return {
        "completed": loss["completed"],
        "lost_control_reason": loss["lost_control_reason"],
        "lost_control_at": loss["lost_control_at_s"],
        **{key: metrics[key] for key in METRIC_COLUMNS[3:]},
        "engine": result.metadata.get("engine", ""),
    }


@functools.lru_cache(maxsize=8)
def _context(source_json: str, design: str, plant: tuple[tuple[str, Any], ...]
             ) -> tuple[Any, ...]:
    # A worker flies many chunks of one campaign: the spec is checked and the control system
    # built (its CasADi forms, its compiled loop) once per process, design and plant.
    spec = parse_spec(json.loads(source_json))
    scenario = spec.scenario()
    vehicle = spec.plant_for(dict(plant)).build() if plant else scenario.vehicle.build()
    label = next(d for d in spec.design_objects() if d.label == design)
    controller = CasadiController(label.build_law(vehicle), 1.0 / CONTROL_RATE)
    system = FlightControlSystem(controller, label.build_allocator(vehicle))
    config = SimulationConfig(duration=scenario.duration, control_rate=CONTROL_RATE)
    return spec, spec.points(), scenario, vehicle, system, config


def run_chunk(source: Mapping[str, Any], design: str, indices: Sequence[int], engine: str,
              threads: int = 1) -> list[dict[str, Any]]:
    """Fly one chunk: ``design`` at the spec's points ``indices``; one row per flight.

    The task a worker runs (module-level and fed plain data, so Dask can ship it). Points of
    one plant fly as one batch. Rows hold ``point``, ``design``, the axes, the fault strings
    and :data:`METRIC_COLUMNS`.
    """
    text = json.dumps(source, sort_keys=True)
    points = _context(text, design, ())[1]
    groups: dict[tuple[tuple[str, Any], ...], list[int]] = {}
    for i in indices:
        groups.setdefault(tuple(sorted(points[i].plant.items())), []).append(i)
    rows: dict[int, dict[str, Any]] = {}
    for plant, members in groups.items():
        spec, _, scenario, vehicle, system, config = _context(text, design, plant)
        reference = scenario.build_reference()
        chosen = [points[i] for i in members]
        # Everything of the base scenario but its faults: disturbances, payload events and
        # parametric uncertainty fly in every flight of the campaign.
        disturbances = scenario.disturbance_set()
        parameters = scenario.parameter_schedule(vehicle)
        information = spec.information_for(vehicle)
        flights = [{"reference": reference,
                    "faults": FaultSchedule.from_text(point.faults, vehicle.n_motors),
                    "information": information, "loss": scenario.loss,
                    "disturbances": disturbances, "parameters": parameters}
                   for point in chosen]
        batch = simulate_batch(vehicle, system, config, flights, reduce=flight_row,
                               threads=threads, engine=engine)
        for point, metrics in zip(chosen, batch.values, strict=True):
            rows[point.index] = {"point": point.index, "design": design, **point.values,
                                 "faults": ";".join(point.faults), **metrics}
    return [rows[i] for i in indices]


def _columns(spec: CampaignSpec) -> list[str]:
    return ["point", "design", *spec.axis_names, "faults", *METRIC_COLUMNS, "engine"]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool | np.bool_):
        return str(bool(value))
    if isinstance(value, float | np.floating):
        return repr(float(value))  # shortest exact form: a resumed run writes the same bytes
    return str(value)


def _csv_text(rows: Iterable[Mapping[str, Any]], columns: Sequence[str]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    return buffer.getvalue()


def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _chunk_done(path: Path, columns: Sequence[str], expected: int,
                identity: Mapping[str, Any]) -> bool:
    """A chunk file that is whole (the campaign's header and one row per flight) and was
    flown as ``identity`` says (its ``.json`` beside it: spec digest, engine, versions), so a
    chunk of another spec or toolkit is never taken for this campaign's."""
    try:
        if json.loads(path.with_suffix(".json").read_text()) != identity:
            return False
    except (OSError, ValueError):
        return False
    try:
        with path.open(newline="") as handle:
            reader = csv.reader(handle)
            header = next(reader, None)
            n = sum(1 for _ in reader)
    except OSError:
        return False
    return header == list(columns) and n == expected


Task = tuple[str, str, tuple[int, ...]]  # (chunk id, design, point indices)


@dataclass(frozen=True)
class CampaignPlan:
    """What a run of a campaign into a directory would do (``campaign run --dry-run``).

    Attributes
    ----------
    points
        The spec's points.
    columns
        The columns of ``results.csv``.
    tasks
        Every chunk: ``(chunk id, design, point indices)``.
    todo
        The chunks not yet flown in the directory (with this spec, engine and versions).
    identity
        What a flown chunk records beside itself: spec digest, engine, package versions.
    """

    points: Sequence[Any]
    columns: Sequence[str]
    tasks: Sequence[tuple[str, str, tuple[int, ...]]]
    todo: Sequence[tuple[str, str, tuple[int, ...]]]
    identity: Mapping[str, Any]

    @property
    def flights_to_fly(self) -> int:
        """Flights of the chunks not yet flown."""
        return sum(len(indices) for _, _, indices in self.todo)


def check_campaign_dir(spec: CampaignSpec, out_dir: str | Path, engine: str = "fused"
                       ) -> None:
    """Refuse an unknown engine or an ``out_dir`` holding another spec's or engine's chunks
    (without listing anything: the check before a long run).

    Raises
    ------
    ValueError
        Naming the engine or the directory.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    chunk_dir = Path(out_dir) / "chunks"
    stamp = chunk_dir / _DIGEST_FILE
    if stamp.exists() and stamp.read_text() != f"{spec.digest()} {engine}\n":
        raise ValueError(f"{chunk_dir} holds the chunks of another campaign (its spec or engine "
                         "differ); choose another --out, or --force to start it afresh")


def campaign_plan(spec: CampaignSpec, out_dir: str | Path, engine: str = "fused"
                  ) -> CampaignPlan:
    """The chunks of ``spec`` and which of them ``out_dir`` still lacks; nothing is written.

    Raises
    ------
    ValueError
        For an unknown engine or an ``out_dir`` holding the chunks of another spec or engine.
    """
    check_campaign_dir(spec, out_dir, engine)
    chunk_dir = Path(out_dir) / "chunks"
    points = spec.points()
    columns = _columns(spec)
    tasks = chunks(spec, points)
    identity = json.loads(json.dumps({"spec": spec.digest(), "engine": engine,
                                      "versions": package_versions()}))
    todo = [(cid, design, idx) for cid, design, idx in tasks
            if not _chunk_done(chunk_dir / f"{cid}.csv", columns, len(idx), identity)]
    return CampaignPlan(points, columns, tasks, todo, identity)


def holds_campaign(out_dir: str | Path) -> bool:
    """Whether ``out_dir`` holds a campaign's results (``campaign.json`` or ``chunks/``)."""
    out = Path(out_dir)
    return (out / "campaign.json").exists() or (out / "chunks").is_dir()


def clear_campaign(out_dir: str | Path) -> None:
    """Remove a campaign's results from ``out_dir`` (``campaign run --force``): its chunks,
    ``results.csv``, ``campaign.json`` and ``figures/``; nothing else.

    Raises
    ------
    ValueError
        If ``out_dir`` holds files but no campaign (no ``campaign.json`` and no
        ``chunks/``).
    """
    out = Path(out_dir)
    if not out.exists() or not any(out.iterdir()):  # nothing to clear
        return
    if not holds_campaign(out):
        raise ValueError(f"{out} holds no campaign (no campaign.json, no chunks/); --force "
                         "removes only a campaign's results")
    for name in ("chunks", "figures"):
        if (out / name).is_dir():
            shutil.rmtree(out / name)
    for name in ("results.csv", "campaign.json"):
        (out / name).unlink(missing_ok=True)


def run_campaign(spec: CampaignSpec, out_dir: str | Path, *, workers: int = 1,
                 scheduler: str | None = None, engine: str = "fused",
                 dashboard: bool = False, progress: bool = True,
                 figures: bool = True, executor: Executor | None = None) -> CampaignResult:
    """Run (or resume) the campaign ``spec`` into ``out_dir``.

    Parameters
    ----------
    spec
        A checked spec (:func:`studies.campaign_spec.load_spec`).
    out_dir
        Results directory: ``results.csv``, ``campaign.json``, ``figures/``, ``chunks/``.
    workers
        Local worker processes (1: in this process, no cluster).
    scheduler
        Address of an existing Dask scheduler (``tcp://HOST:PORT``); overrides ``workers``.
    engine
        ``"fused"`` (generated-C loop; a design that cannot be fused flies stepwise, and its
        rows say so in ``engine``) or ``"stepwise"``.
    dashboard
        Start the local cluster's dashboard (127.0.0.1:8787).
    progress
        Show a progress bar of finished flights.
    figures
        Write the atlas figures.
    executor
        An executor already open (:func:`studies.execution.open_executor`, shared with other
        work); overrides ``workers``, ``scheduler`` and ``dashboard``, and is left open.

    Raises
    ------
    ValueError
        For an unknown engine, ``workers < 1``, or an ``out_dir`` holding the chunks of
        another spec or engine (found before anything runs).
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    start = time.perf_counter()
    plan = campaign_plan(spec, out_dir, engine)
    out = Path(out_dir)
    chunk_dir = out / "chunks"
    chunk_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(chunk_dir / _DIGEST_FILE, f"{spec.digest()} {engine}\n")

    columns, tasks, todo = plan.columns, plan.tasks, plan.todo
    identity = plan.identity
    total = spec.n_flights
    done_before = total - plan.flights_to_fly
    own = executor is None
    tag = f"{spec.digest()[:16]}-{engine}"
    if not todo:
        executor = None
    elif executor is None:  # connect (or start the cluster) first: an unreachable scheduler
        # fails at once. Keys name the campaign (spec digest and engine) and the chunk: a
        # chunk resubmitted to a shared cluster is the same task.
        if workers > len(todo) and scheduler is None:
            # More workers than chunks would idle (and each costs a process start-up); one
            # chunk flies in this process.
            if progress:
                tqdm.write(f"campaign: {workers} workers capped at the {len(todo)} chunk(s) to "
                           "fly", file=sys.stderr)
            workers = len(todo)
        executor = open_executor(workers, scheduler, dashboard=dashboard, tag=tag)
    bar = tqdm(total=total, initial=done_before, disable=not progress, desc="campaign",
               unit="flight", mininterval=0.5)
    flown = 0
    try:
        if executor is not None:
            source = dict(spec.source)
            for cid, design, indices in todo:
                executor.submit(f"{tag}-{cid}", run_chunk, source, design, indices, engine)
            for key, rows in executor.completed():
                cid = key.removeprefix(f"{tag}-")
                atomic_write_text(chunk_dir / f"{cid}.csv", _csv_text(rows, columns))
                # Written last: a chunk counts as flown only with its identity beside it.
                atomic_write_text(chunk_dir / f"{cid}.json", json.dumps(identity) + "\n")
                flown += len(rows)
                bar.update(len(rows))
    finally:
        bar.close()
        if executor is not None and own:
            executor.close()
    wall = time.perf_counter() - start

    rows = _assemble(spec, tasks, chunk_dir)
    results = atomic_write_text(out / "results.csv", _csv_text(rows, columns))
    written: list[Path] = []
    if figures:
        from .campaign_figures import atlas_figures

        written = atlas_figures(spec, rows, out / "figures")
    engines = sorted({row["engine"] for row in rows})
    run = {"where": executor.description if executor is not None else "nothing to run",
           "workers": executor.workers if executor is not None else 0,
           "flown_this_run": flown, "resumed_flights": done_before,
           "wall_time_s": round(wall, 3),
           "flights_per_s": round(flown / wall, 3) if flown and wall > 0 else None,
           "versions": package_versions()}
    runs = [*_earlier_runs(out / "campaign.json", spec.digest(), engine), run]
    # The record is that of the last run that flew something (a rerun that found everything
    # finished keeps it, and is listed under "runs").
    flying = next((r for r in reversed(runs) if r["flown_this_run"]), run)
    summary = {
        "spec": spec.source,
        "spec_sha256": spec.digest(),
        "engine": engine,
        "engines_used": engines,
        **{key: flying[key] for key in ("where", "workers", "flown_this_run",
                                        "resumed_flights")},
        "flights": total,
        "chunks": len(tasks),
        "chunk_size": spec.chunk_size,
        "wall_time_s": flying["wall_time_s"],
        "flights_per_s": flying["flights_per_s"],
        "completed_fraction": (sum(r["completed"] == "True" for r in rows) / len(rows)
                               if rows else None),
        "versions": flying["versions"],
        "runs": runs,
    }
    path = atomic_write_text(out / "campaign.json", json.dumps(summary, indent=2) + "\n")
    return CampaignResult(results=results, summary=path, figures=written, flights=total,
                          flown=flown, wall_s=wall)


def _earlier_runs(path: Path, digest: str, engine: str) -> list[dict[str, Any]]:
    """The runs recorded in an earlier ``campaign.json`` of the same spec and engine (a
    record without ``runs``, from before they were listed, counts as one run)."""
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return []
    if not isinstance(record, dict) or record.get("spec_sha256") != digest or \
            record.get("engine") != engine:
        return []
    runs = record.get("runs")
    if isinstance(runs, list):
        return [r for r in runs if isinstance(r, dict) and "flown_this_run" in r]
    keys = ("where", "workers", "flown_this_run", "resumed_flights", "wall_time_s",
            "flights_per_s", "versions")
    return [{k: record.get(k) for k in keys}] if "flown_this_run" in record else []


def _assemble(spec: CampaignSpec, tasks: Sequence[Task],
              chunk_dir: Path) -> list[dict[str, str]]:
    """All rows, ordered by point, then by the spec's design order."""
    order = {design: i for i, design in enumerate(spec.designs)}
    rows = []
    for cid, _, _ in tasks:
        rows += _read_csv(chunk_dir / f"{cid}.csv")
    rows.sort(key=lambda r: (int(r["point"]), order[r["design"]]))
    return rows
