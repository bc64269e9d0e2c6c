"""The Chapter 3 studies (:mod:`studies.ch3`) fly the Table 4.4 calibration (8 N motors) and say
so."""

import pytest

from studies.ch3 import CALIBRATION, CH3_STUDIES


def test_chapter_3_studies_fly_the_table_4_4_calibration_and_say_so():
    assert CALIBRATION == "table-4.4"
    for study in CH3_STUDIES:
        assert "8 N motors (Table 4.4 calibration)" in study.description
        for scenario in study.scenarios:
            assert scenario.vehicle.calibration == "table-4.4"
            assert scenario.vehicle.build().actuators.max_thrust == pytest.approx(8.0)
            assert "8 N per motor (table-4.4)" in scenario.description
