"""``rotorftc fdd train`` and ``rotorftc fdd evaluate`` (:mod:`studies.fdd_commands`): the files
they write, and one-line errors (exit 2) before any long work for every bad input."""

from __future__ import annotations

import csv
import hashlib
import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

import studies.ch5 as ch5
from estimation.fdd_model import DEFAULT_MODEL, load_model
from studies.cli import main

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = DEFAULT_MODEL
FAULT = "loe:motor=2,loss=0.3,start=1"


def _no_work(*args, **kwargs):
    raise AssertionError("the flight started before the arguments were checked")


def _one_line_error(capsys, *fragments: str) -> str:
    err = capsys.readouterr().err
    assert err.startswith("rotorftc: ") and err.count("\n") == 1, err
    for fragment in fragments:
        assert fragment in err, err
    return err


@pytest.mark.parametrize("estimator", ["kalman-oracle", "kalman-fair", "rnn"])
def test_evaluate_writes_estimates_metrics_and_a_figure(estimator, tmp_path, capsys):
    out = tmp_path / "ev"
    assert main(["fdd", "evaluate", "--fault", FAULT, "--fault",
                 "loe:motor=3,loss=0.2,start=1.5,profile=incipient,rate=1", "--duration", "2.5",
                 "--estimator", estimator, "--out", str(out)]) == 0
    with (out / "estimates.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["t", *(f"true_{j}" for j in range(1, 5)),
                             *(f"est_{j}" for j in range(1, 5))]
    assert len(rows) == 2500 and float(rows[-1]["true_2"]) == pytest.approx(0.7)
    metrics = json.loads((out / "metrics.json").read_text())
    for motor in "1234":
        assert {"rmse_after_settle", "detection_delay_s", "false_alarm"} <= set(metrics[motor])
    assert metrics["run"]["estimator"] == estimator and metrics["run"]["loop"] == "active"
    assert metrics["run"]["readings"] == {"actuator_noise": "thesis"}
    assert (out / "estimates.png").stat().st_size > 10_000
    if estimator == "kalman-oracle":
        assert metrics["2"]["rmse_after_settle"] < 0.05
    assert "rmse_after_settle" in capsys.readouterr().out


def test_evaluate_passive_loop(tmp_path):
    out = tmp_path / "passive"
    assert main(["fdd", "evaluate", "--fault", FAULT, "--duration", "2", "--estimator",
                 "kalman-fair", "--loop", "passive", "--actuator-noise", "none", "--out",
                 str(out)]) == 0
    run = json.loads((out / "metrics.json").read_text())["run"]
    assert run["loop"] == "passive" and run["readings"] == {"actuator_noise": "none"}


def _model_copy(tmp_path: Path) -> Path:
    copy = tmp_path / "model"
    shutil.copytree(SHIPPED, copy)
    return copy


