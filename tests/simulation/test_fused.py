"""The fused engine (``simulate(..., engine="fused")``, :mod:`simulation.fused`) flies what the
stepwise engine flies with the compiled allocator and controller, bit for bit.

Every array of the result and every logged signal is compared for equality, except
``v_allocated`` (``B_eff u``: BLAS in the stepwise engine, a plain loop in the driver), which
is compared to 1e-12 of its size. Covered: every study scenario, the fault onsets, partial
and delayed information, stuck motors, rate limits, noise, disturbances and payload, each
loss (ground, tilt, envelope, at step 0 too), invalid demands and commands, the allocator's
Python fallback, the Ch3 motor-output laws and each generated allocator (wpi, rpi, wls, qp);
the lag-aware allocator, whose memory rides in the loop (to round-off: its two WLS solves run
as generated code); and the designs that fall back to the stepwise engine say why.
"""

from __future__ import annotations

import ctypes
import math
import warnings
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from allocation import AllocationProblem, LagAwareAllocation
from allocation.compiled_allocator import CompiledAllocator
from codegen import compile_function
from codegen.loop import FIELDS, LoopBuildError, LoopIO, compile_loop
from controllers.base import CasadiController, ControllerLaw
from controllers.open_loop import OpenLoop
from controllers.smc import PositionLoop
from models.disturbances import DisturbanceSet, ParameterSchedule, PayloadEvent, StepDisturbance
from models.fault_information import PerfectInformation
from models.references import Constant, Reference
from models.sensors import ActuatorNoise, MeasurementNoise
from models.trim import hover_trim
from models.vehicle import coaxial_octorotor_vehicle, qball_x4
from simulation.flight import SimulationConfig
from simulation.flight_control import FlightControlSystem
from simulation.fused import NotFusable, fused_parts
from simulation.loss import LossCriteria
from simulation.simulator import simulate
from studies.ch3 import PITCH
from studies.ch6 import CASE2
from studies.design_questions import CIRCLE_SCENARIOS
from studies.designs import Design, parse_design
from studies.registry import STUDIES
from studies.runner import run_design

ARRAYS = ("t", "state", "command", "applied", "health", "reported_health", "reference",
          "disturbance", "uncertain", "invalid_command")
#: Logged ``B_eff u``, equal to round-off only (see the module docstring): the allocated
#: virtual control, and the demand logged for an invalid one (the held command's).
ROUND_OFF = {"v_allocated": 1e-12, "v_demand": 1e-12}
GENERATED = ("wpi", "rpi", "wls", "qp")


def assert_same_run(stepwise, fused) -> dict[str, float]:
    """The two runs are the same; returns the largest difference of each array."""
    assert stepwise.metadata["engine"] == "stepwise"
    assert fused.metadata["engine"] == "fused", fused.metadata.get("engine_note")
    for key in ("completed", "lost_control_at", "lost_control_reason"):
        assert fused.metadata[key] == stepwise.metadata[key], key
    diffs = {}
    for name in ARRAYS:
        a, b = getattr(stepwise, name), getattr(fused, name)
        assert a.dtype == b.dtype and a.shape == b.shape, name
        np.testing.assert_array_equal(b, a, err_msg=name)
        diffs[name] = _largest_difference(a, b)
    assert list(fused.signals) == list(stepwise.signals)
    for key, a in stepwise.signals.items():
        b = fused.signals[key]
        assert a.dtype == b.dtype and a.shape == b.shape, key
        if key in ROUND_OFF:
            scale = max(1.0, float(np.max(np.abs(a)))) if a.size else 1.0
            np.testing.assert_allclose(b, a, rtol=0, atol=ROUND_OFF[key] * scale, err_msg=key)
            if key == "v_demand":  # the controller's own demand where it was valid
                valid = ~stepwise.invalid_command
                np.testing.assert_array_equal(b[valid], a[valid], err_msg=key)
        else:
            np.testing.assert_array_equal(b, a, err_msg=key)
        diffs[key] = _largest_difference(a, b)
    assert fused.metadata["allocator"] == stepwise.metadata["allocator"]
    assert fused.metadata["controller"] == stepwise.metadata["controller"]
    return diffs


