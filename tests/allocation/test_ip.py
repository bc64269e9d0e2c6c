"""The interior-point allocator (``ip``, QCAT ip_alloc, :class:`~allocation.ip.InteriorPoint`)
against WLS on the seeded test set, its gap tolerance and iteration cap, its numpy kernel, its
generated C and branch-free form against its Python form, and its properties.

It solves the WLS problem ``min ||Wu_eff (u - u_pref)||^2 + gamma ||Wv (B_eff u - v)||^2`` on the
limits, with the same fault-updated weights and normalised gamma; WLS's active set finds its
optimum (to round-off), so the comparison measures what the approximate method achieves:
``ip`` converges in 15-27 iterations (cap 50) on the seeded octorotor and Qball-X4 problems,
to ~2e-8 of the range of the WLS commands (a bound whose multiplier is ~0 is the slowest to
settle), ~3e-15 on the Qball-X4, and to a relative cost within ~4e-11 of the optimum. Its
generated C agrees with Python to 1e-13 except on the ill-posed octorotor cases (unattainable
demand, rank-deficient free effectiveness, see tests/allocation/test_codegen.py), where the
rounding of the data moves the optimum itself and the two agree to ~5e-10."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from allocation import AllocationProblem, make_allocator
from allocation.codegen import allocation_cases
from allocation.ip import box_qp_interior_point
from allocation.registry import allocation_function
from codegen import compile_function
from models.vehicle import coaxial_octorotor_vehicle
from tests.allocation.wls_comparison import (
    COMPILER,
    OCTO,
    VEHICLES,
    build,
    c_call,
    case_problem,
    compare_with_wls,
    hyp,
    needs_compiler,
    split,
    working_health,
)


@pytest.fixture(scope="module", params=sorted(VEHICLES))
def base(request) -> AllocationProblem:
    return AllocationProblem(VEHICLES[request.param]().effectiveness, 0.0, 1.0)


@pytest.fixture(scope="module")
def octo() -> AllocationProblem:
    return AllocationProblem(coaxial_octorotor_vehicle().effectiveness, 0.0, 1.0)


def ill_posed(base: AllocationProblem, x: np.ndarray, u: np.ndarray, status: str) -> bool:
    """Unattainable demand with dependent columns in the effectiveness of the free motors at
    the optimum ``u`` (as in tests/allocation/test_codegen.py)."""
    k, m = base.B.shape
    _, l_c, umin, umax, _ = split(x, k, m)
    free = (u > umin + 1e-9) & (u < umax - 1e-9) & (l_c >= 1e-6)
    if status != "infeasible_demand" or not free.any():
        return False
    sv = np.linalg.svd((base.B * l_c)[:, free], compute_uv=False)
    return int((sv > 1e-9 * sv[0]).sum()) < int(free.sum())


# ---------------------------------------------------------------------------------------------
# Accuracy against WLS.
# ---------------------------------------------------------------------------------------------

def test_ip_matches_wls_on_1000_seeded_problems(base):
    """Attainable and unattainable demands, degraded and failed motors, rate windows: the
    default cap (50) is never reached, commands within 1e-7 of the range, cost within 1e-9."""
    stats = compare_with_wls(base, "ip", 1000)
    print(f"\nip vs wls: {stats}")
    assert stats["not_converged"] == 0
    assert stats["iterations"] <= 30
    assert stats["du"] <= 1e-7
    assert stats["gap"] <= 1e-9
    assert stats["gap_min"] >= -1e-12  # WLS is the optimum
    assert stats["failed_motors"] >= 200 and stats["degraded"] >= 200
    assert stats["unattainable"] >= 300


def test_ip_accuracy_follows_its_gap_tolerance_and_its_cap(octo):
    """A looser gap tolerance stops earlier and further from the optimum; a cap below the
    iterations needed gives "solver_failed" with commands within the limits."""
    loose = compare_with_wls(octo, "ip", 300, gap_tol=1e-6)
    tight = compare_with_wls(octo, "ip", 300)
    print(f"\nip gap_tol 1e-6: {loose}\nip gap_tol 1e-12: {tight}")
    assert loose["iterations"] < tight["iterations"]
    assert tight["du"] < loose["du"] <= 1e-2
    assert loose["gap"] <= 1e-4
    capped = compare_with_wls(octo, "ip", 100, max_iter=5)
    assert capped["not_converged"] >= 90
    assert capped["iterations"] == 5


def test_box_qp_kernel_on_a_small_problem():
    """The numpy kernel alone: ``min 1/2 |u - (2, -1, 0.5)|^2`` on [0, 1]^3."""
    A, t = np.zeros((1, 3)), np.zeros(1)
    u, iterations, converged = box_qp_interior_point(
        A, t, 1.0, np.eye(3), np.array([2.0, -1.0, 0.5]), np.zeros(3), np.ones(3),
        gap_tol=1e-14, max_iter=50)
    assert converged and iterations < 30
    np.testing.assert_allclose(u, [1.0, 0.0, 0.5], atol=1e-7)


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
def test_generated_ip_equals_python_on_1000_problems(base, compiled_functions):
    k, m = base.B.shape
    worst = worst_ill = 0.0
    n_ill = 0
    for x in allocation_cases(base, 1000, seed=2, u_prev=True):
        v = x[:k]
        problem = case_problem(base, x)
        ref = make_allocator("ip", problem).allocate(v)
        u, iterations, converged = c_call(compiled_functions["ip"], x, k, m, False)
        assert converged
        assert iterations == ref.iterations
        error = float(np.abs(u - ref.u).max())
        wls = make_allocator("wls", problem).allocate(v)
        if ill_posed(base, x, wls.u, wls.status):
            n_ill += 1
            worst_ill = max(worst_ill, error)
        else:
            worst = max(worst, error)
    print(f"\nC ip vs Python: {worst:.2e} ({1000 - n_ill} cases), ill-posed {worst_ill:.2e} "
          f"({n_ill} cases)")
    assert worst <= 1e-12
    assert worst_ill <= 5e-9
    assert n_ill <= 60


def test_branch_free_ip_equals_the_early_exit_form(octo):
    """CasADi's virtual machine on both forms (the same expressions as the generated code)."""
    early = allocation_function("ip", octo)
    flat = allocation_function("ip", octo, early_exit=False)
    k, m = octo.B.shape
    for x in allocation_cases(octo, 40, seed=3):
        args = list(split(x, k, m)[:4])
        a, b = early(*args), flat(*args)
        np.testing.assert_array_equal(np.array(a[0]), np.array(b[0]))
        assert int(a[2]) == int(b[2])


def test_float32_ip_is_refused(octo):
    with pytest.raises(ValueError, match="single-precision"):
        allocation_function("ip", octo, float32=True)


@hyp
@given(u_star=arrays(float, 8, elements=st.floats(0.0, 1.0)),
       health=arrays(float, 8, elements=working_health))
def test_ip_meets_every_attainable_demand(u_star, health):
    v = (OCTO * health) @ u_star
    result = build("ip", health).allocate(v)
    assert result.status == "optimal"
    assert np.max(np.abs(result.v_error)) <= 1e-6 * max(1.0, np.max(np.abs(v)))
