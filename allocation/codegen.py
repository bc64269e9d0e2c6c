"""Generated C allocators: the exported package of an allocation method, with its test set.

:func:`generate_allocation_code` exports (through :func:`codegen.export_function`) the CasADi
form of an allocation method for a vehicle or problem, with a README stating the constants, the
fault-weight semantics and the call, and a deterministic random test set of attainable,
saturating and unattainable demands, degraded and failed motors and rate-limit windows
(:func:`allocation_cases`).
"""

from __future__ import annotations

import inspect
import os
from pathlib import Path

import numpy as np

from codegen import export_function

from .casadi_problem import INPUT_DESCRIPTIONS, OUTPUT_DESCRIPTIONS
from .methods import HEALTH_STAGE_METHODS, method_allocator
from .problem import AllocationProblem
from .registry import ALLOCATORS, CASADI_METHODS, allocation_function

__all__ = ["allocation_cases", "generate_allocation_code"]


# ---------------------------------------------------------------------------------------------
# Allocation.
# ---------------------------------------------------------------------------------------------

def allocation_cases(
    problem: AllocationProblem,
    n: int = 1000,
    *,
    seed: int = 0,
    u_prev: bool = False,
) -> np.ndarray:
    """A deterministic random test set for a generated allocator, one row per case.

    Each row is ``(v, l_c, umin, umax)`` (plus ``u_prev`` with ``u_prev=True``), the flat
    input of the generated function. Cases cycle through four demands, each
    ``B diag(l_c) u_r + delta`` for a random command ``u_r`` within the limits: attainable
    (``delta = 0``), slightly, clearly and far out of reach (``delta`` normal with 5 %, 30 %
    and 100 % of the row sums of ``|B|``). Health: 40 % of the cases fault-free, 30 %
    degraded (uniform in [0.2, 1]), 30 % with one or two failed motors (0) and the others
    in [0.5, 1]. A quarter of the cases have a rate-limit window (15 % of the range on each
    side of a random command) in place of the problem's limits. ``u_prev`` is the midpoint of
    the limits or a random command within them, alternately.

    Parameters
    ----------
    problem
        Supplies ``B`` and the limits.
    n
        Number of cases.
    seed
        Seed of :func:`numpy.random.default_rng`.
    u_prev
        Append the warm start (the input of the WLS function).

    Returns
    -------
    numpy.ndarray
        ``(n, k + 3 m)`` or ``(n, k + 4 m)``.
    """
    rng = np.random.default_rng(seed)
    k, m = problem.B.shape
    spread = np.abs(problem.B).sum(axis=1)
    rows = []
    for i in range(n):
        draw = rng.random()
        health = np.ones(m)
        if draw >= 0.7:
            health = rng.uniform(0.5, 1.0, m)
            health[rng.choice(m, size=int(rng.integers(1, 3)), replace=False)] = 0.0
        elif draw >= 0.4:
            health = rng.uniform(0.2, 1.0, m)
        umin, umax = problem.umin.copy(), problem.umax.copy()
        if rng.random() < 0.25:
            centre = rng.uniform(umin, umax)
            half = 0.15 * (umax - umin)
            umin, umax = np.maximum(umin, centre - half), np.minimum(umax, centre + half)
        delta = (0.0, 0.05, 0.3, 1.0)[i % 4] * spread * rng.normal(size=k)
        v = (problem.B * health) @ rng.uniform(umin, umax) + delta
        row = [v, health, umin, umax]
        if u_prev:
            row.append(0.5 * (umin + umax) if i % 2 == 0 else rng.uniform(umin, umax))
        rows.append(np.concatenate(row))
    return np.array(rows)


def _problem_of(vehicle_or_problem: object) -> tuple[AllocationProblem, str]:
    if isinstance(vehicle_or_problem, AllocationProblem):
        return vehicle_or_problem, "alloc"
    B = getattr(vehicle_or_problem, "effectiveness", None)
    name = getattr(vehicle_or_problem, "name", None)
    if B is None or name is None:
        raise TypeError("expected an AllocationProblem or a models.Vehicle, got "
                        f"{type(vehicle_or_problem).__name__}")
    return AllocationProblem(B, 0.0, 1.0), f"{name}_alloc"


def _matrix_text(M: np.ndarray) -> str:
    rows = ["    [" + ", ".join(f"{x:.6g}" for x in row) + "]" for row in np.atleast_2d(M)]
    return "\n".join(rows)


