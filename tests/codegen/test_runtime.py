"""Tests for codegen.runtime: generated C vs CasADi's VM, caching, fallback, input checks."""

from __future__ import annotations

import os
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor

import casadi as ca
import numpy as np
import pytest

from codegen import (
    CompiledFunction,
    VirtualMachineFunction,
    compile_function,
    to_numpy_output,
)


def _sx_multi() -> ca.Function:
    """SX function, several vector inputs/outputs, a scalar and a matrix-valued output."""
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 3)
    p = ca.SX.sym("p")
    m = ca.SX.sym("M", 2, 4)
    xdot = ca.vertcat(
        x[1] * ca.cos(x[2]) + u[0],
        -p * ca.sin(x[0]) + u[1] * x[3],
        ca.exp(-(x[2] ** 2)) * u[2],
        ca.tanh(x[3]) - ca.sqrt(1 + x[0] ** 2),
    )
    outer = ca.mtimes(x, u.T)  # 4x3 matrix output
    return ca.Function(
        "sx_multi",
        [x, u, p, m],
        [xdot, ca.dot(x, x) * p, outer, ca.mtimes(m, x), m.T],
        ["x", "u", "p", "M"],
        ["xdot", "energy", "outer", "Mx", "Mt"],
    )


def _mx_linear() -> ca.Function:
    """MX function with an SX-function call node, mtimes and a small linear solve."""
    z = ca.SX.sym("z", 3)
    inner = ca.Function("inner_fn", [z], [ca.sin(z) * ca.cos(z[0]) + z**2])
    a = ca.MX.sym("A", 3, 3)
    b = ca.MX.sym("b", 3)
    return ca.Function(
        "mx_linear",
        [a, b],
        [ca.solve(a, b), ca.mtimes(a, inner(b)), ca.mtimes(a.T, a)],
        ["A", "b"],
        ["x", "y", "AtA"],
    )


def _sparse_jac() -> ca.Function:
    """Jacobian with structural zeros (sparse output) plus a sparse (lower-triangular) input."""
    x = ca.SX.sym("x", 4)
    ell = ca.SX.sym("L", ca.Sparsity.lower(3))
    expr = ca.vertcat(x[0] * x[1], ca.sin(x[2]), x[3] ** 3, x[0] + x[3])
    jac = ca.jacobian(expr, x)
    assert not jac.sparsity().is_dense()
    return ca.Function("sparse_jac", [x, ell], [jac, 2 * ell, expr], ["x", "L"], ["J", "twoL", "f"])


def _random_inputs(fn: ca.Function, rng: np.random.Generator) -> list[np.ndarray]:
    args = []
    for i in range(fn.n_in()):
        sp = fn.sparsity_in(i)
        val = rng.standard_normal((sp.size1(), sp.size2()))
        if fn.name_in(i) == "A":
            val += 4.0 * np.eye(sp.size1())  # well conditioned
        args.append(val[:, 0] if sp.size2() == 1 else val)
    return args


def _as_tuple(out: np.ndarray | tuple) -> tuple:
    return out if isinstance(out, tuple) else (out,)


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> str:
    return str(tmp_path_factory.mktemp("rotorftc_cache"))


@pytest.mark.parametrize("make", [_sx_multi, _mx_linear, _sparse_jac])
def test_compiled_matches_vm(make, cache_dir):
    fn = make()
    cf = compile_function(fn, cache_dir=cache_dir)
    assert isinstance(cf, CompiledFunction)
    assert cf.library_path.exists()
    assert (cf.name, cf.n_in, cf.n_out) == (fn.name(), fn.n_in(), fn.n_out())
    assert cf.name_in == tuple(fn.name_in())
    assert cf.name_out == tuple(fn.name_out())
    vm = VirtualMachineFunction(fn)
    rng = np.random.default_rng(42)
    for _ in range(5):
        args = _random_inputs(fn, rng)
        got, want = _as_tuple(cf(*args)), _as_tuple(vm(*args))
        ref = fn(*args)
        ref = ref if isinstance(ref, tuple | list) else (ref,)
        assert len(got) == len(want) == fn.n_out()
        for j, (g, w, r) in enumerate(zip(got, want, ref, strict=True)):
            sp = fn.sparsity_out(j)
            expected_shape = (sp.size1(),) if sp.size2() == 1 else (sp.size1(), sp.size2())
            assert g.shape == w.shape == expected_shape
            np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(g, to_numpy_output(ca.DM(r), sp), rtol=1e-12, atol=1e-12)


