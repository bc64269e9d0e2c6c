"""The study ``readings``: which reading of the thesis reproduces which of its claims.

Where the thesis is ambiguous the toolkit makes the reading a named option
(:data:`studies.readings.READINGS`). This study flies the thesis' studies of Chapters 3 to 6
(:data:`READINGS_STUDIES`) under

- ``default``: every reading at its default;
- one reading changed at a time (``KEY=VALUE``), flown only by the studies that take it (the
  other cells of its column read ``n/a``: the study does not depend on the reading);
- ``best``: the combination of the readings that agree best with the thesis, each reading
  chosen on its own one-at-a-time column (:func:`best_combination`), not a full factorial.

and writes

- ``readings.md``: per chapter, the matrix claim x variant with ``HOLDS`` / ``DOES NOT HOLD``
  / ``tie`` (a comparison lost by less than its margin), then the numbers of every cell, then
  Table 4.4's relative distances;
- ``readings.csv``: one row per claim and variant: ``chapter, study, claim, variant,
  readings, verdict, detail``;
- ``table44_distance.csv``: per variant and ``ch4-table44`` row, the relative distance of
  e_RMSE and max_u to the thesis' cells of Table 4.4;
- ``run.json``: the variants, the best combination and why, and the versions;
- ``flights/<variant>/<study>/``: every study's own output under that variant.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

from tqdm import tqdm

from codegen.files import atomic_write_text
from codegen.provenance import package_versions

from .catalog import BASE_STUDIES
from .execution import Executor
from .output import csv_text
from .output import format_markdown_table as format_summary
from .readings import READINGS
from .study import Study

__all__ = [
    "READINGS_STUDIES",
    "READINGS_STUDY",
    "CellVerdict",
    "Table44Distance",
    "Variant",
    "best_combination",
    "one_at_a_time",
    "run_readings",
    "study_verdicts",
    "table44_distances",
    "verdict_word",
]

#: The studies whose claims the readings study judges, in chapter order.
READINGS_STUDIES: tuple[str, ...] = (
    "ch3-case1", "ch3-case2", "ch3-case3", "ch4-payload", "ch4-disturbance", "ch4-table44",
    "ch5-estimation", "ch5-active-ftc", "ch6-case1", "ch6-case2")

#: The study with Table 4.4's cells (its ``thesis_e_rmse`` and ``thesis_max_u`` columns).
TABLE44_STUDY = "ch4-table44"

#: The verdict words of the matrix.
HOLDS, FAILS, TIE, NOT_APPLICABLE = "HOLDS", "DOES NOT HOLD", "tie", "n/a"


@dataclass(frozen=True)
class Variant:
    """A column of the matrix: the readings changed from the defaults (none: ``default``)."""

    name: str
    changed: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "changed", MappingProxyType(dict(self.changed)))

    @property
    def folder(self) -> str:
        """Folder name of the variant's flights."""
        return self.name.replace("=", "-").replace(",", "_").replace(" ", "")

    def takes(self, study: Study) -> bool:
        """Whether ``study`` depends on a reading this variant changes (``default``: yes)."""
        return not self.changed or any(key in study.reading_keys for key in self.changed)

    def readings_for(self, study: Study) -> dict[str, str]:
        """The changed readings that ``study`` takes."""
        return {key: value for key, value in self.changed.items() if key in study.reading_keys}


DEFAULT = Variant("default")


def one_at_a_time(keys: Sequence[str] | None = None) -> tuple[Variant, ...]:
    """``default``, then every other value of every reading of ``keys`` (all of
    :data:`~studies.readings.READINGS` if None), one at a time.

    Raises
    ------
    ValueError
        For an unknown reading key.
    """
    keys = list(READINGS) if keys is None else list(keys)
    unknown = [key for key in keys if key not in READINGS]
    if unknown:
        raise ValueError(f"unknown reading(s) {unknown}; known: {', '.join(READINGS)}")
    out = [DEFAULT]
    for key in keys:
        reading = READINGS[key]
        out += [Variant(f"{key}={value}", {key: value})
                for value in reading.values if value != reading.default]
    return tuple(out)


@dataclass(frozen=True)
class CellVerdict:
    """One claim of one study under one variant."""

    chapter: int
    study: str
    claim: str
    variant: str
    readings: Mapping[str, str]
    verdict: str
    detail: str

    def as_dict(self) -> dict[str, Any]:
        """A row of ``readings.csv`` (readings as ``key=value`` separated by spaces)."""
        return {"chapter": self.chapter, "study": self.study, "claim": self.claim,
                "variant": self.variant,
                "readings": " ".join(f"{k}={v}" for k, v in self.readings.items()),
                "verdict": self.verdict, "detail": self.detail}


