"""Exporting CasADi functions as standalone C packages for a flight computer.

:func:`export_function` turns any :class:`casadi.Function` of the project (allocators, control
laws, models) into a directory that builds without CasADi: ``<name>.c`` and ``<name>.h`` (C99,
no heap allocation), a README stating the call signature and the meaning of every argument, and
optionally an example ``main.c`` with a ``Makefile`` (templates in ``templates/``) that builds
``lib<name>.a``, a test executable that evaluates ``testset.txt`` (``--bench`` for the mean and
worst time per call) and a sanitizer build. The code compiles with ``gcc -std=c99 -Wall
-Wextra -Werror``: CasADi gives every function the signature ``(arg, res, iw, w, mem)`` used or
not, so the source starts with a pragma that silences ``-Wunused-parameter`` in that file only
(:data:`UNUSED_PARAMETER_PRAGMA`; a test checks it hides nothing else). At ``-O1`` GCC 12
reports a spurious ``-Wmaybe-uninitialized`` inside CasADi's qrqp runtime; the Makefile uses
``-O2``.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from .files import atomic_write_text
from .options import code_generator, render_template
from .runtime import compile_function

__all__ = ["CFLAGS", "UNUSED_PARAMETER_PRAGMA", "export_function", "generate_c_source"]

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

def generate_c_source(fn: ca.Function, *, float32: bool = False,
                      companions: Sequence[ca.Function] = ()) -> dict[str, str]:
    """The C source and header CasADi generates for ``fn``.

    Parameters
    ----------
    fn
        Any code-generatable CasADi function.
    float32
        ``casadi_real`` is ``float`` instead of ``double``.
    companions
        Further functions generated into the same source and header (named by ``fn``).

    Returns
    -------
    dict
        ``{"<name>.c": source, "<name>.h": header}``.
    """
    name = fn.name()
    cg = code_generator(name, float32=float32, with_header=True)
    cg.add(fn)
    for companion in companions:
        cg.add(companion)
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
    companions: Sequence[ca.Function] = (),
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
    companions
        Further functions in the same source and header, each with its call and argument
        tables in the README (for example the health stage of a split allocator, whose
        output is an input of ``fn``); the example executable tests and times ``fn``.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = fn.name()
    written = []
    for file_name, text in generate_c_source(fn, float32=float32,
                                             companions=companions).items():
        written.append(atomic_write_text(out / file_name, text))
    written.append(atomic_write_text(out / "README.md",
                          _readme(fn, float32, description, dict(arguments or {}), example,
                                  companions)))
    if example:
        if testset is None:
            testset = np.random.default_rng(0).uniform(-1.0, 1.0, (100, fn.nnz_in()))
        testset = np.asarray(testset, dtype=float)
        if testset.ndim != 2 or testset.shape[1] != fn.nnz_in():
            raise ValueError(f"testset must have shape (cases, {fn.nnz_in()}), "
                             f"got {testset.shape}")
        written.append(atomic_write_text(out / "main.c", _main_c(fn)))
        written.append(atomic_write_text(out / "Makefile", _makefile(name)))
        expected = _expected_outputs(fn, testset, float32)
        written.append(atomic_write_text(out / "testset.txt",
                                         _testset_text(name, testset, expected)))
    return written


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


def _companion_section(fn: ca.Function, header: str, arguments: Mapping[str, str]
                       ) -> list[str]:
    """The README section of a further function of the same code: its call, arguments and
    work sizes."""
    name = fn.name()
    signature = ", ".join(fn.name_in())
    results = ", ".join(fn.name_out())
    return [
        f"## Also in this code: `{name}`",
        "",
        f"`{name}({signature}) -> ({results})`, declared in `{header}.h` and called as "
        f"`{header}` is (its own `{name}_SZ_ARG`, `{name}_SZ_RES`, `{name}_SZ_IW` = "
        f"{fn.sz_iw()}, `{name}_SZ_W` = {fn.sz_w()}, `{name}_checkout`/`{name}_release`).",
        "",
        "### Inputs",
        "",
        *_argument_table(fn.name_in(), [fn.sparsity_in(i) for i in range(fn.n_in())],
                         arguments),
        "",
        "### Outputs",
        "",
        *_argument_table(fn.name_out(), [fn.sparsity_out(i) for i in range(fn.n_out())],
                         arguments),
        "",
    ]


def _readme(fn: ca.Function, float32: bool, description: str, arguments: dict[str, str],
            example: bool, companions: Sequence[ca.Function] = ()) -> str:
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
    for companion in companions:
        text += _companion_section(companion, name, arguments)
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
            "input table, then the outputs this code computed on this machine when it was "
            "generated (all output nonzeros in order; `nan` where the call failed); the "
            "executable checks its own outputs against them and exits with 1 if any differs, "
            "so a port to another compiler or target can be verified. The executable looks for "
            "it next to itself unless a path is given. "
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
    return render_template("main.c.in", {
        "NAME": name, "N_IN": fn.n_in(), "N_OUT": fn.n_out(), "NNZ_IN": _c_array(nnz_in),
        "NNZ_OUT": _c_array(nnz_out), "TOTAL_IN": sum(nnz_in), "TOTAL_OUT": sum(nnz_out),
        "OUT_NAMES": out_names,
    })


def _makefile(name: str) -> str:
    return render_template("Makefile.in", {"NAME": name, "CFLAGS": " ".join(CFLAGS)})


def _expected_outputs(fn: ca.Function, testset: np.ndarray, float32: bool) -> np.ndarray | None:
    """Outputs of ``fn`` on each case, from the same C compiled for this machine (NaN rows for
    calls that fail); None in single precision without a compiler."""
    try:
        compiled = compile_function(fn, float32=float32)
    except RuntimeError:
        return None
    rows = np.full((testset.shape[0], fn.nnz_out()), np.nan)
    for i, case in enumerate(testset):
        try:
            rows[i] = compiled.call_flat(case)
        except RuntimeError:
            pass  # the call is expected to fail: NaN row
    return rows


def _testset_text(name: str, testset: np.ndarray, expected: np.ndarray | None) -> str:
    n_out = 0 if expected is None else expected.shape[1]
    lines = [f"# test set of {name}: {testset.shape[0]} cases of {testset.shape[1]} input "
             "nonzeros" + (f", each followed by its {n_out} expected output nonzeros"
                           if n_out else ""),
             f"{testset.shape[0]} {testset.shape[1]} {n_out}"]
    for i, row in enumerate(testset):
        values = [f"{x:.17g}" for x in row]
        if expected is not None:
            values += ["nan" if not np.isfinite(x) else f"{x:.17g}" for x in expected[i]]
        lines.append(" ".join(values))
    return "\n".join(lines) + "\n"


