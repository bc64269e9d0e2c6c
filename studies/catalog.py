"""The studies of scenario lists, by name: what a campaign may start from.

A campaign spec names its base scenario as ``"study/scenario"``
(:func:`studies.campaign_spec.resolve_base`). The studies that hold scenarios are the chapter
modules' comparison studies; the atlas studies are campaigns themselves, built on
:mod:`studies.campaign_spec`. So the catalog of bases is this module, below the campaigns, and
:mod:`studies.registry` adds the atlas studies to it for ``rotorftc study``.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from .ch3 import CH3_STUDIES
from .ch4 import CH4_STUDIES
from .ch5 import CH5_STUDIES
from .ch6 import CH6_STUDIES
from .design_questions import CH3_THRUST_MARGIN
from .lag_aware import LAG_AWARE_STUDIES
from .open_loop import OPEN_LOOP_FAULTS
from .study import Study
from .yaw_last import YAW_LAST

__all__ = ["BASE_STUDIES", "base_study"]

#: The studies a campaign may take its base scenario from, by name.
BASE_STUDIES: Mapping[str, Study] = MappingProxyType(
    {study.name: study for study in (OPEN_LOOP_FAULTS, *CH3_STUDIES, *CH6_STUDIES, YAW_LAST,
                                     CH3_THRUST_MARGIN, *LAG_AWARE_STUDIES, *CH4_STUDIES,
                                     *CH5_STUDIES)})


def base_study(name: str) -> Study:
    """The study called ``name`` among :data:`BASE_STUDIES`.

    Raises
    ------
    ValueError
        If there is none, listing the known ones.
    """
    try:
        return BASE_STUDIES[name]
    except KeyError:
        raise ValueError(f"unknown study {name!r}; the studies with scenarios are "
                         f"{', '.join(BASE_STUDIES)}") from None
