"""Pieces of the ``rotorftc`` command line that its command modules share
(:mod:`studies.cli`, :mod:`studies.fdd_commands`): the one-line error and the check of an
output directory."""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path
from typing import NoReturn

__all__ = ["CommandError", "OneLineParser", "number", "output_directory", "positive_int"]


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr (exit status 2), as every other
    error of the command line, with a pointer to ``--help`` instead of the usage block."""

    def error(self, message: str) -> NoReturn:
        """Print ``<prog>: error: <message> (see <prog> --help)`` on stderr; exit with 2."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class CommandError(Exception):
    """A problem with the command line, reported as one line on stderr (exit status 2)."""


def positive_int(option: str, text: str) -> int:
    """``text`` as a positive integer, else a :class:`CommandError` naming ``option``."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise CommandError(f"{option} must be a positive integer, got {text!r}")
    return value


def number(option: str, text: str, *, positive: bool = True, unit: str | None = None) -> float:
    """``text`` as a finite float, > 0 (``positive``) or >= 0, else a :class:`CommandError`
    naming ``option`` (and the ``unit``, if given)."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and (value > 0 if positive else value >= 0)):
        kind = "positive" if positive else "non-negative"
        shown = f"finite number ({unit})" if unit else "number"
        raise CommandError(f"{option} must be a {kind} {shown}, got {text!r}")
    return value


def output_directory(text: str, what: str = "results") -> Path:
    """The directory ``text`` names, checked writable before any work starts.

    ``~`` is expanded. The directory is created if needed, and a probe file is written and
    removed, so that a bad ``--out`` (empty, an existing file, a read-only or impossible
    location) fails at once instead of after the first simulation.

    Raises
    ------
    CommandError
        ``cannot write <what> to <text>: <reason>``.
    """
    def fail(reason: str) -> CommandError:
        return CommandError(f"cannot write {what} to {text!r}: {reason}")

    if not text.strip():
        raise fail("the path is empty")
    path = Path(text).expanduser()
    if path.exists() and not path.is_dir():
        raise fail("it exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".rotorftc-probe-"):
            pass
    except OSError as exc:
        raise fail(exc.strerror or str(exc)) from None
    return path
