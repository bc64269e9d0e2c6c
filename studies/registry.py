"""The named studies that ``rotorftc study`` and :func:`studies.run` know, derived from the
:class:`~studies.study.Study` declarations of the chapter modules: the studies of scenarios
(:data:`studies.catalog.BASE_STUDIES`, which campaigns may start from), the atlas studies,
which are campaigns over them, and the readings study (:mod:`studies.readings_study`)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from .atlas import ATLAS_STUDIES
from .catalog import BASE_STUDIES
from .readings_study import READINGS_STUDY
from .study import Study

__all__ = ["STUDIES", "get_study"]

#: Every study by name, in the order ``rotorftc study list`` shows them: the studies of
#: scenarios, the atlas campaigns over them, then the readings study, which flies the
#: thesis' studies under each reading.
STUDIES: Mapping[str, Study] = MappingProxyType(
    {**BASE_STUDIES, **{study.name: study for study in (*ATLAS_STUDIES, READINGS_STUDY)}})


def get_study(name: str) -> Study:
    """The study called ``name``.

    Raises
    ------
    ValueError
        If there is none, listing the known ones.
    """
    try:
        return STUDIES[name]
    except KeyError:
        raise ValueError(f"unknown study {name!r}; known: {', '.join(STUDIES)}") from None