def verdict_word(record: Mapping[str, Any]) -> str:
    """``HOLDS``, ``tie`` (it fails only by comparisons within their margin,
    :attr:`studies.claims.Verdict.tie`) or ``DOES NOT HOLD``, of a claim as ``run.json``
    records it."""
    if record["holds"]:
        return HOLDS
    return TIE if record.get("tie", False) else FAILS


def chapter_of(study: str) -> int:
    """The thesis chapter of a study named ``chN-...``.

    Raises
    ------
    ValueError
        For a name that does not start with a chapter.
    """
    head = study.split("-", 1)[0]
    if not (head.startswith("ch") and head[2:].isdigit()):
        raise ValueError(f"study {study!r} is not named after a chapter (chN-...)")
    return int(head[2:])


def study_verdicts(run_json: Path, variant: str) -> list[CellVerdict]:
    """The claims of a study's ``run.json`` as cells of ``variant``.

    Raises
    ------
    ValueError
        If the file records no readings or no claims list (not a study's ``run.json``).
    """
    meta = json.loads(Path(run_json).read_text())
    if "claims" not in meta or "readings" not in meta:
        raise ValueError(f"{run_json}: not a study's run.json (no claims or readings)")
    study = str(meta["study"])
    return [CellVerdict(chapter_of(study), study, claim["text"], variant,
                        dict(meta["readings"]), verdict_word(claim),
                        claim["detail"])
            for claim in meta["claims"]]


@dataclass(frozen=True)
class Table44Distance:
    """One row of ``ch4-table44`` against Table 4.4: ``|value - thesis| / thesis``."""

    variant: str
    scenario: str
    controller: str
    completed: bool
    e_rmse: float
    thesis_e_rmse: float
    max_u: float
    thesis_max_u: float

    @property
    def e_rmse_distance(self) -> float:
        """Relative distance of e_RMSE (NaN without a thesis cell)."""
        return _relative(self.e_rmse, self.thesis_e_rmse)

    @property
    def max_u_distance(self) -> float:
        """Relative distance of max_u (NaN without a thesis cell)."""
        return _relative(self.max_u, self.thesis_max_u)

    def as_dict(self) -> dict[str, Any]:
        """A row of ``table44_distance.csv``."""
        return {"variant": self.variant, "scenario": self.scenario,
                "controller": self.controller, "completed": self.completed,
                "e_rmse": self.e_rmse, "thesis_e_rmse": self.thesis_e_rmse,
                "e_rmse_distance": self.e_rmse_distance, "max_u": self.max_u,
                "thesis_max_u": self.thesis_max_u, "max_u_distance": self.max_u_distance}


def _relative(value: float, thesis: float) -> float:
    if not (math.isfinite(value) and math.isfinite(thesis)) or thesis == 0.0:
        return math.nan
    return abs(value - thesis) / abs(thesis)


def _float(text: str) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def table44_distances(metrics_csv: Path, variant: str) -> list[Table44Distance]:
    """The rows of a ``ch4-table44`` ``metrics.csv`` against the thesis' cells."""
    with open(metrics_csv, newline="") as handle:
        rows = list(csv.DictReader(handle))
    return [Table44Distance(variant, row["scenario"], row["controller"],
                            row["completed"] == "True", _float(row["e_rmse"]),
                            _float(row["thesis_e_rmse"]), _float(row["max_u"]),
                            _float(row["thesis_max_u"]))
            for row in rows]


@dataclass(frozen=True)
class Table44Score:
    """Table 4.4 under one variant: rows lost, and the mean relative distances of the rows
    that completed (a lost run's e_RMSE is over part of a flight: not comparable)."""

    variant: str
    rows: int
    lost: int
    e_rmse_distance: float
    max_u_distance: float

    @property
    def key(self) -> tuple[int, float]:
        """Order of agreement: fewer rows lost, then the smaller mean distance."""
        mean = (self.e_rmse_distance + self.max_u_distance) / 2.0
        return self.lost, (mean if math.isfinite(mean) else math.inf)


def table44_score(distances: Sequence[Table44Distance], variant: str) -> Table44Score:
    """Summary of one variant's Table 4.4 distances."""
    done = [d for d in distances if d.completed]

    def mean(values: list[float]) -> float:
        finite = [v for v in values if math.isfinite(v)]
        return sum(finite) / len(finite) if finite else math.nan

    return Table44Score(variant, len(distances), len(distances) - len(done),
                        mean([d.e_rmse_distance for d in done]),
                        mean([d.max_u_distance for d in done]))


