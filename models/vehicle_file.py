"""Vehicle files: a multirotor described in TOML, checked key by key, built into a
:class:`~models.vehicle.Vehicle`.

A file holds what the models need and nothing they would ignore::

    name = "hexa"                  # an identifier: it names the generated C
    layout = "hexa-x"              # optional, the layout's label in results

    [body]
    mass = 1.5                     # kg
    inertia = [0.03, 0.03, 0.05]   # principal moments, kg m^2, or the symmetric positive
                                   # definite 3x3 tensor (products of inertia included)
    # arm_length, translational_drag, rotational_drag, rotor_inertia, gravity: optional,
    # the defaults of models.parameters.RigidBodyParams; arm_length defaults to the largest
    # horizontal rotor distance.

    [motors]
    max_thrust = 8.0               # N per motor at full command (or thrust_gain, torque_gain
    moment_ratio = 0.05            # and pwm_span as Table 3.1 gives them); reaction torque
    bandwidth = 40.0               # per newton of thrust, m; motor lag, rad/s
    # max_speed, u_min, u_max: optional

    [[rotors]]                     # one table per motor, motor 1 first
    position = [0.25, 0.0, 0.0]    # m, body frame: x forward, y left, z up
    spin = "cw"                    # seen from above ("cw" or "ccw")
    # axis = [0, 0, 1]             # thrust direction, default straight up
    # max_thrust, moment_ratio     # this rotor's, if not the motors' ones
    # thrust_scale = 1.0           # e.g. below 1 for the lower rotor of a coaxial pair

Every error is one line that names the file and the key (``vehicle.toml: rotors[3].axis: a
zero vector``). :data:`THESIS_VEHICLES` are the two vehicles of the thesis as such files;
they build the vehicles of :func:`~models.vehicle.qball_x4` and
:func:`~models.vehicle.coaxial_octorotor_vehicle` exactly (the same parameters, bit for
bit).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .geometry import RotorGeometry
from .parameters import ActuatorParams, RigidBodyParams
from .validation import finite
from .vehicle import Vehicle

__all__ = ["THESIS_VEHICLES", "RotorSpec", "VehicleSpec", "load_vehicle", "read_vehicle_file",
           "spec_of", "vehicle_spec_from_mapping"]

#: The vehicle files shipped with the toolkit, by name.
THESIS_VEHICLES: Mapping[str, Path] = {
    "qball_x4": Path(__file__).with_name("vehicles") / "qball_x4.toml",
    "octorotor": Path(__file__).with_name("vehicles") / "octorotor.toml",
}

_SPINS = {"cw": 1.0, "ccw": -1.0}
_TOP = {"name", "layout", "form", "body", "motors", "rotors"}
_BODY = {"mass", "inertia", "arm_length", "translational_drag", "rotational_drag",
         "rotor_inertia", "gravity"}
_MOTORS = {"max_thrust", "moment_ratio", "thrust_gain", "torque_gain", "pwm_span", "bandwidth",
           "max_speed", "u_min", "u_max"}
_ROTOR = {"position", "axis", "spin", "max_thrust", "moment_ratio", "thrust_scale"}


@dataclass(frozen=True)
class RotorSpec:
    """One rotor of a vehicle file (body frame x forward, y left, z up).

    ``max_thrust`` (N) and ``moment_ratio`` (m: reaction torque per newton of thrust) are
    this rotor's when given, else the motors' ones.
    """

    position: tuple[float, float, float]
    spin: float
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    max_thrust: float | None = None
    moment_ratio: float | None = None
    thrust_scale: float = 1.0


@dataclass(frozen=True)
class VehicleSpec:
    """The content of a vehicle file, checked (:func:`vehicle_spec_from_mapping`)."""

    name: str
    rotors: tuple[RotorSpec, ...]
    body: Mapping[str, Any]
    motors: Mapping[str, Any]
    layout: str = "custom"
    form: str = "full"
    source: str = field(default="<vehicle>", compare=False)

    @property
    def n_rotors(self) -> int:
        """Number of rotors."""
        return len(self.rotors)

    def actuators(self) -> ActuatorParams:
        """The motors' parameters; with per-rotor thrusts, scaled to the strongest rotor."""
        m = dict(self.motors)
        common = {k: m[k] for k in ("bandwidth", "max_speed", "u_min", "u_max") if k in m}
        if "pwm_span" in m or "thrust_gain" in m or "torque_gain" in m:
            gains = {k: m[k] for k in ("thrust_gain", "torque_gain", "pwm_span") if k in m}
            return ActuatorParams(**gains, **common)
        thrust = self.reference_thrust()
        ratio = self.reference_moment_ratio()
        gain = ActuatorParams.thrust_gain  # the dataclass default, N per unit PWM
        # torque_gain such that max_torque = ratio * max_thrust on the same PWM span.
        return ActuatorParams.from_max_thrust(thrust, torque_gain=ratio * gain, **common)

    def reference_thrust(self) -> float:
        """The thrust the motors' ``max_thrust`` stands for: the motors' value, else the
        largest rotor's."""
        if "max_thrust" in self.motors:
            return float(self.motors["max_thrust"])
        return max(float(r.max_thrust) for r in self.rotors if r.max_thrust is not None)

    def reference_moment_ratio(self) -> float:
        """The motors' moment ratio, else the largest rotor's."""
        if "moment_ratio" in self.motors:
            return float(self.motors["moment_ratio"])
        return max(float(r.moment_ratio) for r in self.rotors if r.moment_ratio is not None)

    def rotor_coefficients(self, rotor: RotorSpec,
                           actuators: ActuatorParams | None = None) -> tuple[float, float]:
        """``(thrust, moment_ratio)`` of a rotor: its thrust at full command (N, its own
        ``max_thrust`` or the motors', times ``thrust_scale``) and its reaction torque per
        newton of thrust (m: its own ratio, else the motors' torque over this thrust for a
        rotor that gives neither, else the motors' ratio)."""
        a = self.actuators() if actuators is None else actuators
        thrust = (a.max_thrust if rotor.max_thrust is None else rotor.max_thrust) \
            * rotor.thrust_scale
        if rotor.moment_ratio is not None:
            return float(thrust), float(rotor.moment_ratio)
        if rotor.max_thrust is None:
            return float(thrust), float(a.max_torque / thrust)  # the motors' torque
        return float(thrust), float(a.max_torque / a.max_thrust)

    def geometry(self) -> RotorGeometry:
        """The rotor layout; per-rotor thrusts and moment ratios
        (:meth:`rotor_coefficients`) become thrust and torque scales against
        :meth:`actuators`."""
        a = self.actuators()
        thrust_scale, torque_scale = [], []
        for r in self.rotors:
            thrust, ratio = self.rotor_coefficients(r, a)
            thrust_scale.append(r.thrust_scale if r.max_thrust is None
                                else thrust / a.max_thrust)
            # A rotor that gives neither has the motors' torque exactly (no round trip).
            torque_scale.append(1.0 if r.max_thrust is None and r.moment_ratio is None
                                else ratio * thrust / a.max_torque)
        return RotorGeometry(
            positions=np.array([r.position for r in self.rotors], dtype=float),
            spin=np.array([r.spin for r in self.rotors]),
            thrust_scale=np.array(thrust_scale), name=self.layout,
            axes=np.array([r.axis for r in self.rotors], dtype=float),
            torque_scale=np.array(torque_scale))

    def rigid_body(self) -> RigidBodyParams:
        """The airframe's parameters (arm length: the file's, else the largest horizontal
        rotor distance)."""
        body = dict(self.body)
        inertia = np.asarray(body.pop("inertia"), dtype=float)
        body["inertia"] = tuple(float(x) for x in (np.diag(inertia) if inertia.ndim == 2
                                                   else inertia))
        if inertia.ndim == 2 and np.any(inertia != np.diag(np.diag(inertia))):
            body["products_of_inertia"] = (float(inertia[0, 1]), float(inertia[0, 2]),
                                           float(inertia[1, 2]))
        if "arm_length" not in body:
            body["arm_length"] = max(math.hypot(r.position[0], r.position[1])
                                     for r in self.rotors)
        for key in ("translational_drag", "rotational_drag"):
            if key in body:
                body[key] = tuple(float(x) for x in body[key])
        return RigidBodyParams(**body)

    def build(self) -> Vehicle:
        """The :class:`~models.vehicle.Vehicle` of this file (tilted rotors: see
        :attr:`~models.vehicle.Vehicle.lateral_force_note`)."""
        return Vehicle(name=self.name, body=self.rigid_body(), actuators=self.actuators(),
                       geometry=self.geometry(), form=self.form)  # type: ignore[arg-type]

    def to_toml(self) -> str:
        """The file's text (read back by :func:`vehicle_spec_from_mapping` to this spec)."""
        lines = [f"name = {_toml(self.name)}", f"layout = {_toml(self.layout)}"]
        if self.form != "full":
            lines.append(f"form = {_toml(self.form)}")
        for section, values in (("body", self.body), ("motors", self.motors)):
            lines += ["", f"[{section}]"]
            lines += [f"{key} = {_toml(value)}" for key, value in values.items()]
        for r in self.rotors:
            lines += ["", "[[rotors]]", f"position = {_toml(list(r.position))}",
                      f"spin = {_toml('cw' if r.spin > 0 else 'ccw')}"]
            if r.axis != (0.0, 0.0, 1.0):
                lines.append(f"axis = {_toml(list(r.axis))}")
            for key in ("max_thrust", "moment_ratio"):
                if getattr(r, key) is not None:
                    lines.append(f"{key} = {_toml(getattr(r, key))}")
            if r.thrust_scale != 1.0:
                lines.append(f"thrust_scale = {_toml(r.thrust_scale)}")
        return "\n".join(lines) + "\n"


