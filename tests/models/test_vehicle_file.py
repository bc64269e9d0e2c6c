"""Vehicle files: the thesis vehicles shipped as files build today's vehicles bit for bit,
every key is checked with a one-line error naming it, tilted rotors enter the 6-row matrix."""

from __future__ import annotations

import tomllib

import casadi as ca
import numpy as np
import pytest

from models.geometry import RotorGeometry, effectiveness_matrix, wrench_effectiveness
from models.vehicle import coaxial_octorotor_vehicle, qball_x4
from models.vehicle_file import (
    THESIS_VEHICLES,
    load_vehicle,
    spec_of,
    vehicle_spec_from_mapping,
)


@pytest.mark.parametrize(("name", "make"), [("qball_x4", qball_x4),
                                            ("octorotor", coaxial_octorotor_vehicle)])
def test_the_shipped_thesis_files_build_todays_vehicles_bit_for_bit(name, make):
    ours, ref = load_vehicle(THESIS_VEHICLES[name]), make()
    assert ours.describe() == ref.describe()
    assert ours.body == ref.body and ours.actuators == ref.actuators
    assert np.array_equal(ours.effectiveness, ref.effectiveness)
    rng = np.random.default_rng(0)
    f, g = ours.step(1), ref.step(1)
    for _ in range(5):
        args = [rng.uniform(-1, 1, f.size_in(i)) for i in range(f.n_in() - 1)] + [1e-3]
        assert np.array_equal(np.asarray(f(*args)), np.asarray(g(*args)))
    assert ca.Function.name(f) == ca.Function.name(g)


def test_spec_of_a_vehicle_reads_back_from_its_text():
    spec = spec_of(coaxial_octorotor_vehicle())
    again = vehicle_spec_from_mapping(tomllib.loads(spec.to_toml()))
    assert again == spec


BASE = {"name": "v", "body": {"mass": 1.0, "inertia": [0.01, 0.01, 0.02]},
        "motors": {"max_thrust": 5.0, "moment_ratio": 0.02, "bandwidth": 30.0},
        "rotors": [{"position": [0.2, 0.0, 0.0], "spin": "cw"},
                   {"position": [-0.2, 0.0, 0.0], "spin": "cw"},
                   {"position": [0.0, 0.2, 0.0], "spin": "ccw"},
                   {"position": [0.0, -0.2, 0.0], "spin": "ccw"}]}


def _with(path: str, value):
    import copy

    data = copy.deepcopy(BASE)
    target = data
    keys = path.split(".")
    for key in keys[:-1]:
        target = target[int(key)] if key.isdigit() else target[key]
    if value is None:
        del target[keys[-1]]
    else:
        target[keys[-1]] = value
    return data


@pytest.mark.parametrize(("path", "value", "message"), [
    ("body.mass", -1.0, r"f: body\.mass: must be positive"),
    ("body.mass", None, r"f: body\.mass: missing"),
    ("body.inertia", [0.01, -0.01, 0.02], r"body\.inertia: I_yy must be positive"),
    ("body.inertia", [[0.01, 0.02, 0], [0.02, 0.01, 0], [0, 0, 0.02]],
     r"body\.inertia: the inertia matrix is not positive definite"),
    ("rotors.1.axis", [0, 0, 0], r"rotors\[2\]\.axis: a zero vector"),
    ("rotors.0.spin", "left", r"rotors\[1\]\.spin: must be 'cw' or 'ccw'"),
    ("rotors.0.position", [0.1, "a", 0.0], r"rotors\[1\]\.position\[1\]: expected a number"),
    ("motors.bandwidth", None, r"motors\.bandwidth: missing"),
    ("motors.colour", "red", r"motors\.colour: unknown key"),
    ("name", "my vehicle", r"name: must be an identifier"),
])
def test_a_bad_key_is_one_line_naming_it(path, value, message):
    with pytest.raises(ValueError, match=message) as info:
        vehicle_spec_from_mapping(_with(path, value), "f")
    assert "\n" not in str(info.value)


