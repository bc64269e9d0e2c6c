"""The motor-lag-aware predictive allocator (``lagaware``,
:class:`~allocation.predictive.LagAwareAllocation`): WLS without lag, its solvers against the
active set and against a CVXPY reference, settled motors held, the lagged thrust tracking a step
faster than plain allocation, the horizon against the overshoot under a rate limit, box and
rate limits through the lag, the status, its properties, bad options, the label, the lag's
Toeplitz matrix, the CasADi form and (slow) the generated C."""

import math
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from allocation import AllocationProblem, LagAwareAllocation, WLSActiveSet, make_allocator
from allocation.codegen import allocation_cases
from allocation.predictive import LagMemory, lag_pole, lag_toeplitz
from models.vehicle import coaxial_octorotor_vehicle

OCTO = coaxial_octorotor_vehicle().effectiveness
HOVER = np.array([1.7 * 9.8, 0.0, 0.0, 0.0])
COMPILER = shutil.which("gcc") or shutil.which("cc")
needs_compiler = pytest.mark.skipif(COMPILER is None, reason="no C compiler (gcc or cc)")
hyp = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
unit = st.floats(0.0, 1.0, allow_nan=False)


def lag_response(commands: np.ndarray, x0: np.ndarray, a: float) -> np.ndarray:
    """The lagged commands ``x_1 ..`` of the zero-order-hold lag for a command sequence."""
    out, x = [], x0
    for u in commands:
        x = a * x + (1.0 - a) * u
        out.append(x)
    return np.array(out)


@pytest.mark.parametrize("solver", ["active-set", "daqp", "osqp"])
@pytest.mark.parametrize("horizon", [1, 3])
def test_without_lag_the_predictive_allocator_is_wls(solver, horizon):
    """omega -> infinity (a = 0): every stage is the WLS problem, u_0 the WLS command."""
    problem = AllocationProblem(OCTO, 0.0, 1.0)
    lag = LagAwareAllocation(problem, bandwidth=1e9, horizon=horizon, solver=solver)
    assert lag.a == 0.0
    wls = WLSActiveSet(problem)
    rng = np.random.default_rng(4)
    # DAQP works on the condensed Hessian gamma L'L + I (x) W, condition ~1e9 without the lag
    # (~2e6 at 15 rad/s), and keeps about 1e-7 here (1.5e-7 with daqp 0.11, 0.9e-7 with
    # earlier releases): a conditioning limit, not an error of the method, so its tolerance is
    # OSQP's. The active set refines on the stacked residual as WLS does.
    tol = {"active-set": 1e-9, "daqp": 1e-6, "osqp": 1e-6}[solver]
    for i in range(60):
        v = OCTO @ rng.uniform(0.0, 1.0, 8) + (0.3 * rng.normal(size=4) if i % 2 else 0.0)
        lag.set_lagged_state(rng.uniform(0.0, 1.0, 8))
        np.testing.assert_allclose(lag.allocate(v).u, wls.allocate(v).u, atol=tol)


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_box_limited_plans_of_daqp_and_osqp_match_the_active_set(solver):
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=np.array([1, 1, 0, 1, 0.7, 1, 1, 1.0]))
    exact = LagAwareAllocation(problem, horizon=3)
    other = LagAwareAllocation(problem, horizon=3, solver=solver)
    rng = np.random.default_rng(14)
    for i in range(40):
        v = HOVER + rng.uniform(-1, 1, 4) * np.array([3.0, 0.4, 0.4, 0.08]) * (1 + i % 2)
        x0 = rng.uniform(0.2, 0.8, 8)
        for lag in (exact, other):
            lag.reset()
            lag.set_lagged_state(x0)
        np.testing.assert_allclose(other.allocate(v).u, exact.allocate(v).u, atol=1e-6)


def test_one_step_with_the_rate_window_and_no_lag_is_wls_with_the_window():
    problem = AllocationProblem(OCTO, 0.0, 1.0, rate_limit=30.0, dt=1e-3)
    lag = LagAwareAllocation(problem, bandwidth=1e9, horizon=1)
    wls = WLSActiveSet(problem)
    rng = np.random.default_rng(8)
    for _ in range(40):
        v, u_prev = OCTO @ rng.uniform(0, 1, 8), rng.uniform(0, 1, 8)
        lag.reset()
        lag.set_lagged_state(rng.uniform(0, 1, 8))
        np.testing.assert_allclose(lag.allocate(v, u_prev).u, wls.allocate(v, u_prev).u,
                                   atol=1e-9)


