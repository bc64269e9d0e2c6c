"""What ``ip`` and ``fxp``, the two allocators that approximate the WLS optimum by iterating
(QCAT ip_alloc and fxp_alloc), both do, each check parametrised over the two: the compiled
allocator behaves as the Python one, the generated source allocates nothing on the heap,
commands are finite and within the limits, neither beats the WLS optimum, non-finite demands,
bad construction and bad health are refused, all motors pinned give the pinned command, and
(slow) the time per call in Python and in C."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from allocation import AllocationProblem, make_allocator
from allocation.codegen import allocation_cases
from allocation.compiled_allocator import CompiledAllocator
from allocation.registry import allocation_function
from codegen import compile_function, generate_c_source
from models.vehicle import coaxial_octorotor_vehicle
from tests.allocation.wls_comparison import (
    OCTO,
    build,
    hyp,
    needs_compiler,
    wls_cost,
    working_health,
)

HOVER_OCTO = np.array([1.7 * 9.8, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def octo() -> AllocationProblem:
    return AllocationProblem(coaxial_octorotor_vehicle().effectiveness, 0.0, 1.0)


@needs_compiler
@pytest.mark.parametrize("method", ["ip", "fxp"])
def test_compiled_allocator_behaves_as_the_python_one(method, octo):
    compiled = CompiledAllocator(octo, method=method)
    python = make_allocator(method, AllocationProblem(octo.B, 0.0, 1.0))
    u_prev = None
    for health in (np.ones(8), np.array([0, 1, 1, 1, 0.6, 1, 1, 1.0]),
                   np.array([0, 1, 1, 1, 0, 1, 1, 1.0])):
        compiled.set_health(health)
        python.set_health(health)
        for v in (HOVER_OCTO, HOVER_OCTO + np.array([0, 0.3, -0.2, 0.05]),
                  4 * HOVER_OCTO + np.array([0, 3, 3, 1])):
            result = compiled.allocate(v, u_prev)
            expected = python.allocate(v, u_prev)
            np.testing.assert_allclose(result.u, expected.u, atol=1e-12)
            assert result.status == expected.status
            assert result.iterations == expected.iterations
            u_prev = result.u
    bad = compiled.allocate(np.array([np.nan, 0, 0, 0]), u_prev)
    assert bad.status == "invalid_input"
    np.testing.assert_array_equal(bad.u, u_prev)


_CALL = re.compile(r"\b([A-Za-z_]\w*)\s*\(")


@pytest.mark.parametrize("method", ["ip", "fxp"])
def test_generated_source_allocates_nothing_on_the_heap(method, octo):
    source = generate_c_source(allocation_function(method, octo))[f"alloc_{method}.c"]
    assert not set(_CALL.findall(source)) & {"malloc", "calloc", "realloc", "free",
                                             "aligned_alloc"}


finite = st.floats(-50.0, 50.0, allow_nan=False)
health_values = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0))


@pytest.mark.parametrize("method", ["ip", "fxp"])
@hyp
@given(v=arrays(float, 4, elements=finite), health=arrays(float, 8, elements=health_values),
       u_prev=arrays(float, 8, elements=st.floats(-1.0, 2.0)))
def test_commands_are_finite_and_within_limits(method, v, health, u_prev):
    result = build(method, health).allocate(v, u_prev)
    assert np.all(np.isfinite(result.u))
    assert np.all(result.u >= 0.0) and np.all(result.u <= 1.0)
    assert np.all(result.u[health < 1e-6] == 0.0)  # failed motors pinned at clip(u_pref)
    assert result.status in ("optimal", "saturated", "solver_failed")
    np.testing.assert_allclose(result.v, (OCTO * health) @ result.u, atol=1e-12)


@pytest.mark.parametrize("method", ["ip", "fxp"])
@hyp
@given(v=arrays(float, 4, elements=finite), health=arrays(float, 8, elements=working_health))
def test_no_method_beats_the_wls_optimum(method, v, health):
    # Working motors above 20 % health: with a motor near 1e-3 the normalised error weight
    # reaches ~1e12 and the WLS active set itself stops short of its optimum (its multiplier
    # tolerance grows with gamma), so it is no reference there (hypothesis found fxp below it
    # with a motor at 0.002).
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=health)
    x = np.concatenate([v, health, np.zeros(8), np.ones(8), np.zeros(8)])
    base = AllocationProblem(OCTO, 0.0, 1.0)
    optimum = wls_cost(base, x, make_allocator("wls", problem).allocate(v).u)
    cost = wls_cost(base, x, make_allocator(method, problem).allocate(v).u)
    assert cost >= optimum * (1 - 1e-12) - 1e-12
    if method == "ip":
        assert cost <= optimum * (1 + 1e-9) + 1e-9


@pytest.mark.parametrize("method", ["ip", "fxp"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_demand_is_flagged_and_holds_the_previous_command(method, bad):
    allocator = build(method, np.ones(8))
    u_prev = np.full(8, 0.4)
    result = allocator.allocate(np.array([16.0, bad, 0.0, 0.0]), u_prev=u_prev)
    assert result.status == "invalid_input"
    np.testing.assert_array_equal(result.u, u_prev)


@pytest.mark.parametrize(("method", "options", "message"), [
    ("ip", {"gamma": 0.0}, "gamma"),
    ("ip", {"gamma": -1.0}, "gamma"),
    ("ip", {"max_iter": 0}, "max_iter must be >= 1"),
    ("ip", {"gap_tol": 0.0}, "gap_tol"),
    ("ip", {"tol": -1e-6}, "tol"),
    ("fxp", {"gamma": 0.0}, "gamma"),
    ("fxp", {"max_iter": 0}, "max_iter must be >= 1"),
    ("fxp", {"tol": 0.0}, "tol"),
])
def test_bad_construction_raises_value_error(method, options, message):
    with pytest.raises(ValueError, match=message):
        build(method, np.ones(8), **options)


@pytest.mark.parametrize("method", ["ip", "fxp"])
def test_set_health_rejects_values_outside_the_unit_interval(method):
    allocator = build(method, np.ones(8))
    with pytest.raises(ValueError, match="health of motor 2"):
        allocator.set_health([1, 1.5, 1, 1, 1, 1, 1, 1])


@pytest.mark.parametrize("method", ["ip", "fxp"])
def test_all_motors_pinned_gives_the_pinned_command(method):
    allocator = build(method, np.zeros(8))
    result = allocator.allocate(HOVER_OCTO)
    np.testing.assert_array_equal(result.u, np.zeros(8))
    assert result.iterations == 0 and result.status == "saturated"


@pytest.mark.slow
@needs_compiler
def test_time_per_call_python_and_c(octo, capsys):
    """µs per call on 1000 seeded octorotor demands (fault-free, limits [0, 1]), Python and
    generated C (through ctypes); printed, and only the ordering asserted."""
    import time

    k, m = octo.B.shape
    cases = allocation_cases(octo, 1000, seed=0, u_prev=True)
    times = {}
    for method in ("wls", "ip", "fxp"):
        allocator = make_allocator(method, octo)
        start = time.perf_counter()
        for x in cases:
            allocator.allocate(x[:k])
        times[f"python {method}"] = (time.perf_counter() - start) * 1e3
        fn = compile_function(allocation_function(method, octo))
        rows = [np.ascontiguousarray(x if fn.nnz_in == x.size else x[:k + 3 * m])
                for x in cases]
        start = time.perf_counter()
        for row in rows:
            fn.call_flat(row)
        times[f"C {method}"] = (time.perf_counter() - start) * 1e3
    with capsys.disabled():
        print("\n" + ", ".join(f"{key} {value:.1f} us/call" for key, value in times.items()))
    assert times["C ip"] < times["python ip"]
    assert times["C fxp"] < times["python fxp"]
