"""The fixed-point allocator (``fxp``, QCAT fxp_alloc, :class:`~allocation.fxp.FixedPoint`)
against WLS on the seeded test set at its default and at more iterations, warm-started in a
loop, and its generated C (double and single precision) against its Python form.

It solves the WLS problem ``min ||Wu_eff (u - u_pref)||^2 + gamma ||Wv (B_eff u - v)||^2`` on the
limits, with the same fault-updated weights and normalised gamma; WLS's active set finds its
optimum (to round-off), so the comparison measures what the approximate method achieves:
``fxp`` takes its 100 iterations (QCAT's default) and no more: the step ``1 / ||H||_F`` is set
by the thrust axis (eigenvalue 9e8 of H), so the demand error shrinks per iteration by 0.98
on roll and pitch, 0.9989 on yaw and not at all along the null space of B. After 100
iterations the achieved virtual control is up to ~0.6 (N, N m) from WLS's and the cost up to
1e6 times the optimum (an attainable demand's optimal cost is the effort alone, ~1, while
the remaining yaw error weighs gamma_eff = 3e6). With 1e4 iterations the Qball-X4 (no null
space) comes within ~1e-3 of WLS, the octorotor's demand error within ~1e-3, while its split
of the commands along the null space stays where it started. The generated C agrees with
Python to ~1e-14."""

from __future__ import annotations

import numpy as np
import pytest

from allocation import AllocationProblem, make_allocator
from allocation.codegen import allocation_cases
from allocation.compiled_allocator import CompiledAllocator
from allocation.registry import allocation_function
from codegen import compile_function
from models.vehicle import coaxial_octorotor_vehicle
from tests.allocation.wls_comparison import (
    COMPILER,
    VEHICLES,
    c_call,
    case_problem,
    compare_with_wls,
    needs_compiler,
    split,
)


@pytest.fixture(scope="module", params=sorted(VEHICLES))
def base(request) -> AllocationProblem:
    return AllocationProblem(VEHICLES[request.param]().effectiveness, 0.0, 1.0)


@pytest.fixture(scope="module")
def octo() -> AllocationProblem:
    return AllocationProblem(coaxial_octorotor_vehicle().effectiveness, 0.0, 1.0)


def test_fxp_at_its_default_100_iterations_is_far_from_wls(base):
    """What 100 iterations achieve (see the module docstring): the cost is never below the
    optimum, at most ~2e6 times it; the achieved virtual control within 0.7 of WLS's."""
    stats = compare_with_wls(base, "fxp", 400, warm=True)
    print(f"\nfxp (100 iterations, warm) vs wls: {stats}")
    assert stats["iterations"] == 100
    assert stats["gap_min"] >= -1e-12
    assert stats["gap"] <= 2e6
    assert stats["dv"] <= 0.7
    assert stats["du"] >= 0.3  # not a converged method at this count


def test_fxp_converges_in_the_demand_with_more_iterations(base):
    """The demand error shrinks with the iteration count; on the Qball-X4 (square B) the
    commands follow, on the octorotor the split along the null space of B does not move."""
    rows = {n: compare_with_wls(base, "fxp", 40, max_iter=n) for n in (100, 1000, 10000)}
    for n, stats in rows.items():
        print(f"\nfxp {n} iterations vs wls: {stats}")
    assert rows[100]["dv"] > rows[1000]["dv"] > rows[10000]["dv"]
    assert rows[10000]["dv"] <= 2e-3
    assert rows[10000]["gap"] <= 3.0
    if base.m == base.k:
        assert rows[10000]["du"] <= 2e-3
    else:
        assert rows[10000]["du"] >= 0.1


def test_fxp_warm_started_in_a_loop_adds_up_its_iterations(octo):
    """A held demand (thrust and yaw, attainable), warm-started from the previous command:
    100 calls of 100 iterations are one call of 1e4, and the yaw error falls from 0.43 N m to
    below 1e-5."""
    fxp = make_allocator("fxp", octo)
    v = octo.B @ np.array([0.8, 0.8, 0.2, 0.2, 0.2, 0.2, 0.8, 0.8])  # (24, 0, 0, 0.48)
    u = None
    errors = []
    for _ in range(100):
        result = fxp.allocate(v, u)
        u = result.u
        errors.append(float(np.abs(result.v_error).max()))
    once = make_allocator("fxp", octo, max_iter=10_000).allocate(v)
    assert errors[0] > 0.4 and errors[-1] < 1e-5
    assert result.status == "optimal"
    np.testing.assert_allclose(u, once.u, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Generated C against Python.
# ---------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def compiled_functions(base):
    if COMPILER is None:
        pytest.skip("no C compiler (gcc or cc)")
    return {method: compile_function(allocation_function(method, base))
            for method in ("ip", "fxp")}


@needs_compiler
def test_generated_fxp_equals_python_on_1000_problems(base, compiled_functions):
    k, m = base.B.shape
    worst = 0.0
    for x in allocation_cases(base, 1000, seed=2, u_prev=True):
        v, *_, u_prev = split(x, k, m)
        ref = make_allocator("fxp", case_problem(base, x)).allocate(v, u_prev)
        u, iterations, converged = c_call(compiled_functions["fxp"], x, k, m, True)
        assert converged and iterations == ref.iterations == 100
        worst = max(worst, float(np.abs(u - ref.u).max()))
    print(f"\nC fxp vs Python: {worst:.2e}")
    assert worst <= 1e-12


@needs_compiler
def test_float32_fxp_matches_python_to_1e_5_of_the_range(octo):
    compiled = CompiledAllocator(octo, method="fxp", float32=True)
    k, m = octo.B.shape
    worst = 0.0
    for x in allocation_cases(octo, 200, seed=3, u_prev=True):
        v, l_c, umin, umax, u_prev = split(x, k, m)
        ref = make_allocator("fxp", case_problem(octo, x)).allocate(v, u_prev)
        u = compiled.evaluate(v, l_c, umin, umax, u_prev)[0]
        worst = max(worst, float(np.abs(u - ref.u).max()))
    assert worst <= 1e-5


# ---------------------------------------------------------------------------------------------
# Slow: many fixed-point iterations in C.
# ---------------------------------------------------------------------------------------------

@pytest.mark.slow
@needs_compiler
def test_fxp_with_1e5_iterations_in_c_reaches_wls_on_the_qball_and_the_demand_on_the_octo():
    for name, builder in VEHICLES.items():
        base = AllocationProblem(builder().effectiveness, 0.0, 1.0)
        k, m = base.B.shape
        fn = compile_function(allocation_function("fxp", base, max_iter=100_000,
                                                  name="alloc_fxp_1e5"))
        du = dv = 0.0
        for x in allocation_cases(base, 100, seed=4, u_prev=True):
            ref = make_allocator("wls", case_problem(base, x)).allocate(x[:k])
            u, _, _ = c_call(fn, x, k, m, True)
            du = max(du, float(np.abs(u - ref.u).max()))
            dv = max(dv, float(np.abs((base.B * x[k:k + m]) @ u - ref.v).max()))
        print(f"\nfxp 1e5 iterations (C) vs wls, {name}: du {du:.2e}, dv {dv:.2e}")
        assert dv <= 1e-5
        if name == "qball_x4":
            assert du <= 1e-8
        else:
            assert du >= 0.1  # the null space of the octorotor's B
