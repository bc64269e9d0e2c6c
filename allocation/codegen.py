"""Standalone C code for CasADi functions, and for the allocators in particular.

:func:`export_function` turns any :class:`casadi.Function` of the project into a directory that
builds without CasADi: the generated ``<name>.c`` and ``<name>.h`` (C99, no heap allocation), a
README stating the call signature and the meaning of every argument, and optionally an example
``main.c`` with a ``Makefile`` that builds the static library ``lib<name>.a`` and a test
executable ``<name>_test``. The executable evaluates the function on the cases of
``testset.txt`` and prints the outputs; with ``--bench`` it reports the mean and worst time per
call over the cases (``clock_gettime(CLOCK_MONOTONIC)``).

:func:`generate_allocation_code` does this for an allocator of
:mod:`allocation.casadi_allocators` with a deterministic random test set of attainable,
saturating and unattainable demands, degraded and failed motors and rate-limit windows
(:func:`allocation_cases`).

Compiler warnings. The generated code compiles with ``gcc -std=c99 -Wall -Wextra -Werror``.
Every function CasADi generates has the signature ``(arg, res, iw, w, mem)`` whether it uses
its work arrays and memory index or not, and no CodeGenerator option removes or marks the unused
ones (CasADi 3.8); the exporter therefore prefixes the source with a GCC/Clang pragma that
silences ``-Wunused-parameter`` in that file only (:data:`UNUSED_PARAMETER_PRAGMA`), and a test
checks that it hides nothing else. No other warning occurs at
``-O2`` (the Makefile's level, also for its sanitizer build): at ``-O1`` GCC 12 reports a
spurious ``-Wmaybe-uninitialized`` inside CasADi's qrqp runtime (``casadi_qrqp_...``: ``neg``).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import MappingProxyType

import casadi as ca
import numpy as np

from models.results import atomic_write_text

from .casadi_allocators import (
    ALLOCATION_METHODS,
    INPUT_DESCRIPTIONS,
    OUTPUT_DESCRIPTIONS,
    allocation_function,
)
from .problem import AllocationProblem

__all__ = [
    "CFLAGS",
    "allocation_cases",
    "export_function",
    "generate_allocation_code",
    "generate_c_source",
]

#: Warning flags the generated code is compiled with (see the module docstring).
CFLAGS: tuple[str, ...] = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror")

#: Prefixed to every generated source: CasADi's function signatures carry parameters that many
#: functions do not use (see the module docstring).
UNUSED_PARAMETER_PRAGMA = """\
/* CasADi generates every function with the signature (arg, res, iw, w, mem), used or not. */
#if defined(__GNUC__) || defined(__clang__)
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif
"""

_METHOD_TITLES: Mapping[str, str] = MappingProxyType({
    "wpi": "weighted pseudo-inverse (6-13), fault-updated weights, clipped to the limits",
    "rpi": "redistributed pseudo-inverse (cascading generalised inverse, QCAT cgi_alloc), "
           "m passes unrolled",
    "wls": "weighted least squares by the primal active set of QCAT wls_alloc",
    "qp": "weighted least squares as a QP (CasADi qrqp) finished exactly by the active set",
})

#: The Python allocator each generated method reproduces.
_REFERENCES: Mapping[str, str] = MappingProxyType({
    "wpi": "the Python `WeightedPseudoInverse` of `rotorftc`",
    "rpi": "the Python `RedistributedPseudoInverse` of `rotorftc`",
    "wls": "the Python `WLSActiveSet` of `rotorftc`",
    "qp": "the Python `WLSActiveSet` of `rotorftc` (and `QPAllocator` to its solver's "
          "tolerance)",
})


def generate_c_source(fn: ca.Function, *, float32: bool = False) -> dict[str, str]:
    """The C source and header CasADi generates for ``fn``.

    Parameters
    ----------
    fn
        Any code-generatable CasADi function.
    float32
        ``casadi_real`` is ``float`` instead of ``double``.

    Returns
    -------
    dict
        ``{"<name>.c": source, "<name>.h": header}``.
    """
    name = fn.name()
    cg = ca.CodeGenerator(name, {
        "with_header": True, "casadi_real": "float" if float32 else "double",
        "casadi_int": "int", "verbose": False,
    })
    cg.add(fn)
    with tempfile.TemporaryDirectory() as tmp:
        cg.generate(tmp + os.sep)
        source = UNUSED_PARAMETER_PRAGMA + Path(tmp, f"{name}.c").read_text()
        return {f"{name}.c": source, f"{name}.h": Path(tmp, f"{name}.h").read_text()}


def export_function(
    fn: ca.Function,
    out_dir: str | os.PathLike,
    *,
    float32: bool = False,
    description: str = "",
    arguments: Mapping[str, str] | None = None,
    testset: np.ndarray | None = None,
    example: bool = True,
) -> list[Path]:
    """Write standalone C code for ``fn``: source, header, README and an example build.

    Parameters
    ----------
    fn
        Any code-generatable CasADi function (SX or MX, dense or sparse arguments).
    out_dir
        Directory to write (created if needed); existing files of the same names are replaced.
    float32
        Generate single-precision code (``casadi_real`` is ``float``).
    description
        Markdown paragraph(s) on what the function computes, for the README.
    arguments
        Meaning of inputs and outputs by name (units, order), for the README.
    testset
        Inputs of the example executable, shape ``(cases, fn.nnz_in())``: each row all input
        nonzeros concatenated in argument order. Default: 100 cases uniform in [-1, 1]
        (seed 0).
    example
        Also write ``main.c``, ``Makefile`` and ``testset.txt``.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = fn.name()
    written = []
    for file_name, text in generate_c_source(fn, float32=float32).items():
        written.append(_write(out / file_name, text))
    written.append(_write(out / "README.md",
                          _readme(fn, float32, description, dict(arguments or {}), example)))
    if example:
        if testset is None:
            testset = np.random.default_rng(0).uniform(-1.0, 1.0, (100, fn.nnz_in()))
        testset = np.asarray(testset, dtype=float)
        if testset.ndim != 2 or testset.shape[1] != fn.nnz_in():
            raise ValueError(f"testset must have shape (cases, {fn.nnz_in()}), "
                             f"got {testset.shape}")
        written.append(_write(out / "main.c", _main_c(fn)))
        written.append(_write(out / "Makefile", _makefile(name)))
        written.append(_write(out / "testset.txt", _testset_text(name, testset)))
    return written


