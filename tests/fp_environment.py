"""The math kernels the stored study baselines were made with, asked for before numpy is first
imported: by the test session (``conftest.py``) and by ``regenerate_baseline.py``, so that a
regenerated baseline holds the numbers the tests compute (see ``conftest.py`` for why).

No numpy here: the variables only act if set before numpy and OpenBLAS load.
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


def use_baseline_kernels() -> None:
    """On x86-64 Linux, ask OpenBLAS for its Haswell (AVX2) kernels and numpy not to use its
    AVX-512 ones, unless the variables are set already."""
    if platform.system() == "Linux" and platform.machine() == "x86_64":
        flags = _cpu_flags()
        if {"avx2", "fma"} <= flags:
            os.environ.setdefault("OPENBLAS_CORETYPE", "Haswell")
        if "avx512f" in flags:
            os.environ.setdefault("NPY_DISABLE_CPU_FEATURES", "X86_V4 AVX512_ICL")
