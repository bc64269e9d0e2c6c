"""Test session set-up: the floating-point environment the stored study baselines were made in.

The baselines under ``tests/data`` are compared number for number (``tests/study_baseline.py``),
and the last bits of a trajectory depend on the CPU's kernels as well as on the package
versions: OpenBLAS picks its kernels by CPU (on an AVX-512 machine the SkylakeX ones, whose
summation order differs from the Haswell ones), and numpy has AVX-512 versions of ``sin``,
``exp`` and the like. In the chaotic runs (boundary-layer limit cycles on 15 rad/s motors) such
differences grow: on an AVX-512 machine ch3-case1's 15 rad/s height RMSE moved by 3e-4 and the
round-off roll of ch4-disturbance by 80 %. The baselines were made with the AVX2 kernels, so
on an x86-64 Linux machine that has them this file asks for them (``OPENBLAS_CORETYPE``,
``NPY_DISABLE_CPU_FEATURES``) before numpy is first imported, unless the variables are set
already. Elsewhere the comparisons skip, naming the fingerprint that differs
(:func:`study_baseline.floating_point_fingerprint`). Studies run outside the tests use the
machine's fastest kernels.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

# Figures are files here, whatever display the machine has: test modules that import pyplot
# themselves (tests/studies/test_figures.py) would otherwise pick an interactive backend
# before studies.output.pyplot could choose Agg.
os.environ.setdefault("MPLBACKEND", "Agg")

# pytest's importlib import mode (pyproject.toml) puts nothing on sys.path: this directory is
# where the support modules are imported from (``doubles``, ``px4_reference``,
# ``study_baseline``), and the project root keeps the packages themselves importable, so that
# the test directories named after them (tests/allocation, tests/models, ...; no __init__.py)
# never stand in for them as namespace packages.
_HERE = Path(__file__).resolve().parent
for _path in (str(_HERE.parent), str(_HERE)):
    if _path not in sys.path:
        sys.path.insert(0, _path)

# The helper modules beside the tests of a package (tests/allocation/wls_comparison.py, ...)
# assert too: rewritten as the test modules are, a failing assert there explains itself.
pytest.register_assert_rewrite(*(f"tests.{package}" for package in (
    "allocation", "codegen", "controllers", "estimation", "models", "simulation", "studies")))


from fp_environment import use_baseline_kernels  # noqa: E402 - sys.path first

use_baseline_kernels()

# Property tests draw their examples from a seed derived from each test in `make test` (CI
# proves the README: a red build must mean a change broke something, not a new draw), and at
# random in `make test-full` (ROTORFTC_HYPOTHESIS=explore), where a new counterexample is a
# finding to pin with @example.
from hypothesis import settings as _hypothesis_settings  # noqa: E402

_hypothesis_settings.register_profile("ci", derandomize=True, database=None)
_hypothesis_settings.register_profile("explore")
_hypothesis_settings.load_profile(os.environ.get("ROTORFTC_HYPOTHESIS", "ci"))
