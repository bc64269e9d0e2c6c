"""Generated C allocators against the Python allocators; the generated code and its build.

The compiled functions are those of :class:`allocation.compiled_allocator.CompiledAllocator`
(built once, cached like every compiled function). The references are the Python allocators
on the same problem; for the QP it is :class:`~allocation.wls.WLSActiveSet`, the exact optimum
of the same problem (``QPAllocator`` with OSQP agrees with it only to ~1e-6).

Ill-posed cases. When the demand is unattainable and the motors left free at the optimum have
a rank-deficient effectiveness (3 free motors of 4 axes, or coaxial pairs), the optimum along
the null space of the free effectiveness is set by the effort term against an error term about
``gamma_eff = 3e6`` times larger. Rounding of the data then moves the exact optimum itself by up
to ``~eps gamma_eff |error| |B|``: the Python active set is up to 5e-9 from the exact optimum
of its (rational) data there (see :func:`ill_posed`), so the two float64 implementations agree
to 1e-8, not 1e-9, on those cases (3 % of the test set, of which a few in 1000 differ by more
than 1e-9). In single precision ``eps gamma_eff ~ 0.2``: whenever the demand is unattainable,
the multipliers of the bounds held by the effort term are resolved only to
``~eps gamma_eff |A| |error|``, and on a few cases in 1000 the active set found differs; the
commands then differ by up to 0.4 of the range at a cost within 1e-5 of the optimum, and only
the cost is compared.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from allocation import AllocationProblem, make_allocator
from allocation.codegen import allocation_cases, generate_allocation_code
from allocation.compiled_allocator import CompiledAllocator
from allocation.qp import qp_function
from allocation.registry import CASADI_METHODS, allocation_function
from allocation.rules import error_weight
from codegen import CFLAGS, UNUSED_PARAMETER_PRAGMA, compile_function, generate_c_source
from models.vehicle import coaxial_octorotor_vehicle, qball_x4
from studies.cli import main as cli_main
from tests.codegen.harness import parse_harness_output

METHODS = ("wpi", "rpi", "wls", "qp")
COMPILER = shutil.which("gcc") or shutil.which("cc")
needs_compiler = pytest.mark.skipif(COMPILER is None, reason="no C compiler (gcc or cc)")
needs_make = pytest.mark.skipif(COMPILER is None or shutil.which("make") is None,
                                reason="no C compiler or no make")


@pytest.fixture(scope="module")
def octo() -> AllocationProblem:
    return AllocationProblem(coaxial_octorotor_vehicle().effectiveness, 0.0, 1.0)


@pytest.fixture(scope="module")
def compiled(octo):
    """One compiled allocator per method (double precision)."""
    if COMPILER is None:
        pytest.skip("no C compiler (gcc or cc)")
    return {method: CompiledAllocator(octo, method=method) for method in METHODS}


def split(x: np.ndarray, k: int, m: int) -> tuple[np.ndarray, ...]:
    """``(v, l_c, umin, umax, u_prev or None)`` of a test-set row."""
    u_prev = x[k + 3 * m:] if x.size > k + 3 * m else None
    return x[:k], x[k:k + m], x[k + m:k + 2 * m], x[k + 2 * m:k + 3 * m], u_prev


def python_reference(base: AllocationProblem, method: str, x: np.ndarray):
    """The Python allocator's result for a test-set row (WLS for the QP)."""
    k, m = base.B.shape
    v, l_c, umin, umax, u_prev = split(x, k, m)
    problem = AllocationProblem(base.B, umin, umax, health=l_c, Wv=base.Wv, Wu=base.Wu,
                                u_pref=base.u_pref)
    return make_allocator("wls" if method == "qp" else method, problem).allocate(v, u_prev)


def ill_posed(base: AllocationProblem, x: np.ndarray, u: np.ndarray, status: str) -> bool:
    """Unattainable demand with dependent columns in the effectiveness of the free motors at
    the optimum ``u`` (see the module docstring)."""
    k, m = base.B.shape
    _, l_c, umin, umax, _ = split(x, k, m)
    free = (u > umin + 1e-9) & (u < umax - 1e-9) & (l_c >= 1e-6)
    if status != "infeasible_demand":
        return False
    if not free.any():
        return False
    sv = np.linalg.svd((base.B * l_c)[:, free], compute_uv=False)
    return int((sv > 1e-9 * sv[0]).sum()) < int(free.sum())