@pytest.mark.parametrize("solver", ["active-set", "daqp"])
@pytest.mark.parametrize("horizon", [1, 3])
def test_motors_settled_at_the_wls_command_are_held_there(monkeypatch, solver, horizon):
    """With the stage weights 1 - a^(N - j) the plan that holds the WLS command is optimal
    when the lagged state is that command, at any bandwidth (here the QP is solved: the
    settled shortcut is switched off)."""
    import allocation.predictive as predictive

    monkeypatch.setattr(predictive, "HOLD_TOL", -1.0)
    health = np.array([0, 1, 1, 1, 0.6, 1, 1, 1.0])
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=health)
    wls = WLSActiveSet(problem)
    lag = LagAwareAllocation(problem, horizon=horizon, solver=solver)
    rng = np.random.default_rng(13)
    for i in range(30):
        v = (OCTO * health) @ rng.uniform(0, 1, 8) + (0.3 * rng.normal(size=4) if i % 2 else 0)
        static = wls.allocate(v).u
        lag.reset()
        lag.set_lagged_state(static)
        np.testing.assert_allclose(lag.allocate(v).u, static, atol=1e-7)


def test_in_steady_state_the_allocator_delivers_the_static_allocation():
    problem = AllocationProblem(OCTO, 0.0, 1.0)
    a = lag_pole(15.0, 1e-3)
    v = HOVER + np.array([0.5, 0.1, -0.2, 0.02])
    lag = LagAwareAllocation(problem)
    x = u = WLSActiveSet(problem).allocate(HOVER).u
    for _ in range(1500):
        u = lag.allocate(v, u).u
        x = a * x + (1 - a) * u
    np.testing.assert_allclose(u, WLSActiveSet(problem).allocate(v).u, atol=1e-9)
    np.testing.assert_allclose(x, u, atol=1e-9)


@pytest.mark.parametrize("horizon", [1, 3, 5])
def test_the_lagged_thrust_tracks_a_step_faster_than_plain_allocation(horizon):
    """Through the exact lag model from hover: to within 1 % of a pitch-moment step the lagged
    virtual control of WLS takes the lag's 4.6 time constants (~307 ms at 15 rad/s); the
    predictive allocator's at most a tenth of that."""
    problem = AllocationProblem(OCTO, 0.0, 1.0)
    a = lag_pole(15.0, 1e-3)
    wls = WLSActiveSet(problem)
    lag = LagAwareAllocation(problem, horizon=horizon)
    x0 = wls.allocate(HOVER).u
    v1 = HOVER + np.array([0.0, 0.0, 0.3, 0.0])
    n = 600
    static = lag_response(np.tile(wls.allocate(v1).u, (n, 1)), x0, a)
    commands, u = [], x0
    for _ in range(n):
        u = lag.allocate(v1, u).u
        commands.append(u)
    predictive = lag_response(np.array(commands), x0, a)
    np.testing.assert_allclose(lag.lagged_estimate, predictive[-2], atol=1e-12)

    def settling(x: np.ndarray) -> int:
        error = np.abs((x @ OCTO.T)[:, 2] - v1[2])
        return int(np.nonzero(error > 0.01 * 0.3)[0].max()) + 1

    assert 290 <= settling(static) <= 320
    assert settling(predictive) <= 30
    assert np.all(np.array(commands) >= 0.0) and np.all(np.array(commands) <= 1.0)