def _largest_difference(a: np.ndarray, b: np.ndarray) -> float:
    if a.size == 0:
        return 0.0
    x, y = a.astype(float), b.astype(float)
    same = (x == y) | (np.isnan(x) & np.isnan(y))
    return float(np.max(np.where(same, 0.0, np.abs(x - y))))


def fly_both(vehicle, system, config, **conditions):
    stepwise = simulate(vehicle, system, config, **conditions)
    fused = simulate(vehicle, system, config, engine="fused", **conditions)
    return stepwise, fused


def short(scenario, after_fault: float = 1.0):
    """``scenario`` flown up to ``after_fault`` s past its fault (its whole length if none)."""
    end = scenario.duration if scenario.fault_time is None else \
        min(scenario.duration, scenario.fault_time + after_fault)
    return replace(scenario, duration=end, quick_duration=end)


def compiled_design(design: Design) -> Design | None:
    """The design with its allocator as generated C (the stepwise reference), or None for an
    allocator without a CasADi form."""
    if design.allocator is None or design.allocator.startswith("compiled-"):
        return design
    method = design.allocator.partition("-")[0]
    if method not in GENERATED or design.allocator.startswith("qp-"):
        return None
    return replace(design, allocator=f"compiled-{method}")


def study_cases():
    """Every scenario of every study, with the designs it is flown with (the thrust-margin
    sweep flies its circles with the PD position loop, as ``ch3-case3``)."""
    circle = tuple(parse_design(label, position_loop=PositionLoop())
                   for label in ("NSMC", "ASMC"))
    circles = set(map(id, CIRCLE_SCENARIOS.values()))
    return [(study.name, scenario,
             circle if study.name == "ch3-thrust-margin" and id(scenario) in circles
             else study.designs)
            for study in STUDIES.values() for scenario in study.scenarios]


STUDY_CASES = study_cases()


def representative(cases: list) -> set[tuple[str, str]]:
    """``(study, scenario)`` pairs of the quick suite's sweep: each study's first scenario and
    the first of each kind that study flies otherwise (the thrust-margin circles fly with the
    position loop, Chapter 5's "multiple" has two faults, Chapter 6's "limits" caps the
    commands at 0.55 with the fault known). The other scenarios differ in plant, fault size
    or time only; they are swept in ``make test-full``."""
    chosen: set[tuple[str, str]] = set()
    seen: set[str] = set()
    for name, scenario, _ in cases:
        if name not in seen:
            seen.add(name)
            chosen.add((name, scenario.name))
    circle = next(s.name for n, s, _ in cases
                  if n == "ch3-thrust-margin" and s.name.startswith("circle"))
    return chosen | {("ch3-thrust-margin", circle), ("ch5-active-ftc", "multiple"),
                      ("ch6-case2", "limits")}


QUICK_CASES = representative(STUDY_CASES)


def test_every_study_has_scenarios_to_compare():
    names = {name for name, _, _ in STUDY_CASES}
    assert {"ch3-case1", "ch3-case2", "ch3-case3", "ch6-case1", "ch6-case2", "ch6-allocators",
            "ch3-case2-yaw-last", "ch3-thrust-margin"} <= names
    # Every study with scenarios is in the quick suite's sweep, and every case it names exists.
    assert {name for name, _ in QUICK_CASES} == names
    assert QUICK_CASES <= {(name, scenario.name) for name, scenario, _ in STUDY_CASES}


@pytest.mark.parametrize(("study", "scenario", "designs"), [
    pytest.param(n, s, d, id=f"{n}-{s.name}",
                 marks=() if (n, s.name) in QUICK_CASES else pytest.mark.slow)
    for n, s, d in STUDY_CASES])
def test_every_study_scenario_flies_the_same_fused(study, scenario, designs):
    # One design per scenario here, the first with a CasADi form, up to 1 s after the fault;
    # every design at the quick length is the slow test below. The quick suite flies the
    # representative scenarios (QUICK_CASES), make test-full all of them.
    design = next(d for d in (compiled_design(d) for d in designs) if d is not None)
    flight = short(scenario)
    stepwise = run_design(flight, design, engine="stepwise")
    fused = run_design(flight, design, engine="fused")
    assert_same_run(stepwise, fused)