def _holds(cells: Sequence[CellVerdict], variant: str, studies: set[str]) -> int:
    return sum(c.verdict == HOLDS for c in cells if c.variant == variant and c.study in studies)


def best_combination(cells: Sequence[CellVerdict], scores: Mapping[str, Table44Score],
                     studies: Mapping[str, Study], variants: Sequence[Variant]
                     ) -> tuple[dict[str, str], list[str]]:
    """The readings that agree best with the thesis, each chosen on its own column.

    For each reading changed by a one-at-a-time variant, its value is kept over the default if
    it makes more of the thesis' claims hold among the studies that take it; with as many, if
    it brings Table 4.4 closer (fewer rows lost, then a smaller mean relative distance);
    otherwise the default stays.

    Returns
    -------
    readings, reasons
        The readings that differ from the defaults, and one sentence per reading considered.
    """
    chosen: dict[str, str] = {}
    reasons: list[str] = []
    for variant in variants:
        if not variant.changed:
            continue
        (key, value), = variant.changed.items()
        taking = {name for name, study in studies.items() if key in study.reading_keys}
        if not taking:
            continue
        held, held_default = _holds(cells, variant.name, taking), _holds(cells, "default", taking)
        score, score_default = scores.get(variant.name), scores.get("default")
        closer = (score is not None and score_default is not None
                  and TABLE44_STUDY in taking and score.key < score_default.key)
        default = READINGS[key].default
        if held > held_default or (held == held_default and closer):
            chosen[key] = value
            why = "more claims hold" if held > held_default else \
                "as many claims hold and Table 4.4 is closer"
        else:
            why = "no more claims hold" + (" and Table 4.4 is not closer"
                                           if TABLE44_STUDY in taking else "")
        pick = value if key in chosen else default
        reasons.append(f"{key}: {pick} ({key}={value}: {held} claims hold against {held_default}"
                       f" under {key}={default} in {', '.join(sorted(taking))}; {why})")
    return chosen, reasons


def _fly(study: Study, variant: Variant, out: Path, quick: bool, engine: str,
         executor: Executor | None) -> tuple[list[CellVerdict], list[Table44Distance]]:
    folder = out / "flights" / variant.folder
    study.run(folder, quick=quick, engine=engine, readings=variant.readings_for(study),
              executor=executor, progress=False)
    cells = study_verdicts(folder / study.name / "run.json", variant.name)
    distances = (table44_distances(folder / study.name / "metrics.csv", variant.name)
                 if study.name == TABLE44_STUDY else [])
    return cells, distances


def _not_applicable(cells: Sequence[CellVerdict], study: str, variant: Variant
                    ) -> list[CellVerdict]:
    return [CellVerdict(c.chapter, c.study, c.claim, variant.name, {}, NOT_APPLICABLE,
                        f"{study} takes none of {', '.join(variant.changed)}")
            for c in cells if c.study == study and c.variant == "default"]