def test_with_a_rate_limit_a_longer_horizon_cuts_the_overshoot_of_the_lagged_thrust():
    """Without a rate limit one step ahead is enough (no overshoot, 8 ms to 1 %); with one the
    greedy step overshoots (the command cannot come back in time) and the horizon plans for
    it: at 20/s, about 49 % with N = 1, 11 % with N = 10."""
    a = lag_pole(15.0, 1e-3)
    v1 = HOVER + np.array([0.0, 0.0, 0.3, 0.0])

    def overshoot(problem: AllocationProblem, horizon: int) -> float:
        lag = LagAwareAllocation(problem, horizon=horizon)
        x = u = WLSActiveSet(problem).allocate(HOVER).u
        peak = -np.inf
        for _ in range(300):
            u = lag.allocate(v1, u).u
            x = a * x + (1 - a) * u
            peak = max(peak, float((OCTO @ x)[2]))
        return (peak - 0.3) / 0.3

    free = AllocationProblem(OCTO, 0.0, 1.0)
    assert overshoot(free, 1) < 1e-6 and overshoot(free, 5) < 1e-6
    rated = AllocationProblem(OCTO, 0.0, 1.0, rate_limit=20.0, dt=1e-3)
    assert overshoot(rated, 1) > 0.4
    assert overshoot(rated, 10) < 0.15


@pytest.mark.parametrize("solver", ["daqp", "osqp"])
def test_box_and_rate_limits_hold_in_closed_loop_through_the_lag(solver):
    rate, dt = 5.0, 1e-3
    problem = AllocationProblem(OCTO, 0.0, 1.0, rate_limit=rate, dt=dt)
    lag = LagAwareAllocation(problem, horizon=4, solver=solver)
    rng = np.random.default_rng(9)
    u = WLSActiveSet(problem).allocate(HOVER).u
    statuses = set()
    for i in range(400):
        if i % 50 == 0:
            v = HOVER + rng.uniform(-1, 1, 4) * np.array([3.0, 0.5, 0.5, 0.1])
        result = lag.allocate(v, u)
        statuses.add(result.status)
        assert np.all(result.u >= 0.0) and np.all(result.u <= 1.0)
        assert np.all(np.abs(result.u - u) <= rate * dt + 1e-12)
        if lag._plan is not None:
            plan = lag._plan.reshape(4, 8)
            assert np.all(np.abs(np.diff(plan, axis=0)) <= rate * dt + 1e-6)
        u = result.u
    # OSQP needs ~2000 iterations per call here and misses its cap on about 1 % of the calls
    # (then the redistributed pseudo-inverse, within the limits all the same); DAQP ~4.
    allowed = {"optimal", "saturated"} | ({"solver_failed"} if solver == "osqp" else set())
    assert statuses <= allowed


def test_rate_limited_plans_of_daqp_and_osqp_match_a_cvxpy_reference():
    cp = pytest.importorskip("cvxpy")
    n, m, step = 4, 8, 0.02
    problem = AllocationProblem(OCTO, 0.0, 1.0, rate_limit=step / 1e-3, dt=1e-3)
    solvers = {name: LagAwareAllocation(problem, horizon=n, solver=name)
               for name in ("daqp", "osqp")}
    data = solvers["daqp"]._data
    U = cp.Variable(n * m)
    T, LO, HI = cp.Parameter(n * 4), cp.Parameter(n * m), cp.Parameter(n * m)
    D = data.difference()
    effort = np.kron(np.diag(np.sqrt(data.stage_weights)), data.Wu_eff)
    cost = (cp.sum_squares(math.sqrt(data.gamma) * (data.L @ U - T))
            + cp.sum_squares(effort @ U))
    reference = cp.Problem(cp.Minimize(cost), [U >= LO, U <= HI, cp.abs(D @ U) <= step])
    rng = np.random.default_rng(12)
    errors = {name: [] for name in solvers}
    for i in range(40):
        v = OCTO @ rng.uniform(0.2, 0.8, 8) + (0.3 * rng.normal(size=4) if i % 3 == 0 else 0)
        x0 = rng.uniform(0.2, 0.8, 8)
        u_prev = np.clip(x0 + 0.05 * rng.normal(size=8), 0.0, 1.0)
        lo, hi = problem.bounds(u_prev)
        T.value = data.target(v, x0)
        LO.value = np.concatenate((lo, np.zeros((n - 1) * m)))
        HI.value = np.concatenate((hi, np.ones((n - 1) * m)))
        reference.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12,
                        tol_feas=1e-12)
        for name, lag in solvers.items():
            lag.reset()
            lag.set_lagged_state(x0)
            result = lag.allocate(v, u_prev)
            if result.status != "solver_failed":
                errors[name].append(float(np.abs(lag._plan - U.value).max()))
    # DAQP on the condensed Hessian (condition ~2e6): ~1e-11 typically, 3e-7 at worst in 200.
    assert len(errors["daqp"]) == 40 and max(errors["daqp"]) < 1e-6
    # Cold-started OSQP often needs thousands of iterations here; where it converges it agrees.
    assert len(errors["osqp"]) >= 20 and np.median(errors["osqp"]) < 1e-4