def test_call_flat_and_output_copies(cache_dir):
    fn = _sx_multi()
    cf = compile_function(fn, cache_dir=cache_dir)
    rng = np.random.default_rng(0)
    args = _random_inputs(fn, rng)
    flat = np.concatenate([np.ravel(a, order="F") for a in args])
    assert flat.size == cf.nnz_in == fn.nnz_in()
    out = cf.call_flat(flat)
    assert out.shape == (cf.nnz_out,)
    ref = np.concatenate([np.ravel(o, order="F") for o in cf(*args)])
    np.testing.assert_array_equal(out, ref)
    # __call__ returns copies: a later evaluation must not change earlier results.
    first = cf(*args)
    cf(*_random_inputs(fn, rng))
    np.testing.assert_array_equal(np.concatenate([np.ravel(o, order="F") for o in first]), ref)
    with pytest.raises(ValueError, match="call_flat"):
        cf.call_flat(flat[:-1])


def test_scalar_and_transposed_vector_inputs(cache_dir):
    fn = _sx_multi()
    cf = compile_function(fn, cache_dir=cache_dir)
    rng = np.random.default_rng(3)
    x, u, _p, m = _random_inputs(fn, rng)
    ref = cf(x, u, np.array([0.7]), m)
    variants = [
        (x.reshape(4, 1), u.reshape(1, 3), 0.7, m),
        (list(x), u, np.float64(0.7), m),
        (x, u, np.array([[0.7]]), m),
    ]
    for args in variants:
        for g, r in zip(cf(*args), ref, strict=True):
            np.testing.assert_array_equal(g, r)


def test_cache_hit_and_miss(tmp_path):
    fn = _sx_multi()
    a = compile_function(fn, cache_dir=tmp_path)
    stat = os.stat(a.library_path)
    b = compile_function(fn, cache_dir=tmp_path)
    assert isinstance(b, CompiledFunction)
    assert b.library_path == a.library_path
    stat2 = os.stat(b.library_path)
    assert (stat2.st_ino, stat2.st_mtime_ns) == (stat.st_ino, stat.st_mtime_ns)  # not rebuilt
    # A structurally identical rebuilt Function hashes to the same library.
    c = compile_function(_sx_multi(), cache_dir=tmp_path)
    assert c.library_path == a.library_path
    # A different function or different flags -> a different library.
    d = compile_function(_mx_linear(), cache_dir=tmp_path)
    assert d.library_path != a.library_path
    e = compile_function(fn, cache_dir=tmp_path, cflags=("-O1",))
    assert e.library_path != a.library_path
    libs = sorted(p.name for p in tmp_path.iterdir() if p.suffix == a.library_path.suffix)
    assert len(libs) == 3
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp leftovers


