"""The hostile-input sweep over every allocator label (issue 22): demands that are NaN, inf,
huge, tiny or zero, effectiveness matrices and command limits across the documented ranges
(``allocation.problem.B_RANGE``, ``LIMIT_RANGE``, ``WEIGHT_RANGE``), and what lies
beyond them, refused with a ``ValueError`` naming the argument.

Inside the ranges every label answers with finite commands within the limits and a status of
:class:`allocation.AllocationStatus`, never an exception; the exact methods meet an attainable
demand. Before the ranges were enforced, ``umax = 1e12`` made sls and mls return ``u = 0`` with
``infeasible_demand`` for an easy hover demand, ``B * 1e160`` raised ``OverflowError`` in the
error weight and ``qp`` on ``B * 1e300`` raised ``OSQPException``.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from allocation import AllocationProblem, AllocationStatus, allocate, make_allocator
from allocation.methods import CASADI_METHODS, METHODS
from allocation.qp import SOLVERS
from models.vehicle import coaxial_octorotor_vehicle

OCTO = coaxial_octorotor_vehicle().effectiveness
#: Every label: the methods, the other QP solvers, the generated C of each CasADi method, and
#: yaw given up first.
LABELS = (*METHODS, *(f"qp-{s}" for s in SOLVERS if s != "osqp"),
          *(f"compiled-{m}" for m in CASADI_METHODS), "yawlast-wls")
STATUSES = {s.value for s in AllocationStatus}
hostile = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
#: Exact methods that miss attainable demands at some scale in range, with the reason (a
#: finding, pinned below as a strict xfail).
SCALE_LIMITED = {
    "qp-daqp": "DAQP's absolute tolerances: with the largest entry of B below about 1e-3 "
               "it stops with a demand of 1e-3 N unmet (infeasible_demand)",
}
#: (scale of B, umax, symmetric limits): the corners and the middle of the ranges.
PROBLEMS = ((1e-5, 1e-3, False), (1.0, 1.0, False), (1e5, 1e6, True), (1e-2, 1e4, True))
#: Labels whose answer to a huge demand takes long (ProxQP ran to its iteration cap on
#: demands of 1e12-1e15 for up to a second, 13 s at 1e300 before such demands skipped it):
#: swept in ``make test-full``.
SLOW_ON_HUGE = {"qp-proxqp"}
#: Demand entries no flight should send, and some it might: NaN, inf, overflowing sums, huge,
#: tiny, subnormal, zero, ordinary.
entries = st.one_of(
    st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308, 1e300, 1e16, 5e-324, 0.0]),
    st.floats(-1e300, 1e300, allow_nan=False, allow_infinity=False),
    st.floats(-1e-300, 1e-300),
    st.floats(-50.0, 50.0),
)
_BUILT: dict[tuple[str, int], object] = {}


def _allocator(label, problem):
    # Built once per label and problem: the compiled labels generate and compile C.
    if (label, problem) not in _BUILT:
        scale, umax, symmetric = PROBLEMS[problem]
        _BUILT[label, problem] = make_allocator(
            label, AllocationProblem(OCTO * scale, -umax if symmetric else 0.0, umax))
    return _BUILT[label, problem]


@pytest.mark.parametrize("label", [
    pytest.param(label, marks=pytest.mark.slow) if label in SLOW_ON_HUGE else label
    for label in LABELS])
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problem=st.integers(0, len(PROBLEMS) - 1), v=st.lists(entries, min_size=4, max_size=4),
       u_prev=st.one_of(st.none(), st.lists(entries, min_size=8, max_size=8)))
def test_every_label_answers_hostile_demands_in_range_with_a_flagged_bounded_command(
        label, problem, v, u_prev):
    allocator = _allocator(label, problem)
    _, umax, symmetric = PROBLEMS[problem]
    umin = -umax if symmetric else 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning on the way either
        result = allocator.allocate(np.array(v), None if u_prev is None else np.array(u_prev))
    assert np.all(np.isfinite(result.u))
    assert np.all(result.u >= umin) and np.all(result.u <= umax)
    assert result.status in STATUSES
    assert (result.status == "invalid_input") == (not np.all(np.isfinite(v)))


@pytest.mark.parametrize("label", LABELS)
def test_every_label_refuses_a_complex_demand_or_previous_command(label):
    allocator = _allocator(label, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # not cast with a warning on the way (lag-aware did)
        with pytest.raises(ValueError, match="v_d must be real"):
            allocator.allocate(np.array([16.0, 0.0, 0.1j, 0.0]))
        with pytest.raises(ValueError, match="u_prev must be real"):
            allocator.allocate(np.array([16.0, 0.0, 0.1, 0.0]), np.full(8, 0.5 + 0.0j))


@pytest.mark.parametrize("label", [label for label in LABELS if label not in SCALE_LIMITED
                                   and not label.startswith("compiled-")])
@hostile
@given(scale=st.floats(-5.0, 5.0).map(lambda e: 10.0 ** e),  # B's largest entry 6e-5 .. 6e5
       umax=st.floats(-3.0, 6.0).map(lambda e: 10.0 ** e),   # 1e-3 .. 1e6
       fractions=st.lists(st.floats(0.2, 0.8), min_size=8, max_size=8))
def test_exact_labels_meet_an_attainable_demand_at_every_scale_in_range(
        label, scale, umax, fractions):
    allocator = make_allocator(label, AllocationProblem(OCTO * scale, 0.0, umax))
    if not allocator.exact:
        return
    B = OCTO * scale
    v = B @ (np.array(fractions) * umax)
    result = allocator.allocate(v)
    assert np.linalg.norm(B @ result.u - v) <= 1e-6 * np.linalg.norm(v) + 1e-8
    assert result.status == "optimal"


@pytest.mark.parametrize("label", LABELS)
@pytest.mark.parametrize(("arguments", "message"), [
    ({"umax": 1e12}, r"umax of motor 1 is 1e\+12, beyond the \+-1e\+06"),
    ({"umax": 1e9}, r"umax of motor 1 is 1e\+09"),
    ({"umin": -1e7}, r"umin of motor 1 is -1e\+07"),
    ({"B": OCTO * 1e300}, r"B's largest entry 6e\+300 is outside the range \[1e-06, 1e\+06\]"),
    ({"B": OCTO * 1e160}, r"B's largest entry 6e\+160"),
    ({"B": OCTO * 1e-300}, r"B's largest entry 6e-300"),
    ({"Wv": np.eye(4) * 1e160}, r"Wv's largest entry 1e\+160"),
    ({"Wu": np.eye(8) * 1e-9}, r"Wu's largest entry 1e-09"),
])
def test_limits_and_matrices_beyond_the_documented_ranges_are_refused_naming_them(
        label, arguments, message):
    kwargs = {"B": OCTO, "umin": 0.0, "umax": 1.0, **arguments}
    with pytest.raises(ValueError, match=message):
        make_allocator(label, AllocationProblem(kwargs.pop("B"), kwargs.pop("umin"),
                                                kwargs.pop("umax"), **kwargs))


def test_the_issues_cases_are_refused_not_answered_wrongly():
    hover = np.array([16.66, 0.0, 0.1, 0.0])
    for method in ("sls", "mls", "ip", "dyn", "dir"):
        with pytest.raises(ValueError, match="LIMIT_RANGE"):
            allocate(method, OCTO, hover, 0.0, 1e12)
    with pytest.raises(ValueError, match="B_RANGE"):
        allocate("qp", OCTO * 1e300, hover, 0.0, 1.0)
    with pytest.raises(ValueError, match="B_RANGE"):
        allocate("wls", OCTO * 1e160, hover, 0.0, 1.0)


@pytest.mark.xfail(strict=True, reason=SCALE_LIMITED["qp-daqp"])
def test_daqp_meets_an_attainable_demand_with_a_small_effectiveness():
    B = OCTO * 3.2e-4
    v = B @ np.full(8, 0.5 * 22.0)
    result = make_allocator("qp-daqp", AllocationProblem(B, 0.0, 22.0)).allocate(v)
    assert result.status == "optimal"


def _small_attainable_demand(label, scale, umax, fraction=3e-4):
    """An attainable demand of commands at ``fraction`` of a large box, and the result."""
    B = OCTO * scale
    u_star = np.linspace(0.8, 1.2, 8) * fraction * umax
    v = B @ u_star
    result = make_allocator(label, AllocationProblem(B, 0.0, umax)).allocate(v)
    return np.linalg.norm(B @ result.u - v) / np.linalg.norm(v), result.status


# Findings of the sweep inside the ranges, pinned (strict: a fix makes them fail, and they are
# then turned into ordinary tests). Each answer below is within 1e-6 or flagged, never wrong
# and unflagged.
@pytest.mark.xfail(strict=True, reason="compiled dyn keeps the error its gamma weighting "
                   "leaves, about 1e-7 of the command range: a demand of commands at 3e-4 of a "
                   "[0, 1000] box is missed by 2e-6 (relative) and reported infeasible_demand")
def test_compiled_dyn_meets_a_small_demand_in_a_large_box():
    error, status = _small_attainable_demand("compiled-dyn", 1.0, 1e3)
    assert error <= 1e-6 and status == "optimal"


@pytest.mark.xfail(strict=True, reason="qrqp fails with B * 1e-3 and limits of 1e6: the "
                   "fallback's command meets the demand (1e-16) but the status says "
                   "solver_failed")
def test_compiled_qp_reports_optimal_with_a_small_b_and_large_limits():
    error, status = _small_attainable_demand("compiled-qp", 1e-3, 1e6, fraction=0.01)
    assert error <= 1e-6 and status == "optimal"


def test_dyns_combined_weight_is_not_refused_for_weights_inside_the_range():
    # W combines Wu and W2; checked again it refused Wu = 1e6 (inside WEIGHT_RANGE).
    make_allocator("dyn", AllocationProblem(OCTO, 0.0, 1.0, Wu=np.full(8, 1e6)))
    with pytest.raises(ValueError, match=r"W2's largest entry 1e\+07 is beyond the 1e\+06"):
        make_allocator("dyn-1e7", AllocationProblem(OCTO, 0.0, 1.0))
