"""Which software a result was made with: the versions every run record and model file carry."""

from __future__ import annotations

import functools
import platform
from importlib import metadata as importlib_metadata

__all__ = ["package_versions"]


def package_versions() -> dict[str, str]:
    """Versions of Python and of the packages a result depends on (a fresh copy)."""
    return dict(_package_versions())


@functools.cache
def _package_versions() -> dict[str, str]:
    # Reading the installed distributions costs about 9 ms: once per process is enough.
    versions = {"python": platform.python_version()}
    for name in ("rotorftc", "casadi", "numpy", "scipy", "osqp", "qpsolvers", "cvxpy"):
        try:
            versions[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions
