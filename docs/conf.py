"""Sphinx configuration of the rotorftc documentation (``make docs``; warnings fail the build)."""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MPLBACKEND", "Agg")

project = "rotorftc"
author = "the rotorftc developers"
copyright = "2026, the rotorftc developers"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
    "myst_parser",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "figures/*.md"]
templates_path = ["_templates"]


# API reference: one page per module, generated from the docstrings (numpydoc style): what a
# module's __all__ lists, else what it defines; a package's page has its docstring and its
# modules. A reference to a package's re-export (``allocation.allocate``) resolves to the object
# where it is defined (:func:`_resolve_reexport`).
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "undoc-members": True}
autodoc_typehints = "none"  # the numpydoc sections say the types
autodoc_member_order = "bysource"
autodoc_preserve_defaults = True  # signatures show defaults as written, not their repr
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False

# Every cross-reference must resolve (a stale module path in a docstring fails the build),
# except to the libraries, whose inventories are not fetched (no network at build time).
nitpicky = True
nitpick_ignore_regex = [
    (r"py:.*", r"(numpy|np|casadi|ca|scipy|matplotlib|distributed|dask|tqdm|pathlib|os|"
               r"collections|typing|ctypes|concurrent|argparse|enum|dataclasses|types|abc|"
               r"tomllib|qpsolvers|osqp|daqp|cvxpy|threadpoolctl|skfuzzy)(\..*)?"),
    (r"py:class", r"(optional|callable|sequence|mapping|array_like|array|int|float|str|bool|"
                  r"dict|list|tuple|None|object|type|bytes|complex|iterable)"),
]

myst_enable_extensions = ["colon_fence"]
myst_heading_anchors = 3

html_theme = "alabaster"
html_title = "rotorftc"
html_static_path: list[str] = []


def _resolve_reexport(app, env, node, contnode):
    """Resolve ``package.name`` (a re-export) to the documented ``module.name`` it is."""
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "")
    parent, _, attr = target.rpartition(".")
    if not parent:  # a name of the module whose docstring refers to it
        parent = node.get("py:module") or ""
    if not parent:
        return None
    try:
        obj = getattr(importlib.import_module(parent), attr)
    except (ImportError, AttributeError, ValueError):
        return None
    module, name = getattr(obj, "__module__", None), getattr(obj, "__qualname__", None)
    if not module or not name or f"{module}.{name}" == target:
        return None
    return env.get_domain("py").resolve_xref(env, node["refdoc"], app.builder, node["reftype"],
                                             f"{module}.{name}", node, contnode)


def setup(app):
    app.connect("missing-reference", _resolve_reexport)
