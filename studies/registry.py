"""The named studies that ``rotorftc study`` and :func:`studies.run` know, derived from the
:class:`~studies.study.Study` declarations of the chapter modules.

The mapping is published to :mod:`studies.catalog`, where :func:`get_study` looks names up
(and where the modules below this one, such as :mod:`studies.campaign_spec`, find a study by
name without importing the registry that imports them)."""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from .atlas import ATLAS_STUDIES
from .catalog import get_study, publish
from .ch3 import CH3_STUDIES
from .ch4 import CH4_STUDIES
from .ch5 import CH5_STUDIES
from .ch6 import CH6_STUDIES
from .design_questions import CH3_THRUST_MARGIN
from .lag_aware import LAG_AWARE_STUDIES
from .open_loop import OPEN_LOOP_FAULTS
from .study import Study
from .yaw_last import YAW_LAST

__all__ = ["STUDIES", "get_study"]

STUDIES: Mapping[str, Study] = MappingProxyType(
    {study.name: study for study in (OPEN_LOOP_FAULTS, *CH3_STUDIES, *CH6_STUDIES, YAW_LAST,
                                     CH3_THRUST_MARGIN, *LAG_AWARE_STUDIES, *CH4_STUDIES,
                                     *ATLAS_STUDIES, *CH5_STUDIES)})

publish(STUDIES)