@pytest.mark.slow
@pytest.mark.parametrize(("study", "scenario", "designs"), STUDY_CASES,
                         ids=[f"{n}-{s.name}" for n, s, _ in STUDY_CASES])
def test_every_study_design_flies_the_same_fused_at_the_quick_length(study, scenario, designs):
    for design in designs:
        reference = compiled_design(design)
        if reference is None:
            continue
        stepwise = run_design(scenario, reference, quick=True, engine="stepwise")
        fused = run_design(scenario, reference, quick=True, engine="fused")
        assert_same_run(stepwise, fused)


# ---- Chapter 6 case 2 with each generated allocator, and what they log --------------------

@pytest.fixture(scope="module")
def case2():
    scenario = CASE2[0]  # motor 1 fails, motor 5 loses 40 % at 14 s; told of motor 1 only
    vehicle = scenario.vehicle.build()
    law = parse_design("ASMCA/wpi").build_law(vehicle)
    conditions = dict(reference=scenario.build_reference(),
                      faults=scenario.fault_schedule(vehicle.n_motors),
                      information=scenario.information, loss=scenario.loss)
    return vehicle, law, conditions


def asmca(vehicle, law, method, **problem_options):
    a = vehicle.actuators
    problem = AllocationProblem(vehicle.effectiveness, a.u_min, a.u_max, **problem_options)
    return FlightControlSystem(CasadiController(law, 1e-3), CompiledAllocator(problem,
                                                                              method=method))


def faulted_at(case2, start: float) -> dict:
    """``case2``'s conditions with its faults at ``start`` s instead of 14 s."""
    vehicle, _, conditions = case2
    scenario = CASE2[0]
    # Every fault is moved, or a flight would pass without the fault it is about.
    assert scenario.faults and all(f.endswith(",start=14") for f in scenario.faults)
    early = replace(scenario, faults=tuple(f.replace("start=14", f"start={start:g}")
                                           for f in scenario.faults), fault_time=start)
    return {**conditions, "faults": early.fault_schedule(vehicle.n_motors)}


#: Fault times of the case 2 flights below: 1 s in the quick suite (the same statuses and
#: logs, a tenth of the flight), the scenario's 14 s in make test-full.
FAULT_STARTS = [1.0, pytest.param(14.0, marks=pytest.mark.slow)]


@pytest.mark.parametrize("start", FAULT_STARTS)
@pytest.mark.parametrize("method", GENERATED)
def test_ch6_case2_with_each_generated_allocator(case2, method, start):
    vehicle, law, _ = case2
    conditions = faulted_at(case2, start)
    stepwise, fused = fly_both(vehicle, asmca(vehicle, law, method),
                               SimulationConfig(duration=start + 1.0), **conditions)
    diffs = assert_same_run(stepwise, fused)
    assert stepwise.metadata["completed"]
    after = stepwise.t >= start
    # The fault shows in the logs: motor 1 pinned, so never flagged as saturated after it.
    assert not stepwise.signals["alloc_saturated"][after, 0].any()
    assert diffs["state"] == 0.0 and diffs["command"] == 0.0


def test_stuck_motor_delayed_information_and_an_intermittent_fault(case2):
    vehicle, law, conditions = case2
    faults = CASE2[0].variant("stuck", faults=(
        "fail:motor=1,start=1", "stuck:motor=3,value=0.7,start=1.5,end=2.5",
        "intermittent:motor=6,loss=0.5,start=0.5,end=2.8,period=0.4,duty=0.5"))
    conditions = {**conditions, "faults": faults.fault_schedule(8),
                  "information": PerfectInformation(delay=0.25)}
    stepwise, fused = fly_both(vehicle, asmca(vehicle, law, "wls"),
                               SimulationConfig(duration=3.0), **conditions)
    assert_same_run(stepwise, fused)
    stuck = (stepwise.t >= 1.5) & (stepwise.t < 2.5)
    assert np.all(fused.applied[stuck, 2] == 0.7)
    assert np.any(fused.command[stuck, 2] != 0.7)
    # The delay: motor 1 reported failed 0.25 s after it failed.
    assert fused.reported_health[fused.t.searchsorted(1.2), 0] == 1.0
    assert fused.reported_health[fused.t.searchsorted(1.3), 0] == 0.0