def test_status_reports_whether_the_lagged_thrust_reaches_the_demand():
    problem = AllocationProblem(OCTO, 0.0, 1.0)
    lag = LagAwareAllocation(problem)
    settled = lag.allocate(HOVER)
    assert settled.status == "optimal"
    np.testing.assert_array_equal(lag.lagged_estimate, settled.u)
    lost = LagAwareAllocation(AllocationProblem(OCTO, 0.0, 1.0,
                                                health=np.array([0, 1, 1, 1, 0, 1, 1, 1.0])))
    result = lost.allocate(HOVER + np.array([0, 0, 0.2, 0]))
    assert result.status == "saturated"
    assert result.u[0] == 0.0 and result.u[4] == 0.0


@hyp
@given(v=arrays(float, 4, elements=st.floats(-50, 50)), x=arrays(float, 8, elements=unit),
       u_prev=arrays(float, 8, elements=unit),
       health=arrays(float, 8, elements=st.one_of(st.just(0.0), st.just(1.0), unit)))
def test_lag_aware_commands_are_finite_and_within_limits_from_any_lagged_state(v, x, u_prev,
                                                                               health):
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=health, rate_limit=20.0, dt=1e-3)
    lag = LagAwareAllocation(problem, horizon=1)
    lag.set_lagged_state(x)
    result = lag.allocate(v, u_prev)
    assert np.all(np.isfinite(result.u))
    assert np.all(result.u >= 0.0) and np.all(result.u <= 1.0)
    working = health >= 1e-6
    assert np.all(np.abs(result.u - u_prev)[working] <= 0.02 + 1e-12)
    assert result.status in ("optimal", "saturated", "solver_failed")  # as for dyn above


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_lag_aware_flags_non_finite_demand_and_keeps_estimating(bad):
    lag = LagAwareAllocation(AllocationProblem(OCTO, 0.0, 1.0))
    first = lag.allocate(HOVER + np.array([0, 0.2, 0, 0]), np.full(8, 0.5))
    before = lag.lagged_estimate
    held = lag.allocate(np.array([bad, 0, 0, 0]), first.u)
    assert held.status == "invalid_input"
    np.testing.assert_array_equal(held.u, first.u)
    a = lag.a
    np.testing.assert_allclose(lag.lagged_estimate, a * before + (1 - a) * first.u, atol=1e-15)


@pytest.mark.parametrize(("options", "message"), [
    ({"bandwidth": 0.0}, "bandwidth"), ({"bandwidth": np.nan}, "bandwidth"),
    ({"bandwidth": "fast"}, "bandwidth must be a number"),
    ({"horizon": 0}, "horizon must be an integer >= 1"),
    ({"horizon": 2.5}, "horizon must be an integer >= 1"),
    ({"horizon": True}, "horizon must be an integer >= 1"),
    ({"dt": -1e-3}, "dt"), ({"solver": "cplex"}, "unknown solver"),
    ({"gamma": 0.0}, "gamma"), ({"max_iter": 0}, "max_iter"),
])
def test_lag_aware_rejects_bad_options(options, message):
    with pytest.raises(ValueError, match=message):
        LagAwareAllocation(AllocationProblem(OCTO, 0.0, 1.0), **options)


