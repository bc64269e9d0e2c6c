"""The WLS CasADi form split at the health (``Allocator.casadi_stages``): the health stage
(the normalised gamma) run once and the solve per call give the one-call form's answer bit for
bit, and the fused loop runs the stage once per reported-health segment."""

from __future__ import annotations

import numpy as np
import pytest

from allocation import AllocationProblem, make_allocator
from allocation.codegen import allocation_cases
from codegen.loop import LoopBuildError, layout_of
from models.vehicle import coaxial_octorotor_vehicle


@pytest.fixture(scope="module")
def wls():
    vehicle = coaxial_octorotor_vehicle()
    return make_allocator("wls", AllocationProblem(vehicle.effectiveness, 0.0, 1.0))


def test_stage_then_solve_equals_the_one_call_form_bit_for_bit(wls):
    whole = wls.casadi_function()
    stage, call = wls.casadi_stages()
    k, m = wls.problem.B.shape
    for row in allocation_cases(wls.problem, 60, seed=3, u_prev=True):
        v, l_c, umin, umax, u_prev = (row[:k], row[k:k + m], row[k + m:k + 2 * m],
                                      row[k + 2 * m:k + 3 * m], row[k + 3 * m:])
        gamma = stage(l_c)
        split = call(v, l_c, umin, umax, u_prev, gamma)
        one = whole(v, l_c, umin, umax, u_prev)
        for a, b in zip(split, one, strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b))


def test_the_stage_depends_on_the_health_alone_and_the_solve_is_guarded(wls):
    stage, call = wls.casadi_stages()
    assert stage.n_in() == 1 and stage.name_in(0) == "l_c" and stage.nnz_out(0) == 1
    k, m = wls.problem.B.shape
    u, _, iterations, converged = call(np.full(k, np.nan), np.ones(m), np.zeros(m),
                                       np.ones(m), np.full(m, 0.5), 1e6)
    assert np.all(np.isfinite(np.asarray(u))) and float(iterations) == -1
    assert float(converged) == 0


def test_a_method_whose_form_does_not_split_has_no_stages(wls):
    wpi = make_allocator("wpi", wls.problem)
    assert wpi.casadi_stages() is None
    assert wpi.fused_form().health_stage is None
    assert wls.fused_form().health_stage is not None


def test_the_loop_refuses_a_health_stage_that_does_not_fit(wls):
    from studies.designs import parse_design

    vehicle = coaxial_octorotor_vehicle()
    law = parse_design("ASMCA/wls").build_law(vehicle, readings={})
    stage, call = wls.casadi_stages()
    plant = vehicle.step(1)
    assert layout_of(law.step, plant, call, alloc_stage=stage).np == 1
    with pytest.raises(LoopBuildError, match="needs an allocator"):
        layout_of(law.step, plant, None, alloc_stage=stage)
    with pytest.raises(LoopBuildError, match=r"u_prev of allocator .* the loop needs 1"):
        layout_of(law.step, plant, wls.casadi_function(), alloc_stage=stage)
