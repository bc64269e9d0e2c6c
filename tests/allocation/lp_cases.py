"""The octorotor cases of the ``dir`` and ``l1`` tests: its effectiveness and hover, the fault
cases, seeded demands around hover, the limits with failed motors pinned, random problems and
the hypothesis strategies."""

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from allocation import AllocationProblem
from models.vehicle import coaxial_octorotor_vehicle

OCTO = coaxial_octorotor_vehicle().effectiveness
HOVER = np.array([1.7 * 9.8, 0.0, 0.0, 0.0])
U_HOVER = np.full(8, HOVER[0] / OCTO[0].sum())
HEALTHY = np.ones(8)
MOTOR_1 = np.array([0, 1, 1, 1, 1, 1, 1, 1.0])
MOTORS_1_5 = np.array([0, 1, 1, 1, 0, 1, 1, 1.0])
CASE_2 = np.array([0, 1, 1, 1, 0.6, 1, 1, 1.0])
CASES = {"healthy": HEALTHY, "motor 1 failed": MOTOR_1, "motors 1 and 5 failed": MOTORS_1_5,
         "motor 1 failed, 5 at 60 %": CASE_2}

hyp = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def demands(n: int, scale: float, seed: int) -> np.ndarray:
    """Hover plus random moments (as benchmarks/bench_alloc.py); ``scale`` > 1 leaves the
    attainable set."""
    rng = np.random.default_rng(seed)
    spread = np.array([3.0, 0.4, 0.4, 0.08]) * np.array([1.0, scale, scale, scale])
    return HOVER + rng.uniform(-1.0, 1.0, (n, 4)) * spread


def pinned_limits(health: np.ndarray, u_pref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[0, 1] with failed motors pinned at ``clip(u_pref)``, as the allocators pin them."""
    pin = np.clip(u_pref, 0.0, 1.0)
    failed = health < 1e-6
    return np.where(failed, pin, 0.0), np.where(failed, pin, 1.0)


def random_problem(rng: np.random.Generator) -> tuple[AllocationProblem, np.ndarray]:
    """k in 1..4 axes, m in 4..8 motors, random limits (not around 0) and a demand that is
    attainable or out of reach."""
    k, m = int(rng.integers(1, 5)), int(rng.integers(4, 9))
    B = rng.normal(size=(k, m)) * rng.uniform(0.5, 5.0)
    umin = rng.uniform(-1.0, 0.5, m)
    umax = umin + rng.uniform(0.2, 2.0, m)
    problem = AllocationProblem(B, umin, umax, u_pref=rng.uniform(umin, umax),
                                Wu=rng.uniform(0.5, 2.0, m))
    v = B @ rng.uniform(umin, umax) + rng.normal(size=k) * rng.choice([0.0, 0.3, 3.0])
    return problem, v


finite = st.floats(-50.0, 50.0, allow_nan=False)
health_values = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.0, 1.0))