def wls_cost(base: AllocationProblem, x: np.ndarray, u: np.ndarray) -> float:
    """The (normalised-gamma) WLS cost of ``u`` for a test-set row, in double precision."""
    k, m = base.B.shape
    v, l_c, *_ = split(x, k, m)
    B_eff = base.B * l_c
    gamma = error_weight(1e6, base.Wv @ B_eff, l_c >= 1e-6, True)
    Wu = base.effective_Wu(l_c)
    return float(np.sum((Wu @ (u - base.u_pref)) ** 2)
                 + gamma * np.sum((base.Wv @ (B_eff @ u - v)) ** 2))


# ---------------------------------------------------------------------------------------------
# Accuracy: double precision.
# ---------------------------------------------------------------------------------------------

@needs_compiler
@pytest.mark.parametrize("method", METHODS)
def test_generated_allocator_equals_python_on_1000_octorotor_problems(method, octo, compiled):
    """1000 cases: attainable, saturating and unattainable demands, degraded and failed motors,
    rate-limit windows; commands to 1e-9 (1e-8 on ill-posed cases) and the same iterations."""
    allocator = compiled[method]
    cases = allocation_cases(octo, 1000, seed=1, u_prev=method == "wls")
    k, m = octo.B.shape
    worst = worst_ill = 0.0
    statuses = set()
    n_failed = n_ill = 0
    for x in cases:
        v, l_c, umin, umax, u_prev = split(x, k, m)
        ref = python_reference(octo, method, x)
        u, v_achieved, iterations, converged = allocator.evaluate(v, l_c, umin, umax, u_prev)
        statuses.add(ref.status)
        n_failed += int(not l_c.all())
        assert converged
        np.testing.assert_allclose(v_achieved, (octo.B * l_c) @ u, atol=1e-12)
        assert np.all(u >= umin - 1e-15) and np.all(u <= umax + 1e-15)
        error = float(np.abs(u - ref.u).max())
        if ill_posed(octo, x, ref.u, ref.status):
            n_ill += 1
            worst_ill = max(worst_ill, error)
        else:
            worst = max(worst, error)
        if method != "qp":
            assert iterations == ref.iterations
    assert worst <= 1e-9
    assert worst_ill <= 1e-8
    assert n_ill <= 60
    assert n_failed >= 200
    expected = {"optimal", "infeasible_demand"} if method in ("wls", "qp") \
        else {"optimal", "saturated"}
    assert expected <= statuses


@needs_compiler
def test_early_exit_redistribution_equals_the_branch_free_one(octo, compiled):
    early = CompiledAllocator(octo, method="rpi", early_exit=True)
    k, m = octo.B.shape
    for x in allocation_cases(octo, 300, seed=2):
        a = compiled["rpi"].evaluate(*split(x, k, m))
        b = early.evaluate(*split(x, k, m))
        np.testing.assert_array_equal(a[0], b[0])
        assert a[2] == b[2]


@pytest.mark.parametrize("method", METHODS)
def test_general_weights_and_sizes_match_python(method):
    """Random k x m problems (k 1..4, m 4..8) with full Wv, Wu and u_pref, evaluated by CasADi's
    virtual machine (the same expressions as the generated code)."""
    rng = np.random.default_rng(7)
    worst = 0.0
    for trial in range(25):
        k, m = int(rng.integers(1, 5)), int(rng.integers(4, 9))
        B = rng.normal(size=(k, m)) * rng.uniform(0.5, 5.0)
        umin = rng.uniform(-1.0, 0.0, m)
        umax = umin + rng.uniform(0.2, 2.0, m)
        Wv = np.diag(rng.uniform(0.5, 2.0, k)) + 0.2 * rng.normal(size=(k, k))
        Wu = np.diag(rng.uniform(0.5, 2.0, m)) + 0.2 * rng.normal(size=(m, m))
        u_pref = rng.uniform(umin, umax)
        l_c = np.ones(m)
        if trial % 2:
            l_c = rng.uniform(0.3, 1.0, m)
            l_c[rng.integers(m)] = 0.0
        v = (B * l_c) @ rng.uniform(umin, umax) + rng.normal(size=k) * (0.0, 0.3, 3.0)[trial % 3]
        base = AllocationProblem(B, umin, umax, Wv=Wv, Wu=Wu, u_pref=u_pref)
        fn = allocation_function(method, base)
        args = [v, l_c, umin, umax] + ([0.5 * (umin + umax)] if method == "wls" else [])
        u = np.array(fn(*args)[0]).ravel()
        problem = AllocationProblem(B, umin, umax, Wv=Wv, Wu=Wu, u_pref=u_pref, health=l_c)
        ref = make_allocator("wls" if method == "qp" else method, problem).allocate(v)
        worst = max(worst, float(np.abs(u - ref.u).max()))
    assert worst <= 1e-9


