"""Design questions the thesis leaves open, answered by sweeping one parameter of its studies.

``ch3-thrust-margin``: which Chapter 3 claims hold at which per-motor thrust limit. Table 3.1's
K_u = 120 N on the ESCs' 0.05 duty-cycle span gives 6 N per motor, with which a 50 % loss on
motor 1 leaves no hover with zero moments (12 N < m g = 13.72 N); the thesis' own Table 4.4
needs at least 7.66 N (``docs/theory.md``, "Thrust margin"). The study flies case 2 (50 % loss
on motor 1 at 14 s, pitch steps (3-41)) on both Chapter 3 plants and the circle of case 3 on
the 100 rad/s plant, at each limit of :data:`LIMITS`, with NSMC and ASMC, and writes
``thrust_margin.md`` / ``.csv``: one row per limit, each claim HOLDS or DOES NOT HOLD, and how
every run ended.

The circle is flown on the 100 rad/s plant only: on the 15 rad/s plant ASMC is lost before the
first fault (50 s) whatever the limit (the thesis' boundary layer is unstable with that motor
lag; ``ch3-case3`` shows it at 8 N, lost by the ground at 18.2 s), so the limit cannot decide
the case-3 claim there.

It is a :class:`~studies.study.Study` with its own runner only because the circle's designs
carry the PD position loop and the pitch cases' do not (one study flies one set of designs on
every scenario); scenarios, designs, columns and claims are declared as for any comparison.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from tqdm import tqdm

from allocation import check_vehicle_hover
from codegen.files import atomic_write_text
from codegen.provenance import package_versions
from controllers.smc import PositionLoop
from models.vehicle import Vehicle
from simulation.results import SimulationResult

from .ch3 import CIRCLE, PITCH, PLANTS, plant_description
from .claims import (
    CHATTERING_AFTER_FAULT,
    PITCH_RMSE_AFTER_FAULT,
    Claim,
    Completed,
    Lower,
    MetricsTable,
    Row,
    Verdict,
)
from .designs import Design
from .execution import Executor
from .metrics import (
    UNITS,
    AfterFaultChattering,
    AfterFaultHighFrequencyChattering,
    AfterFaultRMSE,
)
from .output import format_markdown_table, pyplot, save_figure, write_table
from .runner import (
    compile_loops,
    compile_run,
    identical_notes,
    loop_key,
    metrics_row,
    readings_line,
    run_design,
)
from .scenario import Plant, Scenario
from .study import Study

__all__ = [
    "CASE2_SCENARIOS",
    "CH3_THRUST_MARGIN",
    "CIRCLE_SCENARIOS",
    "LIMITS",
    "MARGIN_CLAIMS",
    "TABLE_4_4_PEAK",
    "MarginClaim",
    "run_thrust_margin",
    "table_4_4_thrust",
    "thrust_margin_rows",
]

#: Per-motor thrust limits flown, N: the 6 N of Table 3.1's span, the 7.66 N bound of Table 4.4
#: (7.7 N), the 8 N default of the Chapter 3 studies, and margins beyond.
LIMITS: tuple[float, ...] = (6.0, 7.0, 7.7, 8.0, 9.0, 10.0)

#: Table 4.4: peak command of motor 1 of the proposed AFSMC in the real flight with a 50 % loss
#: on motor 1 (scenario 2), and that loss.
TABLE_4_4_PEAK = 0.8959
TABLE_4_4_LOSS = 0.5

#: The case-2 fault and the motors it leaves at 50 %.
CASE2_FAULT = "loe:motor=1,loss=0.5,start=14"
CASE2_HEALTH = (0.5, 1.0, 1.0, 1.0)

#: The plant the circle is flown on (see the module docstring for why only this one).
CIRCLE_PLANT = "lag100"


def table_4_4_thrust(weight: float, n_motors: int = 4, loss: float = TABLE_4_4_LOSS,
                     peak: float = TABLE_4_4_PEAK) -> float:
    """The smallest per-motor thrust limit, N, with which the faulty motor's steady hover
    command is at most the peak command Table 4.4 reports.

    Steady hover with pitch, roll and yaw held (yaw torque proportional to thrust, (2-13), and
    scaled by the same health) needs every motor to give ``weight / n_motors``; the faulty
    motor gives ``(1 - loss) F u``, and its steady command cannot exceed the run's peak
    ``peak``, so ``F >= weight / (n_motors (1 - loss) peak)``.

    Examples
    --------
    >>> round(table_4_4_thrust(1.4 * 9.8), 2)
    7.66
    """
    return weight / (n_motors * (1.0 - loss) * peak)


def _limit_tag(limit: float) -> str:
    return f"{limit:g}N"


def _at_limit(base: Scenario, prefix: str, plant: str, limit: float) -> Scenario:
    vehicle = Plant("qball_x4", bandwidth=PLANTS[plant], max_thrust=limit)
    return base.variant(f"{prefix}-{plant}-{_limit_tag(limit)}", vehicle=vehicle,
                        description=f"{base.description}, {plant_description(vehicle)}")


CASE2 = replace(PITCH, faults=(CASE2_FAULT,), description="case 2, 50 % loss on motor 1 at 14 s")
CASE3 = replace(CIRCLE, description=f"case 3, {CIRCLE.description}")

#: ``(limit, plant) -> scenario`` of case 2 and of the circle.
CASE2_SCENARIOS: Mapping[tuple[float, str], Scenario] = MappingProxyType({
    (limit, plant): _at_limit(CASE2, "case2", plant, limit)
    for limit in LIMITS for plant in PLANTS})
CIRCLE_SCENARIOS: Mapping[tuple[float, str], Scenario] = MappingProxyType({
    (limit, CIRCLE_PLANT): _at_limit(CASE3, "circle", CIRCLE_PLANT, limit) for limit in LIMITS})


@dataclass(frozen=True)
class MarginClaim:
    """A claim of the sweep and where the summary table shows it.

    Parameters
    ----------
    limit
        The per-motor thrust limit, N (the table's row).
    column
        The table's column (``case2_lag100_asmc_better``).
    claim
        The claim, on the scenario of that limit.
    """

    limit: float
    column: str
    claim: Claim


def _case2_claims(limit: float, plant: str) -> tuple[MarginClaim, ...]:
    name = CASE2_SCENARIOS[limit, plant].name
    where = f"case 2 ({plant}, {limit:g} N)"
    return (
        MarginClaim(limit, f"case2_{plant}_asmc_better", Claim(
            f"{where}: after the fault ASMC has a lower pitch RMSE and less chattering than "
            "NSMC", Lower(PITCH_RMSE_AFTER_FAULT, "ASMC", "NSMC", scenario=name),
            Lower(CHATTERING_AFTER_FAULT, "ASMC", "NSMC", scenario=name),
            Completed(scenario=name))),
        MarginClaim(limit, f"case2_{plant}_both_complete", Claim(
            f"{where}: both designs complete the flight", Completed(scenario=name))),
    )


def _circle_claim(limit: float) -> MarginClaim:
    name = CIRCLE_SCENARIOS[limit, CIRCLE_PLANT].name
    return MarginClaim(limit, f"case3_{CIRCLE_PLANT}_asmc_keeps_circle", Claim(
        f"case 3 ({CIRCLE_PLANT}, {limit:g} N): ASMC keeps tracking the circle after the faults "
        "on motors 1 and 4", Completed(scenario=name, designs="ASMC")))


#: Every claim of the sweep, limit by limit.
MARGIN_CLAIMS: tuple[MarginClaim, ...] = tuple(
    claim for limit in LIMITS
    for claim in (*(c for plant in PLANTS for c in _case2_claims(limit, plant)),
                  _circle_claim(limit)))

#: Column headers of the claims table in ``thrust_margin.md``.
_CLAIM_HEADERS: Mapping[str, str] = {
    **{f"case2_{p}_asmc_better": f"case 2 {p}: ASMC lower pitch RMSE and less chattering"
       for p in PLANTS},
    **{f"case2_{p}_both_complete": f"case 2 {p}: both complete" for p in PLANTS},
    f"case3_{CIRCLE_PLANT}_asmc_keeps_circle": f"case 3 {CIRCLE_PLANT}: ASMC keeps the circle",
}


# --------------------------------------------------------------------------------------------
# the runner
# --------------------------------------------------------------------------------------------


def _designs_for(study: Study, scenario: Scenario) -> tuple[Design, ...]:
    """The study's designs, with the PD position loop on the circle (as ``ch3-case3``)."""
    if scenario.reference != CIRCLE.reference:
        return tuple(study.designs)
    return tuple(replace(d, law_options={**d.law_options, "position_loop": PositionLoop()})
                 for d in study.designs)


def _outcome(row: Row) -> str:
    if row["completed"]:
        return "completed"
    reason = row["lost_control_reason"]
    return f"lost at {row['lost_control_at_s']:.2f} s" + (f" ({reason})" if reason else "")


#: How the summary table names a failed part of a claim.
_PART_NAMES: Mapping[str, str] = {
    PITCH_RMSE_AFTER_FAULT.column: "pitch RMSE",
    **{quantity.column: "chattering" for quantity in CHATTERING_AFTER_FAULT.choices.values()}}


def _verdict_cell(claim: Claim, verdict: Verdict, table: MetricsTable) -> str:
    """``HOLDS``, or ``DOES NOT HOLD`` with the failed parts of a claim of several checks
    (``"DOES NOT HOLD (chattering)"``; ``lost``: a run did not complete)."""
    if verdict.holds:
        return "HOLDS"
    if len(claim.checks) == 1:
        return "DOES NOT HOLD"
    failed = [_PART_NAMES.get(check.quantity.column, check.quantity.label)
              if isinstance(check, Lower) else "lost"
              for check in claim.checks if not check.evaluate(table).holds]
    return f"DOES NOT HOLD ({', '.join(failed)})"


def _attainability(vehicle: Vehicle) -> dict[str, float]:
    """Hover after the case-2 fault on ``vehicle``: the command of each motor at healthy hover,
    the zero-moment thrust left with motor 1 at 50 %, motor 1's steady command there (every
    motor giving m g / 4), and the nose-up pitch moment left at hover (NaN if unattainable)."""
    weight = vehicle.body.mass * vehicle.body.gravity
    limit = vehicle.actuators.max_thrust
    check = check_vehicle_hover(vehicle, health=np.asarray(CASE2_HEALTH), margin=0.0)
    envelope = check.envelope
    return {
        "hover_u": weight / (vehicle.n_motors * limit),
        "zero_moment_thrust_N": float(envelope.thrust_range[1]),
        "motor1_hover_u_after_fault": weight / (vehicle.n_motors * CASE2_HEALTH[0] * limit),
        "pitch_up_margin_Nm": float(envelope.max[1]) if envelope.feasible else math.nan,
    }


def thrust_margin_rows(table: MetricsTable) -> list[dict[str, Any]]:
    """The summary table of ``thrust_margin.csv``: one row per limit of :data:`LIMITS`.

    Columns: ``limit_N``; hover after the case-2 fault (``hover_u``, the healthy hover
    command; ``zero_moment_thrust_N``, the most thrust with zero moments and motor 1 at 50 %;
    ``motor1_hover_u_after_fault``; ``pitch_up_margin_Nm``, the nose-up moment left at hover,
    NaN if hover is unattainable); each claim of :data:`MARGIN_CLAIMS` (``HOLDS``, or
    ``DOES NOT HOLD`` with the failed parts: ``pitch RMSE``, ``chattering``, ``lost``); and
    each run's outcome (``completed``, or ``lost at 14.65 s (envelope)``).

    Parameters
    ----------
    table
        The metrics of the study's runs.
    """
    rows = []
    for limit in LIMITS:
        row: dict[str, Any] = {"limit_N": limit}
        row.update(_attainability(CASE2_SCENARIOS[limit, "lag100"].vehicle.build()))
        for margin in MARGIN_CLAIMS:
            if margin.limit == limit:
                row[margin.column] = _verdict_cell(margin.claim, margin.claim.evaluate(table),
                                                   table)
        scenarios = [*(CASE2_SCENARIOS[limit, p] for p in PLANTS),
                     CIRCLE_SCENARIOS[limit, CIRCLE_PLANT]]
        for scenario in scenarios:
            group = scenario.name.removesuffix(f"-{_limit_tag(limit)}").replace("-", "_")
            for result in table.select(scenario.name):
                row[f"{group}_{result.design}"] = _outcome(result)
        rows.append(row)
    return rows


def _markdown(rows: Sequence[Mapping[str, Any]], verdicts: Mapping[str, Verdict],
              weight: float, quick: bool) -> str:
    claim_keys = ["limit_N", "hover_u", "zero_moment_thrust_N", "motor1_hover_u_after_fault",
                  "pitch_up_margin_Nm", *_CLAIM_HEADERS]
    headers = {"limit_N": "limit (N)", "hover_u": "hover u",
               "zero_moment_thrust_N": "zero-moment thrust, motor 1 at 50 % (N)",
               "motor1_hover_u_after_fault": "motor 1 u at hover after the fault",
               "pitch_up_margin_Nm": "nose-up moment left (N m)", **_CLAIM_HEADERS}
    claims = [{headers[k]: row[k] for k in claim_keys} for row in rows]
    run_keys = ["limit_N", *(k for k in rows[0] if k not in claim_keys)]
    runs = [{("limit (N)" if k == "limit_N" else k): row[k] for k in run_keys} for row in rows]
    lines = [
        "> Quick run (`--quick`): every flight shortened for checks (case 2 ends 4 s after "
        "the fault, the circle 5 s after the first); these are not the study's results.\n"
        if quick else "",
        "# ch3-thrust-margin: the Chapter 3 claims against the per-motor thrust limit\n",
        f"Hover needs {weight:.2f} N. With motor 1 at 50 % and pitch, roll and yaw held, every "
        f"motor must give {weight / 4:.2f} N, so hover is attainable only from "
        f"{weight / 2:.2f} N per motor; Table 4.4 (peak command {TABLE_4_4_PEAK} of motor 1 "
        f"at 50 %) implies at least {table_4_4_thrust(weight):.2f} N. The Chapter 3 studies "
        "use 8 N (calibration `table-4.4`); 6 N is K_u times the 0.05 PWM span "
        "(`pwm-span`).\n",
        "## Claims\n", format_markdown_table(claims),
        "## Runs\n", format_markdown_table(runs),
        "## Claim details\n",
        *(v.line(text)
          for text, v in verdicts.items()),
    ]
    return "\n".join(line for line in lines if line) + "\n"


def _plot_summary(table: MetricsTable, path: Path, weight: float) -> Path:
    """Post-fault pitch RMSE and chattering against the limit, per design and plant; a cross
    marks a lost run, a dot a completed one."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), sharex=True)
    groups = [(f"case 2 {p}", {lim: CASE2_SCENARIOS[lim, p].name for lim in LIMITS})
              for p in PLANTS]
    groups.append((f"case 3 {CIRCLE_PLANT}",
                   {lim: CIRCLE_SCENARIOS[lim, CIRCLE_PLANT].name for lim in LIMITS}))
    styles = {"NSMC": "--", "ASMC": "-"}
    for ax, quantity in zip(axes, (PITCH_RMSE_AFTER_FAULT, CHATTERING_AFTER_FAULT), strict=True):
        for j, (group, names) in enumerate(groups):
            for design, ls in styles.items():
                rows = [table.row(names[lim], design) for lim in LIMITS]
                y = np.array([quantity.shown(r[quantity.column]) for r in rows])
                done = np.array([bool(r["completed"]) for r in rows])
                x = np.asarray(LIMITS)
                ax.plot(x, y, ls=ls, color=f"C{j}", lw=1.0, label=f"{group} {design}")
                ax.plot(x[done], y[done], "o", color=f"C{j}", ms=5, label="_done")
                ax.plot(x[~done], y[~done], "x", color=f"C{j}", ms=8, mew=2, label="_lost")
        ax.axvline(weight / 2, color="k", ls=":", lw=0.9)
        ax.axvline(table_4_4_thrust(weight), color="r", ls=":", lw=0.9)
        ax.set_yscale("log")
        ax.set_xlabel("per-motor thrust limit (N)")
        ax.set_ylabel(f"{quantity.label} ({quantity.unit})\n(a lost run: up to its loss)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].plot([], [], "ko", label="completed")
    axes[0].plot([], [], "kx", label="lost")
    axes[0].plot([], [], "k:", label=f"hover attainable, {weight / 2:.2f} N")
    axes[0].plot([], [], "r:", label=f"Table 4.4 bound, {table_4_4_thrust(weight):.2f} N")
    handles, labels = axes[0].get_legend_handles_labels()
    axes[1].legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.suptitle("ch3-thrust-margin: case 2 (50 % loss on motor 1) and the circle of case 3 "
                 "against the per-motor thrust limit")
    fig.tight_layout()
    try:
        return save_figure(fig, path)
    finally:
        plt.close(fig)


@dataclass(frozen=True)
class _PitchTrace:
    """What the pitch figure needs of a run: time, pitch error (deg) and how it ended."""

    t: np.ndarray
    error_deg: np.ndarray
    lost: str

    @classmethod
    def of(cls, result: SimulationResult) -> _PitchTrace:
        meta = result.metadata
        lost = "" if meta["completed"] else \
            f", lost ({meta['lost_control_reason']}) at {meta['lost_control_at']:.2f} s"
        return cls(result.t, np.degrees(result.tracking_error("theta")), lost)


def _plot_pitch(traces: Mapping[str, Mapping[str, _PitchTrace]], plant: str,
                path: Path) -> Path:
    """Pitch tracking error of case 2 on ``plant`` at every limit, one panel per design."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(11, 6.5), sharex=True)
    for ax, design in zip(axes, ("NSMC", "ASMC"), strict=True):
        for j, limit in enumerate(LIMITS):
            trace = traces[CASE2_SCENARIOS[limit, plant].name][design]
            ax.plot(trace.t, trace.error_deg, color=f"C{j}", lw=0.9,
                    label=f"{limit:g} N{trace.lost}")
        ax.axvline(CASE2.fault_time, color="k", ls=":", lw=0.8)
        ax.set_ylim(-15, 15)
        ax.set_ylabel(f"{design}\npitch error (deg)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"case 2 ({plant}): pitch error against the per-motor thrust limit "
                 "(clipped to +-15 deg)")
    fig.tight_layout()
    try:
        return save_figure(fig, path)
    finally:
        plt.close(fig)


def run_thrust_margin(study: Study, out_dir: Path, quick: bool = False, *,
                      readings: Mapping[str, str] | None = None,
                      executor: Executor | None = None,
                      engine: str = "fused") -> list[Path]:
    """Fly every scenario of ``study`` with its designs (the circle with the position loop),
    then write the metrics, the claims, ``thrust_margin.md``/``.csv`` and the figures.

    Returns
    -------
    list of pathlib.Path
        Every file written (the runs' time series are not kept): ``metrics.csv``,
        ``metrics.md``, ``thrust_margin.csv``,
        ``thrust_margin.md``, ``thrust_margin.png``, ``pitch_error_<plant>.png``, ``run.json``.
    """
    out = Path(out_dir) / study.name
    readings = dict(readings or {})
    rows: list[Row] = []
    written: list[Path] = []
    notes: list[str] = []
    # Only the pitch traces of case 2 are kept for the figure: a whole sweep of runs in memory
    # would take about a gigabyte.
    pitch: dict[str, dict[str, _PitchTrace]] = {}
    if engine == "fused":
        # The loops first, side by side on the cores, each once.
        builds = {json.dumps([loop_key(scenario, design), repr(design.law_options)]):
                  (lambda s=scenario, d=design: compile_run(
                      s, d, quick=quick, control_rate=study.control_rate, readings=readings))
                  for scenario in study.scenarios for design in _designs_for(study, scenario)}
        compile_loops(builds, name=study.name)
    with tqdm(total=len(study.scenarios) * len(study.designs), desc=study.name,
              unit="run") as progress:
        for scenario in study.scenarios:
            runs: dict[str, SimulationResult] = {}
            for design in _designs_for(study, scenario):
                result = run_design(scenario, design, quick=quick,
                                    control_rate=study.control_rate, readings=readings,
                                    engine=engine)
                runs[design.label] = result
                # No per-run time series: the sweep's 36 runs would take 1.3 GB, and its 8 N
                # runs are those that ch3-case2 and ch3-case3 keep.
                rows.append(metrics_row(study, scenario, design, result))
                progress.update()
            notes += identical_notes(study, {scenario.name: runs})
            if scenario.reference == CASE2.reference:
                pitch[scenario.name] = {label: _PitchTrace.of(r) for label, r in runs.items()}
    table = MetricsTable(tuple(rows))
    claims = [claim.resolved(readings) for claim in study.claims]
    verdicts = {claim.text: claim.evaluate(table) for claim in claims}
    body = CASE2_SCENARIOS[LIMITS[0], "lag100"].vehicle.build().body
    weight = body.mass * body.gravity
    lines = ["", "## Identical designs", "", *notes] if notes else []
    lines += ["", "## Thesis claims", "",
              *(v.line(text)
                for text, v in verdicts.items())]
    prefix = ("> Quick run (`--quick`): every flight shortened for checks; these are not the "
              "study's results.\n\n" if quick else "") + readings_line(readings)
    written += write_table(table.as_dicts(), out, "metrics", markdown_suffix="\n".join(lines),
                           markdown_prefix=prefix, units=UNITS)
    summary = thrust_margin_rows(table)
    written += write_table(summary, out, "thrust_margin")
    written.append(atomic_write_text(out / "thrust_margin.md",
                                     _markdown(summary, verdicts, weight, quick)))
    written.append(_plot_summary(table, out / "thrust_margin.png", weight))
    written += [_plot_pitch(pitch, plant, out / f"pitch_error_{plant}.png") for plant in PLANTS]
    meta = {
        "study": study.name, "description": study.description, "quick": quick,
        "control_rate": study.control_rate, "limits_N": list(LIMITS),
        "scenarios": [s.name for s in study.scenarios],
        "designs": [d.label for d in study.designs],
        "readings": readings,
        "claims": [v.record(t)
                   for t, v in verdicts.items()],
        "identical": notes, "summary": summary,
        "setup": [{**s.describe(), "max_thrust": s.vehicle.thrust_limit}
                  for s in study.scenarios],
        "versions": package_versions(),
    }
    written.append(atomic_write_text(out / "run.json", json.dumps(meta, indent=2) + "\n"))
    return written


CH3_THRUST_MARGIN = Study(
    "ch3-thrust-margin",
    "Qball-X4, Chapter 3 case 2 (50 % loss on motor 1 at 14 s, pitch steps; motors at 15 and "
    "100 rad/s) and the case-3 circle (100 rad/s) at per-motor thrust limits of 6, 7, 7.7, 8, 9 "
    "and 10 N: NSMC against ASMC, and which claims hold at which limit (thrust_margin.md).",
    scenarios=(*CASE2_SCENARIOS.values(), *CIRCLE_SCENARIOS.values()),
    designs=("NSMC", "ASMC"),
    claims=tuple(m.claim for m in MARGIN_CLAIMS),
    columns=(AfterFaultRMSE("theta"), AfterFaultChattering(),
             AfterFaultHighFrequencyChattering()),
    runner=run_thrust_margin,
)