def run_readings(study: Study, out_dir: Path, quick: bool = False, *,
                 readings: Mapping[str, str] | None = None,
                 studies: Sequence[str] = READINGS_STUDIES,
                 keys: Sequence[str] | None = None, engine: str = "fused",
                 executor: Executor | None = None) -> list[Path]:
    """Fly ``studies`` under the one-at-a-time variants of ``keys`` and the best combination,
    and write the matrix (module docstring).

    Parameters
    ----------
    study
        The ``readings`` study (its name is the output folder).
    out_dir
        Parent folder of the output.
    quick
        Shortened flights (for checks; the verdicts are then not the study's).
    readings
        Unused: the study sweeps the readings (accepted as every runner's).
    studies
        Names of the studies judged (:data:`READINGS_STUDIES`).
    keys
        The readings varied (every one of :data:`~studies.readings.READINGS` if None).
    engine
        Engine of the comparison studies (``"fused"``: the same flights as stepwise, faster).
    executor
        Where the studies' runs fly (:class:`studies.execution.Executor`; None: in this
        process).

    Raises
    ------
    ValueError
        For an unknown study or reading, before anything is flown.
    """
    unknown = [name for name in studies if name not in BASE_STUDIES]
    if unknown:
        raise ValueError(f"unknown stud(y/ies) {unknown}; the studies of scenarios are "
                         f"{', '.join(BASE_STUDIES)}")
    judged = {name: BASE_STUDIES[name] for name in studies}
    for name in judged:
        chapter_of(name)
    variants = one_at_a_time(keys)
    out = Path(out_dir) / study.name
    cells: list[CellVerdict] = []
    distances: list[Table44Distance] = []
    jobs = [(variant, judged[name]) for variant in variants for name in judged
            if variant.takes(judged[name])]
    for variant, base in tqdm(jobs, desc=study.name, unit="study"):
        new_cells, new_distances = _fly(base, variant, out, quick, engine, executor)
        cells += new_cells
        distances += new_distances
    for variant in variants[1:]:
        for name, base in judged.items():
            if not variant.takes(base):
                cells += _not_applicable(cells, name, variant)
    scores = {v.name: table44_score([d for d in distances if d.variant == v.name], v.name)
              for v in variants if any(d.variant == v.name for d in distances)}
    chosen, reasons = best_combination(cells, scores, judged, variants)
    shown = [*variants]
    if chosen:
        best = Variant("best", chosen)
        for base in tqdm([b for b in judged.values() if best.takes(b)],
                         desc=f"{study.name} (best)", unit="study"):
            new_cells, new_distances = _fly(base, best, out, quick, engine, executor)
            cells += new_cells
            distances += new_distances
        for name, base in judged.items():
            if not best.takes(base):
                cells += [_as_variant(c, "best") for c in cells
                          if c.study == name and c.variant == "default"]
        if any(d.variant == "best" for d in distances):
            scores["best"] = table44_score([d for d in distances if d.variant == "best"],
                                           "best")
        shown.append(best)
    return _write(out, study, quick, shown, cells, distances, scores, chosen, reasons, engine)


def _as_variant(cell: CellVerdict, variant: str) -> CellVerdict:
    # A study the variant does not change flies as under the defaults.
    return CellVerdict(cell.chapter, cell.study, cell.claim, variant, cell.readings,
                       cell.verdict, cell.detail)


def _effective(cells: Sequence[CellVerdict], variant: str) -> list[CellVerdict]:
    """The variant's cells, a study it does not change counted with its default verdicts."""
    default = {(c.study, c.claim): c for c in cells if c.variant == "default"}
    return [default[(c.study, c.claim)] if c.verdict == NOT_APPLICABLE else c
            for c in cells if c.variant == variant]


def _summary(variants: Sequence[Variant], cells: Sequence[CellVerdict],
             scores: Mapping[str, Table44Score]) -> list[dict[str, Any]]:
    rows = []
    for variant in variants:
        effective = _effective(cells, variant.name)
        score = scores.get(variant.name)
        rows.append({
            "variant": variant.name,
            "claims_hold": sum(c.verdict == HOLDS for c in effective),
            "ties": sum(c.verdict == TIE for c in effective),
            "claims": len(effective),
            "table44_lost": score.lost if score else None,
            "table44_rows": score.rows if score else None,
            "table44_e_rmse_distance": score.e_rmse_distance if score else None,
            "table44_max_u_distance": score.max_u_distance if score else None,
        })
    return rows


def _matrix(chapter: int, variants: Sequence[Variant], cells: Sequence[CellVerdict],
            studies: Mapping[str, Study]) -> list[str]:
    names = [n for n, s in studies.items() if chapter_of(n) == chapter]
    shown = [v for v in variants
             if not v.changed or v.name == "best" or any(v.takes(studies[n]) for n in names)]
    by_key = {(c.study, c.claim, c.variant): c for c in cells}
    claims = [(c.study, c.claim) for c in cells
              if c.variant == "default" and c.study in names]
    lines = [f"## Chapter {chapter}", ""]
    if not claims:
        return [*lines, "(no claims)", ""]
    lines += ["| study | claim | " + " | ".join(f"`{v.name}`" for v in shown) + " |",
              "|---|---|" + "---|" * len(shown)]
    for name, claim in claims:
        row = [by_key[(name, claim, v.name)].verdict if (name, claim, v.name) in by_key
               else "" for v in shown]
        lines.append(f"| {name} | {claim} | " + " | ".join(row) + " |")
    lines += ["", "The numbers:", ""]
    for name, claim in claims:
        lines.append(f"- **{name}**: {claim}")
        for v in shown:
            cell = by_key.get((name, claim, v.name))
            if cell is not None and cell.verdict != NOT_APPLICABLE:
                lines.append(f"  - `{v.name}`: {cell.verdict} — {cell.detail}")
    return [*lines, ""]