# ---------------------------------------------------------------------------------------------
# Accuracy: single precision.
# ---------------------------------------------------------------------------------------------

def _float32_sweep(octo: AllocationProblem, method: str, n: int) -> None:
    allocator = CompiledAllocator(octo, method=method, float32=True)
    k, m = octo.B.shape
    worst = 0.0
    unresolved = 0
    for x in allocation_cases(octo, n, seed=3, u_prev=method == "wls"):
        v, l_c, umin, umax, u_prev = split(x, k, m)
        ref = python_reference(octo, method, x)
        u = allocator.evaluate(v, l_c, umin, umax, u_prev)[0]
        assert np.all(u >= umin - 1e-6) and np.all(u <= umax + 1e-6)
        error = float(np.abs(u - ref.u).max() / np.max(umax - umin))
        if method == "wls" and ref.status == "infeasible_demand" and error > 1e-4:
            # Not resolved in single precision (see the module docstring): the cost is.
            unresolved += 1
            assert wls_cost(octo, x, u) <= wls_cost(octo, x, ref.u) * (1 + 1e-4)
            continue
        worst = max(worst, error)
    assert worst <= 1e-4
    assert unresolved <= n // 100


@needs_compiler
@pytest.mark.parametrize("method", ["wpi", "wls"])
def test_float32_smoke(method, octo):
    _float32_sweep(octo, method, 200)


@pytest.mark.slow
@needs_compiler
@pytest.mark.parametrize("method", ["wpi", "rpi", "wls"])
def test_float32_matches_python_to_1e_4_of_the_range_on_1000_problems(method, octo):
    _float32_sweep(octo, method, 1000)


def test_float32_qp_is_refused(octo):
    with pytest.raises(ValueError, match="single precision"):
        qp_function(octo.B, float32=True)


# ---------------------------------------------------------------------------------------------
# The allocator interface.
# ---------------------------------------------------------------------------------------------

@needs_compiler
@pytest.mark.parametrize("method", METHODS)
def test_compiled_allocator_behaves_as_the_python_one(method, octo, compiled):
    allocator = compiled[method]
    python = make_allocator("wls" if method == "qp" else method,
                            AllocationProblem(octo.B, 0.0, 1.0))
    hover = np.array([1.7 * 9.8, 0.0, 0.0, 0.0])
    u_prev = None
    for health in (np.ones(8), np.array([0, 1, 1, 1, 0.6, 1, 1, 1.0]),
                   np.array([0, 1, 1, 1, 0, 1, 1, 1.0])):
        allocator.set_health(health)
        python.set_health(health)
        for v in (hover, hover + np.array([0, 0.3, -0.2, 0.05]),
                  4 * hover + np.array([0, 3, 3, 1])):
            result = allocator.allocate(v, u_prev)
            expected = python.allocate(v, u_prev)
            np.testing.assert_allclose(result.u, expected.u, atol=1e-9)
            assert result.status == expected.status
            assert not result.saturated[health == 0].any()
            u_prev = result.u
    bad = allocator.allocate(np.array([np.nan, 0, 0, 0]), u_prev)
    assert bad.status == "invalid_input"
    np.testing.assert_array_equal(bad.u, u_prev)
    with pytest.raises(ValueError, match="motor 2"):
        allocator.set_health([1, 2, 1, 1, 1, 1, 1, 1])
    described = allocator.describe()
    assert described["method"] == method and described["library"]
    allocator.set_health(np.ones(8))


def test_unknown_method_is_refused(octo):
    with pytest.raises(ValueError, match="sls"):
        CompiledAllocator(octo, method="sls")


# ---------------------------------------------------------------------------------------------
# The generated code.
# ---------------------------------------------------------------------------------------------