def _write(path: Path, text: str) -> Path:
    return atomic_write_text(path, text)


def _shape(sp: ca.Sparsity) -> str:
    rows, cols = sp.size1(), sp.size2()
    if cols == 1:
        return f"[{rows}]" if rows != 1 else "scalar"
    return f"[{rows}x{cols}]"


def _argument_table(names: Sequence[str], sparsities: Sequence[ca.Sparsity],
                    meaning: Mapping[str, str]) -> list[str]:
    lines = ["| # | name | shape | nonzeros | meaning |", "|---|---|---|---|---|"]
    for i, (n, sp) in enumerate(zip(names, sparsities, strict=True)):
        dense = "" if sp.is_dense() else " (sparse)"
        lines.append(f"| {i} | `{n}` | {_shape(sp)}{dense} | {sp.nnz()} | "
                     f"{meaning.get(n, '')} |")
    return lines


def _readme(fn: ca.Function, float32: bool, description: str, arguments: dict[str, str],
            example: bool) -> str:
    name = fn.name()
    real = "float" if float32 else "double"
    ins = [fn.sparsity_in(i) for i in range(fn.n_in())]
    outs = [fn.sparsity_out(i) for i in range(fn.n_out())]
    signature = ", ".join(f"{n}{_shape(sp) if _shape(sp) != 'scalar' else ''}"
                          for n, sp in zip(fn.name_in(), ins, strict=True))
    results = ", ".join(f"{n}{_shape(sp) if _shape(sp) != 'scalar' else ''}"
                        for n, sp in zip(fn.name_out(), outs, strict=True))
    arg_init = ", ".join(fn.name_in())
    res_init = ", ".join(n if outs[i].nnz() != 1 else f"&{n}"
                         for i, n in enumerate(fn.name_out()))
    declarations = [f"casadi_real {n}[{sp.nnz()}];" if sp.nnz() != 1 else f"casadi_real {n};"
                    for n, sp in zip([*fn.name_in(), *fn.name_out()], [*ins, *outs],
                                     strict=True)]
    text = [
        f"# `{name}`: generated C code",
        "",
        description.strip(),
        "",
        "## Call",
        "",
        f"`{name}({signature}) -> ({results})`",
        "",
        "```c",
        f"int {name}(const casadi_real** arg, casadi_real** res, casadi_int* iw, "
        "casadi_real* w, int mem);",
        "```",
        "",
        f"`casadi_real` is `{real}` and `casadi_int` is `int` (both set in `{name}.h`). "
        "`arg[i]` points to the nonzeros of input i and `res[j]` to those of output j, each "
        "a contiguous array in the order of the table, matrices column-major (vectors are "
        "plain arrays). The function returns 0 on success, nonzero on failure (the outputs "
        "are then not to be used).",
        "",
        "### Inputs",
        "",
        *_argument_table(fn.name_in(), ins, arguments),
        "",
        "### Outputs",
        "",
        *_argument_table(fn.name_out(), outs, arguments),
        "",
        "### Work memory and threads",
        "",
        f"The caller provides the work arrays: `{name}_SZ_ARG` = {fn.sz_arg()} pointers "
        f"`arg`, `{name}_SZ_RES` = {fn.sz_res()} pointers `res`, `{name}_SZ_IW` = "
        f"{fn.sz_iw()} `casadi_int` and `{name}_SZ_W` = {fn.sz_w()} `casadi_real` (macros of "
        "the header; entries of `arg` and `res` beyond the inputs and outputs are scratch). "
        "There is no heap allocation and no global state in the evaluation: calls with "
        "separate work arrays may run concurrently. Bracket calls with "
        f"`{name}_incref()`/`{name}_decref()` and `mem = {name}_checkout()`/"
        f"`{name}_release(mem)` as for any CasADi function (they do nothing here).",
        "",
        "```c",
        f'#include "{name}.h"',
        *declarations,
        f"const casadi_real* arg[{name}_SZ_ARG] = {{{arg_init}}};",
        f"casadi_real* res[{name}_SZ_RES] = {{{res_init}}};",
        f"casadi_int iw[{name}_SZ_IW + 1];  /* + 1: C has no empty arrays */",
        f"casadi_real w[{name}_SZ_W + 1];",
        f"int mem = {name}_checkout();",
        f"int flag = {name}(arg, res, iw, w, mem);",
        f"{name}_release(mem);",
        "```",
        "",
    ]
    if example:
        text += [
            "## Example build",
            "",
            "```sh",
            f"make            # lib{name}.a and the test executable {name}_test",
            f"./{name}_test   # evaluates testset.txt, one line of outputs per case",
            f"./{name}_test --bench [--reps N]   # mean and worst ns per call over the cases",
            "make sanitize   # the test executable with -fsanitize=address,undefined, run",
            "```",
            "",
            "`testset.txt` holds one case per line: all input nonzeros in the order of the "
            "input table. The executable looks for it next to itself unless a path is given. "
            "The Makefile compiles with `" + " ".join(CFLAGS) + "`. The source starts with "
            "a pragma that silences `-Wunused-parameter` in that file: every CasADi-generated "
            "function has the signature `(arg, res, iw, w, mem)` whether it uses its work "
            "arrays or not.",
            "",
        ]
    return "\n".join(text)


