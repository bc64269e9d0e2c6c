"""Command line of rotorftc: ``rotorftc demo``, ``rotorftc study list|run``,
``rotorftc codegen allocation``, ``rotorftc campaign run`` (fault campaigns on Dask,
``studies.campaign``), ``rotorftc fdd train|evaluate`` (the Chapter 5 fault estimators,
``studies.fdd_commands``) and ``rotorftc analyse boundary-layer`` (stability of a
sliding-mode law inside its boundary layer with the motor lag, and the predicted limit cycle;
``controllers.analysis``)."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from uuid import uuid4

from allocation.registry import CASADI_METHODS, HEALTH_STAGE_METHODS
from controllers.readings import BOUNDARY_LAYER

from .command_line import CommandError, OneLineParser, number, output_directory, positive_int
from .fdd_commands import add_fdd_parser, run_fdd
from .readings import READINGS, parse_readings
from .registry import STUDIES, get_study
from .runner import PARALLEL_FROM_RUNS, STUDY_ENGINE
from .study import Study
from .vehicle_commands import add_vehicle_parser, run_vehicle

__all__ = ["main"]

#: The headline study that ``rotorftc demo`` (and ``make demo``) runs.
DEMO_STUDIES = ("ch6-case2", "ch6-allocators")

#: Vehicles of ``rotorftc codegen allocation``.
CODEGEN_VEHICLES = ("octorotor", "qball_x4")


def _run_and_report(names: Sequence[str], out: Path, quick: bool,
                    engine: str = STUDY_ENGINE, readings: dict[str, str] | None = None, *,
                    workers: int = 1, scheduler: str | None = None, auto: bool = False) -> None:
    from .execution import open_executor

    # One executor for all the studies: a local cluster is started once, at the first study
    # that uses it (with ``auto``, a study with a few runs flies them here).
    with open_executor(workers, scheduler, tag=f"study-{uuid4().hex}") as executor:
        if not executor.in_process:  # started only for a study with enough runs
            print(f"parallel runs: {executor.description}", file=sys.stderr)
            if auto and any(_planned_runs(get_study(name)) >= PARALLEL_FROM_RUNS
                            for name in names):
                # A first small study flies here while the workers start (the demo's
                # ch6-case2 before ch6-allocators).
                executor.prepare()
        for name in names:
            start = time.perf_counter()
            written = get_study(name).run(out, quick=quick, engine=engine, readings=readings,
                                          executor=executor, workers=None if auto else workers)
            for path in written:
                if path.name == "metrics.md":
                    print(f"\n## {name}\n")
                    print(path.read_text())
            figures = [p for p in written if p.suffix == ".png"]
            print("figures:")
            for path in figures:
                print(f"  {path}")
            print(f"{name}: {time.perf_counter() - start:.1f} s")


def _planned_runs(study: Study) -> int:
    """The runs of a comparison study (scenarios times designs; 0 for a study with its own
    runner), stored ones included."""
    return 0 if study.runner is not None else len(study.scenarios) * len(study.designs)


def _workers(text: str | None, scheduler: str | None) -> int:
    """``--workers``: a positive integer, the usable cores if None; more than the usable
    cores is capped at them (one line on stderr), and it is ignored with ``--scheduler``."""
    from .execution import usable_cores

    cores = usable_cores()
    if text is None:
        return 1 if scheduler is not None else cores
    workers = positive_int("--workers", text)
    if scheduler is not None:
        print(f"rotorftc: --workers {workers} ignored: the cluster at {scheduler} has its own "
              "workers", file=sys.stderr)
        return 1
    if workers > cores:
        print(f"rotorftc: --workers {workers} capped at the {cores} usable cores",
              file=sys.stderr)
        return cores
    return workers


def _scheduler(text: str | None) -> str | None:
    """``--scheduler``: an address like ``tcp://HOST:PORT``, checked before any work."""
    if text is None:
        return None
    scheme, _, rest = text.partition("://")
    host, _, port = rest.rpartition(":")
    if scheme not in ("tcp", "tls", "inproc", "ucx") or not host or not port.isdigit():
        raise CommandError(f"--scheduler must be an address like tcp://HOST:PORT, got "
                           f"{text!r}")
    return text


