"""``rotorftc fdd``: train the Chapter 5 estimator bank, and evaluate a fault estimator.

``rotorftc fdd train --out MODEL_DIR [--quick] [--seed N] [--data-cache DIR]``
    Flies (or reuses, from the cache) the training data of :mod:`studies.fdd_data`, trains the
    four networks with the EKF of :mod:`estimation.ekf_training` (progress bars) and writes
    ``weights.npz`` and ``model.json`` atomically (:func:`estimation.fdd_model.save_model`).
    ``--quick``: :meth:`~studies.fdd_data.DataSettings.quick` data and
    :meth:`~estimation.ekf_training.TrainingSettings.quick` training. ``--seed`` seeds both
    the data and the initial weights; the shipped model (``estimation/data/fdd_default``) is
    ``fdd train --seed`` of the seed recorded in its ``model.json``.

``rotorftc fdd evaluate --fault SPEC [--fault SPEC ...] --out DIR [OPTIONS]``
    (options ``--model MODEL_DIR``, ``--duration T``, ``--estimator rnn|kalman``, ``--loop
    active|passive``). Flies the Qball-X4 of the Chapter 5 studies (8 N, 15 rad/s motors, sensor
    noise, pitch steps) with the faults (:func:`models.faults.parse_fault` syntax), the active
    FTC (5-20) told the estimate (``--loop passive``: the adaptive SMC without fault
    information, the estimator only watching), and writes ``DIR/estimates.csv`` (``t``,
    ``true_1`` .. ``true_4``, ``est_1`` .. ``est_4``), ``DIR/metrics.json`` (per motor ``"1"``
    .. ``"4"``: ``rmse_after_settle``, ``detection_delay_s``, ``false_alarm`` and the other
    metrics of :func:`estimation.metrics.estimation_metrics`; NaN as null) and
    ``DIR/estimates.png`` (true against estimated effectiveness). Without ``--model`` it uses
    the shipped model.

Every argument is checked before any long work: a bad one is one line on stderr
(``rotorftc: ...``) and exit status 2 (:func:`studies.cli.main`).
"""

from __future__ import annotations

import argparse
import io
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from codegen import atomic_write_text
from models.faults import FaultSchedule

from .command_line import output_directory

__all__ = ["MAX_DURATION", "add_fdd_parser", "evaluate", "run_fdd", "train"]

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
    train_.add_argument("--quick", action="store_true",
                        help="small data and short training (for checks)")
    train_.add_argument("--seed", default="0",
                        help="seed of the data and of the initial weights (default 0)")
    train_.add_argument("--data-cache", default=None,
                        help="where the training data are cached (default: the rotorftc cache)")
    ev = actions.add_parser(
        "evaluate", help="fly the Qball-X4 with faults and a fault estimator: estimates.csv, "
        "metrics.json, estimates.png")
    ev.add_argument("--model", default=None, help="model directory (default: the shipped one)")
    ev.add_argument("--fault", action="append", default=[], metavar="SPEC",
                    help="a fault, e.g. loe:motor=1,loss=0.25,start=5,end=20 (repeatable)")
    ev.add_argument("--duration", default="30", help="flight length, s (default 30)")
    ev.add_argument("--estimator", default="rnn", help="rnn (default) or kalman")
    ev.add_argument("--loop", default="active",
                    help="active (default: the FTC is told the estimate) or passive")
    ev.add_argument("--out", required=True, help="output directory")


def run_fdd(args: argparse.Namespace) -> int:
    """Dispatch ``rotorftc fdd``: check every argument, then do the work."""
    if args.fdd_action == "train":
        return train(**_train_request(args))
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


def _train_request(args: argparse.Namespace) -> dict[str, Any]:
    seed = _seed(args.seed)
    out = output_directory(args.out, "the model")
    cache = None if args.data_cache is None else output_directory(args.data_cache,
                                                                  "the training data")
    return {"out": out, "quick": bool(args.quick), "seed": seed, "data_cache": cache}


