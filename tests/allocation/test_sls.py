"""Sequential least-squares allocation (``sls``, :class:`~allocation.sls.SequentialLeastSquares`)
as the limit of WLS when gamma grows: the deviation falls like 1/gamma, on random problems and
on the octorotor's fault cases."""

import numpy as np

from allocation import AllocationProblem, SequentialLeastSquares, WLSActiveSet
from tests.allocation.sequential_cases import OCTO, OCTO_CASES, octo_demands, random_problem


def test_sls_is_the_limit_of_wls_as_gamma_grows():
    """WLS tends to the sequential solution as gamma -> inf, the deviation falling like
    1/gamma. (Much beyond gamma = 1e7, WLS's own multiplier tolerance, which scales with
    gamma, lets it stop short of its optimum on some octorotor demands.)"""
    rng = np.random.default_rng(26)
    worst = {1e6: 0.0, 1e7: 0.0}
    for _ in range(100):
        B, v, lo, hi, Wv, Wu, ud = random_problem(rng)
        problem = AllocationProblem(B, lo, hi, Wv=Wv, Wu=Wu, u_pref=ud)
        u = SequentialLeastSquares(problem).allocate(v).u
        for gamma in worst:
            wls = WLSActiveSet(problem, gamma=gamma).allocate(v).u
            worst[gamma] = max(worst[gamma], np.abs(wls - u).max())
    assert worst[1e7] <= 2e-5
    assert worst[1e7] < 0.2 * worst[1e6]
    for health, spread in OCTO_CASES.values():
        problem = AllocationProblem(OCTO, 0.0, 1.0, health=health)
        sls, wls = SequentialLeastSquares(problem), WLSActiveSet(problem, gamma=1e7)
        for v in octo_demands(20, spread, rng):
            np.testing.assert_allclose(wls.allocate(v).u, sls.allocate(v).u, atol=1e-6)