def _c_array(values: Sequence[int]) -> str:
    return "{" + ", ".join(str(int(v)) for v in values) + "}"


def _main_c(fn: ca.Function) -> str:
    name = fn.name()
    nnz_in = [fn.nnz_in(i) for i in range(fn.n_in())]
    nnz_out = [fn.nnz_out(i) for i in range(fn.n_out())]
    out_names = ", ".join(f'"{n}"' for n in fn.name_out())
    return _MAIN_C.replace("@NAME@", name).replace("@N_IN@", str(fn.n_in())).replace(
        "@N_OUT@", str(fn.n_out())).replace("@NNZ_IN@", _c_array(nnz_in)).replace(
        "@NNZ_OUT@", _c_array(nnz_out)).replace("@TOTAL_IN@", str(sum(nnz_in))).replace(
        "@TOTAL_OUT@", str(sum(nnz_out))).replace("@OUT_NAMES@", out_names)


def _makefile(name: str) -> str:
    return _MAKEFILE.replace("@NAME@", name).replace("@CFLAGS@", " ".join(CFLAGS))


def _testset_text(name: str, testset: np.ndarray) -> str:
    lines = [f"# test set of {name}: {testset.shape[0]} cases of {testset.shape[1]} input "
             "nonzeros", f"{testset.shape[0]} {testset.shape[1]}"]
    lines += [" ".join(f"{x:.17g}" for x in row) for row in testset]
    return "\n".join(lines) + "\n"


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


