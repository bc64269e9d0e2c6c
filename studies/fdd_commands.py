"""``rotorftc fdd``: train the Chapter 5 estimator bank, compare training seeds, and evaluate a
fault estimator.

``rotorftc fdd train --out MODEL_DIR [--quick] [--seed N] [--data-cache DIR] [OPTIONS]``
    Flies (or reuses, from the cache) the training data of :mod:`studies.fdd_data`, trains the
    four networks with the EKF of :mod:`estimation.ekf_training` (progress bars) and writes
    ``weights.npz`` and ``model.json`` atomically (:func:`estimation.fdd_model.save_model`).
    ``--quick``: :meth:`~studies.fdd_data.DataSettings.quick` data and
    :meth:`~estimation.ekf_training.TrainingSettings.quick` training. ``--seed`` seeds both
    the data and the initial weights; the shipped model (``estimation/data/fdd_default``) is
    ``fdd train --seed`` of the seed recorded in its ``model.json``. The options
    (:data:`TRAIN_OPTIONS`) change the thesis' settings: ``--flights N`` and
    ``--flight-duration S`` (the data size, 18 flights of 12 s), ``--actuator-noise
    thesis|none`` (Section 5.4.1), ``--dead-zone A`` (the update rule ``|alpha| > A`` of
    Algorithm 1, 0.05), ``--schedule geometric|linear`` (the annealing of Section 5.4.3),
    ``--epochs N`` (200) and ``--points N`` (8000).

``rotorftc fdd seeds --seeds 0..4 --out DIR [--quick] [--data-cache DIR] [OPTIONS]``
    Trains one bank per seed (``DIR/seed_<n>/``, with the options of ``train``; a model
    already there with the same settings is reused) and evaluates each on the scenarios of
    ``ch5-estimation`` (:func:`seed_table`): one adaptive-SMC flight per scenario, every bank
    replayed on it. Writes ``DIR/seeds.csv`` (per seed and scenario the estimation metrics of
    :func:`studies.ch5.estimation_row_values` and the mean of every motor's
    ``rmse_after_settle``), ``DIR/seeds_summary.csv`` and ``DIR/seeds.md`` (mean, std, min
    and max over the seeds), and ``DIR/seeds.json`` with the median seed by
    :data:`SEED_CRITERION`. ``--ship DIR2`` copies the median seed's model there with the
    comparison recorded in its ``model.json`` (``seed_selection``).

``rotorftc fdd evaluate [--fault SPEC ...] --out DIR [OPTIONS]``
    (options ``--model MODEL_DIR``, ``--duration T``, ``--estimator
    rnn|kalman-oracle|kalman-fair``, ``--loop active|passive``, ``--actuator-noise
    thesis|none``). Flies the Qball-X4 of the Chapter 5 studies (8 N, 15 rad/s motors, sensor
    and actuator noise, pitch steps) with the faults (:func:`models.faults.parse_fault`
    syntax), the active FTC (5-20) told the estimate (``--loop passive``: the adaptive SMC
    without fault information, the estimator only watching), and writes ``DIR/estimates.csv``
    (``t``, ``true_1`` .. ``true_4``, ``est_1`` .. ``est_4``), ``DIR/metrics.json`` (per motor
    ``"1"`` .. ``"4"``: ``rmse_after_settle``, ``detection_delay_s``, ``false_alarm`` and the
    other metrics of :func:`estimation.metrics.estimation_metrics`; NaN as null) and
    ``DIR/estimates.png`` (true against estimated effectiveness). Without ``--model`` it uses
    the shipped model. The Kalman filters (:data:`studies.ch5.ESTIMATORS`): ``kalman-oracle``
    (the plant's own model and noise) and ``kalman-fair`` (a model 10 % off, a guessed
    actuator noise).

Every argument is checked before any long work: a bad one is one line on stderr
(``rotorftc: ...``) and exit status 2 (:func:`studies.cli.main`).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import statistics
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from codegen import atomic_write_text
from models.faults import FaultSchedule
from simulation.flight import SimulationConfig

from .command_line import number, output_directory, positive_int

__all__ = ["MAX_DURATION", "SEED_CRITERION", "SEED_METRICS", "TRAIN_OPTIONS", "add_fdd_parser",
           "evaluate", "median_seed", "parse_seeds", "run_fdd", "seed_summary", "seed_table",
           "seeds", "train", "training_settings"]

#: Longest ``--duration`` accepted, s (a flight of 10 minutes at 1 kHz).
MAX_DURATION = 600.0


class FddError(ValueError):
    """A bad ``fdd`` argument: reported by ``rotorftc`` as one line, exit status 2."""


def add_fdd_parser(sub: Any) -> None:
    """Add the ``fdd`` command and its ``train`` and ``evaluate`` actions to ``sub``."""
    fdd = sub.add_parser("fdd", help="train the Chapter 5 RNN estimator bank, evaluate an "
                         "estimator")
    actions = fdd.add_subparsers(dest="fdd_action", required=True)
    train_ = actions.add_parser(
        "train", help="fly the training data (or reuse it), train the four networks, write "
        "weights.npz and model.json")
    train_.add_argument("--out", required=True, help="model directory")
    train_.add_argument("--force", action="store_true",
                        help="replace a model already in --out")
    train_.add_argument("--quick", action="store_true",
                        help="small data and short training (for checks)")
    train_.add_argument("--seed", default="0",
                        help="seed of the data and of the initial weights (default 0)")
    train_.add_argument("--data-cache", default=None,
                        help="where the training data are cached (default: the rotorftc cache)")
    _add_training_options(train_)
    seeds_ = actions.add_parser(
        "seeds", help="train one bank per seed, evaluate each on the ch5-estimation scenarios, "
        "write the mean and spread and the median seed")
    seeds_.add_argument("--seeds", default="0..4",
                        help="seeds: A..B (inclusive) or a comma list (default 0..4)")
    seeds_.add_argument("--out", required=True, help="output directory")
    seeds_.add_argument("--quick", action="store_true",
                        help="small data, short training and the quick scenarios (for checks)")
    seeds_.add_argument("--data-cache", default=None,
                        help="where the training data are cached (default: the rotorftc cache)")
    seeds_.add_argument("--ship", default=None, metavar="MODEL_DIR",
                        help="copy the median seed's model there, the comparison recorded in "
                        "its model.json")
    _add_training_options(seeds_)
    ev = actions.add_parser(
        "evaluate", help="fly the Qball-X4 with faults and a fault estimator: estimates.csv, "
        "metrics.json, estimates.png")
    ev.add_argument("--model", default=None, help="model directory (default: the shipped one)")
    ev.add_argument("--fault", action="append", default=[], metavar="SPEC",
                    help="a fault, e.g. loe:motor=1,loss=0.25,start=5,end=20 (repeatable; "
                    "none: a fault-free flight, the false-alarm check)")
    ev.add_argument("--duration", default="30",
                    help=f"flight length, s (default 30, at most {MAX_DURATION:g})")
    ev.add_argument("--estimator", default="rnn",
                    help="rnn (default), kalman-oracle or kalman-fair")
    ev.add_argument("--loop", default="active",
                    help="active (default: the FTC is told the estimate) or passive")
    ev.add_argument("--actuator-noise", default=None,
                    help="thesis (default: Section 5.4.1's noise on the actuators) or none")
    ev.add_argument("--out", required=True, help="output directory")


#: The training options of ``fdd train`` and ``fdd seeds``: option, help.
TRAIN_OPTIONS: Mapping[str, str] = {
    "--flights": "training flights (default 18; quick 3)",
    "--flight-duration": "length of each training flight, s (default 12; quick 10)",
    "--actuator-noise": "thesis (default: Section 5.4.1's noise on the actuators) or none",
    "--dead-zone": "update only when |alpha| exceeds it (Algorithm 1 line 13; default 0.05)",
    "--schedule": "annealing schedule: geometric (default) or linear",
    "--epochs": "training epochs (default 200; quick 12)",
    "--points": "training points per network (default 8000; quick 1500)",
}


def _add_training_options(parser: Any) -> None:
    for option, text in TRAIN_OPTIONS.items():
        parser.add_argument(option, default=None, help=text)
    parser.add_argument("--reading", action="append", default=[], metavar="KEY=VALUE",
                        help="a reading of the law that flies the training flights (ASMC5's "
                             "boundary_layer, psi_adaptation; repeatable; default: the "
                             "defaults, 'rotorftc study readings' lists them)")


def run_fdd(args: argparse.Namespace) -> int:
    """Dispatch ``rotorftc fdd``: check every argument, then do the work."""
    if args.fdd_action == "train":
        return train(**_train_request(args))
    if args.fdd_action == "seeds":
        return seeds(**_seeds_request(args))
    return evaluate(**_evaluate_request(args))


# --------------------------------------------------------------------------------------------
# train
# --------------------------------------------------------------------------------------------


def _seed(text: str) -> int:
    try:
        seed = int(text)
    except ValueError:
        raise FddError(f"--seed must be a non-negative integer, got {text!r}") from None
    if seed < 0:
        raise FddError(f"--seed must be a non-negative integer, got {text!r}")
    return seed


def _choice(option: str, text: str, valid: Sequence[str]) -> str:
    if text not in valid:
        raise FddError(f"{option} must be one of {', '.join(valid)}, got {text!r}")
    return text


def _training_changes(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, Any]]:
    """The changes of the data and training settings the options ask for, checked."""
    from estimation.ekf_training import SCHEDULES

    from .readings import ACTUATOR_NOISE, ACTUATOR_NOISE_STD

    data: dict[str, Any] = {}
    training: dict[str, Any] = {}
    if args.flights is not None:
        data["episodes"] = positive_int("--flights", args.flights)
    if args.flight_duration is not None:
        data["duration"] = number("--flight-duration", args.flight_duration)
    if args.actuator_noise is not None:
        noise = _choice("--actuator-noise", args.actuator_noise, tuple(ACTUATOR_NOISE.values))
        data["actuator_noise_std"] = ACTUATOR_NOISE_STD if noise == "thesis" else 0.0
    if args.dead_zone is not None:
        training["alpha_threshold"] = number("--dead-zone", args.dead_zone, positive=False)
    if args.schedule is not None:
        training["annealing"] = _choice("--schedule", args.schedule, tuple(SCHEDULES))
    if args.epochs is not None:
        training["epochs"] = positive_int("--epochs", args.epochs)
    if args.points is not None:
        training["points"] = positive_int("--points", args.points)
    if args.reading:
        data["law_readings"] = _law_readings(args.reading)
    return data, training


def _law_readings(texts: Sequence[str]) -> dict[str, str]:
    from controllers.registry import LAWS

    from .fdd_data import TRAINING_LAW
    from .readings import parse_readings

    try:
        given = parse_readings(texts)
    except ValueError as exc:
        raise FddError(str(exc)) from None
    takes = LAWS[TRAINING_LAW].readings
    foreign = [key for key in given if key not in takes]
    if foreign:
        raise FddError(f"--reading {foreign[0]} is not a reading of the training law "
                       f"{TRAINING_LAW} (its readings: {', '.join(takes)})")
    return given


def training_settings(seed: int, quick: bool = False, data_changes: Mapping[str, Any] | None =
                      None, training_changes: Mapping[str, Any] | None = None) -> tuple[Any, Any]:
    """:func:`studies.fdd_data.settings_for`, its error as one line.

    Raises
    ------
    FddError
        If the changed settings are inconsistent (e.g. flights too short for a fault onset).
    """
    from .fdd_data import settings_for

    try:
        return settings_for(seed, quick, data_changes, training_changes)
    except ValueError as exc:
        raise FddError(f"bad training settings: {exc}") from None


def _train_request(args: argparse.Namespace) -> dict[str, Any]:
    seed = _seed(args.seed)
    data_changes, training_changes = _training_changes(args)
    training_settings(seed, bool(args.quick), data_changes, training_changes)  # checked now
    existing = [name for name in ("model.json", "weights.npz")
                if (Path(args.out).expanduser() / name).exists()]
    if existing and not args.force:
        raise FddError(f"{args.out} holds a model ({', '.join(existing)}): give --force to "
                       "replace it")
    out = output_directory(args.out, "the model")
    cache = None if args.data_cache is None else output_directory(args.data_cache,
                                                                  "the training data")
    return {"out": out, "quick": bool(args.quick), "seed": seed, "data_cache": cache,
            "data_changes": data_changes, "training_changes": training_changes}


def train(out: Path, quick: bool = False, seed: int = 0, data_cache: Path | None = None,
          progress: bool = True, *, data_changes: Mapping[str, Any] | None = None,
          training_changes: Mapping[str, Any] | None = None) -> int:
    """Generate (or reuse) the data, train the bank, save it; print what was done.

    ``data_changes`` and ``training_changes`` change the fields of
    :class:`studies.fdd_data.DataSettings` and
    :class:`estimation.ekf_training.TrainingSettings` (the options of :data:`TRAIN_OPTIONS`).
    """
    _train_one(out, seed, quick, data_cache, progress, data_changes, training_changes)
    return 0


def _train_one(out: Path, seed: int, quick: bool, data_cache: Path | None, progress: bool,
               data_changes: Mapping[str, Any] | None,
               training_changes: Mapping[str, Any] | None) -> list[Path]:
    from .fdd_data import trained_model

    data_settings, training = training_settings(seed, quick, data_changes, training_changes)
    written, done = trained_model(data_settings, training, out, data_cache=data_cache,
                                  progress=progress)
    how = "reused from the cache" if done["reused"] else f"flown in {done['flight_seconds']:.1f} s"
    print(f"training data: {done['samples']} samples from {done['flights']} flights "
          f"({done['lost']} lost), {how}")
    print(f"trained {done['networks']} networks on {done['points']} points, "
          f"{done['epochs']} epochs, in {done['training_seconds']:.1f} s")
    print("final training RMSE per network: "
          + ", ".join(f"{j + 1}: {v:.4f}" for j, v in enumerate(done["rmse"])))
    for path in written:
        print(path)
    return written


# --------------------------------------------------------------------------------------------
# seeds
# --------------------------------------------------------------------------------------------

#: How the median seed is chosen: per seed, the mean over the ``ch5-estimation`` scenarios of
#: the mean over the four motors of ``rmse_after_settle``; the seed whose value is the median
#: (the lower one of the middle two for an even count).
SEED_CRITERION = ("mean over the ch5-estimation scenarios of the mean over the motors of "
                  "rmse_after_settle (the RNN replayed on the adaptive-SMC flight)")
#: The metrics of the seeds table (:func:`studies.ch5.estimation_row_values`' summary and the
#: mean motor RMSE).
SEED_METRICS = ("est_rmse_faulty", "est_rmse_all", "mean_motor_rmse", "est_settling_s",
                "est_delay_s", "false_alarms", "est_min_healthy")


def parse_seeds(text: str) -> tuple[int, ...]:
    """``A..B`` (inclusive) or ``a,b,c`` as distinct non-negative seeds.

    Raises
    ------
    FddError
        One line naming the form, for anything else.
    """
    bad = FddError(f"--seeds must be A..B or a comma list of non-negative integers, got "
                   f"{text!r}")
    try:
        if ".." in text:
            first, _, last = text.partition("..")
            values = tuple(range(int(first), int(last) + 1))
        else:
            values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise bad from None
    if not values or any(v < 0 for v in values) or len(set(values)) != len(values):
        raise bad
    return values


def _seeds_request(args: argparse.Namespace) -> dict[str, Any]:
    values = parse_seeds(args.seeds)
    data_changes, training_changes = _training_changes(args)
    training_settings(values[0], bool(args.quick), data_changes, training_changes)
    out = output_directory(args.out)
    cache = None if args.data_cache is None else output_directory(args.data_cache,
                                                                  "the training data")
    ship = None if args.ship is None else output_directory(args.ship, "the model")
    return {"seed_values": values, "out": out, "quick": bool(args.quick), "data_cache": cache,
            "ship": ship, "data_changes": data_changes, "training_changes": training_changes}


def _same_training(model_dir: Path, data: Any, training: Any) -> bool:
    """Whether ``model_dir`` holds a model trained with these settings (reused)."""
    try:
        from .ch5 import load_rnn

        _, meta = load_rnn(model_dir)
    except ValueError:
        return False
    return (meta.get("data", {}).get("digest") == data.digest()
            and meta.get("training") == json.loads(json.dumps(training.to_dict())))


def seed_table(models: Mapping[int, tuple[Any, Mapping[str, Any]]], quick: bool = False,
               readings: Mapping[str, str] | None = None, progress: bool = True
               ) -> list[dict[str, Any]]:
    """The estimation metrics of each bank on every ``ch5-estimation`` scenario.

    Each scenario is flown once by the adaptive SMC without fault information
    (:func:`studies.ch5.fly`, the study's flight), and every bank of ``models`` (seed to the
    loaded ``(bank, meta)``) is replayed on it as in the study.

    Returns
    -------
    list of dict
        One row per seed and scenario: ``seed``, ``scenario`` and :data:`SEED_METRICS`.
    """
    from tqdm.auto import tqdm

    from .ch5 import (
        CH5_ESTIMATION,
        Ch5Design,
        estimation_row_values,
        fly,
        make_estimator,
        scenario_noise,
    )
    from .fdd_data import replay_estimator

    readings = CH5_ESTIMATION.resolve_readings(readings)
    rows = []
    for scenario in tqdm(CH5_ESTIMATION.scenarios, desc="seed evaluation", unit="scenario",
                         disable=not progress):
        result = fly(scenario, Ch5Design("ASMC", "ASMC5"), quick=quick, readings=readings)
        vehicle = scenario.vehicle.build()
        for seed, rnn in models.items():
            estimate, _ = replay_estimator(make_estimator("rnn", vehicle, 1000.0, rnn), result,
                                           scenario_noise(scenario))
            values, per_motor = estimation_row_values(result.t, result.health, estimate)
            motor_rmse = [m["rmse_after_settle"] for m in per_motor.values()]
            rows.append({"seed": seed, "scenario": scenario.name,
                         **{key: values[key] for key in SEED_METRICS if key in values},
                         "mean_motor_rmse": float(np.mean(motor_rmse))})
    return [{"seed": r["seed"], "scenario": r["scenario"], **{k: r[k] for k in SEED_METRICS}}
            for r in rows]


def _spread(values: Sequence[float]) -> dict[str, float]:
    finite = [v for v in values if isinstance(v, int | float) and math.isfinite(v)]
    if not finite:
        return {"mean": math.nan, "std": math.nan, "min": math.nan, "max": math.nan,
                "n": 0}
    return {"mean": statistics.fmean(finite),
            "std": statistics.pstdev(finite) if len(finite) > 1 else 0.0,
            "min": min(finite), "max": max(finite), "n": len(finite)}


def seed_summary(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Mean, population std, min and max over the seeds of every metric of :func:`seed_table`,
    per scenario (``n``: the seeds with a finite value; a metric that is NaN for a seed, such as
    a settling time never reached, is left out and counted by ``n``)."""
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    out = []
    for scenario in scenarios:
        mine = [r for r in rows if r["scenario"] == scenario]
        for metric in SEED_METRICS:
            out.append({"scenario": scenario, "metric": metric,
                        **_spread([float(r[metric]) for r in mine])})
    return out