_DEFINITION = re.compile(r"^[A-Za-z_][\w \t\*]*?\b([A-Za-z_]\w*)\s*\(([^;{}]*?)\)\s*\{", re.M)
_CALL = re.compile(r"\b([A-Za-z_]\w*)\s*\(")
_HEAP = {"malloc", "calloc", "realloc", "free", "aligned_alloc"}


def c_functions(source: str) -> dict[str, str]:
    """Name -> body of each function defined at file scope in a C source."""
    functions = {}
    pos = 0
    while (match := _DEFINITION.search(source, pos)) is not None:
        depth, i = 0, match.end() - 1
        while True:
            depth += {"{": 1, "}": -1}.get(source[i], 0)
            i += 1
            if depth == 0:
                break
        functions[match.group(1)] = source[match.end():i - 1]
        pos = i
    return functions


def call_graph_from(entries: list[str], functions: dict[str, str]) -> set[str]:
    """The defined functions reachable from ``entries``."""
    seen, todo = set(), list(entries)
    while todo:
        name = todo.pop()
        if name in seen or name not in functions:
            continue
        seen.add(name)
        todo.extend(_CALL.findall(functions[name]))
    return seen


@pytest.mark.parametrize("method", METHODS)
def test_no_heap_allocation_in_the_evaluation_call_graph(method, octo):
    """The evaluation (and checkout/release) call graph of the generated source calls no
    allocator; CasADi 3.8 in fact emits no malloc/free anywhere in these files."""
    name = f"alloc_{method}"
    source = generate_c_source(allocation_function(method, octo))[f"{name}.c"]
    functions = c_functions(source)
    assert name in functions and len(functions) > 5
    entries = [name, f"{name}_checkout", f"{name}_release", f"{name}_incref", f"{name}_decref"]
    reachable = call_graph_from(entries, functions)
    assert len(reachable) >= 2
    for function in reachable:
        called = set(_CALL.findall(functions[function]))
        assert not called & _HEAP, f"{function} calls {called & _HEAP}"
    assert not set(_CALL.findall(source)) & _HEAP


def test_call_graph_scanner_finds_a_planted_malloc():
    source = ("static int helper(int n) {\n  void* p = malloc(n);\n  free(p);\n  return 0;\n}\n"
              "int entry(const double** arg) {\n  if (arg) { return helper(1); }\n  return 0;\n}\n"
              "void unused(void) {\n  free(0);\n}\n")
    functions = c_functions(source)
    assert set(functions) == {"helper", "entry", "unused"}
    assert call_graph_from(["entry"], functions) == {"entry", "helper"}


