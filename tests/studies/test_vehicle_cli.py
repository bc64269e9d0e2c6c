"""``rotorftc vehicle``: import a PX4 airframe, show it, export it; bad input is one line on
stderr with exit status 2 and nothing written; a near-singular failure case (PX4-Autopilot
issue #28589) is flagged before flight and every allocator stays sane on it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from allocation import AllocationProblem, make_allocator
from allocation.methods import METHODS
from models.vehicle_file import read_vehicle_file, vehicle_spec_from_mapping
from studies.cli import main
from studies.vehicle_commands import vehicle_report

DATA = Path(__file__).resolve().parents[1] / "data" / "px4"


def _run(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_import_show_and_export_a_px4_hexa(tmp_path, capsys):
    out = tmp_path / "hexa.toml"
    code, stdout, _ = _run(["vehicle", "import-px4", str(DATA / "11001_hexa_cox"),
                            "--mass", "2.0", "--inertia", "0.04,0.04,0.07",
                            "--bandwidth", "40", "--out", str(out)], capsys)
    assert code == 0 and out.is_file() and str(out) in stdout
    spec = read_vehicle_file(out)
    assert spec.n_rotors == 6 and spec.motors["bandwidth"] == 40.0
    code, stdout, _ = _run(["vehicle", "show", str(out), "--format", "json",
                            "--figure", str(tmp_path / "f.png")], capsys)
    report = json.loads(stdout[:stdout.rindex("}") + 1])
    assert code == 0 and (tmp_path / "f.png").is_file()
    assert set(report) >= {"effectiveness", "px4_effectiveness", "hover_command",
                           "hover_margin", "condition", "cases"}
    assert len(report["cases"]) == 1 + 6 + 15
    code, stdout, _ = _run(["vehicle", "export-px4", str(out)], capsys)
    assert code == 0 and "param set-default CA_ROTOR_COUNT 6" in stdout
    code, text, _ = _run(["vehicle", "show", str(out)], capsys)
    assert code == 0 and "failures" in text and "PX4 effectiveness" in text


@pytest.mark.parametrize(("content", "extra", "message"), [
    ("param set-default CA_ROTOR0_PX 0.1\n", [], "CA_ROTOR_COUNT is not set"),
    ("param set-default CA_ROTOR_COUNT 1\nparam set-default CA_ROTOR3_PX 0.1\n", [],
     "CA_ROTOR3_PX is set but CA_ROTOR_COUNT = 1"),
    ("param set-default CA_ROTOR_COUNT 1\nparam set-default CA_ROTOR0_AZ 0\n", [],
     "axis .* is a zero vector"),
    ("param set-default CA_ROTOR_COUNT 1\nparam set-default CA_ROTOR0_KM x\n", [],
     "is not a number"),
    ("param set-default CA_ROTOR_COUNT 4\n", ["--mass", "-1"], "--mass must be a positive"),
    ("param set-default CA_ROTOR_COUNT 4\n", ["--inertia", "0.1,0,0.1"],
     "--inertia must be a positive"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, content, extra,
                                                          message):
    source = tmp_path / "airframe"
    source.write_text(content)
    out = tmp_path / "v.toml"
    argv = ["vehicle", "import-px4", str(source), "--out", str(out)]
    if "--mass" not in extra:
        argv += ["--mass", "1.0"]
    if "--inertia" not in extra:
        argv += ["--inertia", "0.01,0.01,0.02"]
    code, _, err = _run([*argv, *extra], capsys)
    assert code == 2 and err.count("\n") == 1 and err.startswith("rotorftc: ")
    assert __import__("re").search(message, err), err
    assert not out.exists()


def test_a_vehicle_file_with_a_non_positive_definite_inertia_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "v"\n[body]\nmass = 1.0\ninertia = [[1, 2, 0], [2, 1, 0], [0, 0, 1]]\n'
                   '[motors]\nmax_thrust = 5.0\nmoment_ratio = 0.02\nbandwidth = 30.0\n'
                   '[[rotors]]\nposition = [0.2, 0, 0]\nspin = "cw"\n')
    code, _, err = _run(["vehicle", "show", str(bad)], capsys)
    assert code == 2 and err.count("\n") == 1 and "not positive definite" in err


def test_an_existing_output_needs_force(tmp_path, capsys):
    out = tmp_path / "v.toml"
    out.write_text("keep")
    code, _, err = _run(["vehicle", "import-px4", str(DATA / "4001_quad_x"), "--mass", "1",
                         "--inertia", "0.01,0.01,0.02", "--out", str(out)], capsys)
    assert code == 2 and "--force" in err and out.read_text() == "keep"


def _surveyed_hexa() -> dict:
    """A hexa X whose arms were measured (a few mm off the drawing): with motor 1 failed and
    its opposite, motor 4, stopped (PX4's CA_FAILURE_MODE 'remove the opposite motor'), the
    four motors left are a nearly singular set (exactly singular on the drawing: motors 2 + 6
    and 3 + 5 give the same wrench)."""
    angles = np.deg2rad([0, 60, 120, 180, 240, 300])
    survey = np.array([0.003, -0.002, 0.004, -0.001, 0.002, -0.003])
    rotors = [{"position": [float((0.25 + e) * np.cos(a)), float((0.25 + e) * np.sin(a)), 0.0],
               "spin": "cw" if i % 2 == 0 else "ccw"}
              for i, (a, e) in enumerate(zip(angles, survey, strict=True))]
    return {"name": "surveyed_hexa", "body": {"mass": 1.6, "inertia": [0.03, 0.03, 0.05]},
            "motors": {"max_thrust": 6.0, "moment_ratio": 0.05, "bandwidth": 40.0},
            "rotors": rotors}


def test_a_near_singular_failure_case_is_flagged_before_flight():
    report = vehicle_report(vehicle_spec_from_mapping(_surveyed_hexa()))
    case = next(c for c in report["cases"] if c["failed"] == [1, 4])
    assert case["rank"] == 4 and case["near_singular"], case
    healthy = report["cases"][0]
    assert not healthy["near_singular"] and healthy["hover"]


@pytest.mark.parametrize("method", [*METHODS, "yawlast-wls"])
def test_every_allocator_is_bounded_and_sane_on_the_near_singular_set(method):
    """Zero thrust asked with motors 1 and 4 out: no large command (the vehicle of PX4 issue
    #28589 lifted off at idle); hover asked: commands within the limits and finite."""
    vehicle = vehicle_spec_from_mapping(_surveyed_hexa()).build()
    problem = AllocationProblem(vehicle.effectiveness, 0.0, 1.0)
    allocator = make_allocator(method, problem)
    allocator.set_health(np.array([0.0, 1.0, 1.0, 0.0, 1.0, 1.0]))
    idle = allocator.allocate(np.zeros(4))
    assert np.all(np.isfinite(idle.u)) and np.max(idle.u) <= 0.05, (method, idle.u)
    weight = vehicle.body.mass * vehicle.body.gravity
    hover = allocator.allocate(np.array([weight, 0.0, 0.0, 0.0]))
    assert np.all(np.isfinite(hover.u))
    assert np.all(hover.u >= -1e-12) and np.all(hover.u <= 1 + 1e-12)
    # Hover with zero moments may be out of reach on this set: then the status says so.
    missed = np.abs(hover.v - np.array([weight, 0.0, 0.0, 0.0])).max() > 1e-4 * weight
    assert not (missed and hover.status.value == "optimal"), (method, hover.status)


def _hexa_file(tmp_path, capsys) -> Path:
    out = tmp_path / "hexa.toml"
    code, _, _ = _run(["vehicle", "import-px4", str(DATA / "11001_hexa_cox"), "--mass", "1.7",
                       "--inertia", "0.035,0.035,0.05", "--bandwidth", "100", "--out",
                       str(out)], capsys)
    assert code == 0
    return out


def test_a_plant_and_a_campaign_spec_take_a_vehicle_file(tmp_path, capsys):
    from studies import Plant
    from studies.campaign_spec import parse_spec

    path = str(_hexa_file(tmp_path, capsys))
    assert Plant(path).build().n_motors == 6
    faster = Plant(path, bandwidth=50.0, max_thrust=8.0).build()
    assert faster.actuators.bandwidth == 50.0 and faster.actuators.max_thrust == \
        pytest.approx(8.0)
    spec = parse_spec({"base": "ch6-case1/step-0", "designs": ["ASMCA/wls"],
                       "faults": ["fail:motor={m},start=14"], "axes": {"m": [6]},
                       "plant": {"vehicle": path}})
    plant = spec.plant_for(spec.points()[0].plant)
    assert plant.kind == path and plant.bandwidth is None  # the file's own motors
    with pytest.raises(ValueError, match="motor 7"):
        parse_spec({"base": "ch6-case1/step-0", "designs": ["ASMCA/wls"],
                    "faults": ["fail:motor=7,start=14"], "plant": {"vehicle": path}})


def test_the_atlas_of_an_imported_airframe_runs_from_its_file_alone(tmp_path, capsys):
    path = _hexa_file(tmp_path, capsys)
    code, _, _ = _run(["vehicle", "atlas", str(path), "--quick", "--out",
                            str(tmp_path / "r")], capsys)
    assert code == 0
    metrics = (tmp_path / "r" / "atlas-hexa" / "metrics.md").read_text()
    assert "Analysis against simulation" in metrics and "| 2 | 6 |" in metrics
    assert (tmp_path / "r" / "atlas-hexa" / "failures" / "results.csv").is_file()


def test_generated_allocator_c_for_a_vehicle_file(tmp_path, capsys):
    path = _hexa_file(tmp_path, capsys)
    code, _, _ = _run(["codegen", "allocation", "--vehicle", str(path), "--method", "wls",
                            "--out", str(tmp_path / "c")], capsys)
    assert code == 0 and (tmp_path / "c" / "hexa_alloc_wls.c").is_file()
    code, _, err = _run(["codegen", "allocation", "--vehicle", "hexa", "--out",
                         str(tmp_path / "d")], capsys)
    assert code == 2 and "--vehicle must be" in err and not (tmp_path / "d").exists()


def test_opposite_motors_and_the_stop_opposite_policy():
    from models.fault_information import PerfectInformation, StopOpposite, opposite_motors
    from models.geometry import flat_multirotor

    hexa = flat_multirotor(6, 0.25)
    assert opposite_motors(hexa.positions) == (4, 5, 6, 1, 2, 3)
    coaxial_y6 = read_vehicle_file_from_px4("11001_hexa_cox").geometry()
    with pytest.raises(ValueError, match="motor 1 has no motor opposite it"):
        opposite_motors(coaxial_y6.positions)
    policy = StopOpposite(PerfectInformation(), (4, 5, 6, 1, 2, 3), 1e-6)
    health = np.array([[1.0] * 6, [0.0, 1.0, 1.0, 1.0, 0.5, 1.0]])
    told = policy.report(np.array([0.0, 1.0]), health)
    assert told[0].tolist() == [1.0] * 6
    assert told[1].tolist() == [0.0, 1.0, 1.0, 0.0, 0.5, 1.0]  # motor 4 stopped, 5 kept at 0.5


def read_vehicle_file_from_px4(name: str):
    from models.px4 import read_px4_file, vehicle_spec_from_px4

    return vehicle_spec_from_px4(read_px4_file(DATA / name), name="v", mass=1.7,
                                 inertia=(0.035, 0.035, 0.05)).spec


@pytest.mark.slow
def test_a_flat_hexa_atlas_flies_both_failure_policies(tmp_path, capsys):
    from studies.atlas import vehicle_atlas

    path = tmp_path / "hexx.toml"
    path.write_text(read_vehicle_file_from_px4("1105_rc_hexa_x_sih.hil").to_toml())
    study = vehicle_atlas(path)
    files = study.run(tmp_path / "r", quick=True)
    assert files
    metrics = (tmp_path / "r" / study.name / "metrics.md").read_text()
    assert "## failures: " in metrics and "## failures-stop-opposite: " in metrics


def test_an_unknown_failure_policy_is_one_line():
    from studies.campaign_spec import parse_spec

    with pytest.raises(ValueError, match="failure_policy must be one of remove, "
                                         "remove-opposite"):
        parse_spec({"base": "ch6-case1/step-0", "designs": ["ASMCA/wls"],
                    "failure_policy": "stop-all"})
