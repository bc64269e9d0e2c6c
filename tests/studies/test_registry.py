"""The named studies (:mod:`studies.registry`): the registry is derived from the declarations, in
order, and an unknown name is a ValueError naming the known ones."""

import pytest

import studies
from studies import STUDIES, get_study


def test_unknown_study_raises_value_error():
    with pytest.raises(ValueError, match="known: open-loop-faults"):
        studies.run("nope")


def test_registry_is_derived_from_the_declarations():
    assert list(STUDIES) == ["open-loop-faults", "ch3-case1", "ch3-case2", "ch3-case3",
                             "ch6-case1", "ch6-case2", "ch6-allocators",
                             "ch3-case2-yaw-last", "ch3-thrust-margin", "ch3-case1-lag-aware",
                             "ch6-case2-lag-aware", "ch4-payload", "ch4-disturbance",
                             "ch4-table44", "ch5-estimation", "ch5-active-ftc",
                             "atlas-octorotor", "atlas-qball", "readings"]
    assert all(study.name == name and study.description for name, study in STUDIES.items())
    assert [d.label for d in get_study("ch6-allocators").designs][-2:] == \
        ["ASMCA/compiled-rpi", "ASMCA/compiled-wls"]
