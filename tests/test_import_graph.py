"""The layers point one way, and no module imports itself back.

``codegen`` <- ``models`` <- {``allocation``, ``controllers``, ``estimation``} <- ``simulation``
<- ``studies``. Every import in every module (top level or inside a function, under
``TYPE_CHECKING`` or not) is read from the source, so a layer that reaches upwards, or sideways
between ``allocation``, ``controllers`` and ``estimation``, fails here, and so does a cycle of
modules inside a package (a lazy import that hides one included).
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parents[1]

#: The project packages each layer may import (besides itself).
ALLOWED: dict[str, frozenset[str]] = {
    "codegen": frozenset(),
    "models": frozenset({"codegen"}),
    "allocation": frozenset({"codegen", "models"}),
    "controllers": frozenset({"codegen", "models"}),
    "estimation": frozenset({"codegen", "models"}),
    "simulation": frozenset({"codegen", "models", "allocation", "controllers", "estimation"}),
    "studies": frozenset({"codegen", "models", "allocation", "controllers", "estimation",
                          "simulation"}),
}

#: Modules that must import nothing from their own package either (numpy/CasADi kernels).
SELF_CONTAINED = ("allocation/kernels.py", "allocation/casadi_kernels.py")


def _imports(path: Path) -> set[str]:
    """Top-level names imported by ``path``; relative imports as ``"."``."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            names.add("." if node.level else (node.module or "").split(".")[0])
    return names


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules(root: Path, packages: list[str]) -> dict[str, Path]:
    return {_module_name(path, root): path for package in packages
            for path in sorted((root / package).rglob("*.py"))}


def _module_imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules ``path`` (module ``name``) imports, resolved to module names.

    ``from package import name`` counts as importing ``package.name`` when that is a module,
    else ``package`` (its ``__init__``).
    """
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names if alias.name in modules)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join([*base, *(node.module.split(".") if node.module else [])])
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                if sub in modules:
                    found.add(sub)
                elif target in modules:
                    found.add(target)
    return found - {name}


def import_graph(root: Path = ROOT, packages: list[str] | None = None) -> nx.DiGraph:
    """The module import graph of ``packages`` under ``root`` (an edge ``a -> b``: ``a``
    imports ``b``); the project's layers by default.

    A package's ``__init__`` re-exports its modules, so its own imports of them are left out:
    what matters is whether a module needs, directly or through others, a module that needs it.
    """
    modules = _modules(root, sorted(ALLOWED) if packages is None else packages)
    graph = nx.DiGraph()
    graph.add_nodes_from(modules)
    for name, path in modules.items():
        for target in _module_imports(name, path, modules):
            if path.name == "__init__.py" and target.startswith(name + "."):
                continue
            graph.add_edge(name, target)
    return graph


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_layer_imports_only_the_layers_below_it(layer):
    project = set(ALLOWED)
    violations = []
    for path in sorted((ROOT / layer).rglob("*.py")):
        for name in sorted(_imports(path) & project - {layer} - ALLOWED[layer]):
            violations.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not violations, "\n".join(violations)


def test_no_module_import_cycles():
    cycles = sorted(sorted(c) for c in nx.simple_cycles(import_graph()))
    assert not cycles, "module import cycles:\n" + "\n".join(" <-> ".join(c) for c in cycles)


@pytest.mark.parametrize("module", SELF_CONTAINED)
def test_kernel_modules_import_nothing_from_the_project(module):
    path = ROOT / module
    found = _imports(path) & (set(ALLOWED) | {"."})
    assert not found, f"{module} imports {sorted(found)}"


def test_the_graph_check_sees_an_upward_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from studies import registry\n")
    assert "studies" in _imports(bad)


def test_the_cycle_check_sees_a_lazy_import_cycle(tmp_path):
    package = tmp_path / "pkg"
    package.mkdir()
    (package / "__init__.py").write_text("from .a import f\n")
    (package / "a.py").write_text("def f():\n    from .b import g\n    return g\n")
    (package / "b.py").write_text("from pkg import a\n\ndef g():\n    return a\n")
    cycles = list(nx.simple_cycles(import_graph(tmp_path, ["pkg"])))
    assert sorted(map(sorted, cycles)) == [["pkg.a", "pkg.b"]]
