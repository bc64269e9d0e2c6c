"""The registered studies by name, for the modules below :mod:`studies.registry` that look one
up (a campaign's base scenario: :func:`studies.campaign_spec.resolve_base`).

:mod:`studies.registry` derives the named studies from the chapter modules, and one of those
runs campaigns (:mod:`studies.atlas`); so that a campaign spec can name a study without
importing the registry that imports it, the registry publishes its mapping here
(:func:`publish`) when it is imported, which the package's ``__init__`` does before any of its
modules runs.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .study import Study

__all__ = ["get_study", "publish"]

_STUDIES: Mapping[str, Study] = MappingProxyType({})


def publish(studies: Mapping[str, Study]) -> None:
    """Make ``studies`` (name -> study, in listing order) the ones :func:`get_study` knows."""
    global _STUDIES
    _STUDIES = studies


def get_study(name: str) -> Study:
    """The study called ``name``; ValueError listing the known ones otherwise."""
    try:
        return _STUDIES[name]
    except KeyError:
        raise ValueError(f"unknown study {name!r}; known: {', '.join(_STUDIES)}") from None
