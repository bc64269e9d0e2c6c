"""Studies: the thesis' scenarios and comparisons, with tables and figures.

``studies.run(name, out_dir)`` runs a registered study; ``rotorftc study list`` lists them.
"""

from __future__ import annotations

from pathlib import Path

from .registry import STUDIES, Study, get_study

__all__ = ["STUDIES", "Study", "get_study", "run"]


def run(name: str, out_dir: str | Path = "results", *, quick: bool = False) -> list[Path]:
    """Run study ``name`` into ``out_dir/name``; return the files it wrote."""
    return get_study(name).runner(Path(out_dir), quick)
