"""PX4 airframes: read a vehicle's rotors from PX4's control-allocation parameters, write them
back, and PX4's own 6-row effectiveness.

PX4 describes a multirotor by ``CA_ROTOR_COUNT`` and, for rotor ``i`` (0-based),
``CA_ROTOR{i}_PX/PY/PZ`` (position, m), ``CA_ROTOR{i}_AX/AY/AZ`` (thrust axis),
``CA_ROTOR{i}_CT`` (thrust at full command, N) and ``CA_ROTOR{i}_KM`` (moment ratio, m:
positive for a counter-clockwise rotor), in PX4's body frame FRD (x forward, y right, z down).
A parameter an airframe does not set takes the default of PX4's ``control_allocator``
``module.yaml`` (:data:`PX4_DEFAULTS`: axis (0, 0, -1), i.e. up, KM 0.05, CT 6.5, position 0).

Two sources are read (:func:`parse_px4_parameters`): an airframe script
(``ROMFS/px4fmu_common/init.d/airframes/*``: ``param set-default NAME VALUE`` and
``param set NAME VALUE`` statements, also separated by ``;``, ``#`` comments, the rest ignored;
a value set with ``param set`` wins over a default) and a QGroundControl ``.params`` file
(tab-separated ``vehicle component NAME VALUE type``). The toolkit's body frame is x forward,
y left, z up: a vector ``(x, y, z)`` in FRD is ``(x, -y, -z)`` here, a rotation by pi about x,
under which moments transform as forces do.

:func:`px4_effectiveness` is ``ActuatorEffectivenessRotors::computeEffectivenessMatrix``
(PX4-Autopilot, ``src/modules/control_allocator/ActuatorEffectiveness/
ActuatorEffectivenessRotors.cpp``) computed from a vehicle file: rows roll, pitch, yaw moment,
then Fx, Fy, Fz, in FRD, per unit command.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .vehicle_file import RotorSpec, VehicleSpec, vehicle_spec_from_mapping

__all__ = ["NUM_ROTORS_MAX", "PX4_DEFAULTS", "PX4_ROWS", "Px4Import", "parse_px4_parameters",
           "px4_effectiveness", "px4_parameter_lines", "read_px4_file", "vehicle_spec_from_px4"]

#: Defaults of the per-rotor parameters in PX4's control_allocator module.yaml.
PX4_DEFAULTS: Mapping[str, float] = {"PX": 0.0, "PY": 0.0, "PZ": 0.0, "AX": 0.0, "AY": 0.0,
                                     "AZ": -1.0, "CT": 6.5, "KM": 0.05}
#: Rows of PX4's effectiveness matrix (moments, then forces, body frame FRD).
PX4_ROWS: tuple[str, ...] = ("roll", "pitch", "yaw", "Fx", "Fy", "Fz")
#: PX4's limit on rotors (ActuatorEffectivenessRotors::NUM_ROTORS_MAX).
NUM_ROTORS_MAX = 12

_ROTOR_PARAM = re.compile(r"CA_ROTOR(\d+)_(PX|PY|PZ|AX|AY|AZ|CT|KM)$")
_FLOAT32_EPS = float(np.finfo(np.float32).eps)


def _value(source: str, line: int, name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{source}:{line}: {name} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{source}:{line}: {name} = {text!r} is not finite")
    return value


def parse_px4_parameters(text: str, source: str = "<px4>") -> dict[str, float]:
    """The numeric parameters of an airframe script or a QGroundControl ``.params`` file.

    Raises
    ------
    ValueError
        One line naming the file, the line and the parameter whose value is not a number.
    """
    defaults: dict[str, float] = {}
    values: dict[str, float] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0]
        fields = line.split("\t")
        if len(fields) >= 4 and fields[0].strip().isdigit() and fields[1].strip().isdigit():
            name = fields[2].strip()  # QGroundControl: vehicle, component, name, value, type
            values[name] = _value(source, number, name, fields[3].strip())
            continue
        for statement in line.split(";"):
            words = statement.split()
            if len(words) >= 4 and words[0] == "param" and words[1] in ("set", "set-default"):
                target = values if words[1] == "set" else defaults
                target[words[2]] = _value(source, number, words[2], words[3])
    return {**defaults, **values}


@dataclass(frozen=True)
class Px4Import:
    """What :func:`vehicle_spec_from_px4` made of a PX4 parameter set.

    Attributes
    ----------
    spec
        The vehicle file (the multicopter's rotors, FRD converted to the toolkit's frame).
    px4_index
        PX4's 0-based rotor index of each rotor of ``spec``.
    left_out
        ``(index, reason)`` of each PX4 rotor not in the vehicle (not pushing upwards, e.g.
        a VTOL's pusher motor).
    """

    spec: VehicleSpec
    px4_index: tuple[int, ...]
    left_out: tuple[tuple[int, str], ...]


def _rotors_frd(params: Mapping[str, float], source: str) -> list[dict[str, float]]:
    if "CA_ROTOR_COUNT" not in params:
        raise ValueError(f"{source}: CA_ROTOR_COUNT is not set (PX4's default is 0 rotors)")
    count_value = params["CA_ROTOR_COUNT"]
    count = int(count_value)
    if count != count_value or not 1 <= count <= NUM_ROTORS_MAX:
        raise ValueError(f"{source}: CA_ROTOR_COUNT = {count_value:g} must be a whole number in "
                         f"1..{NUM_ROTORS_MAX}")
    for name in params:
        found = _ROTOR_PARAM.match(name)
        if found and int(found.group(1)) >= count:
            raise ValueError(f"{source}: {name} is set but CA_ROTOR_COUNT = {count} (rotors "
                             f"0..{count - 1})")
    return [{key: params.get(f"CA_ROTOR{i}_{key}", default)
             for key, default in PX4_DEFAULTS.items()} for i in range(count)]


def vehicle_spec_from_px4(params: Mapping[str, float], *, name: str,
                          mass: float | None = None,
                          inertia: tuple[float, float, float] | None = None,
                          bandwidth: float = 15.0, source: str = "<px4>") -> Px4Import:
    """The vehicle file of a PX4 airframe's multicopter rotors.

    Mass and inertia are the given ones, else PX4's simulator parameters ``SIH_MASS``,
    ``SIH_IXX``, ``SIH_IYY``, ``SIH_IZZ`` (and the products ``SIH_IXY``, ``SIH_IXZ``,
    ``SIH_IYZ``, turned to this frame) when the airframe sets them. A rotor counts as the
    multicopter's when PX4's ``getUpwardsMotors`` would (``|ax|, |ay| < 0.1``,
    ``az < -0.5``); the others are left out with the reason.

    Raises
    ------
    ValueError
        One line: a missing or bad ``CA_ROTOR_COUNT``, a rotor index beyond it, a zero axis, a
        zero or negative thrust coefficient, no mass or inertia, a bad vehicle.
    """
    rotors_frd = _rotors_frd(params, source)
    if mass is None:
        mass = params.get("SIH_MASS")
        if mass is None:
            raise ValueError(f"{source}: no mass: give --mass (the airframe sets no SIH_MASS)")
    if inertia is None:
        moments = [params.get(f"SIH_I{a}{a}") for a in "XYZ"]
        if any(m is None for m in moments):
            raise ValueError(f"{source}: no inertia: give --inertia IXX,IYY,IZZ (the airframe "
                             "sets no SIH_IXX, SIH_IYY, SIH_IZZ)")
        jxy, jxz, jyz = (params.get(k, 0.0) for k in ("SIH_IXY", "SIH_IXZ", "SIH_IYZ"))
        if jxy or jxz or jyz:
            # The tensor in FRD, turned to x forward, y left, z up: J_xy, J_xz change sign.
            inertia = [[moments[0], _neg(jxy), _neg(jxz)], [_neg(jxy), moments[1], jyz],
                       [_neg(jxz), jyz, moments[2]]]
        else:
            inertia = tuple(float(m) for m in moments)  # type: ignore[arg-type]
    rotors, index, left_out = [], [], []
    for i, r in enumerate(rotors_frd):
        axis = np.array([r["AX"], r["AY"], r["AZ"]])
        norm = float(np.linalg.norm(axis))
        if norm <= _FLOAT32_EPS:
            raise ValueError(f"{source}: CA_ROTOR{i}: the axis (AX, AY, AZ) is a zero vector")
        if r["CT"] <= _FLOAT32_EPS:
            raise ValueError(f"{source}: CA_ROTOR{i}_CT = {r['CT']:g}: the thrust coefficient "
                             "must be positive")
        a = axis / norm
        if not (abs(a[0]) < 0.1 and abs(a[1]) < 0.1 and a[2] < -0.5):
            left_out.append((i, f"axis ({a[0]:g}, {a[1]:g}, {a[2]:g}) does not push upwards "
                                "(not a multicopter rotor)"))
            continue
        km = r["KM"]
        rotors.append({
            "position": [r["PX"], _neg(r["PY"]), _neg(r["PZ"])],
            "axis": [r["AX"], _neg(r["AY"]), _neg(r["AZ"])],
            # PX4: KM > 0 for a counter-clockwise rotor; the spin gives the sign here.
            "spin": "ccw" if km > 0 else "cw",
            "max_thrust": r["CT"], "moment_ratio": abs(km)})
        index.append(i)
    if not rotors:
        raise ValueError(f"{source}: no rotor pushes upwards: not a multicopter")
    for rotor in rotors:
        if rotor["axis"] == [0.0, 0.0, 1.0]:
            del rotor["axis"]
    data = {"name": name, "layout": f"px4-{name}",
            "body": {"mass": mass, "inertia": [list(r) if isinstance(r, list) else r
                                               for r in inertia]},
            "motors": {"bandwidth": bandwidth}, "rotors": rotors}
    spec = vehicle_spec_from_mapping(data, source)
    return Px4Import(spec=spec, px4_index=tuple(index), left_out=tuple(left_out))


def _neg(x: float) -> float:
    """``-x`` without a negative zero (files read "0.0", not "-0.0")."""
    return -x + 0.0


def _frd(v: tuple[float, float, float]) -> tuple[float, float, float]:
    return (v[0], _neg(v[1]), _neg(v[2]))


def _rotor_coefficients(spec: VehicleSpec, r: RotorSpec) -> tuple[float, float]:
    """``(CT, KM)`` of a rotor in PX4's terms: :meth:`VehicleSpec.rotor_coefficients` with
    PX4's sign (``KM > 0`` counter-clockwise)."""
    thrust, ratio = spec.rotor_coefficients(r)
    return thrust, -r.spin * ratio


def px4_parameter_lines(spec: VehicleSpec) -> str:
    """The ``param set-default CA_ROTOR...`` lines of a vehicle file (PX4's frame, 0-based
    rotors); :func:`vehicle_spec_from_px4` reads them back to the same rotors."""
    lines = [f"# {spec.name}: written by rotorftc vehicle export-px4",
             f"param set-default CA_ROTOR_COUNT {spec.n_rotors}"]
    for i, r in enumerate(spec.rotors):
        ct, km = _rotor_coefficients(spec, r)
        position, axis = _frd(r.position), _frd(r.axis)
        for key, value in (("PX", position[0]), ("PY", position[1]), ("PZ", position[2]),
                           ("AX", axis[0]), ("AY", axis[1]), ("AZ", axis[2]), ("CT", ct),
                           ("KM", km)):
            lines.append(f"param set-default CA_ROTOR{i}_{key} {value!r}")
    return "\n".join(lines) + "\n"


def px4_effectiveness(spec: VehicleSpec) -> np.ndarray:
    """PX4's effectiveness of a vehicle file's rotors: (6, m), rows :data:`PX4_ROWS`, FRD.

    For each rotor the thrust ``CT a`` and the moment ``CT (p x a) - CT KM a`` with the unit
    axis ``a`` and position ``p`` in FRD and PX4's signed ``KM``.
    """
    columns = []
    for r in spec.rotors:
        ct, km = _rotor_coefficients(spec, r)
        p = np.array(_frd(r.position))
        a = np.array(_frd(r.axis)) / np.linalg.norm(r.axis)
        thrust = ct * a
        moment = ct * np.cross(p, a) - ct * km * a
        columns.append(np.concatenate([moment, thrust]))
    return np.array(columns).T


def read_px4_file(path: str | Path) -> dict[str, float]:
    """:func:`parse_px4_parameters` of a file (one-line error if it cannot be read)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the PX4 parameter file ({exc})") from None
    return parse_px4_parameters(text, str(path))
