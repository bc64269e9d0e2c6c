"""The command line (:mod:`studies.cli`): one-line errors before any work, Ctrl-C, file modes;
``study list`` and ``study run``; ``analyse boundary-layer``, its table and its bad input;
``codegen allocation`` refusing a single-precision QP; ``campaign run``'s bad arguments and an
unreachable scheduler."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import studies
from studies.cli import main
from studies.cli import main as cli_main
from tests.studies.campaign_inputs import TOML

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("target", ["file", "empty", "impossible"])
@pytest.mark.parametrize("command", [
    ["study", "run", "open-loop-faults", "--quick"], ["codegen", "allocation"]])
def test_a_bad_output_path_is_one_line_on_stderr_before_any_work(target, command, tmp_path,
                                                                    capsys, monkeypatch):
    import studies.cli as cli

    def no_work(*args, **kwargs):
        raise AssertionError("work started before the output path was checked")

    monkeypatch.setattr(cli, "_run_and_report", no_work)
    monkeypatch.setattr(cli, "_codegen_allocation", no_work)
    existing = tmp_path / "a-file"
    existing.write_text("x")
    out = {"file": str(existing), "empty": "", "impossible": "/proc/self/no/such/dir"}[target]
    assert main([*command, "--out", out]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rotorftc: cannot write ") and err.count("\n") == 1
    assert repr(out) in err


def test_a_tilde_in_the_output_path_means_home(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    from studies.cli import output_directory

    assert output_directory("~/results") == tmp_path / "results"
    assert (tmp_path / "results").is_dir()


def test_ctrl_c_prints_interrupted_and_exits_130_without_a_traceback(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    proc = subprocess.Popen([sys.executable, "-m", "studies.cli", "study", "run", "ch6-case1",
                             "--out", str(tmp_path)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            # A shell's background job starts with SIGINT ignored, which
                            # Python keeps; a user's terminal gives the default.
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    # Wait until the study has started flying (its progress bar), then interrupt.
    while time.monotonic() < deadline and not (tmp_path / "ch6-case1").exists():
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-3000:]
    assert "rotorftc: interrupted" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("error", [ValueError, RuntimeError])
def test_an_error_raised_while_ctrl_c_unwinds_is_reported_as_the_interrupt(monkeypatch, capsys,
                                                                          error):
    """A clean-up that fails on the way out of a Ctrl-C (a cluster's connections cut, a file
    half written) raises a new exception with the interrupt as its context: that is the
    user's Ctrl-C, exit 130, not an error line (or a traceback) about the clean-up."""
    import studies.cli

    def interrupted(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt:
            raise error("clean-up failed") from None

    monkeypatch.setattr(studies.cli, "_dispatch", interrupted)
    assert main(["study", "list"]) == 130
    err = capsys.readouterr().err
    assert err == f"rotorftc: interrupted (while cleaning up: {error.__name__}: clean-up failed)\n"

    def failing(args):
        raise error("a real failure")

    monkeypatch.setattr(studies.cli, "_dispatch", failing)
    if error is ValueError:
        assert main(["study", "list"]) == 2
        assert capsys.readouterr().err == "rotorftc: a real failure\n"
    else:
        with pytest.raises(RuntimeError, match="a real failure"):
            main(["study", "list"])


def test_result_files_honour_the_umask(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    subprocess.run(["sh", "-c", f"umask 022 && {sys.executable} -m studies.cli study run "
                    f"open-loop-faults --quick --out {tmp_path}"], env=env, check=True,
                   capture_output=True)
    files = [p for p in (tmp_path / "open-loop-faults").rglob("*") if p.is_file()]
    assert files
    assert {oct(p.stat().st_mode & 0o777) for p in files} == {"0o644"}


# --------------------------------------------------------------------------------------------
# study list and study run
# --------------------------------------------------------------------------------------------


def test_cli_lists_studies(capsys):
    assert main(["study", "list"]) == 0
    assert "open-loop-faults" in capsys.readouterr().out


def test_cli_rejects_unknown_study(capsys, tmp_path):
    assert main(["study", "run", "no-such-study", "--out", str(tmp_path)]) == 2
    assert "unknown study 'no-such-study'" in capsys.readouterr().err


def test_cli_listing_is_read_from_the_study_declarations(capsys):
    assert main(["study", "list"]) == 0
    out = capsys.readouterr().out
    for study in studies.STUDIES.values():
        assert f"{study.name}\n    {study.description}\n" in out


# --------------------------------------------------------------------------------------------
# codegen allocation
# --------------------------------------------------------------------------------------------


def test_cli_rejects_a_single_precision_qp(tmp_path, capsys):
    assert cli_main(["codegen", "allocation", "--method", "qp", "--float32",
                     "--out", str(tmp_path / "qp")]) == 2
    assert "single precision" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# analyse boundary-layer
# --------------------------------------------------------------------------------------------


def test_cli_prints_the_stable_table_for_asmc_at_15_rad_s_under_the_default_clip_layer(capsys):
    assert main(["analyse", "boundary-layer", "--controller", "asmc", "--bandwidth", "15"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("ASMC on qball_x4 with 15 rad/s motors, inside the boundary layer "
                          "(continuous time; boundary layer read as clip")
    table, cycles = out.split("\n\n")[1:]
    rows = {line.split()[0]: line for line in table.splitlines()[1:]}
    for name in ("phi", "theta"):  # k = kc3 = 12 1/s
        assert rows[name].split()[:4] == [name, "12.0", "0.100", "11.84"]
        assert "stable" in rows[name] and "UNSTABLE" not in rows[name]
    assert cycles.splitlines()[1:] == ["none"]


def test_cli_prints_the_table_for_asmc_at_15_rad_s_under_the_ratio_layer(capsys):
    assert main(["analyse", "boundary-layer", "--controller", "asmc", "--bandwidth", "15",
                 "--boundary-layer", "ratio"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("ASMC on qball_x4 with 15 rad/s motors")
    table, cycles = out.split("\n\n")[1:]
    rows = {line.split()[0]: line for line in table.splitlines()[1:]}
    assert list(rows) == ["z", "phi", "theta", "psi"]
    for name in ("phi", "theta"):
        assert "18.40 rad/s" in rows[name] and "UNSTABLE" in rows[name]
        assert "28.14" in rows[name] and "0.426" in rows[name]
    assert "stable" in rows["z"] and "UNSTABLE" not in rows["z"] + rows["psi"]
    assert cycles.splitlines()[1:] == [
        "phi     25.7 rad/s, |sigma| 0.540 (Phi 0.1), |phi| 1.05 deg",
        "theta   25.7 rad/s, |sigma| 0.540 (Phi 0.1), |theta| 1.05 deg"]


def test_the_discrete_analysis_states_rk4s_limit_and_flags_a_bandwidth_beyond_it(capsys):
    assert main(["analyse", "boundary-layer", "--controller", "asmca", "--bandwidth", "2900",
                 "--discrete"]) == 0
    out = capsys.readouterr().out
    assert ("note: w dt = 2.9 is beyond RK4's stability edge 2.7853: the simulator's step of "
            "the motor lag is itself unstable above 2785 rad/s at 1000 Hz, whatever the law"
            in out)
    assert main(["analyse", "boundary-layer", "--controller", "asmca", "--bandwidth", "100",
                 "--discrete"]) == 0
    assert "stable up to 2785 rad/s at 1000 Hz" in capsys.readouterr().out


def test_afsmcs_frozen_fuzzy_layer_is_said_and_json_carries_the_notes(capsys):
    assert main(["analyse", "boundary-layer", "--controller", "afsmc", "--bandwidth", "100",
                 "--format", "json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["law"] == "AFSMC" and report["bandwidth"] == 100.0
    assert any("holds Phi frozen at Phi0" in note for note in report["notes"])
    assert [c["channel"] for c in report["channels"]] == ["phi", "theta", "psi", "z"]
    assert all(c["stable"] for c in report["channels"])


def test_the_header_keeps_its_columns_apart_at_any_bandwidth(capsys):
    # "stable for w >at 1e-09 rad/s": the bandwidth column ran into the one before.
    assert main(["analyse", "boundary-layer", "--controller", "asmc", "--bandwidth",
                 "0.00123"]) == 0
    header = next(line for line in capsys.readouterr().out.splitlines()
                  if line.startswith("channel"))
    assert "stable for w >  at 0.00123 rad/s" in header


def test_cli_without_drag_reproduces_the_closed_form_and_defaults_to_the_octorotor_for_ch6(
        capsys):
    assert main(["analyse", "boundary-layer", "--controller", "nsmca", "--bandwidth", "15",
                 "--without-drag", "--boundary-layer", "ratio"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("NSMCA on octorotor")
    theta = next(line for line in out.splitlines() if line.startswith("theta"))
    assert "18.22 rad/s" in theta and "0.366" in theta


@pytest.mark.parametrize(("arguments", "message"), [
    (["--controller", "fsmc", "--bandwidth", "15"],
     "rotorftc: unknown controller 'fsmc'; the controllers with a boundary layer are afsmc, "
     "afsmc-dob, asmc, asmc4, asmc4-dob, asmc5, asmca, asmcv, casmc, csmc5, nsmc, nsmca, "
     "nsmcv\n"),
    (["--controller", "lqrca", "--bandwidth", "15"],
     "rotorftc: controller 'lqrca' has no boundary layer; the controllers with one are afsmc, "
     "afsmc-dob, asmc, asmc4, asmc4-dob, asmc5, asmca, asmcv, casmc, csmc5, nsmc, nsmca, "
     "nsmcv\n"),
    (["--controller", "asmc", "--bandwidth", "0"],
     "rotorftc: --bandwidth must be a positive finite number (rad/s), got '0'\n"),
    (["--controller", "asmc", "--bandwidth", "-15"],
     "rotorftc: --bandwidth must be a positive finite number (rad/s), got '-15'\n"),
    (["--controller", "asmc", "--bandwidth", "nan"],
     "rotorftc: --bandwidth must be a positive finite number (rad/s), got 'nan'\n"),
    (["--controller", "asmc", "--bandwidth", "inf"],
     "rotorftc: --bandwidth must be a positive finite number (rad/s), got 'inf'\n"),
    (["--controller", "asmc", "--bandwidth", "fast"],
     "rotorftc: --bandwidth must be a positive finite number (rad/s), got 'fast'\n"),
    (["--controller", "asmc", "--bandwidth", "15", "--vehicle", "hexa"],
     "rotorftc: unknown vehicle 'hexa'; known: qball_x4, octorotor\n"),
    (["--controller", "asmc", "--bandwidth", "15", "--control-rate", "0"],
     "rotorftc: --control-rate must be a positive finite number (Hz), got '0'\n"),
    # Issue 22 item 4: 1e9 --discrete said "stable" after a divide-by-zero warning, 1e8 and
    # (asmc) 1e9 ended in RuntimeError tracebacks, 1e300 in a cryptic numpy message.
    (["--controller", "asmca", "--bandwidth", "1e9", "--discrete"],
     "rotorftc: --bandwidth 1e+09 rad/s is outside the 0.001 to 1e+06 rad/s the analysis "
     "answers\n"),
    (["--controller", "asmc", "--bandwidth", "1e8"],
     "rotorftc: --bandwidth 1e+08 rad/s is outside the 0.001 to 1e+06 rad/s the analysis "
     "answers\n"),
    (["--controller", "asmc", "--bandwidth", "1e300"],
     "rotorftc: --bandwidth 1e+300 rad/s is outside the 0.001 to 1e+06 rad/s the analysis "
     "answers\n"),
    (["--controller", "asmc", "--bandwidth", "1e-9"],
     "rotorftc: --bandwidth 1e-09 rad/s is outside the 0.001 to 1e+06 rad/s the analysis "
     "answers\n"),
])
def test_cli_bad_input_is_one_line_on_stderr_with_exit_2_before_any_work(arguments, message,
                                                                        capsys, monkeypatch):
    import studies.cli as cli

    def no_work(*args, **kwargs):
        raise AssertionError("the analysis started before the arguments were checked")

    monkeypatch.setattr(cli, "_analyse_boundary_layer", no_work)
    assert main(["analyse", "boundary-layer", *arguments]) == 2
    captured = capsys.readouterr()
    assert captured.err == message and captured.out == ""


# --------------------------------------------------------------------------------------------
# campaign run
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("args", "message"), [
    (["missing.toml"], "cannot read campaign spec"),
    (["spec.toml", "--workers", "0"], "--workers must be a positive integer, got '0'"),
    (["spec.toml", "--workers", "two"], "--workers must be a positive integer"),
    (["spec.toml", "--scheduler", "localhost"], "--scheduler must be an address like"),
    (["spec.toml", "--scheduler", "tcp://127.0.0.1:1", "--dashboard"], "cannot be used with"),
    (["bad.toml"], "placeholder {loss6} is not an axis"),
    (["spec.toml", "--dry-run", "--force"], "--dry-run flies nothing and --force removes"),
    (["spec.toml", "--force", "--out", "plain"], "plain holds no campaign (no campaign.json, "
                                                 "no chunks/)"),
    (["spec.toml", "--out", "other"], "holds the chunks of another campaign (its spec or "
                                      "engine differ); choose another --out, or --force"),
])
def test_campaign_command_errors_are_one_line_before_any_work(args, message, tmp_path, capsys,
                                                              monkeypatch):
    import studies.campaign as campaign

    monkeypatch.chdir(tmp_path)
    (tmp_path / "spec.toml").write_text(TOML)
    (tmp_path / "bad.toml").write_text(TOML.replace("{loss5}", "{loss6}"))

    def no_work(*a, **k):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(campaign, "run_campaign", no_work)
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "notes.txt").write_text("mine")
    (tmp_path / "other" / "chunks").mkdir(parents=True)
    (tmp_path / "other" / "chunks" / "DIGEST").write_text("another spec fused\n")
    assert main(["campaign", "run", *args, "--out", str(tmp_path / "out")][
        : None if "--out" not in args else -2]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rotorftc: ") and err.count("\n") == 1 and message in err


def test_a_dry_run_says_what_would_fly_and_writes_nothing(tmp_path, capsys, monkeypatch):
    import studies.campaign as campaign

    monkeypatch.setattr(campaign, "run_campaign",
                        lambda *a, **k: pytest.fail("a dry run flew"))
    (tmp_path / "spec.toml").write_text(TOML)
    out = tmp_path / "out"
    assert main(["campaign", "run", str(tmp_path / "spec.toml"), "--out", str(out),
                 "--dry-run"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[0] == "campaign ch6-case2/info: 4 points x 2 designs = 8 flights"
    assert printed[1].startswith("4 chunks of up to 2 flights; 4 chunks (8 flights) to fly, "
                                 "0 flights found finished in ")
    assert printed[1].endswith("fused engine, 2 s each; nothing flown (--dry-run)")
    assert not out.exists()


def test_force_into_a_new_directory_runs(tmp_path, capsys, monkeypatch):
    import studies.campaign as campaign

    flown = []

    def run(*args, **kwargs):
        flown.append(kwargs)
        raise KeyboardInterrupt  # stop here: the run was reached

    monkeypatch.setattr(campaign, "run_campaign", run)
    (tmp_path / "spec.toml").write_text(TOML)
    code = main(["campaign", "run", str(tmp_path / "spec.toml"), "--out",
                 str(tmp_path / "new"), "--force", "--workers", "1"])
    assert code == 130 and len(flown) == 1
    assert "holds no campaign" not in capsys.readouterr().err


def test_force_removes_only_a_campaigns_results(tmp_path):
    from studies.campaign import clear_campaign

    out = tmp_path / "out"
    (out / "chunks").mkdir(parents=True)
    (out / "chunks" / "d00-c00000.csv").write_text("x")
    (out / "figures").mkdir()
    for name in ("results.csv", "campaign.json", "mine.txt"):
        (out / name).write_text("x")
    clear_campaign(out)
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]


def test_an_unreachable_scheduler_is_one_line(tmp_path, capsys):
    (tmp_path / "spec.toml").write_text(TOML)
    code = main(["campaign", "run", str(tmp_path / "spec.toml"), "--out", str(tmp_path / "o"),
                 "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 2 and "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in err
    assert err.count("\n") == 1


def test_an_argument_error_is_one_line_with_a_pointer_to_help(capsys):
    for argv in (["vehicle", "import-px4"], ["nonsense"], ["study", "run", "--workers"]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        err = capsys.readouterr().err
        assert info.value.code == 2 and err.count("\n") == 1 and "--help)" in err, err