def _loop_note(method: str, options: Mapping[str, object]) -> str:
    if method == "rpi":
        return (" (each after the first skipped once done)" if options.get("early_exit")
                else " (branch-free: every call takes the same path)")
    if method in ("wls", "qp"):
        cap = options.get("max_iter" if method == "wls" else "finish_max_iter", 100)
        return f" (active-set iteration cap {cap}; iterations stop once converged)"
    return ""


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
        One of ``wpi``, ``rpi``, ``wls``, ``qp``.
    out_dir
        Output directory.
    float32
        Single-precision code.
    cases
        Size of the example's test set (:func:`allocation_cases`, seed 0).
    **options
        Passed to :func:`~allocation.casadi_allocators.allocation_function` (``gamma``,
        ``max_iter``, ...).

    Returns
    -------
    list of pathlib.Path
        The files written (see :func:`export_function`); the function is named
        ``<vehicle>_alloc_<method>`` (``alloc_<method>`` for a problem).
    """
    if method not in ALLOCATION_METHODS:
        raise ValueError(f"no generated code for allocation method {method!r}; choose one of "
                         f"{', '.join(ALLOCATION_METHODS)}")
    problem, prefix = _problem_of(vehicle_or_problem)
    fn = allocation_function(method, problem, float32=float32, name=f"{prefix}_{method}",
                             **options)
    k, m = problem.B.shape
    gamma = options.get("gamma", 1e6)
    lines = [
        f"Control allocation, method `{method}`: {_METHOD_TITLES[method]}"
        f"{_loop_note(method, options)}; "
        f"{_REFERENCES[method]} computes the same commands. {k} virtual axes "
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
    if method in ("wls", "qp"):
        lines.append(f"gamma = {gamma:.6g}, divided by the squared smallest nonzero singular "
                     "value of Wv B diag(l_c) over the working motors"
                     if options.get("normalize_gamma", True) else f"gamma = {gamma:.6g}")
    lines += ["```", ""]
    if float32:
        lines += ["Single precision: constants are rounded to `float` (so is the failure "
                  "threshold 1e-6) and the rank and multiplier tolerances are those of "
                  "`allocation.casadi_allocators.tolerances(float32=True)`."
                  + (" With gamma = 1e6, single precision does not resolve the trade-off "
                     "between error and effort for unattainable demands: a few in 1000 end "
                     "on another active set than in double precision, at a cost within 1e-5 "
                     "of the optimum (see `allocation.casadi_allocators.wls_function`)."
                     if method == "wls" else ""), ""]
    meaning = {**INPUT_DESCRIPTIONS, **OUTPUT_DESCRIPTIONS}
    testset = allocation_cases(problem, cases, seed=0, u_prev=method == "wls")
    return export_function(fn, out_dir, float32=float32, description="\n".join(lines),
                           arguments=meaning, testset=testset)


_MAKEFILE = """\
# Builds lib@NAME@.a and the test executable @NAME@_test (generated by rotorftc).
CC ?= cc
CFLAGS ?= @CFLAGS@
SANFLAGS ?= -std=c99 -O2 -g -Wall -Wextra -Werror \\
	-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
