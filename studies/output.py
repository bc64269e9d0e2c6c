"""Atomic writing of study outputs: tables (CSV and Markdown) and figures."""

from __future__ import annotations

import csv
import io
import os
import tempfile
from collections.abc import Mapping, Sequence
from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Any

from codegen.files import atomic_write_text, publish

__all__ = ["csv_text", "format_markdown_table", "pyplot", "save_figure", "write_table"]


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "" if value is None else str(value)


def format_markdown_table(rows: Sequence[Mapping[str, Any]],
                          units: Mapping[str, str] | None = None) -> str:
    """A Markdown table with one column per key of the first row; with ``units``, a first row
    gives each column's unit (blank where unknown or dimensionless-textual)."""
    if not rows:
        return "(no rows)\n"
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    if units:
        lines.append("| " + " | ".join(f"*{units[k]}*" if units.get(k) else ""
                                        for k in keys) + " |")
    lines += ["| " + " | ".join(_cell(row.get(k)) for k in keys) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    """CSV of ``rows`` with one column per key of the first row (floats to 4 significant
    digits, as in the Markdown tables); empty without rows."""
    buffer = io.StringIO()
    if rows:
        writer = csv.DictWriter(buffer, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows({k: _cell(v) if isinstance(v, float) else v for k, v in row.items()}
                         for row in rows)
    return buffer.getvalue()


def write_table(rows: Sequence[Mapping[str, Any]], directory: Path, stem: str, *,
                markdown_suffix: str = "", markdown_prefix: str = "",
                units: Mapping[str, str] | None = None) -> list[Path]:
    """Write ``stem.csv`` and ``stem.md`` (the table, then ``markdown_suffix``) atomically;
    return their paths."""
    return [
        atomic_write_text(directory / f"{stem}.csv", csv_text(rows)),
        atomic_write_text(directory / f"{stem}.md", markdown_prefix
                          + format_markdown_table(rows, units)
                          + (markdown_suffix + "\n" if markdown_suffix else "")),
    ]


@cache
def pyplot() -> ModuleType:
    """``matplotlib.pyplot``, imported at the first figure: on the file-only Agg backend
    unless the process imported pyplot itself.

    A process that draws nothing (the command line's listings and its errors, a campaign's
    workers) then does not pay matplotlib's import, about 0.6 s, and a user's own session
    (a notebook, an interactive backend) keeps its backend: the study's figures are saved and
    closed at once on whichever backend it has.
    """
    import sys

    if "matplotlib.pyplot" not in sys.modules:
        import matplotlib

        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: Path) -> Path:
    """Save a matplotlib figure as PNG through a temporary file and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=120, format="png")
        publish(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
