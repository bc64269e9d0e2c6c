"""The code generator exports the controllers' step functions as it does the allocators."""

import shutil
import subprocess

import numpy as np
import pytest

from codegen import CFLAGS, compile_function, export_function
from controllers.lqr import lqrca_law
from controllers.smc import asmc_law
from controllers.smc_allocation import asmca_law
from models.vehicle import coaxial_octorotor_vehicle, qball_x4

needs_make = pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None,
                                reason="needs make and a C compiler")


@needs_make
@pytest.mark.parametrize("make_law", [
    lambda: asmca_law(coaxial_octorotor_vehicle()),
    lambda: lqrca_law(coaxial_octorotor_vehicle()),
    lambda: asmc_law(qball_x4()),
])
def test_controller_step_exports_builds_strictly_and_matches_python(make_law, tmp_path):
    law = make_law()
    fn = law.step
    rng = np.random.default_rng(0)
    y = rng.normal(0, 0.1, 12)
    r = rng.normal(0, 0.1, (6, 3))
    s = law.initial_state(y, r)
    case = np.concatenate([[0.01], y, r.reshape(-1), s, [1e-3]])
    written = export_function(fn, tmp_path, testset=case[None, :])
    assert {p.name for p in written} >= {f"{fn.name()}.c", f"{fn.name()}.h", "Makefile"}
    assert " ".join(CFLAGS) in (tmp_path / "Makefile").read_text()
    subprocess.run(["make", "-s", "-C", str(tmp_path)], check=True, capture_output=True)
    # The generated step is the one the simulator runs.
    compiled = compile_function(fn)
    np.testing.assert_allclose(compiled.call_flat(case), np.concatenate(
        [np.asarray(v).ravel(order="F") for v in fn(*np.split(case, np.cumsum(
            [fn.nnz_in(i) for i in range(fn.n_in() - 1)])))]), rtol=1e-12, atol=1e-12)