def test_rate_limits_noise_disturbance_and_payload(case2):
    vehicle, law, conditions = case2
    system = asmca(vehicle, law, "wls", rate_limit=20.0, dt=1e-3)
    body = vehicle.body
    stepwise, fused = fly_both(
        vehicle, system, SimulationConfig(duration=2.0), **conditions,
        noise=MeasurementNoise(std=1e-3, seed=3),
        disturbances=DisturbanceSet([StepDisturbance("pitch", 0.5, start=0.5)]),
        parameters=ParameterSchedule(body.mass, body.inertia, events=[PayloadEvent(1.0, 0.3)]))
    assert_same_run(stepwise, fused)
    assert np.max(np.abs(np.diff(fused.command, axis=0))) <= 20.0 * 1e-3 + 1e-12


def test_actuator_noise_and_a_stuck_motor_fly_the_same_fused(case2):
    vehicle, law, conditions = case2
    faults = CASE2[0].variant("stuck", faults=("stuck:motor=3,value=0.7,start=0.5,end=1.5",))
    stepwise, fused = fly_both(
        vehicle, asmca(vehicle, law, "wls"), SimulationConfig(duration=2.0),
        **{**conditions, "faults": faults.fault_schedule(8)},
        actuator_noise=ActuatorNoise(std=0.03, seed=5))
    assert_same_run(stepwise, fused)
    stuck = (fused.t >= 0.5) & (fused.t < 1.5)
    assert np.all(fused.applied[stuck, 2] == 0.7)
    noise = ActuatorNoise(std=0.03, seed=5).sample(fused.t.size, 8)
    np.testing.assert_array_equal(fused.applied[~stuck], fused.command[~stuck] + noise[~stuck])


@pytest.mark.parametrize("allocator", ["wpi", "lagaware"])
def test_chunked_runs_with_a_progress_bar_equal_one_call(case2, allocator):
    # Past the fault at 14 s; the lag-aware allocator's memory crosses the chunks, and its
    # "told" is a change of segment, not a new chunk.
    vehicle, law, conditions = case2
    system = (lag_aware_system(vehicle, law) if allocator == "lagaware"
              else asmca(vehicle, law, allocator))
    whole = simulate(vehicle, system, SimulationConfig(duration=16.0), engine="fused",
                     **conditions)
    chunked = simulate(vehicle, system, SimulationConfig(duration=16.0, progress=True),
                       engine="fused", **conditions)
    for name in ARRAYS:
        np.testing.assert_array_equal(getattr(chunked, name), getattr(whole, name))
    for key, value in whole.signals.items():
        np.testing.assert_array_equal(chunked.signals[key], value)


# ---- Invalid demands and commands, the allocator's Python fallback -------------------------

def poisoned(law: ControllerLaw, start: float, stop: float) -> ControllerLaw:
    """``law`` with a NaN command and a NaN in its new state for ``start <= t < stop``."""
    f = law.step
    args = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    command, s_next, diagnostics = f(*args)
    bad = ca.logic_and(args[0] >= start, args[0] < stop)
    nan = ca.MX(math.nan)
    s_next = ca.vertcat(ca.if_else(bad, nan, s_next[0]), s_next[1:])
    step = ca.Function(f"{f.name()}_poisoned", args,
                       [ca.if_else(bad, nan * ca.MX.ones(command.sparsity()), command), s_next,
                        diagnostics], [f.name_in(i) for i in range(5)],
                       [f.name_out(i) for i in range(3)])
    return replace(law, name=f"{law.name}_poisoned", step=step)