def test_lag_aware_rejects_options_that_contradict_the_problem():
    rated = AllocationProblem(OCTO, 0.0, 1.0, rate_limit=10.0, dt=1e-3)
    with pytest.raises(ValueError, match="differs from the problem's dt"):
        LagAwareAllocation(rated, dt=2e-3)
    with pytest.raises(ValueError, match="active-set solver handles box limits only"):
        LagAwareAllocation(rated, horizon=3, solver="active-set")
    with pytest.raises(ValueError, match="no CasADi form with a rate limit"):
        LagAwareAllocation(rated, horizon=3).casadi_function()
    assert LagAwareAllocation(rated, horizon=3).solver == "daqp"
    assert LagAwareAllocation(rated, horizon=1).solver == "active-set"
    with pytest.raises(ValueError, match="lagged state needs 8 finite values"):
        LagAwareAllocation(rated).set_lagged_state(np.full(8, np.nan))


def test_lag_aware_label_sets_the_bandwidth():
    lag = make_allocator("lagaware-20", AllocationProblem(OCTO, 0.0, 1.0))
    assert lag.bandwidth == 20.0 and lag.a == pytest.approx(math.exp(-0.02))
    assert lag.describe()["horizon"] == 3


def test_lag_toeplitz_maps_commands_to_lagged_commands():
    a = lag_pole(15.0, 1e-3)
    U = np.random.default_rng(0).uniform(0, 1, 5)
    np.testing.assert_allclose(lag_toeplitz(a, 5) @ U, lag_response(U[:, None], np.zeros(1),
                                                                    a).ravel(), atol=1e-15)


def lag_cases(n: int, seed: int):
    """Rows ``(v, l_c, umin, umax, u_prev, x_lag)``: the seeded allocation cases with a random
    lagged state near ``u_prev``."""
    base = AllocationProblem(OCTO, 0.0, 1.0)
    rng = np.random.default_rng(seed)
    for x in allocation_cases(base, n, seed=seed, u_prev=True):
        lo, hi = x[12:20], x[20:28]
        yield np.concatenate((x, np.clip(x[28:] + 0.05 * rng.normal(size=8), lo, hi)))


def python_lag(x: np.ndarray, horizon: int):
    v, l_c, lo, hi, u_prev, x_lag = (x[:4], x[4:12], x[12:20], x[20:28], x[28:36], x[36:])
    lag = LagAwareAllocation(AllocationProblem(OCTO, lo, hi, health=l_c), horizon=horizon)
    lag.set_lagged_state(x_lag)
    return lag.allocate(v, u_prev)


@pytest.mark.parametrize("horizon", [1, 3])
def test_lag_aware_casadi_form_matches_python(horizon):
    fn = LagAwareAllocation(AllocationProblem(OCTO, 0.0, 1.0), horizon=horizon).casadi_function()
    assert fn.name_in() == ["v", "l_c", "umin", "umax", "u_prev", "x_lag"]
    worst = 0.0
    for x in lag_cases(100, seed=3):
        python = python_lag(x, horizon)
        out = fn(x[:4], x[4:12], x[12:20], x[20:28], x[28:36], x[36:])
        worst = max(worst, float(np.abs(np.array(out[0]).ravel() - python.u).max()))
    assert worst < 1e-9
    bad = fn(HOVER, np.ones(8), np.zeros(8), np.ones(8), np.full(8, 0.3), np.full(8, np.nan))
    np.testing.assert_array_equal(np.array(bad[0]).ravel(), 0.3)
    assert float(bad[2]) == -1 and float(bad[3]) == 0


@needs_compiler
@pytest.mark.slow
@pytest.mark.parametrize("horizon", [1, 3])
def test_generated_lag_aware_matches_python_on_1000_cases(horizon):
    from codegen import compile_function

    compiled = compile_function(LagAwareAllocation(AllocationProblem(OCTO, 0.0, 1.0),
                                                   horizon=horizon).casadi_function())
    errors = [float(np.abs(np.array(compiled.call_flat(x))[:8] - python_lag(x, horizon).u).max())
              for x in lag_cases(1000, seed=0)]
    assert max(errors) < 1e-9


# ---- The fused form: the whole call, with what the allocator carries as a memory ---------