AR ?= ar

.PHONY: all clean sanitize bench

all: lib@NAME@.a @NAME@_test

@NAME@.o: @NAME@.c @NAME@.h
	$(CC) $(CFLAGS) -c -o $@ @NAME@.c

lib@NAME@.a: @NAME@.o
	$(AR) rcs $@ $^

@NAME@_test: main.c @NAME@.h lib@NAME@.a
	$(CC) $(CFLAGS) -o $@ main.c -L. -l@NAME@ -lm

@NAME@_test_sanitize: main.c @NAME@.c @NAME@.h
	$(CC) $(SANFLAGS) -o $@ main.c @NAME@.c -lm

sanitize: @NAME@_test_sanitize
	./@NAME@_test_sanitize > /dev/null

bench: @NAME@_test
	./@NAME@_test --bench

clean:
	rm -f @NAME@.o lib@NAME@.a @NAME@_test @NAME@_test_sanitize
"""

_MAIN_C = r"""/* Example and test harness of @NAME@ (generated by rotorftc).
 *
 *   @NAME@_test [--bench] [--reps N] [testset.txt]
 *
 * Evaluates @NAME@ on every case of the test set (default: testset.txt next to the
 * executable) and prints one line of outputs per case; with --bench it prints instead the
 * mean and the worst time per call over the cases, each case timed as the best of three
 * blocks of N calls (default 100) with clock_gettime(CLOCK_MONOTONIC). Exit status: 0, or 1
 * if a call failed, 2 on bad usage or input.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "@NAME@.h"

#define N_IN @N_IN@
#define N_OUT @N_OUT@
#define TOTAL_IN @TOTAL_IN@
#define TOTAL_OUT @TOTAL_OUT@
#define MAX_CASES 20000

static const int nnz_in[N_IN] = @NNZ_IN@;
static const int nnz_out[N_OUT] = @NNZ_OUT@;
static const char* out_names[N_OUT] = {@OUT_NAMES@};

/* All memory is static: the test set, the outputs and CasADi's work arrays. */
static casadi_real cases[MAX_CASES][TOTAL_IN];
static casadi_real outputs[TOTAL_OUT];
static const casadi_real* arg[@NAME@_SZ_ARG + 1];
static casadi_real* res[@NAME@_SZ_RES + 1];
static casadi_int iw[@NAME@_SZ_IW + 1];
static casadi_real w[@NAME@_SZ_W + 1];

static long read_cases(const char* path) {
  FILE* f = fopen(path, "r");
  char line[256] = "";
  long n = 0, width = 0, i, j;
  if (!f) {
    fprintf(stderr, "@NAME@_test: cannot open %s\n", path);
    return -1;
  }
  /* Skip comment lines, then "cases width". */
  while (fgets(line, sizeof line, f)) {
    if (line[0] != '#') break;
  }
  if (sscanf(line, "%ld %ld", &n, &width) != 2 || width != TOTAL_IN || n < 1 ||
      n > MAX_CASES) {
    fprintf(stderr, "@NAME@_test: %s: expected a header '<cases> %d'\n", path, TOTAL_IN);
    fclose(f);
    return -1;
  }
  for (i = 0; i < n; ++i) {
    for (j = 0; j < TOTAL_IN; ++j) {
      double x;
      if (fscanf(f, "%lf", &x) != 1) {
        fprintf(stderr, "@NAME@_test: %s: case %ld is incomplete\n", path, i + 1);
        fclose(f);
        return -1;
      }
      cases[i][j] = (casadi_real) x;
    }
  }
  fclose(f);
  return n;
}