def test_an_invalid_demand_holds_the_command_as_stepwise(case2):
    vehicle, law, conditions = case2
    a = vehicle.actuators
    problem = AllocationProblem(vehicle.effectiveness, a.u_min, a.u_max)
    system = FlightControlSystem(CasadiController(poisoned(law, 0.5, 0.52), 1e-3),
                                 CompiledAllocator(problem, method="rpi"))
    stepwise, fused = fly_both(vehicle, system, SimulationConfig(duration=1.0), **conditions)
    assert_same_run(stepwise, fused)
    assert fused.invalid_command.sum() == 20
    assert np.all(fused.signals["alloc_status"][fused.invalid_command] == 4)


def test_an_invalid_motor_command_is_held_as_stepwise():
    scenario = PITCH
    vehicle = scenario.vehicle.build()
    law = parse_design("NSMC").build_law(vehicle)
    system = FlightControlSystem(CasadiController(poisoned(law, 0.3, 0.31), 1e-3))
    stepwise, fused = fly_both(vehicle, system, SimulationConfig(duration=0.6),
                               reference=scenario.build_reference(), loss=scenario.loss)
    assert_same_run(stepwise, fused)
    assert fused.invalid_command.sum() == 10


def failing_allocator(problem, threshold: float) -> CompiledAllocator:
    """Generated WLS whose command is NaN when the pitch demand exceeds ``threshold``: the
    allocator base class's fallback (the redistributed pseudo-inverse in numpy) takes over."""
    allocator = CompiledAllocator(problem, method="wls")
    f = allocator.function
    args = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    u, v, iterations, converged = f(*args)
    bad = args[0][2] > threshold
    u = ca.if_else(bad, math.nan * ca.MX.ones(u.sparsity()), u)
    allocator.function = ca.Function("alloc_wls_failing", args, [u, v, iterations, converged],
                                     list(f.name_in()), list(f.name_out()))
    allocator.compiled = compile_function(allocator.function)
    return allocator


def test_a_failed_generated_allocation_takes_the_python_fallback_as_stepwise(case2):
    vehicle, law, conditions = case2
    a = vehicle.actuators
    problem = AllocationProblem(vehicle.effectiveness, a.u_min, a.u_max)
    system = FlightControlSystem(CasadiController(law, 1e-3), failing_allocator(problem, 0.02))
    stepwise, fused = fly_both(vehicle, system, SimulationConfig(duration=15.0), **conditions)
    assert_same_run(stepwise, fused)
    failed = stepwise.signals["alloc_status"] == 3
    assert 0 < failed.sum() < failed.size
    assert "fell back" in fused.metadata["engine_note"]


# ---- An allocator that carries a memory: the lag-aware allocator ---------------------------

def lag_aware_system(vehicle, law, **options):
    a = vehicle.actuators
    problem = AllocationProblem(vehicle.effectiveness, a.u_min, a.u_max)
    return FlightControlSystem(CasadiController(law, 1e-3),
                               LagAwareAllocation(problem, bandwidth=100.0, **options))


def assert_same_to_round_off(stepwise, fused, atol: float = 1e-8) -> None:
    """A fused flight whose allocator solves WLS as generated code (the lag-aware allocator's
    two solves, yaw-last's inner and soft ones, as compiled-wls does) is its stepwise one to
    round-off, with the same statuses and iteration counts."""
    assert stepwise.metadata["engine"] == "stepwise"
    assert fused.metadata["engine"] == "fused", fused.metadata.get("engine_note")
    for key in ("completed", "lost_control_at", "lost_control_reason"):
        assert fused.metadata[key] == stepwise.metadata[key], key
    np.testing.assert_allclose(fused.state, stepwise.state, rtol=0, atol=atol)
    np.testing.assert_allclose(fused.command, stepwise.command, rtol=0, atol=atol)
    for key in ("alloc_status", "alloc_iterations", "alloc_saturated"):
        np.testing.assert_array_equal(fused.signals[key], stepwise.signals[key], err_msg=key)