def fused_calls(horizon: int, n_calls: int, seed: int):
    """Python's ``allocate`` and the fused form's ``advance`` + ``step`` (CasADi's virtual
    machine) on the same calls: demands that jump every 25 calls, a health ramp on motor 1
    told every 7 calls and motor 4 failed later; yields both commands, the fused form's
    iterations and verdict, the Python result and both allocators' memories."""
    problem = AllocationProblem(OCTO, 0.0, 1.0)
    python = LagAwareAllocation(problem, bandwidth=100.0, horizon=horizon)
    fused = LagAwareAllocation(problem, bandwidth=100.0, horizon=horizon)
    form = fused.fused_form()
    memory = form.memory()
    rng = np.random.default_rng(seed)
    u_prev, health, v = np.full(8, 0.4), np.ones(8), 1.5 * HOVER
    for k in range(n_calls):
        told = k % 7 == 0
        if told:
            health = np.ones(8)
            health[0] = float(np.clip(1.0 - (k - 100) / 200, 0.0, 1.0))
            if k > 250:
                health[3] = 0.0
            python.set_health(health)
        if k % 25 == 0:
            v = 1.5 * HOVER + rng.normal(size=4) * np.array([5.0, 0.5, 0.5, 0.2])
        result = python.allocate(v, u_prev)
        memory = np.array(form.advance(memory, u_prev, float(told))).ravel()
        segment = form.segment(health)
        lo, hi = segment.lower, segment.upper
        u0 = np.minimum(np.maximum(u_prev, lo), hi)
        u, _, iterations, verdict, memory = (
            np.array(out).ravel() for out in form.function(v, health, lo, hi, u0,
                                                           form.health_stage(health), memory))
        yield np.clip(u, lo, hi), int(iterations[0]), float(verdict[0]), result, \
            python, memory
        u_prev = result.u


@pytest.mark.parametrize("horizon", [1, 3])
def test_the_fused_form_follows_allocate_call_by_call(horizon):
    verdicts = {1.0: "optimal", 2.0: "saturated"}
    seen = set()
    for u, iterations, verdict, result, python, memory in fused_calls(horizon, 320, seed=4):
        np.testing.assert_allclose(u, result.u, rtol=0, atol=1e-9)
        assert iterations == result.iterations
        assert verdicts.get(verdict, "solver_failed") == result.status
        # The memory is the Python method's state: estimate, plan, static command, prediction.
        np.testing.assert_allclose(memory, LagMemory(4, 8, horizon).pack(python), rtol=0,
                                   atol=1e-8)
        seen.add(result.status)
    assert seen == {"optimal", "saturated"}


def test_the_memory_round_trips_through_the_python_state():
    problem = AllocationProblem(OCTO, 0.0, 1.0)
    lag = LagAwareAllocation(problem, horizon=3)
    layout = LagMemory(4, 8, 3)
    empty = layout.pack(lag)
    assert empty.shape == (layout.size,) and not empty.any()  # every flag None
    lag.allocate(HOVER, np.full(8, 0.4))
    lag.allocate(HOVER * 1.2, np.full(8, 0.45))
    lag.set_lagged_state(np.full(8, 0.5))
    memory = layout.pack(lag)
    other = LagAwareAllocation(problem, horizon=3)
    layout.load(other, memory)
    np.testing.assert_array_equal(layout.pack(other), memory)
    np.testing.assert_array_equal(other.lagged_estimate, np.full(8, 0.5))
    with pytest.raises(ValueError, match="needs 49 values"):
        layout.load(other, memory[:-1])
    lag.reset()
    np.testing.assert_array_equal(layout.pack(lag), empty)


def test_a_non_finite_memory_is_forgotten_and_the_call_handed_to_the_fallback():
    form = LagAwareAllocation(AllocationProblem(OCTO, 0.0, 1.0), horizon=3).fused_form()
    memory = form.memory()
    memory[0], memory[2] = 1.0, np.nan  # "estimate known", one entry of it NaN
    u, _, iterations, verdict, kept = form.function(
        HOVER, np.ones(8), np.zeros(8), np.ones(8), np.full(8, 0.3),
        form.health_stage(np.ones(8)), memory)
    np.testing.assert_array_equal(np.array(u).ravel(), 0.3)
    assert float(iterations) == -1 and float(verdict) == 0  # verdict 0: the fallback
    assert not np.array(kept).any()
