"""Which software a result was made with: the versions every run record and model file carry."""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import platform
from importlib import metadata as importlib_metadata
from pathlib import Path

__all__ = ["package_versions", "source_fingerprint"]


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


@functools.cache
def source_fingerprint() -> str:
    """SHA-256 of the toolkit's code and package data (every file of its top-level packages,
    by relative path and contents, byte caches left out), computed once per process.

    Versions name a release; this names the code a result was made with, so that a result
    kept for a resume is not reused after the code changed (a development checkout keeps one
    version number across many changes).
    """
    digest = hashlib.sha256()
    try:
        names = importlib_metadata.distribution("rotorftc").read_text("top_level.txt") or ""
    except importlib_metadata.PackageNotFoundError:
        names = ""
    for name in sorted(names.split()):
        spec = importlib.util.find_spec(name)
        for location in (spec.submodule_search_locations or []) if spec else []:
            root = Path(location)
            for path in sorted(root.rglob("*")):
                if path.is_file() and "__pycache__" not in path.parts \
                        and path.suffix not in (".pyc", ".pyo"):
                    digest.update(f"{name}/{path.relative_to(root).as_posix()}\0".encode())
                    digest.update(path.read_bytes())
    return digest.hexdigest()
