"""Minimal least-squares allocation (``mls``, :class:`~allocation.mls.MinimalLeastSquares`) where
it departs from ``sls``: with coplanar controls (the octorotor without its coaxial pair 1-5) it
gives up the least effort on unmet demands whose least-residual commands form a segment, and
it needs a diagonal actuator weighting where ``sls`` takes any."""

import numpy as np
import pytest

from allocation import AllocationProblem, MinimalLeastSquares, SequentialLeastSquares
from tests.allocation.sequential_cases import (
    HOVER_OCTO,
    OCTO,
    OCTO_CASES,
    effective,
    octo_demands,
    stage_one_set_is_a_point,
)


def test_mls_gives_up_the_least_effort_only_where_the_stage_one_minimiser_is_a_segment():
    """QCAT's mls_alloc "does not handle the case of coplanar controls": with the coaxial pair
    1-5 lost, the octorotor's remaining pairs make unmet demands whose least-residual commands
    form a segment. mls then returns one of them: the same virtual control as sls, more
    effort."""
    rng = np.random.default_rng(25)
    health = OCTO_CASES["1 and 5 failed"][0]
    problem = AllocationProblem(OCTO, 0.0, 1.0, health=health)
    B, lo, hi, Wu = effective(problem, health)
    sls, mls = SequentialLeastSquares(problem), MinimalLeastSquares(problem)
    differing = 0
    for v in octo_demands(60, 4.0, rng):
        a, b = sls.allocate(v), mls.allocate(v)
        np.testing.assert_allclose(b.v, a.v, atol=1e-9)
        if np.abs(b.u - a.u).max() > 1e-9:
            differing += 1
            assert a.status == b.status == "infeasible_demand"
            assert not stage_one_set_is_a_point(B, a.v, lo, hi, rng)
            assert np.linalg.norm(Wu @ a.u) < np.linalg.norm(Wu @ b.u)
    assert differing > 0


def test_mls_rejects_a_coupled_actuator_weighting_and_sls_takes_it():
    Wu = np.eye(8) + 0.1 * np.ones((8, 8))
    problem = AllocationProblem(OCTO, 0.0, 1.0, Wu=Wu)
    with pytest.raises(ValueError, match="mls needs a diagonal Wu"):
        MinimalLeastSquares(problem)
    assert SequentialLeastSquares(problem).allocate(HOVER_OCTO).status == "optimal"