def test_per_rotor_thrust_and_moment_ratio_scale_the_effectiveness():
    data = _with("rotors.0.max_thrust", 4.0)
    data["rotors"][0]["moment_ratio"] = 0.05
    B = vehicle_spec_from_mapping(data).build().effectiveness
    assert B[0].tolist() == pytest.approx([4.0, 5.0, 5.0, 5.0])
    assert B[3].tolist() == pytest.approx([0.2, 0.1, -0.1, -0.1])  # ratio * thrust, cw +


def test_a_tilted_rotor_enters_the_6_row_matrix_and_the_plant_applies_its_lateral_force():
    axis = np.array([0.0, 0.1736, 0.9848])
    spec = vehicle_spec_from_mapping(_with("rotors.0.axis", axis.tolist()), "tilted.toml")
    vehicle = spec.build()
    a = axis / np.linalg.norm(axis)
    W = vehicle.wrench_effectiveness
    np.testing.assert_allclose(W[:3, 0], 5.0 * a)  # force along the axis
    np.testing.assert_allclose(W[3:, 0], 5.0 * np.cross([0.2, 0.0, 0.0], a) + 0.1 * a)
    assert np.array_equal(vehicle.effectiveness, W[[2, 3, 4, 5]])
    assert vehicle.lateral_force_note.startswith("rotors 1 are tilted: their lateral force")
    # Level, at rest, the motors' lag states at 0.5: the body force R (F_x, F_y, U_z) / m.
    x = np.zeros(16)
    x[12:] = 0.5
    xdot = np.asarray(vehicle.dynamics(x, 0.5 * np.ones(4), np.ones(4), np.zeros(6),
                                       vehicle.nominal_uncertain)).ravel()
    force = W[:3] @ (0.5 * np.ones(4))
    drag = 0.0  # at rest
    np.testing.assert_allclose(xdot[3:6], force / 1.0 + np.array([0, 0, -9.8]) - drag,
                               rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="tilted: their lateral force needs force allocation"):
        effectiveness_matrix(vehicle.geometry, 5.0, 0.1)


def test_wrench_rows_of_upright_rotors_are_the_4_row_matrix():
    g = RotorGeometry(positions=[(0.3, 0.1), (-0.2, 0.25), (0.0, -0.3), (-0.1, -0.1)],
                      spin=[1, -1, 1, -1], thrust_scale=[1.0, 0.9, 1.0, 0.8])
    W = wrench_effectiveness(g, 6.0, 0.2)
    assert np.array_equal(W[[2, 3, 4, 5]], effectiveness_matrix(g, 6.0, 0.2))


def test_a_full_inertia_tensor_enters_eulers_equation():
    J = [[0.03, 0.002, -0.001], [0.002, 0.035, 0.0005], [-0.001, 0.0005, 0.05]]
    vehicle = vehicle_spec_from_mapping(_with("body.inertia", J)).build()
    assert vehicle.body.products_of_inertia == (0.002, -0.001, 0.0005)
    rng = np.random.default_rng(1)
    x = np.concatenate([np.zeros(9), rng.normal(size=3), np.full(4, 0.5)])
    u = np.array([0.6, 0.4, 0.5, 0.5])
    xdot = np.asarray(vehicle.dynamics(x, u, np.ones(4), np.zeros(6),
                                       vehicle.nominal_uncertain)).ravel()
    # omega' = J^-1 (tau - omega x J omega): compare with the principal-axis vehicle's torque
    # (the same rotors, drag and gyroscopic terms), which gives tau = I_diag omega'_diag +
    # omega x I_diag omega.
    principal = vehicle_spec_from_mapping(_with("body.inertia", [0.03, 0.035, 0.05])).build()
    xdot_p = np.asarray(principal.dynamics(x, u, np.ones(4), np.zeros(6),
                                           principal.nominal_uncertain)).ravel()
    w, diag = x[9:12], np.array([0.03, 0.035, 0.05])
    tau = diag * xdot_p[9:12] + np.cross(w, diag * w)
    Jm = np.array(J)
    np.testing.assert_allclose(xdot[9:12], np.linalg.solve(Jm, tau - np.cross(w, Jm @ w)),
                               rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="not positive definite"):
        vehicle_spec_from_mapping(_with("body.inertia", [[0.03, 0.04, 0], [0.04, 0.03, 0],
                                                         [0, 0, 0.05]])).build()
