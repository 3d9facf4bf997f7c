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


# -- the core names no model and no built-in protocol ------------------------------------------

# Registered names that are also the core's own words, left out of the check: the source kinds
# (a protocol named for its source, e.g. "rooms", reads as the source's kind, which the core and
# hazebench/sources own), "hazy" (the identity baseline is named for the input it returns) and
# "cap" (the depth cap of --depth-cap, a scoring option, is a word of the harness).
CORE_WORDS = {"hazy", "cap"}


def _text_tokens(source: str):
    """(line, text) of every string, name and comment of ``source`` outside docstrings."""
    import io
    import tokenize

    tree = ast.parse(source)
    docs = {node.body[0].value.lineno for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body
            and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)
            and isinstance(node.body[0].value.value, str)}
    kinds = {tokenize.STRING, tokenize.NAME, tokenize.COMMENT, getattr(tokenize, "FSTRING_MIDDLE", tokenize.STRING)}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type in kinds and tok.start[0] not in docs:
            yield tok.start[0], tok.string


def named_models_and_protocols(source: str, names) -> list[tuple[int, str]]:
    """(line, name) for every ``names`` word in ``source``'s code, strings and comments (not
    its docstrings); a word is delimited by anything but letters, digits and '-', so
    ``lee2020_tables`` names lee2020 and ``joint-baseline`` does not name joint."""
    import re

    pattern = re.compile(r"(?<![A-Za-z0-9-])(" + "|".join(sorted(map(re.escape, names), key=len, reverse=True))
                         + r")(?![A-Za-z0-9-])")
    return [(line, m.group(1)) for line, text in _text_tokens(source) for m in pattern.finditer(text)]


def test_the_name_finder_finds_names_in_code_strings_and_comments_but_not_docstrings():
    source = ('"""The joint network."""\n'
              'from hazebench.baselines.lee2020_tables import X  # for joint\n'
              'def f():\n    """dcp"""\n    return "aodnet", f"{x} dcp", "joint-baseline", "rgbdepthx"\n')
    assert named_models_and_protocols(source, ["joint", "dcp", "aodnet", "lee2020", "rgbdepth"]) == [
        (2, "lee2020"), (2, "joint"), (5, "aodnet"), (5, "dcp")]


def test_the_core_names_no_model_and_no_built_in_protocol():
    """Adding, renaming or removing a model or a built-in protocol needs no edit to
    hazebench/*.py (nor to the metrics or the command line): models declare their facts in baselines/, protocols in
    protocols/, the paper's tables in an experiments module."""
    from hazebench.models import registered_models
    from hazebench.protocol import SOURCE_KINDS, builtin_protocols

    names = ({*registered_models(), *builtin_protocols()} | {n.replace("-", "_") for n in registered_models()}) \
        - set(SOURCE_KINDS) - CORE_WORDS
    assert {"joint", "rgbdepth", "aodnet", "dcp", "hf-depth", "lee2020", "rooms-mini"} <= names
    files = [p for sub in ("", "metrics", "cli") for p in sorted((ROOT / "hazebench" / sub).glob("*.py"))]
    found = [f"{path.relative_to(ROOT)}:{line}: {name}" for path in files
             for line, name in named_models_and_protocols(path.read_text(), names)]
    assert not found, "model or protocol names in the core:\n" + "\n".join(found)
