"""The house's shape (issue 25): which module may import which.

The import graph is read from the source (``ast``), not from a running interpreter, so a lazy
import inside a function counts like one at the top: a circle that only closes at call time is
still a circle. Imports under ``if TYPE_CHECKING:`` are annotations, not dependencies, and are
left out.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# the package's folders and the names they import as (baselines/ installs as hazebench.baselines)
PACKAGES = {"hazebench": "hazebench", "baselines": "hazebench.baselines"}


def _modules(root: Path = ROOT) -> dict[str, Path]:
    mods = {}
    for folder, package in PACKAGES.items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = [p for p in path.relative_to(root / folder).with_suffix("").parts if p != "__init__"]
            mods[".".join([package, *parts])] = path
    return mods


def _is_type_checking(node: ast.AST) -> bool:
    test = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING")
        or (isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"))


def _imports(tree: ast.AST, module: str, is_package: bool, mods: dict[str, Path]) -> set[str]:
    """The project modules ``module`` imports: ``from a import b`` counts as ``a.b`` where that
    is a module, else as ``a``."""
    found: set[str] = set()

    def visit(node):
        if _is_type_checking(node):
            return
        if isinstance(node, ast.ImportFrom):
            name = node.module or ""
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - node.level + 1]
                name = ".".join([*base, name] if name else base)
            subs = {f"{name}.{a.name}" for a in node.names} & mods.keys()
            found.update(subs)
            if len(subs) < len(node.names) and name in mods:
                found.add(name)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in mods)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    found.discard(module)
    return found


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Every module of the checkout at ``root`` and the project modules it imports."""
    mods = _modules(root)
    return {name: _imports(ast.parse(path.read_text()), name, path.name == "__init__.py", mods)
            for name, path in mods.items()}


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def connect(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return out


def test_the_circle_finder_finds_a_circle_and_only_one():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert circles(graph) == [["a", "b", "c"]]
    assert circles({"a": {"b"}, "b": set()}) == []


def test_the_graph_is_read_from_the_source():
    graph = import_graph()
    assert "hazebench.contract" in graph["hazebench.scoring"]  # a top-level import
    assert "hazebench.pipelines" in graph["hazebench.models"]
    assert "hazebench.protocol" not in graph["hazebench.haze"]  # only under TYPE_CHECKING there
    assert "hazebench.train" in graph["hazebench.experiments"]  # imported inside a function only
    # the baselines folder counts as hazebench.baselines
    assert {"hazebench.baselines.joint.losses", "hazebench.models"} <= graph["hazebench.baselines.joint.model"]


def test_the_import_graph_has_no_circle():
    """The haze sits below the protocol (physics constants in physics), the prediction
    contract below the registry and the scorer, pipelines in their own module."""
    assert circles(import_graph()) == []
