"""The simulator's wrapper of a control law (:class:`controllers.base.CasadiController`)."""

from __future__ import annotations

import numpy as np

from controllers import base
from controllers.registry import get_law
from models.trim import hover_trim
from models.vehicle import qball_x4


def test_the_controller_compiles_its_stepwise_law_at_the_first_step_not_when_built(monkeypatch):
    # Issue 20: a fused flight runs the law inside its loop; compiling it for stepwise use in
    # the constructor only cost a cold cache.
    built = []
    real = base.compile_function
    monkeypatch.setattr(base, "compile_function", lambda fn: built.append(fn) or real(fn))
    vehicle = qball_x4()
    controller = base.CasadiController(get_law("ASMC").build(vehicle), 1e-3)
    assert built == []
    y = hover_trim(vehicle).state[:12]
    controller.reset(0.0, y, np.zeros((6, 3)))
    controller.step(0.0, y, np.zeros((6, 3)))
    controller.step(1e-3, y, np.zeros((6, 3)))
    assert len(built) == 1