def test_shared_library_instances_stay_consistent(tmp_path):
    """Two objects backed by the same library share its buffers; results stay correct."""
    fn = _sx_multi()
    a = compile_function(fn, cache_dir=tmp_path)
    b = compile_function(fn, cache_dir=tmp_path)
    rng = np.random.default_rng(5)
    args1, args2 = _random_inputs(fn, rng), _random_inputs(fn, rng)
    vm = VirtualMachineFunction(fn)
    for g, w in zip(a(*args1), vm(*args1), strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
    for g, w in zip(b(*args2), vm(*args2), strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)


def test_env_cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("ROTORFTC_CACHE_DIR", str(tmp_path / "envcache"))
    cf = compile_function(_sparse_jac())
    assert isinstance(cf, CompiledFunction)
    assert cf.library_path.parent == tmp_path / "envcache"


def test_fallback_without_compiler(tmp_path):
    fn = _mx_linear()
    with pytest.warns(RuntimeWarning, match="not found"):
        vmf = compile_function(fn, cache_dir=tmp_path, compiler="/nonexistent/gcc")
    assert isinstance(vmf, VirtualMachineFunction)
    assert vmf.library_path is None
    assert not list(tmp_path.iterdir())
    rng = np.random.default_rng(7)
    args = _random_inputs(fn, rng)
    ref = fn(*args)
    for g, r in zip(vmf(*args), ref, strict=True):
        np.testing.assert_allclose(g, np.asarray(r).reshape(g.shape), rtol=1e-12, atol=1e-12)
    flat = np.concatenate([np.ravel(a, order="F") for a in args])
    np.testing.assert_allclose(
        vmf.call_flat(flat), np.concatenate([np.ravel(o, order="F") for o in vmf(*args)])
    )


def test_fallback_on_build_failure(tmp_path):
    with pytest.warns(RuntimeWarning, match="build failed"):
        vmf = compile_function(_sx_multi(), cache_dir=tmp_path, cflags=["-fno-such-flag-xyz"])
    assert isinstance(vmf, VirtualMachineFunction)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("kind", ["compiled", "vm"])
def test_bad_inputs(kind, cache_dir):
    fn = _sx_multi()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        if kind == "compiled":
            f = compile_function(fn, cache_dir=cache_dir)
        else:
            f = VirtualMachineFunction(fn)
    x, u, p, m = np.zeros(4), np.zeros(3), 1.0, np.zeros((2, 4))
    with pytest.raises(ValueError, match="'M'"):
        f(x, u, p)  # too few: the missing input is named
    with pytest.raises(ValueError, match="4 inputs"):
        f(x, u, p, m, m)
    with pytest.raises(ValueError, match=r"'u'.*\(3, 1\)"):
        f(x, np.zeros(4), p, m)
    with pytest.raises(ValueError, match=r"'M'.*\(2, 4\)"):
        f(x, u, p, np.zeros((4, 2)))  # matrices are not silently reshaped
    with pytest.raises(ValueError, match="'p'"):
        f(x, u, [1.0, 2.0], m)
    with pytest.raises(ValueError, match="no input named 'y'"):
        f(x, u, p, m, y=1.0)
    with pytest.raises(ValueError, match="more than once"):
        f(x, u, p, M=m, x=x)


def test_sparse_input_rejects_wrong_shape(cache_dir):
    cf = compile_function(_sparse_jac(), cache_dir=cache_dir)
    with pytest.raises(ValueError, match=r"'L'.*\(3, 3\)"):
        cf(np.zeros(4), np.zeros((2, 3)))


def test_keyword_arguments(cache_dir):
    fn = _sx_multi()
    cf = compile_function(fn, cache_dir=cache_dir)
    rng = np.random.default_rng(11)
    x, u, p, m = _random_inputs(fn, rng)
    ref = cf(x, u, p, m)
    for got in (cf(M=m, p=p, u=u, x=x), cf(x, u, M=m, p=p)):
        for g, r in zip(got, ref, strict=True):
            np.testing.assert_array_equal(g, r)


def test_single_output_returns_array(cache_dir):
    x = ca.SX.sym("x", 2)
    fn = ca.Function("single", [x], [ca.sumsqr(x)])
    cf = compile_function(fn, cache_dir=cache_dir)
    out = cf(np.array([3.0, 4.0]))
    assert isinstance(out, np.ndarray)
    assert out.shape == (1,)
    assert out[0] == 25.0


_REUSE_CACHE = """
import sys, warnings
import casadi as ca
from codegen import CompiledFunction, compile_function
x = ca.SX.sym("x", 2)
fn = ca.Function("cache_probe", [x], [ca.sin(x) + 2 * x])
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    f = compile_function(fn, cache_dir=sys.argv[1])
assert isinstance(f, CompiledFunction), type(f)
print(float(f([0.5, 1.0])[1]))
print(sum("does not match its manifest" in str(w.message) for w in caught))
"""


def test_builders_of_one_function_at_the_same_time_compile_it_once(tmp_path, monkeypatch):
    # A study's compile threads (or Dask / xdist workers) asking for one function at once:
    # the lock makes the second wait and load the first's build. Without it both builds
    # meet at the barrier and each compiles.
    from codegen import runtime

    real = runtime.build_library
    built = []
    barrier = threading.Barrier(2)

    def build(src, cmd, cflags, target):
        built.append(target)
        try:
            barrier.wait(timeout=1.0)
        except threading.BrokenBarrierError:
            pass
        real(src, cmd, cflags, target)

    monkeypatch.setattr(runtime, "build_library", build)
    fn = _sx_multi()
    with ThreadPoolExecutor(2) as pool:
        a, b = pool.map(lambda _: compile_function(fn, cache_dir=tmp_path), range(2))
    assert len(built) == 1
    assert isinstance(a, CompiledFunction) and isinstance(b, CompiledFunction)
    assert a.library_path == b.library_path


def test_a_build_goes_ahead_unlocked_where_no_lock_can_be_taken(tmp_path, monkeypatch):
    # A file system without flock (ENOLCK): the function is still compiled, not handed to
    # the virtual machine.
    import errno

    from codegen import runtime

    def no_lock(fd, operation):
        raise OSError(errno.ENOLCK, "no locks available")

    monkeypatch.setattr(runtime.fcntl, "flock", no_lock)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        compiled = compile_function(_sx_multi(), cache_dir=tmp_path)
    assert isinstance(compiled, CompiledFunction)


def test_a_truncated_cached_library_is_rebuilt_with_a_warning(tmp_path):
    """Loading a truncated .so kills the process with SIGBUS: the cache must notice first."""
    import subprocess
    import sys

    run = [sys.executable, "-c", _REUSE_CACHE, str(tmp_path)]
    first = subprocess.run(run, capture_output=True, text=True, check=True)
    assert first.stdout.split()[1] == "0"
    (library,) = [p for p in tmp_path.iterdir() if p.suffix == ".so"]
    os.truncate(library, 1000)
    second = subprocess.run(run, capture_output=True, text=True, timeout=120)
    assert second.returncode == 0, second.stderr
    value, warned = second.stdout.split()
    assert value == first.stdout.split()[0]
    assert warned == "1"
    assert library.stat().st_size > 1000
    # The rebuilt entry is trusted again: no warning on the next run.
    third = subprocess.run(run, capture_output=True, text=True, check=True)
    assert third.stdout.split()[1] == "0"


def test_a_library_without_manifest_is_not_loaded(tmp_path):
    fn = _sx_multi()
    first = compile_function(fn, cache_dir=tmp_path)
    manifest = first.library_path.with_name(first.library_path.name + ".json")
    manifest.unlink()
    with pytest.warns(RuntimeWarning, match="does not match its manifest"):
        again = compile_function(fn, cache_dir=tmp_path)
    assert isinstance(again, CompiledFunction)
    assert manifest.exists()


def test_cached_and_exported_files_honour_the_umask(tmp_path):
    from codegen import atomic_write_text

    old = os.umask(0o022)
    try:
        lib = compile_function(_sx_multi(), cache_dir=tmp_path / "cache").library_path
        text = atomic_write_text(tmp_path / "out" / "table.md", "x\n")
    finally:
        os.umask(old)
    assert lib.stat().st_mode & 0o777 == 0o644
    assert lib.with_suffix(".c").stat().st_mode & 0o777 == 0o644
    assert text.stat().st_mode & 0o777 == 0o644