@pytest.mark.parametrize("start", FAULT_STARTS)
def test_the_lag_aware_allocator_flies_fused_carrying_its_estimate_and_plan(case2, start):
    vehicle, law, _ = case2
    conditions = faulted_at(case2, start)
    system = lag_aware_system(vehicle, law)
    config = SimulationConfig(duration=start + 1.0)
    stepwise = simulate(vehicle, system, config, **conditions)
    after_stepwise = (system.allocator.lagged_estimate, system.allocator.prediction)
    fused = simulate(vehicle, system, config, engine="fused", **conditions)
    assert_same_to_round_off(stepwise, fused)
    assert "round-off" in fused.metadata["engine_note"]
    statuses = set(np.unique(fused.signals["alloc_status"]))
    assert statuses >= {0, 1}, statuses  # optimal, and saturated by the lag after the fault
    # The allocator is left as the stepwise flight leaves it: estimate and prediction.
    np.testing.assert_allclose(system.allocator.lagged_estimate, after_stepwise[0], atol=1e-8)
    np.testing.assert_allclose(system.allocator.prediction, after_stepwise[1], atol=1e-6)


def test_a_lag_aware_flight_does_not_depend_on_the_flight_before(case2):
    vehicle, law, conditions = case2
    system = lag_aware_system(vehicle, law)
    config = SimulationConfig(duration=0.5)
    for engine in ("stepwise", "fused"):
        first = simulate(vehicle, system, config, engine=engine, **conditions)
        again = simulate(vehicle, system, config, engine=engine, **conditions)
        np.testing.assert_array_equal(again.state, first.state, err_msg=engine)


@pytest.mark.parametrize("start", FAULT_STARTS)
def test_a_failed_lag_aware_plan_takes_the_python_fallback_as_stepwise(case2, start):
    # Two active-set iterations are too few for the stacked plan of the faulted vehicle: the
    # plan fails ("solver_failed"), the base class's fallback takes over, and the memory the
    # failed call left (plan forgotten) goes on.
    vehicle, law, _ = case2
    conditions = faulted_at(case2, start)
    system = lag_aware_system(vehicle, law, max_iter=2)
    stepwise, fused = fly_both(vehicle, system, SimulationConfig(duration=start + 0.5),
                               **conditions)
    assert_same_to_round_off(stepwise, fused)
    failed = int((fused.signals["alloc_status"] == 3).sum())
    assert 0 < failed < fused.signals["alloc_status"].size
    assert f"{failed} allocation(s) fell back" in fused.metadata["engine_note"]


def test_a_memory_without_its_advance_is_not_fusable(case2):
    vehicle, law, _ = case2
    system = lag_aware_system(vehicle, law)
    broken = replace(system.allocator.fused_form(), advance=None)
    system.allocator.fused_form = lambda: broken
    with pytest.raises(NotFusable, match="both or neither"):
        fused_parts(system)


def test_a_lag_aware_allocator_with_rate_rows_says_why_it_does_not_fuse():
    vehicle = coaxial_octorotor_vehicle()
    a = vehicle.actuators
    rated = AllocationProblem(vehicle.effectiveness, a.u_min, a.u_max, rate_limit=20.0,
                              dt=1e-3)
    allocator = LagAwareAllocation(rated, horizon=3)
    with pytest.raises(NotFusable, match="daqp, which is not a CasADi function"):
        allocator.fused_form()


# ---- Losses ---------------------------------------------------------------------------------

def test_lost_by_the_ground_in_closed_loop_with_the_same_first_violation():
    # ch3 case 3 on the 15 rad/s plant under the "ratio" boundary layer (kc3 sat(sigma / Phi),
    # unstable inside the layer on these motors, "Chapter 3 controllers" in docs/theory.md):
    # ASMC is lost by the ground before the first fault (docs: 18.17 s; the default "clip"
    # reading flies these 25 s).
    study = STUDIES["ch3-case3"]
    scenario = next(s for s in study.scenarios if s.name == "lag15")
    design = next(d for d in study.designs if d.law == "ASMC")
    flight = replace(scenario, duration=25.0, quick_duration=25.0)
    ratio = {"boundary_layer": "ratio"}
    stepwise = run_design(flight, design, readings=ratio, engine="stepwise")
    fused = run_design(flight, design, engine="fused", readings=ratio)
    assert stepwise.metadata["readings"] == ratio
    assert not stepwise.metadata["completed"]
    assert stepwise.metadata["lost_control_reason"] == "ground"
    assert_same_run(stepwise, fused)


