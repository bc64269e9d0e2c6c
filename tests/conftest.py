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
import platform
from pathlib import Path


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


if platform.system() == "Linux" and platform.machine() == "x86_64":
    _FLAGS = _cpu_flags()
    if {"avx2", "fma"} <= _FLAGS:
        os.environ.setdefault("OPENBLAS_CORETYPE", "Haswell")
    if "avx512f" in _FLAGS:
        os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL")