def _compile(path: Path, flags: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([COMPILER, *flags, "-c", str(path), "-o", str(path.with_suffix(".o"))],
                          capture_output=True, text=True, check=False)


def _strict_compile_check(method: str, problem: AllocationProblem, tmp_path: Path,
                          float32: bool = False) -> None:
    fn = allocation_function(method, problem, float32=float32)
    for file_name, text in generate_c_source(fn, float32=float32).items():
        (tmp_path / file_name).write_text(text)
    source = tmp_path / f"{fn.name()}.c"
    strict = _compile(source, list(CFLAGS))
    assert strict.returncode == 0, strict.stderr
    assert "-Wno-unused-parameter" not in CFLAGS
    # Without the pragma the only warnings are unused parameters of CasADi's function
    # signatures: the pragma is needed, and it hides nothing else.
    bare = source.with_name("bare.c")
    bare.write_text(source.read_text().replace(UNUSED_PARAMETER_PRAGMA, ""))
    flags = [f for f in CFLAGS if f != "-Werror"]
    warnings = re.findall(r"\[(-W[\w-]+)\]", _compile(bare, flags).stderr)
    assert warnings and set(warnings) == {"-Wunused-parameter"}


@needs_compiler
def test_generated_code_compiles_with_strict_warnings_smoke(octo, tmp_path):
    _strict_compile_check("wpi", octo, tmp_path)


@pytest.mark.slow
@needs_compiler
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("float32", [False, True])
def test_generated_code_compiles_with_strict_warnings(method, float32, octo, tmp_path):
    if float32 and method == "qp":
        pytest.skip("no single-precision QP")
    _strict_compile_check(method, octo, tmp_path, float32)


@needs_make
def test_cli_writes_the_files_and_the_example_builds_runs_and_benchmarks(tmp_path, octo, capsys):
    out = tmp_path / "wpi"
    assert cli_main(["codegen", "allocation", "--vehicle", "octorotor", "--method", "wpi",
                     "--out", str(out)]) == 0
    name = "octorotor_alloc_wpi"
    printed = capsys.readouterr().out.split()
    expected = {f"{name}.c", f"{name}.h", "README.md", "main.c", "Makefile", "testset.txt"}
    assert {Path(p).name for p in printed} == expected
    assert {p.name for p in out.iterdir()} == expected
    readme = (out / "README.md").read_text()
    for word in ("l_c", "umin", "umax", "v_achieved", "motor j", "column-major",
                 "-Wunused-parameter"):
        assert word in readme
    subprocess.run(["make", "-s", "-C", str(out)], check=True, capture_output=True)
    assert (out / f"lib{name}.a").exists()
    bench = subprocess.run([str(out / f"{name}_test"), "--bench", "--reps", "3"],
                           capture_output=True, text=True, check=True).stdout
    assert re.search(r"mean [\d.]+ ns/call, worst [\d.]+ ns/call", bench)
    # The standalone build computes what Python does, case by case.
    run = subprocess.run([str(out / f"{name}_test")], capture_output=True, text=True,
                         check=True).stdout
    results = parse_harness_output(run, ["u", "v_achieved", "iterations", "converged"])
    cases = allocation_cases(octo, 1000, seed=0)
    assert len(results) == len(cases) == 1000
    for x, result in zip(cases, results, strict=True):
        np.testing.assert_allclose(result["u"], python_reference(octo, "wpi", x).u, atol=1e-9)


def sanitizer_available(tmp_path: Path) -> str | None:
    """None if ``-fsanitize=address,undefined`` programs build and run, else the reason."""
    if COMPILER is None:
        return "no C compiler"
    probe = tmp_path / "probe.c"
    probe.write_text("#include <stdio.h>\nint main(void) { puts(\"ok\"); return 0; }\n")
    exe = tmp_path / "probe"
    built = subprocess.run([COMPILER, "-fsanitize=address,undefined", str(probe), "-o",
                            str(exe)], capture_output=True, text=True, check=False)
    if built.returncode != 0:
        return f"sanitizer runtime missing: {built.stderr.strip()[:200]}"
    ran = subprocess.run([str(exe)], capture_output=True, text=True, check=False)
    return None if ran.returncode == 0 else f"sanitized programs do not run: {ran.stderr[:200]}"


@pytest.mark.slow
@needs_make
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("vehicle", ["octorotor", "qball_x4"])
def test_example_runs_clean_under_address_and_undefined_sanitizers(method, vehicle, tmp_path):
    reason = sanitizer_available(tmp_path)
    if reason:
        pytest.skip(reason)
    builder = {"octorotor": coaxial_octorotor_vehicle, "qball_x4": qball_x4}[vehicle]
    out = tmp_path / method
    generate_allocation_code(builder(), method, out)
    run = subprocess.run(["make", "-s", "-C", str(out), "sanitize"], capture_output=True,
                         text=True, check=False)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "runtime error" not in run.stderr and "AddressSanitizer" not in run.stderr


@needs_make
def test_the_example_checks_its_outputs_against_the_test_set_and_fails_on_a_difference(
        tmp_path, octo):
    out = tmp_path / "rpi"
    generate_allocation_code(octo, "rpi", out, cases=50)
    subprocess.run(["make", "-s", "-C", str(out)], check=True, capture_output=True)
    (exe,) = [str(p) for p in out.glob("*rpi_test")]
    good = subprocess.run([exe], capture_output=True, text=True, check=False)
    assert good.returncode == 0, good.stderr
    assert "50 cases checked against the expected outputs: 0 differ" in good.stderr
    lines = (out / "testset.txt").read_text().splitlines()
    assert lines[1].split() == ["50", str(4 + 3 * 8), str(8 + 4 + 2)]
    # Change one expected command of case 3: the program must notice.
    tokens = lines[4].split()
    tokens[4 + 3 * 8] = repr(float(tokens[4 + 3 * 8]) + 1e-3)
    lines[4] = " ".join(tokens)
    (out / "bad.txt").write_text("\n".join(lines) + "\n")
    bad = subprocess.run([exe, str(out / "bad.txt")], capture_output=True, text=True,
                         check=False)
    assert bad.returncode == 1
    assert "case 3, output nonzero 0" in bad.stderr
    assert "1 differ" in bad.stderr


@pytest.mark.parametrize("method", CASADI_METHODS)
@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_generated_code_holds_a_finite_command_for_non_finite_input(method, value, octo):
    """Every method with a CasADi form, each of its inputs made non-finite in turn; ``octo`` is
    the octorotor's AllocationProblem on [0, 1]."""
    fn = compile_function(allocation_function(method, octo, name=f"guard_{method}"))
    names = list(fn.name_in)
    good = {"v": np.array([16.66, 0.0, 0.1, 0.0]), "l_c": np.ones(8), "umin": np.zeros(8),
            "umax": np.ones(8), "u_prev": np.full(8, 0.4)}
    for bad in ("v", "l_c", "umin", "u_prev"):
        if bad not in names:
            continue
        args = {**good, bad: good[bad].copy()}
        args[bad][0] = value
        u, v_achieved, iterations, converged = fn(*[args[n] for n in names])
        assert np.all(np.isfinite(u)) and np.all(np.isfinite(v_achieved))
        assert np.all((u >= 0.0) & (u <= 1.0))
        assert converged[0] == 0 and iterations[0] == -1
        # The hold command: u_prev where it is an input and finite, else the midpoint.
        if bad == "u_prev":  # entry by entry: the bad entry falls back to the midpoint
            np.testing.assert_array_equal(u, [0.5, *[0.4] * 7])
        elif "u_prev" in names:
            np.testing.assert_array_equal(u, np.full(8, 0.4))
        elif bad != "umin":
            np.testing.assert_array_equal(u, np.full(8, 0.5))


@needs_make
def test_the_health_stage_package_computes_the_whole_function_bit_for_bit(tmp_path, octo):
    # Issue 20: the gamma normalisation off the per-period path. The split package's C (its
    # health stage, then the call) must give the whole package's outputs exactly.
    whole, split = tmp_path / "whole", tmp_path / "split"
    generate_allocation_code(coaxial_octorotor_vehicle(), "wls", whole, cases=200)
    written = generate_allocation_code(coaxial_octorotor_vehicle(), "wls", split, cases=200,
                                       health_stage=True)
    name = "octorotor_alloc_wls"
    assert {p.name for p in written} == {f"{name}_call.c", f"{name}_call.h", "README.md",
                                         "main.c", "Makefile", "testset.txt"}
    header = (split / f"{name}_call.h").read_text()
    assert f"int {name}_health(" in header and f"int {name}_call(" in header
    readme = (split / "README.md").read_text()
    assert f"Also in this code: `{name}_health`" in readme and "bit for bit" in readme

    def expected(folder: Path, n_in: int) -> tuple[np.ndarray, np.ndarray]:
        rows = np.array([[float(t) for t in line.split()]
                         for line in (folder / "testset.txt").read_text().splitlines()[2:]])
        return rows[:, :n_in], rows[:, n_in:]

    k, m = octo.B.shape
    whole_in, whole_out = expected(whole, k + 4 * m)
    split_in, split_out = expected(split, k + 4 * m + 1)
    np.testing.assert_array_equal(split_in[:, :-1], whole_in)
    np.testing.assert_array_equal(split_out, whole_out)  # computed by each package's own C
    # gamma of each case is the stage's, the normalised weight of its health.
    for x, gamma in zip(split_in[:5], split_in[:5, -1], strict=True):
        healthy = x[k:k + m] >= 1e-6
        assert gamma == pytest.approx(error_weight(1e6, octo.Wv @ (octo.B * x[k:k + m]),
                                                   healthy, True), rel=1e-12)
    for folder in (whole, split):
        subprocess.run(["make", "-s", "-C", str(folder)], check=True, capture_output=True)
    ran = subprocess.run([str(split / f"{name}_call_test")], capture_output=True, text=True,
                         check=False)
    assert ran.returncode == 0 and "200 cases checked against the expected outputs: 0 differ" \
        in ran.stderr


def test_the_health_stage_is_refused_for_a_method_whose_form_does_not_split(tmp_path, octo,
                                                                            capsys):
    with pytest.raises(ValueError, match="'rpi' has no health stage"):
        generate_allocation_code(octo, "rpi", tmp_path / "x", health_stage=True)
    assert cli_main(["codegen", "allocation", "--method", "rpi", "--health-stage", "--out",
                     str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["rotorftc: --health-stage needs a method whose form splits at the health "
                   "(wls), got 'rpi'"]
    assert not (tmp_path / "y").exists()