def test_open_loop_losses_ground_envelope_and_tilt():
    octo = coaxial_octorotor_vehicle()
    falling = fly_both(octo, OpenLoop(np.zeros(8)), SimulationConfig(duration=4.0),
                       initial_state=hover_trim(octo, position=(0, 0, 1.0)).state)
    assert falling[0].metadata["lost_control_reason"] == "ground"
    assert_same_run(*falling)

    quad = qball_x4()
    trim = hover_trim(quad, position=(0, 0, 1.0))
    # The height error exceeds 5 m at step 0: the run keeps that one step.
    away = fly_both(quad, OpenLoop(trim.command), SimulationConfig(0.5),
                    initial_state=trim.state, reference=Reference(z=Constant(10.0)))
    assert away[0].metadata["lost_control_reason"] == "envelope"
    assert away[0].t.size == 1
    assert_same_run(*away)

    high = hover_trim(quad, position=(0, 0, 100.0))
    command = high.command.copy()
    command[0] *= 0.5
    free = LossCriteria(max_attitude_error=(math.inf,) * 3, max_position_error=(math.inf,) * 3)
    tilted = fly_both(quad, OpenLoop(command), SimulationConfig(3.0), initial_state=high.state,
                      loss=free)
    assert tilted[0].metadata["lost_control_reason"] == "tilt"
    assert_same_run(*tilted)


def test_a_non_finite_state_is_lost_as_non_finite():
    quad = qball_x4()
    trim = hover_trim(quad, position=(0, 0, 1.0))
    # A force that overflows the acceleration from 0.1 s.
    push = DisturbanceSet([StepDisturbance("z", 1e308, start=0.1)])
    runs = fly_both(quad, OpenLoop(trim.command), SimulationConfig(0.2),
                    initial_state=trim.state, disturbances=push)
    assert runs[0].metadata["lost_control_reason"] == "non_finite"
    assert runs[0].metadata["lost_control_at"] == pytest.approx(0.101)
    assert_same_run(*runs)


# ---- The Ch3 motor-output laws --------------------------------------------------------------

@pytest.mark.parametrize("label", ["NSMC", "ASMC"])
def test_ch3_motor_output_laws(label):
    study = STUDIES["ch3-case2"]
    scenario = short(study.scenarios[1], after_fault=1.0)
    design = parse_design(label)
    assert_same_run(run_design(scenario, design, engine="stepwise"),
                    run_design(scenario, design, engine="fused"))


# ---- Yaw given up first: two solves and the facets of the attainable set, in the loop -------

@pytest.mark.parametrize(("study", "scenario", "label"), [
    ("ch6-allocators", "limits", "ASMCA/yawlast-wls"),
    ("ch3-case2-yaw-last", "lag100", "NSMCv/yawlast-wls"),
])
def test_yaw_last_flies_fused_as_stepwise_to_round_off(study, scenario, label):
    """Demands met as given, met with yaw moved after the fault, and (Qball-X4) the steady yaw
    spin: the same flight to round-off (its WLS solves run as generated code, as compiled-wls
    does), with the same statuses and iteration counts."""
    flight = short(next(s for s in STUDIES[study].scenarios if s.name == scenario),
                   after_fault=1.5)
    design = parse_design(label)
    stepwise = run_design(flight, design, engine="stepwise")
    fused = run_design(flight, design, engine="fused")
    assert_same_to_round_off(stepwise, fused)
    assert "round-off" in fused.metadata["engine_note"]
    statuses = set(np.unique(fused.signals["alloc_status"]))
    assert len(statuses) > 1, statuses  # the fault makes yaw give way


# ---- What falls back, and what the fused engine changes --------------------------------------