def generate_allocation_code(
    vehicle_or_problem: object,
    method: str,
    out_dir: str | os.PathLike,
    *,
    float32: bool = False,
    cases: int = 1000,
    health_stage: bool = False,
    **options,
) -> list[Path]:
    """Write the generated C allocator of ``method`` for a vehicle or problem.

    Parameters
    ----------
    vehicle_or_problem
        A :class:`models.Vehicle` (its effectiveness, commands in [0, 1], identity weights)
        or an :class:`AllocationProblem` (its B, weights and u_pref; limits and health are
        inputs of the generated function either way).
    method
        A method with a CasADi form (:data:`allocation.methods.CASADI_METHODS`).
    out_dir
        Output directory.
    float32
        Single-precision code.
    cases
        Size of the example's test set (:func:`allocation_cases`, seed 0).
    health_stage
        Export the form split at the health (:meth:`~allocation.base.Allocator.casadi_stages`,
        methods whose form splits: ``wls``): ``<name>_health(l_c) -> gamma``, called when the
        health changes, and ``<name>_call(v, l_c, umin, umax, u_prev, gamma)``, called each
        period, in one source; on finite inputs the pair computes what the single function
        does, bit for bit. The example executable tests and times ``<name>_call`` (its test
        set carries each case's gamma).
    **options
        Passed to :func:`~allocation.registry.allocation_function` (``gamma``,
        ``max_iter``, ...).

    Returns
    -------
    list of pathlib.Path
        The files written (see :func:`export_function`); the function is named
        ``<vehicle>_alloc_<method>`` (``alloc_<method>`` for a problem).
    """
    if method not in CASADI_METHODS:
        raise ValueError(f"no generated code for allocation method {method!r}; choose one of "
                         f"{', '.join(CASADI_METHODS)}")
    problem, prefix = _problem_of(vehicle_or_problem)
    stage = None
    if health_stage:
        if method not in HEALTH_STAGE_METHODS:
            raise ValueError(f"allocation method {method!r} has no health stage to split "
                             "off (its form does not split at the health); export it whole")
        allocator, form_options = method_allocator(method, problem, **dict(options))
        stage, fn = allocator.casadi_stages(float32=float32, name=f"{prefix}_{method}",
                                            **form_options)
    else:
        fn = allocation_function(method, problem, float32=float32, name=f"{prefix}_{method}",
                                 **options)
    k, m = problem.B.shape
    gamma = options.get("gamma", 1e6)
    lines = [
        f"Control allocation, method `{method}`: {ALLOCATORS[method].title}"
        f"{ALLOCATORS[method].code_note(options)}; "
        f"the Python `{ALLOCATORS[method].__name__}` of `rotorftc` computes the same commands. "
        f"{k} virtual axes "
        f"(U_z in N, U_phi, U_theta, U_psi in N m) and {m} "
        "motors with normalised commands; array entry j - 1 belongs to motor j (the thesis' "
        "1-based numbering).",
        "",
        "Inputs are the demand, the health of each motor and the limits, so fault-updated "
        "weights (6-12), (6-13) work as in Python: the effectiveness is `B diag(l_c)`, the "
        "effort weight of motor j is divided by `l_cj / l_min`, a motor with `l_c < 1e-6` is "
        "failed and pinned at `clip(u_pref, umin, umax)`, and the result is clipped to the "
        "limits. Constants of this code (the vehicle's part):",
        "",
        "```text",
        "B =",
        _matrix_text(problem.B),
        "Wv =",
        _matrix_text(problem.Wv),
        "Wu =",
        _matrix_text(problem.Wu),
        "u_pref = " + ", ".join(f"{x:.6g}" for x in problem.u_pref),
    ]
    if "gamma" in inspect.signature(ALLOCATORS[method]).parameters:
        lines.append(f"gamma = {gamma:.6g}, divided by the squared smallest nonzero singular "
                     "value of Wv B diag(l_c) over the working motors"
                     if options.get("normalize_gamma", True) else f"gamma = {gamma:.6g}")
    lines += ["```", ""]
    if float32:
        lines += ["Single precision: constants are rounded to `float` (so is the failure "
                  "threshold 1e-6) and the rank and multiplier tolerances are those of "
                  "`allocation.casadi_problem.tolerances(float32=True)`."
                  + (" With gamma = 1e6, single precision does not resolve the trade-off "
                     "between error and effort for unattainable demands: a few in 1000 end "
                     "on another active set than in double precision, at a cost within 1e-5 "
                     "of the optimum (see `allocation.WLSActiveSet.casadi_function`)."
                     if method == "wls" else ""), ""]
    meaning = {**INPUT_DESCRIPTIONS, **OUTPUT_DESCRIPTIONS}
    testset = allocation_cases(problem, cases, seed=0, u_prev="u_prev" in fn.name_in())
    if stage is not None:
        lines += [f"Split at the health: call `{stage.name()}(l_c) -> gamma` when the health "
                  f"changes and `{fn.name()}(v, l_c, umin, umax, u_prev, gamma)` every period "
                  "with that gamma (the gamma normalisation, a Jacobi eigenvalue solve, is then "
                  "off the per-period path). Together they compute what the single function "
                  f"`{prefix}_{method}` does, bit for bit.", ""]
        meaning["gamma"] = (f"the error weight for this health, the output of "
                            f"`{stage.name()}(l_c)` (recompute it whenever l_c changes)")
        gammas = [float(stage(row[k:k + m])) for row in testset]
        testset = np.column_stack((testset, gammas))
    return export_function(fn, out_dir, float32=float32, description="\n".join(lines),
                           arguments=meaning, testset=testset,
                           companions=() if stage is None else (stage,))