def median_seed(rows: Sequence[Mapping[str, Any]]) -> tuple[int, dict[int, float]]:
    """The seed of the median :data:`SEED_CRITERION` and every seed's value of it."""
    seeds_ = list(dict.fromkeys(int(r["seed"]) for r in rows))
    values = {s: statistics.fmean(float(r["mean_motor_rmse"]) for r in rows
                                  if r["seed"] == s) for s in seeds_}
    ranked = sorted(seeds_, key=lambda s: (values[s], s))
    return ranked[(len(ranked) - 1) // 2], values


def _csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    return buffer.getvalue()


def _seeds_markdown(summary: Sequence[Mapping[str, Any]], chosen: int,
                    values: Mapping[int, float], header: str) -> str:
    lines = [header, "", "| scenario | metric | mean | std | min | max | seeds |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for row in summary:
        lines.append(f"| {row['scenario']} | {row['metric']} | {row['mean']:.4g} | "
                     f"{row['std']:.3g} | {row['min']:.4g} | {row['max']:.4g} | {row['n']} |")
    lines += ["", f"Criterion: {SEED_CRITERION}.", "",
              "| seed | criterion |", "| --- | --- |"]
    lines += [f"| {s}{' (median, chosen)' if s == chosen else ''} | {v:.4f} |"
              for s, v in values.items()]
    return "\n".join(lines) + "\n"


def seeds(seed_values: Sequence[int], out: Path, quick: bool = False,
          data_cache: Path | None = None, ship: Path | None = None, progress: bool = True, *,
          data_changes: Mapping[str, Any] | None = None,
          training_changes: Mapping[str, Any] | None = None) -> int:
    """Train a bank per seed, evaluate each on the ``ch5-estimation`` scenarios, write the table
    of mean and spread and the median seed (and ship its model to ``ship``)."""
    from .ch5 import load_rnn

    models = {}
    timings = {}
    for seed in seed_values:
        folder = out / f"seed_{seed}"
        data, training = training_settings(seed, quick, data_changes, training_changes)
        if _same_training(folder, data, training):
            print(f"seed {seed}: reusing the model in {folder}")
        else:
            start = time.perf_counter()
            _train_one(folder, seed, quick, data_cache, progress, data_changes,
                       training_changes)
            timings[seed] = time.perf_counter() - start
        models[seed] = load_rnn(folder)
    rows = seed_table(models, quick=quick, progress=progress)
    summary = seed_summary(rows)
    chosen, values = median_seed(rows)
    selection = {
        "seeds": list(seed_values), "criterion": SEED_CRITERION,
        "values": {str(s): v for s, v in values.items()}, "chosen": chosen,
        "why": f"seed {chosen} is the median of the {len(values)} seeds by the criterion "
               "(neither the best nor the worst: the shipped model is a typical training, "
               "not one selected on the studies' faults)",
        "quick": quick, "data_changes": dict(data_changes or {}),
        "training_changes": dict(training_changes or {}),
        "training_seconds": {str(s): t for s, t in timings.items()},
    }
    written = [atomic_write_text(out / "seeds.csv", _csv_text(rows)),
               atomic_write_text(out / "seeds_summary.csv", _csv_text(summary)),
               atomic_write_text(out / "seeds.md", _seeds_markdown(
                   summary, chosen, values,
                   f"# The RNN bank over training seeds {', '.join(map(str, seed_values))}"
                   + (" (quick)" if quick else ""))),
               atomic_write_text(out / "seeds.json", json.dumps(
                   {**selection, "summary": summary}, indent=2, allow_nan=True) + "\n")]
    if ship is not None:
        written += ship_model(out / f"seed_{chosen}", ship, selection)
    print(f"median seed by {SEED_CRITERION}: {chosen} "
          + ", ".join(f"{s}: {v:.4f}" for s, v in values.items()))
    for path in written:
        print(path)
    return 0


def ship_model(model_dir: Path, dest: Path, selection: Mapping[str, Any]) -> list[Path]:
    """Copy the model of ``model_dir`` to ``dest`` with ``selection`` (the seeds compared and
    why this one) recorded in its ``model.json`` under ``seed_selection``."""
    from codegen import atomic_write_bytes

    meta = json.loads((model_dir / "model.json").read_text())
    meta["seed_selection"] = dict(selection)
    dest.mkdir(parents=True, exist_ok=True)
    written = [atomic_write_bytes(dest / "weights.npz", (model_dir / "weights.npz").read_bytes())]
    written.append(atomic_write_text(dest / "model.json", json.dumps(
        meta, indent=2, sort_keys=True, allow_nan=False) + "\n"))
    return written


# --------------------------------------------------------------------------------------------
# evaluate
# --------------------------------------------------------------------------------------------


def _duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0.0 < value <= MAX_DURATION):
        raise FddError(f"--duration must be a number of seconds in (0, {MAX_DURATION:g}], got "
                       f"{text!r}")
    try:
        SimulationConfig(duration=value)  # at least one control period
    except ValueError as exc:
        raise FddError(f"--duration: {exc}") from None
    return value


def _evaluate_request(args: argparse.Namespace) -> dict[str, Any]:
    from .ch5 import ESTIMATORS, load_rnn

    # No --fault: a fault-free flight, the false-alarm check.
    try:
        FaultSchedule.from_text(args.fault, 4)
    except ValueError as exc:
        raise FddError(f"bad --fault: {exc}") from None
    from .readings import ACTUATOR_NOISE

    duration = _duration(args.duration)
    if args.estimator not in ESTIMATORS:
        raise FddError(f"--estimator must be one of {', '.join(ESTIMATORS)}, got "
                       f"{args.estimator!r}")
    if args.loop not in ("active", "passive"):
        raise FddError(f"--loop must be active or passive, got {args.loop!r}")
    noise = ACTUATOR_NOISE.default if args.actuator_noise is None else \
        _choice("--actuator-noise", args.actuator_noise, tuple(ACTUATOR_NOISE.values))
    rnn = load_rnn(args.model) if args.estimator == "rnn" else None
    if args.estimator != "rnn" and args.model is not None:
        raise FddError(f"--model is the RNN bank's; the {args.estimator} estimator takes none")
    out = output_directory(args.out)
    return {"faults": tuple(args.fault), "duration": duration, "estimator": args.estimator,
            "loop": args.loop, "out": out, "rnn": rnn,
            "readings": {ACTUATOR_NOISE.key: noise}}


def _json_number(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def evaluate(faults: tuple[str, ...], duration: float, estimator: str, loop: str, out: Path,
             rnn: tuple[Any, dict[str, Any]] | None = None,
             readings: Mapping[str, str] | None = None) -> int:
    """Fly the faults with the estimator, write the estimates, the metrics and the figure.

    ``readings``: the ``actuator_noise`` reading of the flight (its default if None).
    """
    from estimation.metrics import estimation_metrics

    from .ch5 import (
        CRITERIA,
        ESTIMATOR_NAMES,
        SCENARIOS,
        Ch5Design,
        actuator_noise_std,
        fly,
        make_estimator,
        scenario_noise,
    )
    from .fdd_data import replay_estimator
    from .figures import plot_health_estimates

    readings = dict(readings or {})
    base = SCENARIOS["abrupt25"]
    scenario = base.variant("evaluate", faults=faults, duration=duration,
                            fault_time=FaultSchedule.from_text(faults, 4).first_onset,
                            description="; ".join(faults))
    name = ESTIMATOR_NAMES[estimator]
    if loop == "active":
        result = fly(scenario, Ch5Design(f"AFTC-{name}", "ASMC5", estimator), rnn=rnn,
                     readings=readings)
        estimate = result.signals["health_estimate"]
    else:
        result = fly(scenario, Ch5Design("ASMC", "ASMC5"), readings=readings)
        vehicle = scenario.vehicle.build()
        estimate, _ = replay_estimator(
            make_estimator(estimator, vehicle, 1000.0, rnn, scenario=scenario,
                           actuator_noise=actuator_noise_std(readings)),
            result, scenario_noise(scenario))
    metrics = estimation_metrics(result.t, result.health, estimate, CRITERIA)
    m = result.n_motors
    buffer = io.StringIO()
    buffer.write(",".join(["t", *(f"true_{j}" for j in range(1, m + 1)),
                           *(f"est_{j}" for j in range(1, m + 1))]) + "\n")
    np.savetxt(buffer, np.column_stack([result.t, result.health, estimate]), delimiter=",",
               fmt="%.6g")
    written = [atomic_write_text(out / "estimates.csv", buffer.getvalue())]
    report = {motor: {key: _json_number(value) for key, value in values.items()}
              for motor, values in metrics.items()}
    report_meta = {"faults": list(faults), "duration": duration, "estimator": estimator,
                   "loop": loop, "readings": readings,
                   "completed": bool(result.metadata.get("completed", True)),
                   "lost_control_at": result.metadata.get("lost_control_at"),
                   "criteria": CRITERIA.to_dict()}
    if rnn is not None:
        report_meta["model"] = rnn[1].get("model_dir")
    written.append(atomic_write_text(out / "metrics.json", json.dumps(
        {**report, "run": report_meta}, indent=2, allow_nan=False) + "\n"))
    title = (f"{name} estimate ({loop} loop): " + "; ".join(faults))
    written.append(plot_health_estimates(result.t, result.health, {name: (result.t, estimate)},
                                         out / "estimates.png", title=title,
                                         fault_time=scenario.fault_time, alarm=CRITERIA.alarm))
    if not result.metadata.get("completed", True):
        print(f"the flight was lost at {result.metadata.get('lost_control_at'):.2f} s "
              f"({result.metadata.get('lost_control_reason')}); metrics cover the part flown")
    print(f"{'motor':<6}{'rmse_after_settle':>18}{'settling_s':>12}{'delay_s':>10}"
          f"{'false_alarm':>13}{'min_healthy':>13}")
    for motor, values in metrics.items():
        print(f"{motor:<6}{values['rmse_after_settle']:>18.4f}{values['settling_time_s']:>12.3f}"
              f"{values['detection_delay_s']:>10.3f}{values['false_alarm']!s:>13}"
              f"{values['min_when_healthy']:>13.3f}")
    for path in written:
        print(path)
    return 0
