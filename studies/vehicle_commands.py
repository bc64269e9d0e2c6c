"""``rotorftc vehicle``: import a PX4 airframe as a vehicle file, write one back, and show
what a vehicle can do (``import-px4``, ``export-px4``, ``show``).

``show`` reports the 4-row effectiveness the allocators use (U_z, U_phi, U_theta, U_psi, the
toolkit's frame) and PX4's 6-row one (:func:`models.px4.px4_effectiveness`), the hover command
(the minimum-norm command of hover, ``pinv(B) (m g, 0, 0, 0)``) and its margin to the limits,
the condition number of ``B``, and for the healthy vehicle, every single and every double
motor failure: whether hover with a moment margin is attainable
(:func:`allocation.attainability.check_hover`), the condition number of the working motors'
matrix and the authority left about each axis. A case whose matrix is near-singular
(condition number above :data:`NEAR_SINGULAR_CONDITION`) is flagged before it is flown: its
pseudo-inverse gains are huge (PX4-Autopilot issue #28589: a hexa with a failed motor and its
opposite stopped lifted off at idle).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from allocation.attainability import check_hover
from codegen.files import atomic_write_text
from models.px4 import (
    PX4_ROWS,
    px4_effectiveness,
    px4_parameter_lines,
    read_px4_file,
    vehicle_spec_from_px4,
)
from models.vehicle_file import VehicleSpec, read_vehicle_file

from .command_line import CommandError, number, output_directory

__all__ = ["NEAR_SINGULAR_CONDITION", "add_vehicle_parser", "run_vehicle", "vehicle_report"]

#: Condition number of a working motors' effectiveness above which a case is near-singular.
NEAR_SINGULAR_CONDITION = 1e3
#: Moment margin asked of hover in every case, N m (as ``check_vehicle_hover``'s default).
HOVER_MARGIN = 0.05
_ROWS4 = ("U_z", "U_phi", "U_theta", "U_psi")


def add_vehicle_parser(sub: Any) -> None:
    """Add ``rotorftc vehicle`` and its actions to ``sub``."""
    vehicle = sub.add_parser("vehicle", help="vehicle files: import or export a PX4 airframe, "
                             "show what a vehicle can do")
    actions = vehicle.add_subparsers(dest="vehicle_action", required=True)
    imp = actions.add_parser("import-px4", help="a vehicle file from a PX4 airframe script or "
                             "a QGroundControl .params file")
    imp.add_argument("file", help="PX4 airframe (param set-default CA_ROTOR...) or .params")
    imp.add_argument("--mass", default=None, help="mass, kg (default: SIH_MASS of the file)")
    imp.add_argument("--inertia", default=None,
                     help="principal moments IXX,IYY,IZZ, kg m^2 (default: SIH_I* of the file)")
    imp.add_argument("--bandwidth", default="15",
                     help="motor bandwidth, rad/s (default 15, the Qball-X4's)")
    imp.add_argument("--name", default=None,
                     help="vehicle name, an identifier (default: from the output file name)")
    imp.add_argument("--out", required=True, help="vehicle file to write (.toml)")
    imp.add_argument("--force", action="store_true", help="replace an existing --out file")
    exp = actions.add_parser("export-px4", help="the CA_ROTOR parameters of a vehicle file")
    exp.add_argument("file", help="vehicle file (.toml)")
    exp.add_argument("--out", default=None, help="file to write (default: standard output)")
    atlas = actions.add_parser("atlas", help="fly every single and double motor failure of "
                               "a vehicle file and check the attainability analysis against "
                               "the flights (studies.atlas.vehicle_atlas)")
    atlas.add_argument("file", help="vehicle file (.toml)")
    atlas.add_argument("--out", default="results", help="results directory")
    atlas.add_argument("--quick", action="store_true",
                       help="a few fault sets, two designs, 16 s flights (a check)")
    show = actions.add_parser("show", help="effectiveness, hover margin, condition number and "
                              "every single and double failure of a vehicle file")
    show.add_argument("file", help="vehicle file (.toml)")
    show.add_argument("--format", default="text", help="text or json (default text)")
    show.add_argument("--figure", default=None, help="also draw the failure table (PNG)")


def _inertia(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise CommandError(f"--inertia needs three values IXX,IYY,IZZ, got {text!r}")
    values = tuple(number("--inertia", p.strip()) for p in parts)
    return values  # type: ignore[return-value]


def run_vehicle(args: argparse.Namespace) -> int:
    """Dispatch ``rotorftc vehicle``: check every argument, then do the work."""
    if args.vehicle_action == "import-px4":
        return _import(args)
    if args.vehicle_action == "export-px4":
        text = px4_parameter_lines(read_vehicle_file(args.file))
        if args.out is None:
            sys.stdout.write(text)
        else:
            print(atomic_write_text(Path(args.out), text))
        return 0
    if args.vehicle_action == "atlas":
        from .atlas import vehicle_atlas

        study = vehicle_atlas(args.file)  # the file, its designs and faults checked first
        out = output_directory(args.out)
        written = study.run(out, quick=args.quick)
        print(out / study.name / "metrics.md")
        return 0 if written else 1
    if args.format not in ("text", "json"):
        raise CommandError(f"--format must be text or json, got {args.format!r}")
    figure = Path(args.figure) if args.figure is not None else None
    if figure is not None and (figure.is_dir() or not figure.parent.exists()):
        raise CommandError(f"cannot write the figure to {args.figure!r}: not a file in an "
                           "existing directory")
    spec = read_vehicle_file(args.file)
    report = vehicle_report(spec)
    if args.format == "json":
        print(json.dumps(report, indent=1))
    else:
        print(report_text(report))
    if figure is not None:
        print(draw_failures(report, figure))
    return 0


def _import(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix != ".toml":
        raise CommandError(f"--out must name a .toml file, got {args.out!r}")
    if out.exists() and not args.force:
        raise CommandError(f"{args.out} exists (give --force to replace it)")
    if not out.parent.exists():
        raise CommandError(f"cannot write {args.out!r}: its directory does not exist")
    mass = None if args.mass is None else number("--mass", args.mass)
    inertia = None if args.inertia is None else _inertia(args.inertia)
    bandwidth = number("--bandwidth", args.bandwidth)
    name = args.name if args.name is not None else out.stem.replace("-", "_")
    if not name.isidentifier():
        raise CommandError(f"--name must be an identifier (it names generated C), got {name!r}")
    params = read_px4_file(args.file)
    imported = vehicle_spec_from_px4(params, name=name, mass=mass, inertia=inertia,
                                     bandwidth=bandwidth, source=args.file)
    note = imported.spec.build().lateral_force_note  # built: the models can fly it
    header = (f"# Imported by rotorftc vehicle import-px4 from {Path(args.file).name}: PX4 "
              f"rotors {', '.join(str(i) for i in imported.px4_index)} (0-based) are motors "
              f"1..{imported.spec.n_rotors}; body frame x forward, y left, z up.\n")
    for index, reason in imported.left_out:
        header += f"# PX4 rotor {index} left out: {reason}.\n"
    print(atomic_write_text(out, header + imported.spec.to_toml()))
    for index, reason in imported.left_out:
        print(f"PX4 rotor {index} left out: {reason}", file=sys.stderr)
    if note:
        print(note, file=sys.stderr)
    return 0


# ---- The report -----------------------------------------------------------------------------

def _authority(B: np.ndarray, umin: float, umax: float, health: np.ndarray,
               weight: float) -> tuple[bool, list[str], list[float] | None]:
    check = check_hover(B, umin, umax, health=health, weight=weight, margin=HOVER_MARGIN)
    env = check.envelope
    if env.min is None or env.max is None:
        return check.possible, list(check.reasons), None
    return check.possible, list(check.reasons), [float(min(-lo, hi))
                                                 for lo, hi in zip(env.min, env.max,
                                                                   strict=True)]


def _condition(B: np.ndarray) -> float:
    s = np.linalg.svd(B, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")


def vehicle_report(spec: VehicleSpec) -> dict[str, Any]:
    """What ``rotorftc vehicle show`` prints, as JSON-able data (motors 1-based)."""
    vehicle = spec.build()
    B = vehicle.effectiveness
    a = vehicle.actuators
    weight = vehicle.body.mass * vehicle.body.gravity
    hover = np.linalg.pinv(B) @ np.array([weight, 0.0, 0.0, 0.0])
    m = vehicle.n_motors
    cases = []
    for size in (0, 1, 2):
        for failed in itertools.combinations(range(m), size):
            health = np.ones(m)
            health[list(failed)] = 0.0
            working = B[:, health > 0]
            possible, reasons, authority = _authority(B, a.u_min, a.u_max, health, weight)
            rank = int(np.linalg.matrix_rank(working))
            condition = _condition(working) if rank == B.shape[0] else None
            cases.append({"failed": [i + 1 for i in failed], "hover": possible, "rank": rank,
                          "condition": condition,
                          # Full rank but barely: huge pseudo-inverse gains (PX4 #28589).
                          "near_singular": condition is not None
                          and condition > NEAR_SINGULAR_CONDITION,
                          "authority": authority, "reasons": reasons})
    return {
        "name": spec.name, "motors": m, "mass": vehicle.body.mass, "weight": weight,
        "effectiveness_rows": list(_ROWS4), "effectiveness": B.tolist(),
        "px4_effectiveness_rows": list(PX4_ROWS),
        "px4_effectiveness": px4_effectiveness(spec).tolist(),
        "hover_command": hover.tolist(),
        "hover_margin": float(min(a.u_max - hover.max(), hover.min() - a.u_min)),
        "condition": _condition(B),
        "lateral_force_note": vehicle.lateral_force_note,
        "near_singular_condition": NEAR_SINGULAR_CONDITION,
        "hover_moment_margin": HOVER_MARGIN,
        "cases": cases,
    }


def _matrix(rows: list[str], M: list[list[float]]) -> list[str]:
    width = max(len(r) for r in rows)
    return [f"  {name:<{width}} " + " ".join(f"{x:9.4f}" for x in row)
            for name, row in zip(rows, M, strict=True)]


def report_text(report: dict[str, Any]) -> str:
    """The report as text: matrices, hover, then the failure table."""
    m = report["motors"]
    header = " " * 10 + " ".join(f"{f'motor {j}':>9}" for j in range(1, m + 1))
    lines = [f"vehicle {report['name']}: {m} motors, {report['mass']:g} kg "
             f"(hover {report['weight']:.2f} N)", "",
             "effectiveness (toolkit frame x forward, y left, z up; N, N m per unit command):",
             header, *_matrix(report["effectiveness_rows"], report["effectiveness"]), "",
             "PX4 effectiveness (computeEffectivenessMatrix: FRD, moments then forces):",
             header, *_matrix(report["px4_effectiveness_rows"], report["px4_effectiveness"]),
             "", "hover command (minimum norm): "
             + ", ".join(f"{u:.3f}" for u in report["hover_command"])
             + f"; margin to the limits {report['hover_margin']:.3f}",
             f"condition number of B: {report['condition']:.2f}",
             *([report["lateral_force_note"]] if report["lateral_force_note"] else []), "",
             f"failures (hover with {report['hover_moment_margin']:g} N m of moment margin; "
             f"near-singular: condition number above {report['near_singular_condition']:g}):",
             f"  {'failed':<10} {'hover':<6} {'condition':>10}  authority roll/pitch/yaw N m"]
    for case in report["cases"]:
        failed = ",".join(str(j) for j in case["failed"]) or "none"
        cond = (f"rank {case['rank']}" if case["condition"] is None
                else f"{case['condition']:.1f}")
        authority = ("-" if case["authority"] is None
                     else "/".join(f"{x:+.3f}" for x in case["authority"]))
        flag = "  NEAR-SINGULAR" if case["near_singular"] else ""
        lines.append(f"  {failed:<10} {'yes' if case['hover'] else 'no':<6} {cond:>10}  "
                     f"{authority}{flag}")
    return "\n".join(lines)


def draw_failures(report: dict[str, Any], path: Path) -> Path:
    """The failure table as a figure: motor i and j failed in cell (i, j), a single failure
    on the diagonal; green hover attainable, red not, a cross for a near-singular matrix."""
    from matplotlib.colors import ListedColormap

    from .output import pyplot, save_figure

    plt = pyplot()

    m = report["motors"]
    grid = np.full((m, m), np.nan)
    singular = np.zeros((m, m), dtype=bool)
    for case in report["cases"]:
        failed = case["failed"]
        if not failed:
            continue
        i, j = (failed[0] - 1, failed[-1] - 1)
        for a, b in ((i, j), (j, i)):
            grid[a, b] = 1.0 if case["hover"] else 0.0
            singular[a, b] = case["near_singular"]
    fig, ax = plt.subplots(figsize=(1.0 + 0.5 * m, 1.0 + 0.5 * m))
    ax.imshow(grid, cmap=ListedColormap(["#d62728", "#2ca02c"]), vmin=0,
              vmax=1)
    for a, b in zip(*np.nonzero(singular), strict=True):
        ax.text(b, a, "x", ha="center", va="center", color="k")
    ax.set_xticks(range(m), [str(j) for j in range(1, m + 1)])
    ax.set_yticks(range(m), [str(j) for j in range(1, m + 1)])
    ax.set_xlabel("failed motor")
    ax.set_ylabel("failed motor")
    ax.set_title(f"{report['name']}: hover after failures\n(green yes, red no, x near-singular)",
                 fontsize=9)
    fig.tight_layout()
    try:
        return save_figure(fig, path)
    finally:
        plt.close(fig)
