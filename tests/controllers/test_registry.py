"""The control-law registry (:mod:`controllers.registry`): every registered law has the output
(motor commands or a virtual control) it declares."""

import pytest

from controllers.registry import LAWS, get_law, make_law
from models.vehicle import coaxial_octorotor_vehicle, qball_x4


def test_every_registered_law_has_the_output_it_declares():
    assert set(LAWS) == {"NSMC", "ASMC", "NSMCv", "ASMCv", "ASMCA", "NSMCA", "LQRCA", "cASMC",
                         "ASMC4", "AFSMC", "ASMC4-DOB", "AFSMC-DOB", "ASMC5", "CSMC5"}
    for name, spec in LAWS.items():
        # The laws of the Qball-X4 (Chapters 3 and 4); the Chapter 4 laws need a quadrotor.
        chapter3 = name in ("NSMC", "ASMC", "NSMCv", "ASMCv", "cASMC", "ASMC4", "AFSMC",
                            "ASMC4-DOB", "AFSMC-DOB", "ASMC5", "CSMC5")
        vehicle = qball_x4() if chapter3 else coaxial_octorotor_vehicle()
        assert make_law(name, vehicle).output == spec.output
    with pytest.raises(ValueError, match="known: NSMC, ASMC"):
        get_law("nsmc")