def _add_execution(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument("--workers", default=None,
                        help=f"local Dask worker processes that fly the {what} (default: the "
                        "usable cores, or this process for a study of a few runs; 1: in this "
                        "process, no cluster)")
    parser.add_argument("--scheduler", default=None,
                        help="address of an existing Dask scheduler, tcp://HOST:PORT (it must "
                        "be a trusted cluster: Dask ships tasks and results by pickle)")


def _codegen_allocation(vehicle: str, method: str, out: Path, float32: bool,
                        health_stage: bool = False) -> int:
    from allocation.codegen import generate_allocation_code
    from models.vehicle import coaxial_octorotor_vehicle, qball_x4
    from models.vehicle_file import load_vehicle

    builders = {"octorotor": coaxial_octorotor_vehicle, "qball_x4": qball_x4}
    built = builders[vehicle]() if vehicle in builders else load_vehicle(vehicle)
    written = generate_allocation_code(built, method, out, float32=float32,
                                       health_stage=health_stage)
    for path in written:
        print(path)
    return 0


def _boundary_layer_request(args: argparse.Namespace) -> dict:
    """The checked arguments of ``analyse boundary-layer``, before any work."""
    from controllers.analysis import ANALYSIS_VEHICLES, analysed_bandwidth, boundary_layer_law

    try:
        spec = boundary_layer_law(args.controller)
    except ValueError as exc:
        raise CommandError(str(exc)) from None
    bandwidth = number("--bandwidth", args.bandwidth, unit="rad/s")
    rate = number("--control-rate", args.control_rate, unit="Hz")
    vehicle = args.vehicle if args.vehicle is not None else spec.vehicle
    if vehicle not in ANALYSIS_VEHICLES:
        raise CommandError(f"unknown vehicle {vehicle!r}; known: {', '.join(ANALYSIS_VEHICLES)}")
    try:
        analysed_bandwidth(bandwidth)
    except ValueError as exc:
        raise CommandError(f"--{exc}") from None
    return {"law": spec.name, "vehicle": vehicle, "bandwidth": bandwidth,
            "drag": not args.without_drag, "discrete": args.discrete, "period": 1.0 / rate,
            "boundary_layer": args.boundary_layer, "form": args.format}


def _analyse_boundary_layer(law: str, vehicle: str, bandwidth: float, drag: bool,
                            discrete: bool, period: float, boundary_layer: str,
                            form: str = "text") -> int:
    from controllers.analysis import analysis_vehicle, boundary_layer_stability

    report = boundary_layer_stability(
        law, analysis_vehicle(vehicle, drag=drag), bandwidth,
        time_domain="discrete" if discrete else "continuous", control_period=period,
        boundary_layer=boundary_layer)
    print(json.dumps(report.to_dict(), indent=2) if form == "json" else report.to_text())
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``rotorftc`` console script.

    Errors are one line on stderr (``rotorftc: ...``) with exit status 2, found before any
    long work starts; Ctrl-C prints ``rotorftc: interrupted`` and exits with 130, leaving the
    previous complete results in place (every file is written atomically), also when a
    clean-up fails on the way out (the line then names that error).
    """
    args = _parser().parse_args(argv)
    from .execution import keep_freed_memory

    keep_freed_memory()
    try:
        return _dispatch(args)
    except KeyboardInterrupt:
        return _interrupted()
    except Exception as exc:
        if _after_interrupt(exc):
            return _interrupted(exc)
        if not isinstance(exc, (CommandError, ValueError)):
            raise
        print(f"rotorftc: {exc}", file=sys.stderr)
        return 2


def _interrupted(during: BaseException | None = None) -> int:
    """Report a Ctrl-C (and the clean-up error raised while it unwound, if any): exit 130."""
    detail = "" if during is None else \
        f" (while cleaning up: {type(during).__name__}: {during})"
    print(f"rotorftc: interrupted{detail}", file=sys.stderr)
    return 128 + signal.SIGINT


def _after_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` was raised while a Ctrl-C unwound the work (a clean-up that failed on
    the way, e.g. a cluster's connections cut): the user's interrupt, not an error to report.
    Both links of the chain are followed (``raise ... from`` and the exception being
    handled)."""
    seen: set[int] = set()
    stack: list[BaseException] = [exc]
    while stack:
        cause = stack.pop()
        if id(cause) in seen:
            continue
        if isinstance(cause, KeyboardInterrupt):
            return True
        seen.add(id(cause))
        stack.extend(c for c in (cause.__cause__, cause.__context__) if c is not None)
    return False


def _parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="rotorftc", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the headline study and print its tables")
    demo.add_argument("--out", default="results", help="results directory")
    _add_execution(demo, "runs")
    study = sub.add_parser("study", help="list or run studies")
    study_sub = study.add_subparsers(dest="action", required=True)
    study_sub.add_parser("list", help="list the studies")
    study_sub.add_parser("readings", help="list the readings of the thesis a study can be "
                         "flown under (--reading KEY=VALUE), their values and defaults")
    run = study_sub.add_parser(
        "run", help="run a study (or all), resuming the runs an earlier call into the same "
        "--out left")
    run.add_argument("name", nargs="?", default=None, help="a study of 'rotorftc study list'")
    run.add_argument("--all", action="store_true", help="run every study, in the order of "
                     "'rotorftc study list'")
    run.add_argument("--out", default="results", help="results directory")
    run.add_argument("--quick", action="store_true", help="shortened run (for checks)")
    run.add_argument("--engine", choices=("fused", "stepwise"), default=STUDY_ENGINE,
                     help="fused (default): the whole loop in generated C, a design that does "
                     "not fuse flies stepwise; stepwise: the Python loop. The engine changes "
                     "the speed only: the results are the same to round-off")
    _add_execution(run, "runs")
    run.add_argument("--reading", action="append", default=[], metavar="KEY=VALUE",
                     help="a reading of the thesis other than the study's default (repeatable; "
                     "'rotorftc study readings' lists them), e.g. boundary_layer=clip")
    codegen = sub.add_parser("codegen", help="write standalone C code")
    codegen_sub = codegen.add_subparsers(dest="target", required=True)
    alloc = codegen_sub.add_parser(
        "allocation", help="a generated allocator: C source, header, README, example build")
    alloc.add_argument("--vehicle", default="octorotor",
                       help=f"{' or '.join(CODEGEN_VEHICLES)}, or a vehicle file (.toml; "
                       "default octorotor)")
    alloc.add_argument("--method", choices=CASADI_METHODS, default="rpi")
    alloc.add_argument("--out", required=True, help="output directory")
    alloc.add_argument("--float32", action="store_true", help="single-precision code")
    alloc.add_argument("--health-stage", action="store_true",
                       help="split at the health (wls): <name>_health(l_c) -> gamma when the "
                       "health changes, <name>_call(..., gamma) every period")
    analyse = sub.add_parser("analyse", help="analyse a control law")
    analyse_sub = analyse.add_subparsers(dest="analysis", required=True)
    layer = analyse_sub.add_parser(
        "boundary-layer", help="per-channel stability inside the boundary layer with the motor "
        "lag: bandwidth limit, largest stable Kc3/Phi, predicted limit cycle")
    layer.add_argument("--controller", required=True,
                       help="a sliding-mode law: asmc, nsmc, asmca, nsmca, ...")
    layer.add_argument("--bandwidth", required=True,
                       help="motor bandwidth, rad/s (1e-3 to 1e6; with --discrete the output "
                       "states RK4's limit, 2785 rad/s at 1 kHz)")
    layer.add_argument("--format", choices=("text", "json"), default="text",
                       help="output format (default text)")
    layer.add_argument("--vehicle", help="qball_x4 or octorotor (default: the law's thesis "
                       "plant, qball_x4 for Chapter 3, octorotor for Chapter 6)")
    layer.add_argument("--without-drag", action="store_true",
                       help="remove the assumed drag: the design model with the motor lag")
    layer.add_argument("--discrete", action="store_true",
                       help="the sampled loop the simulator flies (law and RK4 plant step)")
    layer.add_argument("--control-rate", default="1000",
                       help="control rate, Hz (sets the law's dt; default 1000)")
    layer.add_argument("--boundary-layer", choices=tuple(BOUNDARY_LAYER.values),
                       default=BOUNDARY_LAYER.default,
                       help="reading of the boundary layer: ratio, kc3 sat(sigma/Phi) (in-layer "
                       "gain kc3/Phi), or clip, kc3 clip(sigma, -Phi, Phi) (in-layer gain kc3); "
                       f"default {BOUNDARY_LAYER.default}")
    campaign = sub.add_parser("campaign", help="fault campaigns: thousands of flights on Dask")
    campaign_sub = campaign.add_subparsers(dest="campaign_action", required=True)
    crun = campaign_sub.add_parser(
        "run", help="run (or resume) the campaign of a TOML spec: results.csv, campaign.json, "
        "atlas figures")
    crun.add_argument("spec", help="campaign spec (TOML; see studies.campaign_spec)")
    crun.add_argument("--out", required=True, help="results directory (rerun to resume)")
    _add_execution(crun, "chunks")
    crun.add_argument("--engine", choices=("fused", "stepwise"), default="fused",
                      help="fused: the whole loop as generated C (default)")
    crun.add_argument("--dashboard", action="store_true",
                      help="start the local cluster's dashboard on 127.0.0.1:8787")
    crun.add_argument("--dry-run", action="store_true",
                      help="check the spec and say what would be flown (points, designs, "
                      "chunks, how many are already finished in --out); fly nothing")
    crun.add_argument("--force", action="store_true",
                      help="remove the campaign results already in --out (chunks, "
                      "results.csv, campaign.json, figures) and start afresh")
    add_fdd_parser(sub)
    add_vehicle_parser(sub)
    return parser


def _campaign_request(args: argparse.Namespace) -> dict:
    """The checked arguments of ``campaign run``, before any work."""
    from .campaign import check_campaign_dir, holds_campaign
    from .campaign_spec import load_spec

    spec = load_spec(args.spec)
    scheduler = _scheduler(args.scheduler)
    workers = _workers(args.workers, scheduler)
    if scheduler is not None:
        if args.dashboard:
            raise CommandError("--dashboard starts a local cluster's dashboard; it cannot be "
                               "used with --scheduler")
    if args.dry_run and args.force:
        raise CommandError("--dry-run flies nothing and --force removes results: give one")
    existed = Path(args.out).expanduser().exists()
    # A dry run writes nothing, not even the directory.
    out = Path(args.out).expanduser() if args.dry_run else output_directory(args.out)
    if not args.force:
        check_campaign_dir(spec, out, args.engine)  # another spec's chunks: refused now
    elif existed and not holds_campaign(out):
        raise CommandError(f"{out} holds no campaign (no campaign.json, no chunks/); --force "
                           "removes only a campaign's results")
    return {"spec": spec, "out_dir": out, "workers": workers, "scheduler": scheduler,
            "engine": args.engine, "dashboard": args.dashboard, "dry_run": args.dry_run,
            "force": args.force}


def _campaign(request: dict) -> int:
    from .campaign import campaign_plan, clear_campaign, run_campaign
    from .execution import open_executor

    request = dict(request)
    dry_run, force = request.pop("dry_run", False), request.pop("force", False)
    spec = request["spec"]
    print(f"campaign {spec.base}: {spec.n_points} points x {len(spec.designs)} designs = "
          f"{spec.n_flights} flights")
    if dry_run:
        plan = campaign_plan(spec, request["out_dir"], request["engine"])
        finished = spec.n_flights - plan.flights_to_fly
        where = (f"scheduler {request['scheduler']}" if request["scheduler"] is not None
                 else f"{min(request['workers'], max(len(plan.todo), 1))} worker(s)")
        print(f"{len(plan.tasks)} chunks of up to {spec.chunk_size} flights; "
              f"{len(plan.todo)} chunks ({plan.flights_to_fly} flights) to fly, {finished} "
              f"flights found finished in {request['out_dir']}; would fly on {where}, "
              f"{request['engine']} engine, {spec.scenario().duration:g} s each; "
              f"nothing flown (--dry-run)")
        return 0
    if force and request["scheduler"] is not None:
        # Connected first: an unreachable scheduler must not cost the results it would clear.
        with open_executor(scheduler=request["scheduler"]) as executor:
            clear_campaign(request["out_dir"])
            result = run_campaign(**request, executor=executor)
    else:
        if force:
            clear_campaign(request["out_dir"])
        result = run_campaign(**request)
    summary = json.loads(result.summary.read_text())
    rate = summary["flights_per_s"]
    print(f"{result.flights} flights ({result.flown} flown now, "
          f"{result.flights - result.flown} found finished) in {result.wall_s:.1f} s"
          + (f", {rate:g} flights/s" if rate and result.flown else "")
          + f" on {summary['runs'][-1]['where']}")
    for path in (result.results, result.summary, *result.figures):
        print(path)
    return 0


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "fdd":
        return run_fdd(args)
    if args.command == "vehicle":
        return run_vehicle(args)
    if args.command == "campaign":
        return _campaign(_campaign_request(args))
    if args.command == "analyse":
        return _analyse_boundary_layer(**_boundary_layer_request(args))
    if args.command == "demo":
        scheduler = _scheduler(args.scheduler)
        workers = _workers(args.workers, scheduler)
        _run_and_report(DEMO_STUDIES, output_directory(args.out), quick=False,
                        workers=workers, scheduler=scheduler, auto=args.workers is None)
        return 0
    if args.command == "codegen":
        if args.vehicle not in CODEGEN_VEHICLES and not args.vehicle.endswith(".toml"):
            raise CommandError(f"--vehicle must be {' or '.join(CODEGEN_VEHICLES)} or a "
                               f"vehicle file (.toml), got {args.vehicle!r}")
        if args.vehicle.endswith(".toml"):
            from models.vehicle_file import read_vehicle_file

            read_vehicle_file(args.vehicle).build()  # a bad file fails before any output
        if args.health_stage and args.method not in HEALTH_STAGE_METHODS:
            raise CommandError(f"--health-stage needs a method whose form splits at the health "
                               f"({', '.join(HEALTH_STAGE_METHODS)}), got {args.method!r}")
        return _codegen_allocation(args.vehicle, args.method,
                                   output_directory(args.out, "generated code"), args.float32,
                                   args.health_stage)
    if args.action == "list":
        for study_ in STUDIES.values():
            print(f"{study_.name}\n    {study_.description}")
        return 0
    if args.action == "readings":
        for reading in READINGS.values():
            print(f"{reading.key} (default {reading.default})")
            for value, meaning in reading.values.items():
                print(f"    {value}: {meaning}")
            print(f"    thesis: {reading.thesis}")
            if reading.why_default:
                print(f"    default because: {reading.why_default}")
        return 0
    # An unknown study, reading, value or option fails before the output is touched.
    if args.all == (args.name is not None):
        raise CommandError("give a study name or --all (not both)")
    if args.all and args.reading:
        raise CommandError("--reading applies to one study; it cannot be used with --all")
    names = list(STUDIES) if args.all else [args.name]
    readings = (None if args.all
                else get_study(args.name).resolve_readings(parse_readings(args.reading)))
    scheduler = _scheduler(args.scheduler)
    workers = _workers(args.workers, scheduler)
    _run_and_report(names, output_directory(args.out), args.quick, args.engine, readings,
                    workers=workers, scheduler=scheduler, auto=args.workers is None)
    return 0


if __name__ == "__main__":
    sys.exit(main())