def train(out: Path, quick: bool = False, seed: int = 0, data_cache: Path | None = None,
          progress: bool = True) -> int:
    """Generate (or reuse) the data, train the bank, save it; print what was done."""
    from estimation.ekf_training import TrainingSettings, train_bank
    from estimation.fdd_model import save_model

    from .fdd_data import DataSettings, load_or_generate

    data_settings = DataSettings.quick(seed=seed) if quick else DataSettings(seed=seed)
    training = TrainingSettings.quick(seed=seed) if quick else TrainingSettings(seed=seed)
    start = time.perf_counter()
    data, info, reused = load_or_generate(data_settings, cache_dir=data_cache,
                                          progress=progress)
    flown = time.perf_counter() - start
    how = "reused from the cache" if reused else f"flown in {flown:.1f} s"
    print(f"training data: {data.n_samples} samples from {len(info['episodes'])} flights "
          f"({info['lost']} lost), {how}")
    bank, report = train_bank(data, training, progress=progress)
    written = save_model(bank, report, training, out, data_info=info)
    print(f"trained {training.architecture.n_networks} networks on {report.points} points, "
          f"{report.epochs} epochs, in {report.seconds:.1f} s")
    print("final training RMSE per network: "
          + ", ".join(f"{j + 1}: {v:.4f}" for j, v in enumerate(report.rmse)))
    for path in written:
        print(path)
    return 0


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
    return value


def _evaluate_request(args: argparse.Namespace) -> dict[str, Any]:
    from .ch5 import ESTIMATORS, load_rnn

    if not args.fault:
        raise FddError("give at least one --fault, e.g. --fault loe:motor=1,loss=0.25,start=5")
    try:
        FaultSchedule.from_text(args.fault, 4)
    except ValueError as exc:
        raise FddError(f"bad --fault: {exc}") from None
    duration = _duration(args.duration)
    if args.estimator not in ESTIMATORS:
        raise FddError(f"--estimator must be one of {', '.join(ESTIMATORS)}, got "
                       f"{args.estimator!r}")
    if args.loop not in ("active", "passive"):
        raise FddError(f"--loop must be active or passive, got {args.loop!r}")
    rnn = load_rnn(args.model) if args.estimator == "rnn" else None
    if args.estimator != "rnn" and args.model is not None:
        raise FddError("--model is the RNN bank's; the kalman estimator takes none")
    out = output_directory(args.out)
    return {"faults": tuple(args.fault), "duration": duration, "estimator": args.estimator,
            "loop": args.loop, "out": out, "rnn": rnn}


def _number(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def evaluate(faults: tuple[str, ...], duration: float, estimator: str, loop: str, out: Path,
             rnn: tuple[Any, dict[str, Any]] | None = None) -> int:
    """Fly the faults with the estimator, write the estimates, the metrics and the figure."""
    from estimation.metrics import estimation_metrics

    from .ch5 import CRITERIA, SCENARIOS, Ch5Design, fly, make_estimator, scenario_noise
    from .fdd_data import replay_estimator
    from .figures import plot_health_estimates

    base = SCENARIOS["abrupt25"]
    scenario = base.variant("evaluate", faults=faults, duration=duration,
                            fault_time=FaultSchedule.from_text(faults, 4).first_onset,
                            description="; ".join(faults))
    name = {"rnn": "RNN", "kalman": "KF"}[estimator]
    if loop == "active":
        result = fly(scenario, Ch5Design(f"AFTC-{name}", "ASMC5", estimator), rnn=rnn)
        estimate = result.signals["health_estimate"]
    else:
        result = fly(scenario, Ch5Design("ASMC", "ASMC5"))
        vehicle = scenario.vehicle.build()
        estimate, _ = replay_estimator(make_estimator(estimator, vehicle, 1000.0, rnn), result,
                                       scenario_noise(scenario))
    metrics = estimation_metrics(result.t, result.health, estimate, CRITERIA)
    m = result.n_motors
    buffer = io.StringIO()
    buffer.write(",".join(["t", *(f"true_{j}" for j in range(1, m + 1)),
                           *(f"est_{j}" for j in range(1, m + 1))]) + "\n")
    np.savetxt(buffer, np.column_stack([result.t, result.health, estimate]), delimiter=",",
               fmt="%.6g")
    written = [atomic_write_text(out / "estimates.csv", buffer.getvalue())]
    report = {motor: {key: _number(value) for key, value in values.items()}
              for motor, values in metrics.items()}
    report_meta = {"faults": list(faults), "duration": duration, "estimator": estimator,
                   "loop": loop, "completed": bool(result.metadata.get("completed", True)),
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
