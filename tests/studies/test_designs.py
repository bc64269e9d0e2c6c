"""Designs as labels (:mod:`studies.designs`): a label names a law and an allocator, bad labels
fail at declaration, options reach the law factory, and a design's allocator uses the
vehicle's limits."""

import numpy as np
import pytest

from controllers.smc import PositionLoop
from models.vehicle import qball_x4
from studies import Plant
from studies.designs import designs, parse_design


def test_design_labels_name_a_law_and_an_allocator():
    design = parse_design("ASMCA/qp-osqp")
    assert (design.law, design.allocator, design.label) == ("ASMCA", "qp-osqp", "ASMCA/qp-osqp")
    assert design.allocator_label == "qp-osqp"
    assert parse_design("NSMC").allocator_label == "none"
    assert parse_design("ASMCA/compiled-wls").allocator == "compiled-wls"


@pytest.mark.parametrize("label, message", [
    ("ASMCA", "give an allocator"),
    ("NSMC/wls", "takes no allocator"),
    ("PID/wls", "unknown control law 'PID'"),
    ("ASMCA/wpi-fast", "has no variants"),
    ("ASMCA/lsq", "unknown allocation method 'lsq'"),
    ("ASMCA/", "empty allocator"),
])
def test_bad_design_labels_fail_at_declaration(label, message):
    with pytest.raises(ValueError, match=message):
        parse_design(label)


def test_design_options_reach_the_law_factory():
    (nsmc,) = designs("NSMC", position_loop=PositionLoop())
    law = nsmc.build_law(qball_x4())
    assert law.parameters["position_loop"] is not None
    assert parse_design("NSMC").build_law(qball_x4()).parameters["position_loop"] is None


def test_allocator_of_a_design_uses_the_vehicle_limits():
    vehicle = Plant("octorotor", u_max=0.55).build()
    allocator = parse_design("ASMCA/wls").build_allocator(vehicle)
    demand = np.array([100.0, 0.0, 0.0, 0.0])  # far beyond what 0.55 commands can lift
    assert np.max(allocator.allocate(demand).u) == pytest.approx(0.55)
    assert parse_design("NSMC").build_allocator(qball_x4()) is None
