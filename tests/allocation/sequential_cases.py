"""The cases of the ``sls`` and ``mls`` tests: the octorotor, its hover and fault cases, random
bounded problems, seeded demands around hover, the problem the allocators solve for a health,
whether a stage-1 set of commands is a single point, and an allocator builder."""

import numpy as np
from scipy.optimize import linprog

from allocation import AllocationProblem, make_allocator
from allocation.rules import NUMPY, pinned_bounds, working_motors
from models.vehicle import coaxial_octorotor_vehicle

OCTO = coaxial_octorotor_vehicle().effectiveness


HOVER_OCTO = np.array([1.7 * 9.8, 0.0, 0.0, 0.0])


SEQUENTIAL = ("sls", "mls")
#: Fault cases of the octorotor (health, demand spread) as the allocator benchmark has them.
OCTO_CASES = {
    "fault-free": (np.ones(8), 1.0),
    "motor 1 failed": (np.array([0, 1, 1, 1, 1, 1, 1, 1.0]), 1.0),
    "1 failed, 5 at 60 %": (np.array([0, 1, 1, 1, 0.6, 1, 1, 1.0]), 1.0),
    "1 and 5 failed": (np.array([0, 1, 1, 1, 0, 1, 1, 1.0]), 4.0),
    "weakened": (np.array([0.3, 1, 0.7, 1, 0.5, 1, 1, 0.9]), 3.0),
}


def random_problem(rng, *, coupled=False):
    """A random bounded problem (as in tests/allocation/test_references.py), demands attainable
    or not; ``coupled`` gives full weighting matrices."""
    m = int(rng.integers(4, 9))
    k = int(rng.integers(1, 5))
    B = rng.normal(size=(k, m)) * rng.uniform(0.1, 10.0)
    lo = rng.uniform(-1.0, 0.0, m)
    hi = lo + rng.uniform(0.1, 2.0, m)
    Wv = np.diag(rng.uniform(0.5, 2.0, k))
    Wu = np.diag(rng.uniform(0.5, 2.0, m))
    if coupled:
        Wv = Wv + 0.3 * rng.normal(size=(k, k))
        Wu = Wu + 0.3 * rng.normal(size=(m, m))
    ud = rng.uniform(lo, hi)
    v = B @ rng.uniform(lo, hi) * (1.0 if rng.random() < 0.5 else rng.uniform(2.0, 10.0))
    return B, v, lo, hi, Wv, Wu, ud


def effective(problem, health):
    """What the allocators solve for ``health``: ``(B_eff, lo, hi, Wu_eff)``, failed motors
    pinned."""
    working, failed = working_motors(health, NUMPY)
    lo, hi = pinned_bounds(working, failed, problem.umin, problem.umax, problem.u_pref, NUMPY)
    return problem.effective_B(health), lo, hi, problem.effective_Wu(health)


def stage_one_set_is_a_point(B, y, lo, hi, rng):
    """Whether ``{lo <= u <= hi : B u = y}`` is a single point: two random linear objectives
    minimised and maximised over it (HiGHS) agree."""
    bounds = list(zip(lo, hi, strict=True))
    for _ in range(2):
        c = rng.normal(size=B.shape[1])
        low = linprog(c, A_eq=B, b_eq=y, bounds=bounds, method="highs")
        high = linprog(-c, A_eq=B, b_eq=y, bounds=bounds, method="highs")
        if np.abs(low.x - high.x).max() > 1e-7:
            return False
    return True


def octo_demands(n, spread, rng):
    """Hover plus random moments, ``spread`` > 1 pushing them out of reach (bench_alloc)."""
    scale = np.array([3.0, 0.4, 0.4, 0.08]) * np.array([1.0, spread, spread, spread])
    return HOVER_OCTO + rng.uniform(-1.0, 1.0, (n, 4)) * scale


def build(method, B, health, **options):
    return make_allocator(method, AllocationProblem(B, 0.0, 1.0, health=health), **options)
