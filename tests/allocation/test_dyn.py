"""Dynamic allocation (``dyn``, Härkegård 2004, QCAT dyn_alloc,
:class:`~allocation.dyn.DynamicAllocation`): the closed form where no limit binds, a CVXPY
reference of Härkegård's problem where limits bind, the static allocation without rate weight,
frequency shaping by the rate weights, the fault-updated steady state, bad rate weights, the
label, its properties, the CasADi form and the generated C."""

import math
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from allocation import (
    AllocationProblem,
    DynamicAllocation,
    WeightedPseudoInverse,
    WLSActiveSet,
    make_allocator,
)
from allocation.codegen import allocation_cases
from allocation.dyn import dyn_closed_form
from allocation.rules import NUMPY, effort_scale, error_weight, working_motors
from models.vehicle import coaxial_octorotor_vehicle

OCTO = coaxial_octorotor_vehicle().effectiveness
HOVER = np.array([1.7 * 9.8, 0.0, 0.0, 0.0])
COMPILER = shutil.which("gcc") or shutil.which("cc")
needs_compiler = pytest.mark.skipif(COMPILER is None, reason="no C compiler (gcc or cc)")
hyp = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
unit = st.floats(0.0, 1.0, allow_nan=False)


def fault_scaled(health: np.ndarray) -> np.ndarray:
    """``diag(1 / sqrt(l_c / l_min))``, the fault update of a diagonal weight."""
    working, failed = working_motors(health, NUMPY)
    return np.diag(1.0 / np.sqrt(effort_scale(health, working, failed, NUMPY)))


RATE_WEIGHTS = {"zero": 0.0, "one": 1.0, "ten": 10.0, "per-motor": np.linspace(1.0, 5.0, 8),
                "matrix": "spd"}


def spd(m: int, seed: int = 3) -> np.ndarray:
    """A symmetric positive definite rate weight with off-diagonal coupling."""
    M = np.random.default_rng(seed).normal(size=(m, m))
    return (M @ M.T + m * np.eye(m)) / m


# A full W2 is checked on the healthy vehicle only: its fault update W2 diag(1/sqrt(l_c/l_min))
# is not symmetric, which the printed closed form assumes.
@pytest.mark.parametrize(("health_name", "w2_name"),
                         [(h, w) for h in ("healthy", "degraded") for w in RATE_WEIGHTS
                          if not (h == "degraded" and w == "matrix")])
def test_dyn_equals_harkegard_closed_form_when_no_limit_binds(health_name, w2_name):
    health = np.ones(8) if health_name == "healthy" else np.array([1, 1, 1, 1, 0.6, 1, 0.8, 1])
    W2 = RATE_WEIGHTS[w2_name]
    W2 = spd(8) if isinstance(W2, str) else W2
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=health)
    dyn = DynamicAllocation(problem, W2=W2)
    scale = fault_scaled(health)
    W2m = W2 if np.ndim(W2) == 2 else np.diag(np.broadcast_to(W2, (8,)))
    E, F = dyn_closed_form(OCTO * health, scale, W2m @ scale if np.ndim(W2) < 2 else W2m)
    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(50):
        v = (OCTO * health) @ rng.uniform(0.4, 0.6, 8)
        u_prev = rng.uniform(0.4, 0.6, 8)
        expected = E @ u_prev + F @ v
        if np.any(expected <= 0.0) or np.any(expected >= 1.0):
            continue
        result = dyn.allocate(v, u_prev)
        assert result.status == "optimal"
        np.testing.assert_allclose(result.u, expected, atol=1e-11)
        checked += 1
    assert checked >= 40