@pytest.mark.parametrize(("label", "reason"), [
    ("ASMCA/sls", "no CasADi form"),
    ("ASMCA/qp-osqp", "solves with osqp"),
    ("ASMCA/yawlast-rpi", "rpi is a heuristic"),
])
def test_designs_that_are_not_casadi_functions_fall_back_with_a_note(label, reason):
    scenario = replace(CASE2[0], duration=0.3, quick_duration=0.3)
    design = parse_design(label)
    # The studies' runs do not warn per run (the study lists the fallbacks); simulate does.
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        fused = run_design(scenario, design, engine="fused")
    assert fused.metadata["engine"] == "stepwise"
    assert reason in fused.metadata["engine_note"]
    stepwise = run_design(scenario, design, engine="stepwise")
    np.testing.assert_array_equal(fused.state, stepwise.state)


def test_simulate_warns_when_it_falls_back_to_the_stepwise_engine():
    from allocation import make_allocator
    from controllers.smc_allocation import asmca_law

    octo = coaxial_octorotor_vehicle()
    allocator = make_allocator("sls", AllocationProblem(octo.effectiveness, 0.0, 1.0))
    system = FlightControlSystem(CasadiController(asmca_law(octo), 1e-3), allocator)
    with pytest.warns(RuntimeWarning, match="flying the stepwise engine"):
        result = simulate(octo, system, SimulationConfig(duration=0.05), engine="fused")
    assert result.metadata["engine"] == "stepwise"
    assert "no CasADi form" in result.metadata["engine_note"]


def test_a_python_allocator_with_a_casadi_form_flies_as_its_generated_code():
    scenario = short(CASE2[0], after_fault=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no fallback warning
        fused = run_design(scenario, parse_design("ASMCA/wls"), engine="fused")
    assert "compiled-wls" in fused.metadata["engine_note"]
    compiled = run_design(scenario, parse_design("ASMCA/compiled-wls"), engine="stepwise")
    np.testing.assert_array_equal(fused.state, compiled.state)
    python = run_design(scenario, parse_design("ASMCA/wls"), engine="stepwise")
    np.testing.assert_allclose(fused.state, python.state, rtol=0, atol=1e-6)


def test_other_systems_are_not_fusable():
    vehicle = coaxial_octorotor_vehicle()

    class Custom:
        output = "motor"

        def reset(self, *args):
            pass

        def step(self, t, y, r):
            return np.zeros(8), {}

    with pytest.raises(NotFusable, match="has no fused form"):
        fused_parts(FlightControlSystem(Custom()))
    with pytest.warns(RuntimeWarning, match="virtual machine"):
        result = simulate(vehicle, OpenLoop(np.full(8, 0.5)),
                          SimulationConfig(0.01, compiled=False), engine="fused")
    assert result.metadata["engine"] == "stepwise"
    with pytest.raises(ValueError, match="engine must be one of"):
        simulate(vehicle, OpenLoop(np.full(8, 0.5)), SimulationConfig(0.01), engine="jit")


# ---- The codegen layer ----------------------------------------------------------------------

def test_the_record_mirror_matches_the_driver_and_signatures_are_checked(case2):
    vehicle, law, _ = case2
    lib = compile_loop(law.step, vehicle.step(1), CompiledAllocator(
        AllocationProblem(vehicle.effectiveness, 0, 1), method="wpi").function)
    assert lib._lib.rotorftc_loop_sizeof_io() == ctypes.sizeof(LoopIO)
    assert len(LoopIO._fields_) == len(FIELDS)
    with pytest.raises(LoopBuildError, match="commands 4 values for 8 motors"):
        compile_loop(law.step, vehicle.step(1))


def test_fused_runs_in_threads_equal_the_same_runs_one_after_the_other(case2):
    # The driver keeps no state and releases the GIL: independent runs may share a library.
    from concurrent.futures import ThreadPoolExecutor

    vehicle, law, conditions = case2
    config = SimulationConfig(duration=3.0)

    def fly(method):
        return simulate(vehicle, asmca(vehicle, law, method), config, engine="fused",
                        **conditions)

    methods = ("wpi", "wls", "wpi", "wls")
    alone = [fly(method) for method in methods]
    with ThreadPoolExecutor(max_workers=2) as pool:
        threaded = list(pool.map(fly, methods))
    for a, b in zip(alone, threaded, strict=True):
        np.testing.assert_array_equal(b.state, a.state)
        np.testing.assert_array_equal(b.signals["alloc_status"], a.signals["alloc_status"])