def _table44_lines(variants: Sequence[Variant], distances: Sequence[Table44Distance]
                   ) -> list[str]:
    names = [v.name for v in variants if any(d.variant == v.name for d in distances)]
    cells = {(d.variant, d.scenario, d.controller): d for d in distances}
    rows = list(dict.fromkeys((d.scenario, d.controller) for d in distances
                              if math.isfinite(d.thesis_e_rmse)))
    lines = ["## Table 4.4: distance to the thesis' cells", "",
             "Each cell: the value, then |value - thesis| / thesis in % (a lost run: `lost`, its "
             "value over the flight until the loss). Rows: the thesis' cells of Table 4.4.", ""]
    for quantity, label in (("e_rmse", "e_RMSE (4-48), deg"), ("max_u", "max control input")):
        lines += [f"{label}:", "",
                  "| scenario | controller | thesis | " + " | ".join(f"`{n}`" for n in names)
                  + " |", "|---|---|---|" + "---|" * len(names)]
        for scenario, controller in rows:
            thesis = getattr(next(d for d in distances
                                  if (d.scenario, d.controller) == (scenario, controller)),
                             f"thesis_{quantity}")
            shown = []
            for name in names:
                d = cells.get((name, scenario, controller))
                if d is None:
                    shown.append("")
                    continue
                value, distance = getattr(d, quantity), getattr(d, f"{quantity}_distance")
                text = f"{value:.4g} ({100 * distance:.0f} %)" if math.isfinite(distance) \
                    else f"{value:.4g}"
                shown.append(text if d.completed else f"lost {text}")
            lines.append(f"| {scenario} | {controller} | {thesis:.4g} | " + " | ".join(shown)
                         + " |")
        lines.append("")
    return lines


def _write(out: Path, study: Study, quick: bool, variants: Sequence[Variant],
           cells: Sequence[CellVerdict], distances: Sequence[Table44Distance],
           scores: Mapping[str, Table44Score], chosen: Mapping[str, str],
           reasons: Sequence[str], engine: str) -> list[Path]:
    judged = {c.study: BASE_STUDIES[c.study] for c in cells}
    defaults = ", ".join(f"`{k}={r.default}`" for k, r in READINGS.items())
    lines = [f"# {study.name}: which reading of the thesis reproduces which claim", ""]
    if quick:
        lines += ["> Quick run (`--quick`): every flight shortened for checks; these are not "
                  "the study's results.", ""]
    lines += [f"Defaults: {defaults}. Each column changes one reading (`n/a`: the study does "
              "not take it, its verdict is the default's); `best` combines the readings that "
              "agree best with the thesis. `tie`: a comparison within its margin.", "",
              "## Best-agreement combination", "",
              ("`best`: " + ", ".join(f"`{k}={v}`" for k, v in chosen.items())) if chosen
              else "`best` is the default: no reading changed alone makes more claims hold "
                   "or brings Table 4.4 closer.", "",
              *[f"- {reason}" for reason in reasons], "",
              "## Summary", "",
              "Claims held over every judged study (a study a variant does not change counted "
              "with its default verdicts); Table 4.4: rows lost, and the mean relative "
              "distance |value - thesis| / thesis of the rows that completed.", "",
              format_summary(_summary(variants, cells, scores)), ""]
    for chapter in sorted({c.chapter for c in cells}):
        lines += _matrix(chapter, variants, cells, judged)
    if distances:
        lines += _table44_lines(variants, distances)
    written = [atomic_write_text(out / "readings.md", "\n".join(lines) + "\n")]
    written.append(atomic_write_text(out / "readings.csv",
                                     csv_text([c.as_dict() for c in cells])))
    if distances:
        written.append(atomic_write_text(out / "table44_distance.csv",
                                         csv_text([d.as_dict() for d in distances])))
    meta = {"study": study.name, "description": study.description, "quick": quick,
            "engine": engine, "studies": list(judged),
            "variants": [{"name": v.name, "changed": dict(v.changed)} for v in variants],
            "defaults": {k: r.default for k, r in READINGS.items()},
            "best": dict(chosen), "reasons": list(reasons),
            "summary": _summary(variants, cells, scores), "versions": package_versions()}
    written.append(atomic_write_text(out / "run.json", json.dumps(meta, indent=2) + "\n"))
    return written


READINGS_STUDY = Study(
    name="readings",
    description="Which reading of the thesis reproduces which claim: the claims of "
                "Chapters 3 to 6 under the default readings, under each reading changed on "
                "its own, and under the best-agreement combination; Table 4.4's relative "
                "distances per reading (readings.md, readings.csv).",
    runner=run_readings,
)
