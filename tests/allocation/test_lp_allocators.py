"""What ``dir`` and ``l1``, the two allocators that solve linear programmes, both do: they
refuse bad construction, flag a non-finite demand and hold the previous command, and fall back
to linprog when their primary solver fails (each check run on both)."""

import numpy as np
import pytest

from allocation import AllocationProblem, DirectAllocation, L1Allocation, make_allocator
from tests.allocation.lp_cases import HOVER, MOTORS_1_5, OCTO, U_HOVER


@pytest.mark.parametrize(("cls", "kwargs", "message"), [
    (DirectAllocation, {"solver": "simplex"}, "unknown direct-allocation solver 'simplex'"),
    (DirectAllocation, {"origin": "hover"}, "unknown direct-allocation origin 'hover'"),
    (DirectAllocation, {"tol": 0.0}, "tol"),
    (L1Allocation, {"solver": "daqp"}, "unknown l1 solver 'daqp'"),
    (L1Allocation, {"gamma": -1.0}, "gamma"),
    (L1Allocation, {"tol": -1.0}, "tol"),
])
def test_bad_construction_raises_value_error(cls, kwargs, message):
    with pytest.raises(ValueError, match=message):
        cls(AllocationProblem(OCTO, 0.0, 1.0), **kwargs)


@pytest.mark.parametrize("method", ["dir", "l1"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_demand_is_flagged_and_holds_the_previous_command(method, bad):
    allocator = make_allocator(method, AllocationProblem(OCTO, 0.0, 1.0))
    result = allocator.allocate(np.array([bad, 0.0, 0.0, 0.0]), u_prev=np.full(8, 0.4))
    assert result.status == "invalid_input"
    np.testing.assert_array_equal(result.u, 0.4)


def test_a_failing_primary_solver_falls_back_to_linprog(monkeypatch):
    from allocation import direct

    v = HOVER + np.array([0.0, 0.3, -0.2, 0.05])
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=MOTORS_1_5, u_pref=U_HOVER)
    expected = DirectAllocation(problem, solver="linprog").allocate(v)
    monkeypatch.setattr(direct._LPData, "daqp", lambda self, A: (None, 2))
    allocator = DirectAllocation(problem, solver="daqp")
    result = allocator.allocate(v)
    assert result.iterations > 2 and result.status == expected.status
    np.testing.assert_allclose(result.v, expected.v, atol=1e-12)
    l1 = L1Allocation(problem)
    reference = L1Allocation(problem, solver="linprog").allocate(v)
    monkeypatch.setattr(l1._model, "solve", lambda *args: (None, 3))
    fallback = l1.allocate(v)
    assert fallback.iterations > 3 and fallback.status == reference.status
    np.testing.assert_allclose(np.abs(fallback.v_error).sum(), np.abs(reference.v_error).sum(),
                               atol=1e-12)
