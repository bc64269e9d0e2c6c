"""PX4 airframes: import (defaults, FRD to the toolkit's frame), export (round trip exact), and
the effectiveness against a transcription of PX4's own computation, on six airframe files of
PX4's repository (tests/data/px4: a quad X, a hexa X, a coaxial hexa, a coaxial octo, the
multicopter part of a standard VTOL, and the asymmetric Iris)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from models.px4 import (
    parse_px4_parameters,
    px4_effectiveness,
    px4_parameter_lines,
    read_px4_file,
    vehicle_spec_from_px4,
)
from models.vehicle_file import vehicle_spec_from_mapping

DATA = Path(__file__).resolve().parents[1] / "data" / "px4"
AIRFRAMES = ("4001_quad_x", "1105_rc_hexa_x_sih.hil", "11001_hexa_cox", "12001_octo_cox",
             "1103_standard_vtol_sih.hil", "10015_gazebo-classic_iris")


def px4_compute_effectiveness(params: dict[str, float]) -> np.ndarray:
    """Transcription of ``ActuatorEffectivenessRotors::computeEffectivenessMatrix``
    (PX4-Autopilot ``src/modules/control_allocator/ActuatorEffectiveness/
    ActuatorEffectivenessRotors.cpp``, with ``updateParams`` for the parameters and the
    defaults of the control_allocator module.yaml), in float32 as PX4 computes it: for each
    rotor, the axis normalised (a rotor with a zero axis or thrust coefficient is left as a
    zero column), ``thrust = ct * axis``, ``moment = ct * position.cross(axis) - ct * km *
    axis``; rows 0..2 the moment, 3..5 the thrust."""
    count = int(params["CA_ROTOR_COUNT"])
    f = np.float32
    E = np.zeros((6, count), dtype=f)
    for i in range(count):
        def get(key: str, default: float, i: int = i) -> np.float32:
            return f(params.get(f"CA_ROTOR{i}_{key}", default))

        position = np.array([get("PX", 0.0), get("PY", 0.0), get("PZ", 0.0)], dtype=f)
        axis = np.array([get("AX", 0.0), get("AY", 0.0), get("AZ", -1.0)], dtype=f)
        ct, km = get("CT", 6.5), get("KM", 0.05)
        norm = f(np.sqrt(np.sum(axis * axis, dtype=f)))
        if norm <= np.finfo(f).eps or abs(ct) < np.finfo(f).eps:
            continue
        axis = axis / norm
        thrust = ct * axis
        moment = ct * np.cross(position, axis) - ct * km * axis
        E[:3, i], E[3:, i] = moment, thrust
    return E


def _import(name: str, **kwargs):
    params = read_px4_file(DATA / name)
    defaults = {"mass": 1.5, "inertia": (0.03, 0.03, 0.05)} if "SIH_MASS" not in params else {}
    return params, vehicle_spec_from_px4(params, name="imported", source=name,
                                         **{**defaults, **kwargs})


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_the_effectiveness_is_pxs_computation_to_1e_6(airframe):
    params, imported = _import(airframe)
    reference = px4_compute_effectiveness(params)[:, list(imported.px4_index)]
    ours = px4_effectiveness(imported.spec)
    assert ours.shape == reference.shape
    np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-6)


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_the_4_row_matrix_is_pxs_in_the_toolkits_frame(airframe):
    """U_z = -Fz, U_phi = roll, U_theta = -pitch, U_psi = -yaw: FRD to x forward, y left,
    z up is a rotation by pi about x."""
    params, imported = _import(airframe)
    E = px4_compute_effectiveness(params)[:, list(imported.px4_index)]
    B = imported.spec.build().effectiveness
    np.testing.assert_allclose(B, np.vstack([-E[5], E[0], -E[1], -E[2]]), rtol=0, atol=1e-6)


def test_the_vtol_keeps_its_four_lift_rotors_and_says_why_the_pusher_is_left_out():
    _, imported = _import("1103_standard_vtol_sih.hil")
    assert imported.px4_index == (0, 1, 2, 3)
    assert [i for i, _ in imported.left_out] == [4]
    assert "does not push upwards" in imported.left_out[0][1]
    # Mass and inertia come from the simulator's parameters.
    assert imported.spec.body["mass"] == 0.2
    assert imported.spec.body["inertia"] == [0.00354, 0.000625, 0.003]


def test_the_iris_is_asymmetric_and_its_motors_keep_pxs_order():
    _, imported = _import("10015_gazebo-classic_iris")
    y = [r.position[1] for r in imported.spec.rotors]
    assert y == [-0.245, 0.1875, 0.245, -0.1875]  # PY negated: y points left here
    assert [r.spin for r in imported.spec.rotors] == [-1.0, -1.0, 1.0, 1.0]  # KM > 0: ccw


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_export_then_import_gives_the_same_rotors_exactly(airframe):
    params, imported = _import(airframe)
    text = px4_parameter_lines(imported.spec)
    again = vehicle_spec_from_px4(parse_px4_parameters(text), name="imported",
                                  mass=imported.spec.body["mass"],
                                  inertia=tuple(imported.spec.body["inertia"]))
    assert again.spec.rotors == imported.spec.rotors
    exported = parse_px4_parameters(text)
    for new, old in enumerate(imported.px4_index):
        for key, default in (("PX", 0.0), ("PY", 0.0), ("PZ", 0.0), ("CT", 6.5), ("KM", 0.05)):
            assert exported[f"CA_ROTOR{new}_{key}"] == params.get(f"CA_ROTOR{old}_{key}",
                                                                  default)


@pytest.mark.parametrize("airframe", AIRFRAMES)
def test_the_vehicle_file_reads_back_to_the_same_vehicle(airframe):
    import tomllib

    _, imported = _import(airframe)
    text = imported.spec.to_toml()
    again = vehicle_spec_from_mapping(tomllib.loads(text))
    assert again == imported.spec
    assert np.array_equal(again.build().effectiveness, imported.spec.build().effectiveness)


def test_statements_separated_by_semicolons_comments_and_qgc_params_are_read():
    text = ("param set-default CA_ROTOR_COUNT 4; param set-default CA_ROTOR0_PX 0.1 # x\n"
            "param set CA_ROTOR0_PX 0.2\nparam set-default CA_ROTOR0_PX 0.3\n"
            "set MIXER quad_x\n")
    params = parse_px4_parameters(text)
    assert params == {"CA_ROTOR_COUNT": 4.0, "CA_ROTOR0_PX": 0.2}  # set wins over defaults
    qgc = "# Onboard parameters\n1\t1\tCA_ROTOR_COUNT\t4\t6\n1\t1\tCA_ROTOR0_PY\t-0.25\t9\n"
    assert parse_px4_parameters(qgc) == {"CA_ROTOR_COUNT": 4.0, "CA_ROTOR0_PY": -0.25}


@pytest.mark.parametrize(("text", "message"), [
    ("param set-default CA_ROTOR0_PX 0.1\n", "CA_ROTOR_COUNT is not set"),
    ("param set-default CA_ROTOR_COUNT 2\nparam set-default CA_ROTOR2_PX 0.1\n",
     "CA_ROTOR2_PX is set but CA_ROTOR_COUNT = 2"),
    ("param set-default CA_ROTOR_COUNT 1\nparam set-default CA_ROTOR0_AZ 0\n",
     "CA_ROTOR0: the axis .* is a zero vector"),
    ("param set-default CA_ROTOR_COUNT 1.5\n", "must be a whole number"),
])
def test_bad_parameters_are_one_line_errors(text, message):
    with pytest.raises(ValueError, match=message):
        vehicle_spec_from_px4(parse_px4_parameters(text, "f"), name="v", mass=1.0,
                              inertia=(1.0, 1.0, 1.0), source="f")


def test_a_non_numeric_value_names_the_line_and_parameter():
    with pytest.raises(ValueError, match=r"f:2: CA_ROTOR0_PX = 'abc' is not a number"):
        parse_px4_parameters("param set-default CA_ROTOR_COUNT 1\n"
                             "param set-default CA_ROTOR0_PX abc\n", "f")