def _toml(value: Any) -> str:
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)  # the shortest text that reads back to the same float
    if isinstance(value, Sequence):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


# ---- Checking -------------------------------------------------------------------------------

def _number(where: str, value: Any) -> float:
    # A TOML number only (models.validation.finite would also take the text "1.5").
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where}: expected a number, got {value!r}")
    return finite(where, value)


def _positive(where: str, value: Any) -> float:
    number = _number(where, value)
    if number <= 0:
        raise ValueError(f"{where}: must be positive, got {number:g}")
    return number


def _vector(where: str, value: Any, size: int = 3) -> tuple[float, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) != size:
        raise ValueError(f"{where}: expected {size} numbers, got {value!r}")
    return tuple(_number(f"{where}[{i}]", v) for i, v in enumerate(value))


def _table(where: str, value: Any, allowed: set[str]) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{where}: expected a table, got {value!r}")
    unknown = sorted(set(value) - allowed)
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown key (known: {', '.join(sorted(allowed))})")
    return dict(value)


def _inertia(where: str, value: Any) -> list[float] | list[list[float]]:
    if isinstance(value, Sequence) and len(value) == 3 and all(
            isinstance(row, Sequence) and not isinstance(row, str) for row in value):
        matrix = np.array([_vector(f"{where}[{i}]", row) for i, row in enumerate(value)])
        if not np.allclose(matrix, matrix.T, rtol=0.0, atol=1e-12 * np.abs(matrix).max()):
            raise ValueError(f"{where}: the inertia matrix is not symmetric")
        if np.linalg.eigvalsh(matrix).min() <= 0:
            raise ValueError(f"{where}: the inertia matrix is not positive definite")
        return [list(map(float, row)) for row in matrix]
    moments = _vector(where, value)
    for axis, moment in zip("xyz", moments, strict=True):
        if moment <= 0:
            raise ValueError(f"{where}: I_{axis}{axis} must be positive (the inertia must be "
                             f"positive definite), got {moment:g}")
    return list(moments)


