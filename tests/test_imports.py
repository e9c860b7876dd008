"""The package's import graph has no cycles (stdlib ``ast`` over its own files).

Every import counts: module level, inside functions (deferred imports) and under
``TYPE_CHECKING``, since each is a dependency a reader has to follow. Importing
``a.b.c`` also runs ``a/__init__.py`` and ``a/b/__init__.py``, so a module depends on
the packages above its target too (except its own ancestors, already importing).
"""

from __future__ import annotations

import ast
from collections.abc import Mapping
from pathlib import Path

import pytest

PACKAGE = "ttavo_jax"
ROOT = Path(__file__).resolve().parents[1] / PACKAGE


def module_names(root: Path = ROOT, package: str = PACKAGE) -> dict[str, Path]:
    """Dotted name → file of every module of the package (an ``__init__`` names its
    package)."""
    names = {}
    for path in sorted(root.rglob("*.py")):
        parts = [package, *path.relative_to(root).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join(parts)] = path
    return names


def _resolve(module: str, is_package: bool, level: int, target: str | None) -> str:
    """The absolute name of ``from <level dots><target> import …`` inside ``module``."""
    if level == 0:
        return target or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join([*base, target] if target else base)


def _ancestors(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def imported_modules(module: str, source: str, is_package: bool, modules: set[str]):
    """The package's modules that ``module``'s source names in an import statement.

    ``from X import name`` names ``X.name`` where that is a module, else ``X`` itself
    (``name`` is then defined by ``X``, so ``X`` has to run first).
    """
    found: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = _resolve(module, is_package, node.level, node.module)
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in modules else base)
    return found & modules


def import_graph(sources: Mapping[str, tuple[str, bool]]) -> dict[str, set[str]]:
    """Module → the package's modules it depends on.

    Args:
        sources: dotted module name → (source text, whether it is an ``__init__``).
    """
    modules = set(sources)
    graph: dict[str, set[str]] = {}
    for module, (source, is_package) in sources.items():
        own = set(_ancestors(module))  # already being imported when ``module`` runs
        edges = set()
        for name in imported_modules(module, source, is_package, modules):
            edges.add(name)
            edges.update(a for a in _ancestors(name) if a in modules and a not in own)
        graph[module] = edges - {module}
    return graph


def find_cycle(graph: Mapping[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a path ``[a, b, …, a]``, or None (depth-first)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def package_graph() -> dict[str, set[str]]:
    sources = {
        name: (path.read_text(), path.name == "__init__.py")
        for name, path in module_names().items()
    }
    return import_graph(sources)


def test_package_has_no_import_cycles():
    graph = package_graph()
    assert len(graph) > 50 and sum(map(len, graph.values())) > 100  # it saw the package
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " → ".join(cycle)


def test_graph_sees_every_import_form():
    graph = package_graph()
    # absolute ``from pkg.mod import name`` (deferred, inside a function)
    assert "ttavo_jax.sim.build" in graph["ttavo_jax.studies.run.simulate"]
    # ``from pkg import module`` and the sub-package's __init__ it runs
    assert "ttavo_jax.studies.sweep.report" in graph["ttavo_jax.studies.sweep.engine"]
    assert "ttavo_jax.studies.avoid" in graph["ttavo_jax.studies.sweep.avoid"]


SYNTHETIC = {
    "p": ("", True),
    "p.a": ("from p import b\n", False),
    "p.b": ("def f():\n    from .c import g\n", False),
    "p.c": (
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import p.a\n",
        False,
    ),
    "p.q": ("from .sub.x import y\n", False),
    "p.sub": ("from . import x\n", True),
    "p.sub.x": ("import os\n", False),
    "p.r": ("from p import VERSION\n", False),  # a name of the package's __init__
}


def test_detector_finds_a_cycle_through_every_import_form():
    graph = import_graph(SYNTHETIC)
    assert graph["p.a"] == {"p.b"}  # ``from p import b``; p is a's own package
    assert graph["p.b"] == {"p.c"}  # relative, inside a function
    assert graph["p.c"] == {"p.a"}  # plain import under TYPE_CHECKING
    assert graph["p.q"] == {"p.sub", "p.sub.x"}  # the sub-package's __init__ runs
    assert graph["p.sub"] == {"p.sub.x"}
    assert graph["p.r"] == {"p"}
    cycle = find_cycle(graph)
    assert cycle is not None and cycle[0] == cycle[-1]
    assert set(cycle) == {"p.a", "p.b", "p.c"}


@pytest.mark.parametrize("broken", ["p.a", "p.b", "p.c"])
def test_detector_passes_once_the_cycle_is_broken(broken):
    sources = dict(SYNTHETIC)
    sources[broken] = ("import os\n", False)
    assert find_cycle(import_graph(sources)) is None


def test_a_name_from_the_own_package_init_is_a_back_edge():
    """``config/sweep.py`` taking ``__version__`` from ``ttavo_jax/__init__.py`` while
    that ``__init__`` imports (through others) ``config/sweep.py``: a cycle."""
    sources = {
        "p": ("from p.api import run\n", True),
        "p.api": ("from p.cfg import load\n", False),
        "p.cfg": ("from p import __version__\n", False),
    }
    assert find_cycle(import_graph(sources)) == ["p", "p.api", "p.cfg", "p"]
    sources["p.cfg"] = ("from p._version import __version__\n", False)
    sources["p._version"] = ("__version__ = '0'\n", False)
    assert find_cycle(import_graph(sources)) is None
