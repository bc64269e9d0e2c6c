"""The generic C exporter (:func:`codegen.export_function`) on functions other than the
allocators: matrix and sparse arguments in single precision, and (slow) the vehicle dynamics;
each exported project builds, and its example program computes what CasADi does on the test
set."""

from __future__ import annotations

import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from codegen import export_function
from models.vehicle import qball_x4
from tests.codegen.harness import parse_harness_output

COMPILER = shutil.which("gcc") or shutil.which("cc")


needs_make = pytest.mark.skipif(COMPILER is None or shutil.which("make") is None,
                                reason="no C compiler or no make")


@needs_make
def test_export_function_builds_a_function_with_matrix_and_sparse_arguments(tmp_path):
    x, M = ca.SX.sym("x", 3), ca.SX.sym("M", 2, 3)
    fn = ca.Function("small", [x, M], [ca.mtimes(M, x), ca.tril(ca.mtimes(x, x.T)), ca.sum1(x)],
                     ["x", "M"], ["y", "outer", "total"])
    testset = np.random.default_rng(1).uniform(-1.0, 1.0, (7, fn.nnz_in()))
    out = tmp_path / "small"
    written = export_function(fn, out, float32=True, testset=testset,
                              arguments={"x": "a vector", "M": "a matrix, column-major"})
    assert "a matrix, column-major" in (out / "README.md").read_text()
    assert "#define casadi_real float" in (out / "small.h").read_text()
    assert len(written) == 6
    subprocess.run(["make", "-s", "-C", str(out)], check=True, capture_output=True)
    run = subprocess.run([str(out / "small_test")], capture_output=True, text=True,
                         check=True).stdout
    results = parse_harness_output(run, ["y", "outer", "total"])
    for row, result in zip(testset, results, strict=True):
        x_val, M_val = row[:3], row[3:].reshape(2, 3, order="F")
        np.testing.assert_allclose(result["y"], M_val @ x_val, rtol=1e-6, atol=1e-6)
        assert result["outer"].size == 6  # the nonzeros of the lower triangle
        np.testing.assert_allclose(result["total"], x_val.sum(), rtol=1e-6, atol=1e-6)


@pytest.mark.slow
@needs_make
def test_export_function_builds_any_project_function(tmp_path):
    """The generic exporter on the vehicle dynamics (five inputs, one output)."""
    fn = qball_x4().dynamics
    rng = np.random.default_rng(0)
    testset = rng.uniform(-0.5, 0.5, (20, fn.nnz_in()))
    out = tmp_path / "dyn"
    written = export_function(fn, out, description="Qball-X4 dynamics.", testset=testset)
    assert {p.name for p in written} >= {f"{fn.name()}.c", f"{fn.name()}.h", "README.md"}
    subprocess.run(["make", "-s", "-C", str(out)], check=True, capture_output=True)
    run = subprocess.run([str(out / f"{fn.name()}_test")], capture_output=True, text=True,
                         check=True).stdout
    results = parse_harness_output(run, list(fn.name_out()))
    offsets = np.cumsum([0] + [fn.nnz_in(i) for i in range(fn.n_in())])
    for x, result in zip(testset, results, strict=True):
        args = [ca.DM(fn.sparsity_in(i), x[offsets[i]:offsets[i + 1]]) for i in range(fn.n_in())]
        expected = np.array(fn(*args)).ravel() if fn.n_out() == 1 else None
        np.testing.assert_allclose(result[fn.name_out(0)], expected, rtol=1e-12, atol=1e-12)