def test_dyn_with_binding_limits_matches_a_cvxpy_reference_of_harkegards_problem():
    """With limits binding, against CLARABEL on ``||W1 (u - u_s)||^2 + ||W2 (u - u_prev)||^2
    + gamma ||Wv (B u - v)||^2`` written literally with ``u_s`` the (6-13) steady state."""
    cp = pytest.importorskip("cvxpy")
    health = np.array([0, 1, 1, 1, 0.6, 1, 1, 1.0])
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=health)
    dyn = DynamicAllocation(problem, W2=3.0)
    B_eff = OCTO * health
    working = health > 0
    scale = fault_scaled(health)
    gamma = error_weight(1e6 * (1 + 9.0), B_eff, working, True)
    wpi = WeightedPseudoInverse(AllocationProblem(OCTO, -1e6, 1e6, health=health))
    u = cp.Variable(8)
    us, up, v_p = cp.Parameter(8), cp.Parameter(8), cp.Parameter(4)
    cost = (cp.sum_squares(scale @ (u - us)) + cp.sum_squares(3.0 * scale @ (u - up))
            + cp.sum_squares(math.sqrt(gamma) * (B_eff @ u - v_p)))
    pinned = ~working
    reference = cp.Problem(cp.Minimize(cost), [u >= 0, u <= 1, u[pinned] == 0])
    rng = np.random.default_rng(11)
    bound = 0
    for i in range(60):
        v = B_eff @ rng.uniform(0.0, 1.0, 8) + (0.5 * rng.normal(size=4) if i % 2 else 0.0)
        u_prev = rng.uniform(0.0, 1.0, 8)
        result = dyn.allocate(v, u_prev)
        us.value, up.value, v_p.value = wpi.allocate(v).u, u_prev, v
        reference.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12,
                        tol_feas=1e-12)
        np.testing.assert_allclose(result.u, u.value, atol=2e-5)
        bound += bool(result.saturated.any())
    assert bound >= 30


def test_dyn_without_rate_weight_is_the_static_allocation():
    problem = AllocationProblem(OCTO, 0.0, 1.0)
    dyn, wls = DynamicAllocation(problem, W2=0.0), WLSActiveSet(problem)
    rng = np.random.default_rng(5)
    for i in range(40):
        v = OCTO @ rng.uniform(0.0, 1.0, 8) + (0.4 * rng.normal(size=4) if i % 2 else 0.0)
        np.testing.assert_allclose(dyn.allocate(v, rng.uniform(0, 1, 8)).u, wls.allocate(v).u,
                                   atol=1e-6)


def test_with_large_rate_weights_a_step_is_taken_by_the_fast_motors_first():
    """Per-motor W2: upper motors 1-4 slow (w2 = 10), lower 5-8 fast (0.1). After a moment
    step the demand is met at every sample, the fast motors take the step and the slow ones
    follow gradually to the steady state (6-13)."""
    problem = AllocationProblem(OCTO, 0.0, 1.0)
    slow, fast = np.arange(4), np.arange(4, 8)
    dyn = DynamicAllocation(problem, W2=np.r_[np.full(4, 10.0), np.full(4, 0.1)])
    static = DynamicAllocation(problem, W2=0.0)
    v0, v1 = HOVER, HOVER + np.array([0.0, 0.3, -0.2, 0.03])
    u = u0 = static.allocate(v0).u
    steady = static.allocate(v1).u
    trajectory = []
    for _ in range(2000):
        result = dyn.allocate(v1, u)
        assert result.status == "optimal"
        np.testing.assert_allclose(OCTO @ result.u, v1, atol=1e-9)
        u = result.u
        trajectory.append(u)
    trajectory = np.array(trajectory)
    first = np.abs(trajectory[0] - u0)
    assert first[fast].max() > 10 * first[slow].max()
    slow_moves = np.abs(np.diff(trajectory[:, slow], axis=0)).max()
    assert slow_moves < 0.02 * np.abs(steady - u0)[slow].max()
    distance = np.linalg.norm(trajectory - steady, axis=1)
    assert np.all(np.diff(distance) <= 1e-12)
    assert distance[-1] < 1e-3 * distance[0]


def test_with_a_scalar_rate_weight_an_off_steady_distribution_relaxes_geometrically():
    """Scalar weights filter only the null-space component: from a command off the steady-state
    distribution it shrinks by w2^2 / (w1^2 + w2^2) per sample (from the steady state of
    another demand there is none, and the step is taken at once)."""
    problem = AllocationProblem(OCTO, 0.0, 1.0)
    w2 = 10.0
    rho = w2 ** 2 / (1.0 + w2 ** 2)
    dyn, static = DynamicAllocation(problem, W2=w2), DynamicAllocation(problem, W2=0.0)
    v1 = HOVER + np.array([0.0, 0.3, -0.2, 0.03])
    steady = static.allocate(v1).u
    u = np.random.default_rng(6).uniform(0.4, 0.7, 8)
    distances = []
    for _ in range(60):
        u = dyn.allocate(v1, u).u
        np.testing.assert_allclose(OCTO @ u, v1, atol=1e-9)
        distances.append(np.linalg.norm(u - steady))
    np.testing.assert_allclose(np.array(distances[1:]) / np.array(distances[:-1]), rho,
                               rtol=1e-6)
    np.testing.assert_allclose(dyn.allocate(v1, static.allocate(HOVER).u).u, steady, atol=1e-12)