def vehicle_spec_from_mapping(data: Mapping[str, Any], source: str = "<vehicle>") -> VehicleSpec:
    """Check the content of a vehicle file (a parsed TOML table).

    Raises
    ------
    ValueError
        One line: ``<source>: <key>: <problem>``.
    """
    try:
        return _spec(data, source)
    except ValueError as exc:
        raise ValueError(f"{source}: {exc}") from None


def _spec(data: Mapping[str, Any], source: str) -> VehicleSpec:
    top = _table("vehicle", data, _TOP)
    for key in ("name", "body", "motors", "rotors"):
        if key not in top:
            raise ValueError(f"{key}: missing")
    name = top["name"]
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"name: must be an identifier (it names the generated C), got {name!r}")
    layout = top.get("layout", "custom")
    if not isinstance(layout, str):
        raise ValueError(f"layout: expected text, got {layout!r}")
    form = top.get("form", "full")
    if form not in ("full", "small_angle"):
        raise ValueError(f"form: must be 'full' or 'small_angle', got {form!r}")

    body = _table("body", top["body"], _BODY)
    for key in ("mass", "inertia"):
        if key not in body:
            raise ValueError(f"body.{key}: missing")
    body["mass"] = _positive("body.mass", body["mass"])
    body["inertia"] = _inertia("body.inertia", body["inertia"])
    for key in ("arm_length", "gravity"):
        if key in body:
            body[key] = _positive(f"body.{key}", body[key])
    if "rotor_inertia" in body:
        body["rotor_inertia"] = _number("body.rotor_inertia", body["rotor_inertia"])
        if body["rotor_inertia"] < 0:
            raise ValueError("body.rotor_inertia: must not be negative")
    for key in ("translational_drag", "rotational_drag"):
        if key in body:
            values = _vector(f"body.{key}", body[key])
            if min(values) < 0:
                raise ValueError(f"body.{key}: must not be negative, got {list(values)}")
            body[key] = list(values)

    motors = _table("motors", top["motors"], _MOTORS)
    for key, value in list(motors.items()):
        motors[key] = _number(f"motors.{key}", value)
    for key in ("max_thrust", "moment_ratio", "thrust_gain", "torque_gain", "pwm_span",
                "bandwidth"):
        if key in motors:
            _positive(f"motors.{key}", motors[key])
    if "bandwidth" not in motors:
        raise ValueError("motors.bandwidth: missing (the motor lag of (2-11), rad/s)")
    gains = {"thrust_gain", "torque_gain", "pwm_span"} & set(motors)
    if gains and {"max_thrust", "moment_ratio"} & set(motors):
        raise ValueError("motors: give max_thrust and moment_ratio, or thrust_gain, "
                         "torque_gain and pwm_span, not both")
    if motors.get("u_min", 0.0) >= motors.get("u_max", 1.0):
        raise ValueError("motors.u_min: must be below motors.u_max")

    rotors_raw = top["rotors"]
    if not isinstance(rotors_raw, Sequence) or isinstance(rotors_raw, str) or not rotors_raw:
        raise ValueError("rotors: expected at least one [[rotors]] table")
    rotors = []
    for i, raw in enumerate(rotors_raw, start=1):
        where = f"rotors[{i}]"
        r = _table(where, raw, _ROTOR)
        if "position" not in r:
            raise ValueError(f"{where}.position: missing")
        if "spin" not in r:
            raise ValueError(f"{where}.spin: missing ('cw' or 'ccw' seen from above)")
        if r["spin"] not in _SPINS:
            raise ValueError(f"{where}.spin: must be 'cw' or 'ccw', got {r['spin']!r}")
        axis = _vector(f"{where}.axis", r.get("axis", (0.0, 0.0, 1.0)))
        if math.hypot(*axis) <= 1e-9:
            raise ValueError(f"{where}.axis: a zero vector")
        thrust = _positive(f"{where}.max_thrust", r["max_thrust"]) if "max_thrust" in r \
            else None
        ratio = None
        if "moment_ratio" in r:
            ratio = _number(f"{where}.moment_ratio", r["moment_ratio"])
            if ratio < 0:
                raise ValueError(f"{where}.moment_ratio: must not be negative (the spin gives "
                                 "the sign)")
        rotors.append(RotorSpec(position=_vector(f"{where}.position", r["position"]),
                                spin=_SPINS[r["spin"]], axis=axis, max_thrust=thrust,
                                moment_ratio=ratio,
                                thrust_scale=_positive(f"{where}.thrust_scale",
                                                       r.get("thrust_scale", 1.0))))
    if not gains:
        for key, per_rotor in (("max_thrust", "max_thrust"), ("moment_ratio", "moment_ratio")):
            if key not in motors and any(getattr(r, per_rotor) is None for r in rotors):
                raise ValueError(f"motors.{key}: missing (some rotors do not give their own)")
    return VehicleSpec(name=name, rotors=tuple(rotors), body=body, motors=motors,
                       layout=layout, form=form, source=source)