static void bind(const casadi_real* input) {
  int i, offset = 0;
  for (i = 0; i < N_IN; ++i) {
    arg[i] = input + offset;
    offset += nnz_in[i];
  }
  offset = 0;
  for (i = 0; i < N_OUT; ++i) {
    res[i] = outputs + offset;
    offset += nnz_out[i];
  }
}

static double now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return 1e9 * (double) t.tv_sec + (double) t.tv_nsec;
}

int main(int argc, char** argv) {
  char default_path[4096];
  const char* path = 0;
  int bench = 0, failed = 0, mem, i;
  long reps = 100, n, c, r;
  for (i = 1; i < argc; ++i) {
    if (strcmp(argv[i], "--bench") == 0) {
      bench = 1;
    } else if (strcmp(argv[i], "--reps") == 0 && i + 1 < argc) {
      reps = strtol(argv[++i], 0, 10);
      if (reps < 1) reps = 1;
    } else if (argv[i][0] == '-') {
      fprintf(stderr, "usage: %s [--bench] [--reps N] [testset.txt]\n", argv[0]);
      return 2;
    } else {
      path = argv[i];
    }
  }
  if (!path) {
    /* testset.txt in the directory of the executable. */
    const char* slash = strrchr(argv[0], '/');
    size_t dir = slash ? (size_t) (slash - argv[0]) + 1 : 0;
    if (dir + sizeof "testset.txt" > sizeof default_path) return 2;
    memcpy(default_path, argv[0], dir);
    strcpy(default_path + dir, "testset.txt");
    path = default_path;
  }
  n = read_cases(path);
  if (n < 0) return 2;

  @NAME@_incref();
  mem = @NAME@_checkout();
  if (!bench) {
    for (c = 0; c < n; ++c) {
      int k, j, offset = 0;
      bind(cases[c]);
      if (@NAME@(arg, res, iw, w, mem)) {
        printf("case %ld: failed\n", c + 1);
        ++failed;
        continue;
      }
      printf("case %ld:", c + 1);
      for (k = 0; k < N_OUT; ++k) {
        printf(" %s", out_names[k]);
        for (j = 0; j < nnz_out[k]; ++j) printf(" %.17g", (double) outputs[offset + j]);
        offset += nnz_out[k];
        fputs(k + 1 < N_OUT ? " |" : "\n", stdout);
      }
    }
  } else {
    double total = 0.0, worst = 0.0, checksum = 0.0;
    long worst_case = 0;
    bind(cases[0]);
    for (r = 0; r < 1000; ++r) failed |= @NAME@(arg, res, iw, w, mem) != 0;  /* warm-up */
    for (c = 0; c < n; ++c) {
      double per_call = 0.0;
      int block;
      bind(cases[c]);
      /* Best of three blocks of calls: interrupts and preemption inflate single blocks. */
      for (block = 0; block < 3; ++block) {
        double t0 = now_ns(), t;
        for (r = 0; r < reps; ++r) failed += @NAME@(arg, res, iw, w, mem) != 0;
        t = (now_ns() - t0) / (double) reps;
        if (block == 0 || t < per_call) per_call = t;
      }
      total += per_call;
      if (per_call > worst) {
        worst = per_call;
        worst_case = c + 1;
      }
      for (i = 0; i < TOTAL_OUT; ++i) checksum += (double) outputs[i];
    }
    printf("@NAME@: %ld cases x %ld calls: mean %.1f ns/call, worst %.1f ns/call "
           "(case %ld), checksum %.17g\n", n, reps, total / (double) n, worst, worst_case,
           checksum);
  }
  @NAME@_release(mem);
  @NAME@_decref();
  if (failed) fprintf(stderr, "@NAME@_test: %d failed call(s)\n", failed);
  return failed ? 1 : 0;
}
"""
