"""``ip`` and ``fxp`` against WLS on the seeded test set
(:func:`allocation.codegen.allocation_cases`): a row split into its inputs, the problem of a
row, the WLS cost of a command, the comparison of a method with WLS, the call of a generated
function; the C compiler, the vehicles, and the octorotor builder and hypothesis strategies of
the property tests."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from allocation import AllocationProblem, make_allocator
from allocation.codegen import allocation_cases
from allocation.rules import error_weight
from models.vehicle import coaxial_octorotor_vehicle, qball_x4

COMPILER = shutil.which("gcc") or shutil.which("cc")
needs_compiler = pytest.mark.skipif(COMPILER is None, reason="no C compiler (gcc or cc)")
VEHICLES = {"octorotor": coaxial_octorotor_vehicle, "qball_x4": qball_x4}


def split(x: np.ndarray, k: int, m: int) -> tuple[np.ndarray, ...]:
    """``(v, l_c, umin, umax, u_prev)`` of a test-set row made with ``u_prev=True``."""
    return x[:k], x[k:k + m], x[k + m:k + 2 * m], x[k + 2 * m:k + 3 * m], x[k + 3 * m:]


def case_problem(base: AllocationProblem, x: np.ndarray) -> AllocationProblem:
    k, m = base.B.shape
    _, l_c, umin, umax, _ = split(x, k, m)
    return AllocationProblem(base.B, umin, umax, health=l_c, Wv=base.Wv, Wu=base.Wu,
                             u_pref=base.u_pref)


def wls_cost(base: AllocationProblem, x: np.ndarray, u: np.ndarray) -> float:
    """The WLS objective (normalised gamma = 1e6) of ``u`` for a test-set row."""
    k, m = base.B.shape
    v, l_c, *_ = split(x, k, m)
    B_eff = base.B * l_c
    gamma = error_weight(1e6, base.Wv @ B_eff, l_c >= 1e-6, True)
    Wu = base.effective_Wu(l_c)
    return float(np.sum((Wu @ (u - base.u_pref)) ** 2)
                 + gamma * np.sum((base.Wv @ (B_eff @ u - v)) ** 2))


def compare_with_wls(base: AllocationProblem, method: str, n: int, *, seed: int = 1,
                     warm: bool = False, **options) -> dict[str, float]:
    """Worst command difference, achieved-virtual-control difference and relative cost gap of
    ``method`` against WLS on ``n`` seeded cases; ``warm`` passes the case's u_prev."""
    k, m = base.B.shape
    out = {"du": 0.0, "dv": 0.0, "gap": 0.0, "gap_min": np.inf, "iterations": 0,
           "failed_motors": 0, "degraded": 0, "unattainable": 0, "not_converged": 0}
    for x in allocation_cases(base, n, seed=seed, u_prev=True):
        v, l_c, _, _, u_prev = split(x, k, m)
        problem = case_problem(base, x)
        ref = make_allocator("wls", problem).allocate(v)
        result = make_allocator(method, problem, **options).allocate(v, u_prev if warm else None)
        j_ref = wls_cost(base, x, ref.u)
        gap = (wls_cost(base, x, result.u) - j_ref) / max(j_ref, 1e-300)
        out["du"] = max(out["du"], float(np.abs(result.u - ref.u).max()))
        out["dv"] = max(out["dv"], float(np.abs(result.v - ref.v).max()))
        out["gap"] = max(out["gap"], gap)
        out["gap_min"] = min(out["gap_min"], gap)
        out["iterations"] = max(out["iterations"], result.iterations)
        out["failed_motors"] += int((l_c == 0).any())
        out["degraded"] += int(((l_c > 0) & (l_c < 1)).any())
        out["unattainable"] += int(ref.status == "infeasible_demand")
        out["not_converged"] += int(result.status == "solver_failed")
        if method == "ip" and result.status != "solver_failed":
            # Approximate method: an unmet demand is "saturated", exactly where WLS proves
            # it unattainable.
            assert (result.status == "saturated") == (ref.status == "infeasible_demand")
    return out


def c_call(fn, x: np.ndarray, k: int, m: int, warm: bool) -> tuple[np.ndarray, int, bool]:
    out = fn.call_flat(x if warm else x[:k + 3 * m])
    return np.array(out[:m]), int(out[m + k]), bool(out[m + k + 1] > 0.5)


OCTO = coaxial_octorotor_vehicle().effectiveness


working_health = st.one_of(st.just(0.0), st.just(1.0), st.floats(0.2, 1.0))
hyp = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def build(method: str, health: np.ndarray, **options):
    return make_allocator(method, AllocationProblem(OCTO, 0.0, 1.0, health=health), **options)
