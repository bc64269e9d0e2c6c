"""Scenarios as data (:mod:`studies.scenario`): a plant asks for a thrust limit by value or by
name, fault strings give the schedules the studies flew before, and bad declarations
(thrust limits, disturbances, payload and uncertainty among them) fail at declaration."""

from __future__ import annotations

import numpy as np
import pytest

from models.disturbances import PayloadEvent
from models.fault_information import PartialInformation
from models.faults import Failure, FaultSchedule, LossOfEffectiveness
from studies import Plant, Scenario, get_study

# --------------------------------------------------------------------------------------------
# scenarios
# --------------------------------------------------------------------------------------------


def test_fault_strings_give_the_schedules_the_studies_flew_before():
    ch6 = {s.name: s for s in (*get_study("ch6-case1").scenarios,
                                *get_study("ch6-case2").scenarios)}
    ramp = [LossOfEffectiveness(motor=1, loss=1.0, start=14.0, profile="ramp", ramp_time=10.0)]
    assert ch6["ramp"].fault_schedule(8) == FaultSchedule(ramp, 8)
    assert ch6["step-0"].fault_schedule(8) == FaultSchedule([], 8)
    assert ch6["step-75"].fault_schedule(8) == FaultSchedule(
        [LossOfEffectiveness(motor=1, loss=0.75, start=14.0)], 8)
    case2 = FaultSchedule([Failure(motor=1, start=14.0),
                           LossOfEffectiveness(motor=5, loss=0.4, start=14.0)], 8)
    assert ch6["info"].fault_schedule(8) == case2 == ch6["limits"].fault_schedule(8)
    assert ch6["info"].information == PartialInformation(motors=(1,))
    assert ch6["limits"].vehicle.build().actuators.u_max == 0.55
    circle = get_study("ch3-case3").scenarios[0]
    assert circle.fault_schedule(4) == FaultSchedule(
        [LossOfEffectiveness(motor=1, loss=0.5, start=50.0),
         LossOfEffectiveness(motor=4, loss=0.5, start=70.0)], 4)
    assert [s.vehicle.build().actuators.bandwidth for s in get_study("ch3-case1").scenarios] \
        == [15.0, 100.0]


def test_scenario_rejects_bad_declarations():
    plant = Plant("octorotor")
    with pytest.raises(ValueError, match="unknown field 'los'"):
        Scenario("s", plant, "ch6", faults=("loe:motor=1,los=0.5,start=14",))
    with pytest.raises(ValueError, match="single string"):
        Scenario("s", plant, "ch6", faults="fail:motor=1,start=14")
    with pytest.raises(ValueError, match="unknown reference 'ch9'"):
        Scenario("s", plant, "ch9")
    with pytest.raises(ValueError, match="unknown vehicle 'hexa'"):
        Plant("hexa")


def test_scenario_rejects_bad_disturbances_payload_and_uncertainty():
    plant = Plant("qball_x4")
    with pytest.raises(ValueError, match="is not a disturbance"):
        Scenario("s", plant, "ch3-pitch", disturbances=(0.5,))
    with pytest.raises(ValueError, match="payload entries must be PayloadEvent"):
        Scenario("s", plant, "ch3-pitch", payload=((10.0, 0.6),))
    with pytest.raises(ValueError, match="must be a ParametricUncertainty"):
        Scenario("s", plant, "ch3-pitch", uncertainty=(1.1, 1.1, 1.1))
    with pytest.raises(ValueError, match="unknown reference 'ch4-mission'"):
        Scenario("s", plant, "ch4-mission")
    with pytest.raises(ValueError, match="mass drops to"):
        Scenario("s", plant, "ch4-payload", payload=(PayloadEvent(5.0, -2.0),)) \
            .parameter_schedule(plant.build())


# --------------------------------------------------------------------------------------------
# the plant
# --------------------------------------------------------------------------------------------


def test_a_plant_asks_for_a_thrust_limit_by_value_or_by_name():
    assert Plant("qball_x4").build().actuators.max_thrust == pytest.approx(6.0)
    fast = Plant("qball_x4", bandwidth=100.0, max_thrust=7.7).build()
    assert fast.actuators.max_thrust == pytest.approx(7.7)
    assert fast.actuators.bandwidth == 100.0
    assert Plant("qball_x4", calibration="table-4.4").build().actuators.max_thrust \
        == pytest.approx(8.0)
    assert Plant("qball_x4", calibration="pwm-span").build().actuators \
        == Plant("qball_x4").build().actuators
    # The effectiveness the laws are designed on follows the limit.
    assert np.max(fast.effectiveness[0]) == pytest.approx(7.7)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"max_thrust": 8.0, "calibration": "table-4.4"}, "max_thrust or a calibration, not both"),
    ({"calibration": "8N"}, r"unknown Qball-X4 calibration '8N'; known: 'pwm-span' \(6 N\)"),
    ({"max_thrust": -1.0}, "max_thrust -1 must be positive"),
    ({"max_thrust": float("nan")}, "max_thrust is not finite"),
])
def test_bad_thrust_limits_fail_at_declaration(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Plant("qball_x4", **kwargs)
