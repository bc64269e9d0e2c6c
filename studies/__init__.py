"""Studies: the thesis' scenarios and comparisons, declared as data
(:class:`~studies.study.Study`, :class:`~studies.scenario.Scenario`, designs such as
``"ASMCA/wls"``, :class:`~studies.claims.Claim`), with tables and figures;
``studies.run(name, out_dir)`` runs a registered study and ``rotorftc study list`` lists them.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from .claims import Claim, MetricsTable
from .designs import Design, parse_design
from .registry import STUDIES, get_study
from .runner import STUDY_ENGINE
from .scenario import Plant, Scenario
from .study import Study

__all__ = [
    "STUDIES",
    "Claim",
    "Design",
    "MetricsTable",
    "Plant",
    "Scenario",
    "Study",
    "get_study",
    "parse_design",
    "run",
]


def run(name: str, out_dir: str | Path = "results", *, quick: bool = False,
        engine: str = STUDY_ENGINE, readings: Mapping[str, str] | None = None,
        workers: int = 1, scheduler: str | None = None) -> list[Path]:
    """Run study ``name`` into ``out_dir/name`` (``engine``: "fused", the default, or "stepwise";
    ``readings``: readings of the thesis other than the defaults, :mod:`studies.readings`;
    ``workers``, ``scheduler``: where the runs fly, :meth:`studies.study.Study.run`); return
    the files it wrote."""
    return get_study(name).run(Path(out_dir), quick=quick, engine=engine, readings=readings,
                               workers=workers, scheduler=scheduler)