def test_dyn_steady_state_is_the_fault_updated_pseudo_inverse():
    health = np.array([1, 1, 1, 1, 0.5, 1, 1, 1.0])
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=health)
    dyn = DynamicAllocation(problem, W2=2.0)
    v = (OCTO * health) @ np.full(8, 0.5) + np.array([0, 0.1, 0.1, 0])
    u = np.full(8, 0.5)
    for _ in range(200):
        u = dyn.allocate(v, u).u
    np.testing.assert_allclose(u, WeightedPseudoInverse(problem).allocate(v).u, atol=1e-9)


@pytest.mark.parametrize(("W2", "message"), [
    (-1.0, "W2 weights must be >= 0"), (np.nan, "W2 must be finite"),
    (np.ones(7), "W2 needs 8 per-motor weights"), ("fast", "W2 must be a number"),
    (np.ones((3, 3)), r"W2 must be a scalar, 8 weights or \(8, 8\)"),
    ({"a": 1}, "W2 must be numeric"),
])
def test_dyn_rejects_bad_rate_weights(W2, message):
    with pytest.raises(ValueError, match=message):
        DynamicAllocation(AllocationProblem(OCTO, 0.0, 1.0), W2=W2)


def test_dyn_label_sets_the_rate_weight():
    dyn = make_allocator("dyn-5", AllocationProblem(OCTO, 0.0, 1.0))
    np.testing.assert_array_equal(dyn.W2, 5.0 * np.eye(8))
    assert dyn.describe()["W2"] == [5.0] * 8


@hyp
@given(v=arrays(float, 4, elements=st.floats(-50, 50)), u_prev=arrays(float, 8, elements=unit),
       health=arrays(float, 8, elements=st.one_of(st.just(0.0), st.just(1.0), unit)))
def test_dyn_commands_are_finite_within_rate_and_position_limits(v, u_prev, health):
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=health, rate_limit=50.0, dt=1e-3)
    result = DynamicAllocation(problem, W2=4.0).allocate(v, u_prev)
    assert np.all(np.isfinite(result.u))
    assert np.all(result.u >= 0.0) and np.all(result.u <= 1.0)
    working = health >= 1e-6
    assert np.all(np.abs(result.u - u_prev)[working] <= 0.05 + 1e-12)
    # A working motor at a health of ~1e-5 makes the fault-updated effort weights of the others
    # ~1e-5 and the normal equations singular: then WLS and dyn alike fall back, flagged.
    assert result.status in ("optimal", "infeasible_demand", "solver_failed")


def test_dyn_casadi_form_matches_python_on_the_seeded_test_set():
    """Python takes the closed form where no limit binds, the CasADi form the weighted active
    set: they agree to the allocation error the gamma weighting leaves (< 1e-6)."""
    base = AllocationProblem(OCTO, 0.0, 1.0)
    fn = DynamicAllocation(base).casadi_function()
    k, m = 4, 8
    worst = 0.0
    for x in allocation_cases(base, 200, seed=1, u_prev=True):
        v, l_c, lo, hi, u_prev = (x[:k], x[k:k + m], x[k + m:k + 2 * m],
                                  x[k + 2 * m:k + 3 * m], x[k + 3 * m:])
        python = DynamicAllocation(AllocationProblem(OCTO, lo, hi, health=l_c)).allocate(v, u_prev)
        out = fn(v, l_c, lo, hi, u_prev)
        worst = max(worst, float(np.abs(np.array(out[0]).ravel() - python.u).max()))
        assert float(out[3]) == 1.0
    assert worst < 1e-6


@needs_compiler
def test_generated_dyn_matches_python_and_guards_non_finite_input():
    from allocation import CompiledAllocator

    base = AllocationProblem(OCTO, 0.0, 1.0)
    compiled = CompiledAllocator(base, method="dyn", W2=10.0)
    python = DynamicAllocation(base, W2=10.0)
    rng = np.random.default_rng(2)
    u = np.full(8, 0.5)
    for i in range(300):
        v = HOVER + rng.uniform(-1, 1, 4) * np.array([3, 0.4, 0.4, 0.08]) * (1 + 3 * (i % 2))
        c, p = compiled.allocate(v, u), python.allocate(v, u)
        np.testing.assert_allclose(c.u, p.u, atol=1e-6)
        u = p.u
    held = compiled.allocate(np.array([np.nan, 0, 0, 0]), u)
    assert held.status == "invalid_input"
    np.testing.assert_array_equal(held.u, u)
