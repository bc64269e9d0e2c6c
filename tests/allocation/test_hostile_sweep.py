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
#: Demands no flight should send, and a few it might: NaN, inf, mixed, overflowing sums,
#: huge, tiny, subnormal, zero.
HOSTILE = (
    [np.nan, 0.0, 0.0, 0.0], [0.0, 0.0, np.inf, -np.inf], [-np.inf, 1.0, 1.0, 1.0],
    [1e308, 1e308, 0.0, 0.0], [0.0, 1e308, -1e308, -1e-300], [1e300, 0.0, 0.0, 0.0],
    [-1e300, 1e300, -1e300, 1e300], [1e16, -1e16, 1e16, 0.0], [1e12, 0.0, 0.0, 1e12],
    [1e-300, -1e-300, 5e-324, 0.0], [0.0, 0.0, 0.0, 0.0], [16.66, 0.0, 0.1, 0.0],
)
#: Labels whose answer to a huge demand takes seconds (ProxQP runs to its iteration cap, 13 s
#: for 1e300): flown in ``make test-full``.
SLOW_ON_HUGE = {"qp-proxqp"}


@pytest.mark.parametrize("label", [
    pytest.param(label, marks=pytest.mark.slow) if label in SLOW_ON_HUGE else label
    for label in LABELS])
def test_every_label_answers_hostile_demands_in_range_with_a_flagged_bounded_command(label):
    for scale, umax, symmetric in PROBLEMS:
        umin = -umax if symmetric else 0.0
        allocator = make_allocator(label, AllocationProblem(OCTO * scale, umin, umax))
        for v in HOSTILE:
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # no overflow warning on the way either
                result = allocator.allocate(np.array(v))
            shown = f"{label} at B * {scale:g}, umax {umax:g}, v = {v}"
            assert np.all(np.isfinite(result.u)), shown
            assert np.all(result.u >= umin) and np.all(result.u <= umax), shown
            assert result.status in STATUSES, shown
            assert (result.status == "invalid_input") == (not np.all(np.isfinite(v))), shown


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