@pytest.mark.parametrize("problem", ["missing", "truncated", "architecture", "no-json"])
def test_a_bad_model_is_one_line_before_any_work(problem, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(ch5, "fly", _no_work)
    model = _model_copy(tmp_path)
    if problem == "missing":
        model = tmp_path / "nowhere"
    elif problem == "truncated":
        data = (model / "weights.npz").read_bytes()
        (model / "weights.npz").write_bytes(data[: len(data) // 2])
    elif problem == "architecture":
        meta = json.loads((model / "model.json").read_text())
        meta["architecture"]["hidden"] = [12, 10]
        (model / "model.json").write_text(json.dumps(meta))
    else:
        (model / "model.json").unlink()
    assert main(["fdd", "evaluate", "--model", str(model), "--fault", FAULT,
                 "--out", str(tmp_path / "out")]) == 2
    _one_line_error(capsys, f"model {model}")
    assert not (tmp_path / "out" / "estimates.csv").exists()


@pytest.mark.parametrize(("args", "fragment"), [
    (["--fault", "loe:motor=9,loss=0.3,start=1"], "bad --fault"),
    (["--fault", "loe:motor=1,loss=1.3,start=1"], "bad --fault"),
    (["--fault", "nonsense"], "bad --fault"),
    (["--fault", FAULT, "--duration", "0"], "--duration"),
    (["--fault", FAULT, "--duration", "nan"], "--duration"),
    (["--fault", FAULT, "--duration", "abc"], "--duration"),
    (["--fault", FAULT, "--duration", "1e6"], "--duration"),
    (["--fault", FAULT, "--duration", "0.0005"], "shorter than one control period"),
    (["--fault", FAULT, "--estimator", "lstm"], "--estimator"),
    (["--fault", FAULT, "--estimator", "kalman"], "rnn, kalman-oracle, kalman-fair"),
    (["--fault", FAULT, "--loop", "open"], "--loop"),
    (["--fault", FAULT, "--estimator", "kalman-fair", "--model", str(SHIPPED)], "--model"),
    (["--fault", FAULT, "--actuator-noise", "loud"], "--actuator-noise must be one of thesis, "
                                                     "none"),
])
def test_bad_evaluate_arguments_are_one_line_before_any_work(args, fragment, tmp_path, capsys,
                                                             monkeypatch):
    monkeypatch.setattr(ch5, "fly", _no_work)
    assert main(["fdd", "evaluate", *args, "--out", str(tmp_path / "out")]) == 2
    _one_line_error(capsys, fragment)


@pytest.mark.parametrize("command", ["evaluate", "train"])
def test_an_unwritable_out_is_one_line_before_any_work(command, tmp_path, capsys, monkeypatch):
    import studies.fdd_data as fdd_data

    monkeypatch.setattr(ch5, "fly", _no_work)
    monkeypatch.setattr(fdd_data, "generate_training_data", _no_work)
    existing = tmp_path / "a-file"
    existing.write_text("x")
    extra = ["--fault", FAULT] if command == "evaluate" else ["--quick"]
    assert main(["fdd", command, *extra, "--out", str(existing)]) == 2
    _one_line_error(capsys, "cannot write")


def test_a_bad_seed_is_one_line(tmp_path, capsys):
    assert main(["fdd", "train", "--seed", "-3", "--out", str(tmp_path / "m")]) == 2
    _one_line_error(capsys, "--seed")


@pytest.mark.parametrize(("args", "fragment"), [
    (["--flights", "0"], "--flights must be a positive integer, got '0'"),
    (["--flights", "many"], "--flights must be a positive integer"),
    (["--flight-duration", "-1"], "--flight-duration must be a positive number"),
    (["--flight-duration", "3"], "bad training settings: onset_range"),
    (["--dead-zone", "nan"], "--dead-zone must be a non-negative number"),
    (["--schedule", "cosine"], "--schedule must be one of geometric, linear, got 'cosine'"),
    (["--epochs", "1.5"], "--epochs must be a positive integer"),
    (["--points", "0"], "--points must be a positive integer"),
    (["--actuator-noise", "loud"], "--actuator-noise must be one of thesis, none"),
    (["--reading", "boundary_layer"], "--reading must be KEY=VALUE"),
    (["--reading", "boundary_layer=thick"], "boundary_layer: unknown value 'thick'"),
    (["--reading", "gain_pairing=printed"],
     "--reading gain_pairing is not a reading of the training law ASMC5"),
])
@pytest.mark.parametrize("action", ["train", "seeds"])
def test_bad_training_options_are_one_line_before_any_work(action, args, fragment, tmp_path,
                                                            capsys, monkeypatch):
    import studies.fdd_data as fdd_data

    monkeypatch.setattr(fdd_data, "generate_training_data", _no_work)
    assert main(["fdd", action, *args, "--out", str(tmp_path / "m")]) == 2
    _one_line_error(capsys, fragment)


@pytest.mark.parametrize("text", ["4..2", "a..b", "1,1", "-1", "", "1;2"])
def test_bad_seed_lists_are_one_line(text, tmp_path, capsys):
    assert main(["fdd", "seeds", "--seeds", text, "--out", str(tmp_path / "s")]) == 2
    _one_line_error(capsys, "--seeds must be A..B or a comma list")


def test_the_training_options_reach_the_settings_and_model_json(tmp_path, capsys):
    out = tmp_path / "model"
    assert main(["fdd", "train", "--quick", "--seed", "1", "--flights", "2",
                 "--flight-duration", "8", "--dead-zone", "0.1", "--schedule", "linear",
                 "--epochs", "3", "--points", "500", "--actuator-noise", "none",
                 "--reading", "boundary_layer=clip", "--reading", "psi_adaptation=printed",
                 "--out", str(out), "--data-cache", str(tmp_path / "cache")]) == 0
    _, meta = load_model(out)
    training, data = meta["training"], meta["data"]["settings"]
    assert (training["alpha_threshold"], training["schedule"], training["epochs"],
            training["points"]) == (0.1, "linear", 3, 500)
    assert (data["episodes"], data["duration"], data["actuator_noise_std"]) == (2, 8.0, 0.0)
    assert data["law_readings"] == {"boundary_layer": "clip", "psi_adaptation": "printed"}
    assert meta["data"]["law_readings"] == data["law_readings"]
    assert len(meta["data"]["episodes"]) == 2 and "2 flights" in capsys.readouterr().out


def test_seeds_train_evaluate_and_ship_the_median(tmp_path, capsys, monkeypatch):
    import studies.fdd_commands as commands

    scenario = replace(ch5.SCENARIOS["abrupt25"], quick_duration=6.0)
    small = replace(ch5.CH5_ESTIMATION, scenarios=(scenario,))
    monkeypatch.setattr(ch5, "CH5_ESTIMATION", small)
    out, ship = tmp_path / "seeds", tmp_path / "shipped"
    argv = ["fdd", "seeds", "--seeds", "0..2", "--quick", "--epochs", "2", "--points", "400",
            "--out", str(out), "--ship", str(ship), "--data-cache", str(tmp_path / "cache")]
    assert main(argv) == 0
    rows = list(csv.DictReader((out / "seeds.csv").open()))
    assert [(r["seed"], r["scenario"]) for r in rows] == [(str(s), "abrupt25") for s in range(3)]
    assert set(commands.SEED_METRICS) <= set(rows[0])
    summary = list(csv.DictReader((out / "seeds_summary.csv").open()))
    rmse = next(r for r in summary if r["metric"] == "mean_motor_rmse")
    values = [float(r["mean_motor_rmse"]) for r in rows]
    assert float(rmse["mean"]) == pytest.approx(sum(values) / 3, rel=1e-5)
    assert float(rmse["min"]) == pytest.approx(min(values), rel=1e-5)
    assert float(rmse["max"]) == pytest.approx(max(values), rel=1e-5)
    selection = json.loads((out / "seeds.json").read_text())
    median = sorted(range(3), key=lambda s: values[s])[1]
    assert selection["chosen"] == median and selection["seeds"] == [0, 1, 2]
    _, meta = load_model(ship)
    assert meta["seed_selection"]["chosen"] == median and meta["data"]["seed"] == median
    assert (ship / "weights.npz").read_bytes() == \
        (out / f"seed_{median}" / "weights.npz").read_bytes()
    assert "| seed | criterion |" in (out / "seeds.md").read_text()
    # A second run reuses the models it finds with the same settings.
    assert main(argv) == 0
    assert capsys.readouterr().out.count("reusing the model") == 3


def test_quick_training_writes_a_loadable_model_and_reuses_its_data(tmp_path, capsys):
    cache, out = tmp_path / "cache", tmp_path / "model"
    argv = ["fdd", "train", "--quick", "--seed", "3", "--out", str(out), "--data-cache",
            str(cache)]
    assert main(argv) == 0
    first = capsys.readouterr().out
    assert "flown in" in first and "final training RMSE per network" in first
    _, meta = load_model(out)
    assert meta["data"]["seed"] == 3 and meta["training"]["seed"] == 3
    assert meta["training"]["epochs"] == 12
    weights = hashlib.sha256((out / "weights.npz").read_bytes()).hexdigest()
    # A model in --out is not replaced without --force (one line, nothing touched).
    before = (out / "model.json").stat().st_mtime_ns
    assert main(argv) == 2
    _one_line_error(capsys, "holds a model (model.json, weights.npz): give --force")
    assert (out / "model.json").stat().st_mtime_ns == before
    assert main([*argv, "--force"]) == 0
    assert "reused from the cache" in capsys.readouterr().out
    # The same seed gives the same weights (deterministic data and training).
    assert hashlib.sha256((out / "weights.npz").read_bytes()).hexdigest() == weights


def test_the_console_script_knows_fdd():
    result = subprocess.run([sys.executable, "-m", "studies.cli", "fdd", "--help"],
                            capture_output=True, text=True, cwd=ROOT, check=False)
    assert result.returncode == 0 and "train" in result.stdout and "evaluate" in result.stdout


@pytest.mark.slow
def test_training_with_the_shipped_seed_reproduces_the_shipped_model(tmp_path):
    meta = json.loads((SHIPPED / "model.json").read_text())
    seed = meta["data"]["seed"]
    out = tmp_path / "model"
    assert main(["fdd", "train", "--seed", str(seed), "--out", str(out), "--data-cache",
                 str(tmp_path / "cache")]) == 0
    assert (out / "weights.npz").read_bytes() == (SHIPPED / "weights.npz").read_bytes()
    fresh = json.loads((out / "model.json").read_text())
    assert fresh["training_error"] == meta["training_error"]
    assert fresh["data"]["digest"] == meta["data"]["digest"]


def test_evaluate_without_a_fault_flies_the_false_alarm_check(tmp_path, capsys):
    assert main(["fdd", "evaluate", "--duration", "2", "--out", str(tmp_path / "ev")]) == 0
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert "false_alarm" in json.dumps(metrics)
    assert (tmp_path / "ev" / "estimates.csv").is_file()