def spec_of(vehicle: Vehicle) -> VehicleSpec:
    """The vehicle file of a vehicle built in Python (its motors as Table 3.1 gives them:
    ``thrust_gain``, ``torque_gain``, ``pwm_span``), which builds it back exactly."""
    g, a, b = vehicle.geometry, vehicle.actuators, vehicle.body
    rotors = tuple(
        RotorSpec(position=tuple(float(x) for x in g.positions[i]), spin=float(g.spin[i]),
                  axis=tuple(float(x) for x in g.axes[i]),
                  thrust_scale=float(g.thrust_scale[i]),
                  moment_ratio=None if g.torque_scale[i] == 1.0 else
                  float(g.torque_scale[i] * a.max_torque / (a.max_thrust * g.thrust_scale[i])))
        for i in range(g.n_rotors))
    body = {"mass": b.mass, "inertia": list(b.inertia), "arm_length": b.arm_length,
            "translational_drag": list(b.translational_drag),
            "rotational_drag": list(b.rotational_drag), "rotor_inertia": b.rotor_inertia,
            "gravity": b.gravity}
    motors = {"thrust_gain": a.thrust_gain, "torque_gain": a.torque_gain,
              "pwm_span": a.pwm_span, "bandwidth": a.bandwidth, "max_speed": a.max_speed,
              "u_min": a.u_min, "u_max": a.u_max}
    return VehicleSpec(name=vehicle.name, rotors=rotors, body=body, motors=motors,
                       layout=g.name, form=vehicle.form)


def read_vehicle_file(path: str | Path) -> VehicleSpec:
    """Read and check a vehicle file.

    Raises
    ------
    ValueError
        One line naming the file and the problem (unreadable, not TOML, a bad key).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the vehicle file ({exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None
    return vehicle_spec_from_mapping(data, str(path))


def load_vehicle(path: str | Path) -> Vehicle:
    """The vehicle of a file (:func:`read_vehicle_file`, then :meth:`VehicleSpec.build`)."""
    return read_vehicle_file(path).build()
