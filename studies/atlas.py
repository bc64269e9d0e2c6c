"""Fault-tolerance atlases: campaigns over fault sets, checked against the attainability
analysis.

``atlas-octorotor`` flies the coaxial octorotor of Chapter 6 (ch6-case1's fault-free base:
lift to 0.5 m, pitch steps (6-39), 100 rad/s motors, full fault information) through every
single and double motor failure at 14 s (each pair once, :mod:`studies.campaign_spec`'s
``unordered``) and motor 1's failure with a 25/50/75 % loss on each other motor, for each
allocator (wpi, rpi, wls and the QP as generated C, ``compiled-qp``) and each controller
(ASMCA, NSMCA, LQRCA). ``atlas-qball`` flies the Qball-X4 of ch3-case2 (pitch steps, 100 rad/s
motors) with a 0-80 % loss on motor 1 at 14 s against the per-motor thrust limit (6-10 N: the
thrust-margin question), for NSMC, ASMC and the Chapter 4 laws when the registry has them.

For each fault set the attainability analysis
(:func:`allocation.attainability.check_vehicle_hover`: hover thrust with a moment margin about
every axis inside the faulty vehicle's attainable set) predicts "attainable" or not; the
simulations say whether any design completed the flight (the loss criteria of the scenario:
ground, tilt, height and roll/pitch envelope; yaw is free), and whether one also tracked the
reference (attitude RMSEs below :data:`ATTITUDE_TRACKED`, height RMSE below
:data:`HEIGHT_TRACKED`): a vehicle can survive a fault set whose hover has no moment margin,
sagging and tilting inside the envelope. ``agreement.md`` gives the agreement table and
every disagreement with its reason, from the numbers.

Quick mode (tests) flies a few fault sets, two designs and 16 s flights in this process;
the full atlas runs on a local Dask cluster of one worker per core.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from allocation.attainability import check_vehicle_hover
from codegen.files import atomic_write_text
from codegen.provenance import package_versions
from controllers.registry import LAWS
from models.fault_information import opposite_motors
from models.faults import FaultSchedule
from models.vehicle_file import read_vehicle_file

from .campaign import run_campaign
from .campaign_spec import CampaignSpec, parse_spec
from .execution import Executor, usable_cores
from .output import format_markdown_table, write_table
from .study import Study

__all__ = ["ATLAS_OCTOROTOR", "ATLAS_QBALL", "ATLAS_STUDIES", "ATTITUDE_TRACKED",
           "HEIGHT_TRACKED", "MARGIN", "VEHICLE_DESIGNS", "agreement_rows", "run_atlas",
           "tracked", "vehicle_atlas"]

#: A completed flight "tracked" if its roll, pitch and yaw RMSEs stay below this, rad (3 deg) ...
ATTITUDE_TRACKED = math.radians(3.0)
#: ... and its height RMSE below this, m.
HEIGHT_TRACKED = 0.1
#: Moment margin the analysis demands about each axis, N m (that of check_vehicle_hover).
#: Attitude authority the attainability check asks for about each axis, N m.
MARGIN = 0.05

OCTO_ALLOCATORS = ("wpi", "rpi", "wls", "compiled-qp")
OCTO_LAWS = ("ASMCA", "NSMCA", "LQRCA")
QBALL_LAWS = ("NSMC", "ASMC", "cASMC", "ASMC4", "AFSMC")


@dataclass(frozen=True)
class AtlasPart:
    """One campaign of an atlas: a name and its spec (full and quick)."""

    name: str
    full: Mapping[str, Any]
    quick: Mapping[str, Any]

    def spec(self, quick: bool) -> CampaignSpec:
        """The checked spec."""
        return parse_spec(self.quick if quick else self.full)


def _octorotor_parts() -> tuple[AtlasPart, ...]:
    designs = [f"{law}/{alloc}" for law in OCTO_LAWS for alloc in OCTO_ALLOCATORS]
    quick_designs = ["ASMCA/wls", "NSMCA/wpi"]
    base = {"base": "ch6-case1/step-0", "chunk_size": 12}
    pairs = {**base, "designs": designs,
             "faults": ["fail:motor={motor_a},start=14", "fail:motor={motor_b},start=14"],
             "axes": {"motor_a": list(range(1, 9)), "motor_b": list(range(1, 9))},
             "unordered": [["motor_a", "motor_b"]]}
    losses = {**base, "designs": designs,
              "faults": ["fail:motor=1,start=14", "loe:motor={motor},loss={loss},start=14"],
              "axes": {"motor": list(range(2, 9)), "loss": [0.25, 0.5, 0.75]}}
    quick = {"designs": quick_designs, "duration": 16.0, "chunk_size": 4}
    return (
        AtlasPart("failures", pairs, {**pairs, **quick,
                                      "axes": {"motor_a": [1, 2, 5], "motor_b": [1, 2, 5]}}),
        AtlasPart("loss-grid", losses, {**losses, **quick,
                                        "axes": {"motor": [2, 5], "loss": [0.5]}}),
    )


def _qball_parts() -> tuple[AtlasPart, ...]:
    laws = [law for law in QBALL_LAWS if law in LAWS]
    spec = {"base": "ch3-case2/lag100", "designs": laws, "chunk_size": 9,
            "faults": ["loe:motor=1,loss={loss_1},start=14"],
            "plant": {"max_thrust": "{thrust_N}"},
            "axes": {"loss_1": [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8],
                     "thrust_N": [6.0, 7.0, 8.0, 9.0, 10.0]}}
    quick = {**spec, "designs": laws[:2], "duration": 16.0, "chunk_size": 4,
             "axes": {"loss_1": [0.0, 0.5], "thrust_N": [6.0, 8.0]}}
    return (AtlasPart("loss-thrust", spec, quick),)


def agreement_rows(spec: CampaignSpec, rows: Sequence[Mapping[str, str]]
                   ) -> list[dict[str, Any]]:
    """One row per fault set (and plant) of a campaign: the analysis' prediction, what the
    designs did, whether the two agree, and why not.

    ``attainable`` is :func:`~allocation.attainability.check_vehicle_hover` (margin
    :data:`MARGIN` N m about each axis) on the health after every fault of the set;
    ``completed`` counts the designs that finished the flight; ``tracked`` those that also
    tracked the reference (:func:`tracked`).
    """
    points = {p.index: p for p in spec.points()}
    groups: dict[int, list[Mapping[str, str]]] = {}
    for row in rows:
        groups.setdefault(int(row["point"]), []).append(row)
    out = []
    for index, members in groups.items():
        point = points[index]
        vehicle = spec.plant_for(point.plant).build()
        faults = FaultSchedule.from_text(point.faults, vehicle.n_motors)
        t = np.array([1e9])
        health = faults.health(t)[0]
        if spec.failure_policy != "remove":
            # The policy stops motors: the analysis sees them as the flight does, at zero.
            told = spec.information_for(vehicle).report(t, health[None, :])[0]
            health = np.minimum(told, health)
        check = check_vehicle_hover(vehicle, health=health, margin=MARGIN)
        bare = check_vehicle_hover(vehicle, health=health, margin=0.0)
        done = [r for r in members if r["completed"] == "True"]
        held = [r for r in done if tracked(r)]
        agree = bool(check.possible) == bool(done)
        out.append({
            "point": index, **point.values,
            "health": " ".join(f"{h:.2f}" for h in health),
            "attainable": bool(check.possible),
            "attainable_no_margin": bool(bare.possible),
            "completed": f"{len(done)}/{len(members)}",
            "tracked": f"{len(held)}/{len(members)}",
            "agrees": agree,
            "agrees_tracked": bool(check.possible) == bool(held),
            "reason": "" if agree else _reason(check, bare, members, done),
        })
    return out


def tracked(row: Mapping[str, str]) -> bool:
    """A completed flight that tracked: attitude RMSEs below :data:`ATTITUDE_TRACKED`, height
    RMSE below :data:`HEIGHT_TRACKED`."""
    return (row["completed"] == "True"
            and all(float(row[f"rmse_{c}"]) < ATTITUDE_TRACKED for c in ("phi", "theta", "psi"))
            and float(row["rmse_z"]) < HEIGHT_TRACKED)


def _reason(check: Any, bare: Any, members: Sequence[Mapping[str, str]],
            done: Sequence[Mapping[str, str]]) -> str:
    """Why prediction and simulation disagree, from the numbers only."""
    if check.possible:
        losses = "; ".join(f"{r['design']} {r['lost_control_reason']} at "
                           f"{float(r['lost_control_at']):.2f} s" for r in members)
        return f"attainable by the analysis, but every design was lost: {losses}"
    def worst_axis(row: Mapping[str, str]) -> float:
        return max(float(row[f"rmse_{c}"]) for c in ("phi", "theta", "psi"))

    best = min(done, key=worst_axis)
    why = "; ".join(check.reasons) if check.reasons else "no margin"
    margin = ("hover is attainable without the margin" if bare.possible
              else "hover is not attainable even without the margin")
    n_tracked = sum(tracked(r) for r in done)

    def shown(row: Mapping[str, str]) -> str:
        deg = {c: math.degrees(float(row[f"rmse_{c}"])) for c in ("phi", "theta", "psi")}
        return (f"{row['design']} (RMSE roll {deg['phi']:.3g}, pitch {deg['theta']:.3g}, yaw "
                f"{deg['psi']:.3g} deg, height {float(row['rmse_z']):.3g} m, largest command "
                f"{float(row['max_u']):.3g})")

    tilt = min(done, key=lambda r: max(float(r["rmse_phi"]), float(r["rmse_theta"])))
    text = (f"not attainable by the analysis ({why}; {margin}), yet {len(done)} of "
            f"{len(members)} designs completed ({n_tracked} tracked); the best attitude: "
            f"{shown(best)}")
    if tilt is not best:
        text += f"; the best roll and pitch: {shown(tilt)}"
    return text


def _read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def _design_summary(spec: CampaignSpec, rows: Sequence[Mapping[str, str]]
                    ) -> list[dict[str, Any]]:
    out = []
    for design in spec.designs:
        mine = [r for r in rows if r["design"] == design]
        done = [r for r in mine if r["completed"] == "True"]
        rmse = [float(r["rmse_theta"]) for r in done]
        out.append({"design": design, "flights": len(mine),
                    "completed": len(done),
                    "tracked": sum(tracked(r) for r in done),
                    "median_rmse_theta_completed": float(np.median(rmse)) if rmse else math.nan})
    return out


def run_atlas(study: Study, out_dir: Path, quick: bool = False, *,
              readings: Mapping[str, str] | None = None,
              executor: Executor | None = None, engine: str = "fused",
              parts: Sequence[AtlasPart] | None = None) -> list[Path]:
    """Run every part of an atlas (a campaign each), then the agreement tables.

    Writes ``<part>/results.csv``, ``<part>/campaign.json``, ``<part>/figures/`` and
    ``<part>/agreement.csv`` per part, and ``metrics.csv`` (per part and design: flights,
    completed, tracked, median pitch RMSE) and ``metrics.md`` (that table, the agreement
    summary with every disagreement, the agreement tables). The campaigns' chunks fly on
    ``executor`` (:class:`studies.execution.Executor`; None: a local cluster of the usable
    cores), or in this process for ``quick``.
    """
    out = Path(out_dir) / study.name
    parts = ATLAS_PARTS[study.name] if parts is None else tuple(parts)
    workers = 1 if quick else usable_cores()
    written: list[Path] = []
    agreement: list[tuple[str, list[dict[str, Any]]]] = []
    designs: list[dict[str, Any]] = []
    lines = []
    if quick:
        lines.append("> Quick run (`--quick`): a few fault sets, two designs, 16 s flights; "
                     "these are not the atlas' results.\n")
    for part in parts:
        spec = part.spec(quick)
        # A quick atlas is a few short flights: in this process, as a cluster would cost more.
        result = run_campaign(spec, out / part.name, workers=workers,
                              executor=None if quick else executor, engine=engine)
        written += [result.results, result.summary, *result.figures]
        rows = _read(result.results)
        table = agreement_rows(spec, rows)
        written += write_table(table, out / part.name, "agreement")
        agreement.append((part.name, table))
        designs += [{"part": part.name, **row} for row in _design_summary(spec, rows)]
        summary = json.loads(result.summary.read_text())
        agree = sum(r["agrees"] for r in table)
        agree_tracked = sum(r["agrees_tracked"] for r in table)
        lines += [f"## {part.name}: {spec.n_points} fault sets x {len(spec.designs)} designs",
                  "", f"{summary['flights']} flights of {spec.scenario().duration:g} s "
                  f"({summary['where']}, {summary['wall_time_s']:g} s this run).", "",
                  f"Analysis against simulation: agrees on {agree} of {len(table)} fault sets "
                  f"(attainable <=> some design completed); on {agree_tracked} of "
                  f"{len(table)} when a design must also track (attitude RMSEs < "
                  f"{math.degrees(ATTITUDE_TRACKED):g} deg, height RMSE < {HEIGHT_TRACKED:g} m).",
                  ""]
        disagreements = [r for r in table if not r["agrees"]]
        if disagreements:
            lines += ["Disagreements:", ""]
            lines += [f"- point {r['point']} (health {r['health']}): {r['reason']}"
                      for r in disagreements]
            lines.append("")
    written.append(write_table(designs, out, "metrics")[0])  # metrics.md follows
    text = "\n".join(lines) + "\n## Designs\n\n" + format_markdown_table(designs)
    for name, table in agreement:
        shown = [{k: v for k, v in row.items() if k != "reason"} for row in table]
        text += f"\n## Agreement: {name}\n\n" + format_markdown_table(shown)
    written.append(atomic_write_text(out / "metrics.md", text))
    meta = {"study": study.name, "description": study.description, "quick": quick,
            "parts": [p.name for p in parts],
            "where": (executor.description if executor is not None and not quick
                      else f"{workers} workers"),
            "attitude_tracked_rad": ATTITUDE_TRACKED, "height_tracked_m": HEIGHT_TRACKED,
            "margin_Nm": MARGIN, "versions": package_versions()}
    written.append(atomic_write_text(out / "run.json", json.dumps(meta, indent=2) + "\n"))
    return written


#: Designs of a vehicle file's atlas (:func:`vehicle_atlas`), and of its quick run.
VEHICLE_DESIGNS = ("ASMCA/wpi", "ASMCA/rpi", "ASMCA/wls", "NSMCA/wls")
VEHICLE_QUICK_DESIGNS = ("ASMCA/wls", "NSMCA/wpi")


def vehicle_atlas(path: str | Path) -> Study:
    """The atlas of a vehicle file (an imported PX4 airframe, say), from the file alone:
    every single and double motor failure at 14 s (each pair once) on the fault-free flight
    of ``ch6-case1`` (lift to 0.5 m, pitch steps (6-39), full fault information) with the
    file's own motors, for :data:`VEHICLE_DESIGNS`, checked against the attainability
    analysis as the thesis atlases are. Quick: motors 1, 2 and the last, two designs, 16 s.

    Raises
    ------
    ValueError
        For a bad vehicle file (one line).
    """
    path = str(Path(path))
    spec = read_vehicle_file(path)
    m = spec.n_rotors
    base = {"base": "ch6-case1/step-0", "chunk_size": 12, "plant": {"vehicle": path}}
    pairs = {**base, "designs": list(VEHICLE_DESIGNS),
             "faults": ["fail:motor={motor_a},start=14", "fail:motor={motor_b},start=14"],
             "axes": {"motor_a": list(range(1, m + 1)), "motor_b": list(range(1, m + 1))},
             "unordered": [["motor_a", "motor_b"]]}
    few = sorted({1, 2, m})
    quick = {**pairs, "designs": list(VEHICLE_QUICK_DESIGNS), "duration": 16.0,
             "chunk_size": 4, "axes": {"motor_a": few, "motor_b": few}}
    parts = [AtlasPart("failures", pairs, quick)]
    try:
        opposite_motors(spec.geometry().positions)
    except ValueError:
        pass  # no motor opposite each one: PX4's second policy does not apply
    else:
        # PX4's CA_FAILURE_MODE "also stop the opposite motor", over the same fault sets:
        # which policy keeps more of them flying.
        policy = {"failure_policy": "remove-opposite"}
        parts.append(AtlasPart("failures-stop-opposite", {**pairs, **policy},
                               {**quick, **policy}))
    for part in parts:
        part.spec(True)  # every design and fault string checked against this vehicle now
    return Study(
        f"atlas-{spec.name}",
        f"{spec.name} ({m} motors, from {Path(path).name}): every single and double motor "
        f"failure at 14 s on ch6-case1's fault-free flight, for {', '.join(VEHICLE_DESIGNS)}, "
        "with the failed motor removed and (PX4's other CA_FAILURE_MODE) with its opposite "
        "stopped too; checked against the attainability analysis",
        runner=partial(run_atlas, parts=tuple(parts)),
    )


ATLAS_PARTS: Mapping[str, tuple[AtlasPart, ...]] = {
    "atlas-octorotor": _octorotor_parts(),
    "atlas-qball": _qball_parts(),
}

ATLAS_OCTOROTOR = Study(
    "atlas-octorotor",
    "coaxial octorotor (100 rad/s motors, pitch steps): every single and double motor failure "
    "at 14 s and motor 1's failure with a 25-75 % loss on each other motor, for ASMCA, NSMCA "
    "and LQRCA with wpi, rpi, wls and compiled-qp; fault campaigns on Dask, checked against "
    "the attainability analysis",
    runner=run_atlas,
)
ATLAS_QBALL = Study(
    "atlas-qball",
    "Qball-X4 (100 rad/s motors, pitch steps): 0-80 % loss on motor 1 at 14 s against the "
    "per-motor thrust limit (6-10 N), for NSMC, ASMC and the Chapter 4 laws present; checked "
    "against the attainability analysis",
    runner=run_atlas,
)
ATLAS_STUDIES = (ATLAS_OCTOROTOR, ATLAS_QBALL)
