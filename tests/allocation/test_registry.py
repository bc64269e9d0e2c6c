"""The allocator registry (:mod:`allocation.registry`): which methods it lists and which of them
have a CasADi form (``ip`` and ``fxp`` do, ``sls``, ``mls``, ``dir`` and ``l1`` do not), and the
labels that select a method's solver variant (``dir-linprog``, ``l1-linprog``)."""

from __future__ import annotations

import numpy as np
import pytest

from allocation import (
    CASADI_METHODS,
    METHODS,
    AllocationProblem,
    DirectAllocation,
    FixedPoint,
    InteriorPoint,
    L1Allocation,
    make_allocator,
)
from tests.allocation.lp_cases import OCTO
from tests.allocation.sequential_cases import SEQUENTIAL, build


def test_labels_select_the_solver_variants():
    problem = AllocationProblem(OCTO, 0.0, 1.0)
    assert make_allocator("dir-linprog", problem).solver == "linprog"
    assert make_allocator("dir", problem).settings() == {"solver": "facet", "origin": "center"}
    assert make_allocator("l1-linprog", problem).solver == "linprog"
    assert not DirectAllocation.has_casadi_form and not L1Allocation.has_casadi_form
    with pytest.raises(NotImplementedError):
        make_allocator("dir", problem).casadi_function()


def test_both_are_registered_with_a_casadi_form():
    assert {"ip", "fxp"} <= set(METHODS) and {"ip", "fxp"} <= set(CASADI_METHODS)
    assert not InteriorPoint.exact and not FixedPoint.exact


def test_the_registry_lists_both_without_a_casadi_form():
    assert {"sls", "mls"} <= set(METHODS)
    assert not {"sls", "mls"} & set(CASADI_METHODS)
    for method in SEQUENTIAL:
        allocator = build(method, OCTO, np.ones(8))
        assert allocator.exact and allocator.describe()["max_iter"] == 100
        with pytest.raises(NotImplementedError, match="has no CasADi form"):
            allocator.casadi_function()
