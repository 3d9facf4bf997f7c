"""Draw hazebench's import graph, before and after issue 25's cuts, into
docs/images/import-graph.png: one column per layer (a module sits right of everything it
imports), circles in red.

    python docs/import_graph.py [--before REV]   # REV: the commit to draw as "before"

The graph is read from the source as tests/test_architecture.py reads it (lazy imports count,
imports under TYPE_CHECKING do not).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.test_architecture import circles, import_graph  # noqa: E402


def _checkout(rev: str, dest: Path) -> Path:
    """The package folders of commit ``rev`` written under ``dest``."""
    for folder in ("hazebench", "baselines"):
        tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, folder], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dest)], input=tar, check=True)
    return dest


def _layers(graph: dict[str, set[str]]) -> dict[str, int]:
    """Each module's column: 0 for those importing nothing of ours, else one more than the
    deepest module it imports (a circle's members share the column of its deepest member)."""
    memo: dict[str, int] = {}

    def depth(m, seen):
        if m in memo:
            return memo[m]
        if m in seen:
            return 0
        d = 1 + max((depth(n, seen | {m}) for n in graph[m]), default=-1)
        memo[m] = d
        return d

    return {m: depth(m, frozenset()) for m in graph}


def _by_top_module(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The graph between hazebench's top-level modules and subpackages: a subpackage's modules
    (``cli.data``, ``sources.rooms.layout``) are one node, importing what any of them imports;
    the baselines are left out."""
    def top(m: str) -> str:
        return ".".join(m.split(".")[:2])

    out: dict[str, set[str]] = {}
    for m, deps in graph.items():
        if not m.startswith("hazebench.baselines"):
            out.setdefault(top(m), set()).update(top(d) for d in deps if not d.startswith("hazebench.baselines"))
    return {m: deps - {m} for m, deps in out.items()}


def draw(ax, graph: dict[str, set[str]], title: str) -> None:
    graph = _by_top_module(graph)
    layers = _layers(graph)
    columns: dict[int, list[str]] = {}
    for m in sorted(graph):
        columns.setdefault(layers[m], []).append(m)
    pos = {m: (x, -i) for x, ms in columns.items() for i, m in enumerate(ms)}
    red = {(a, b) for comp in circles(graph) for a in comp for b in graph[a] if b in comp}
    for a, deps in graph.items():
        for b in deps:
            (x0, y0), (x1, y1) = pos[a], pos[b]
            bad = (a, b) in red
            ax.plot([x0, x1], [y0, y1], color="#d62728" if bad else "#bbbbbb", lw=1.6 if bad else 0.4,
                    zorder=2 if bad else 1)
    for m, (x, y) in pos.items():
        in_circle = any(m in comp for comp in circles(graph))
        ax.text(x, y, m.removeprefix("hazebench."), fontsize=6, ha="center", va="center", zorder=3,
                color="#d62728" if in_circle else "black",
                bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "#d62728" if in_circle else "#888888",
                      "lw": 0.6})
    n = len(circles(graph))
    ax.set_title(f"{title}: {len(graph)} modules, {n} circle{'s' if n != 1 else ''}", fontsize=9)
    ax.set_axis_off()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", default="9098df3", help="the commit drawn as 'before' [default: %(default)s]")
    parser.add_argument("--out", default=str(ROOT / "docs" / "images" / "import-graph.png"))
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with tempfile.TemporaryDirectory() as tmp:
        before = import_graph(_checkout(args.before, Path(tmp)))
    after = import_graph()
    fig, axes = plt.subplots(1, 2, figsize=(16, 9), constrained_layout=True)
    draw(axes[0], before, f"before ({args.before})")
    draw(axes[1], after, "after")
    fig.suptitle("hazebench's modules, each right of what it imports (lazy imports count); circles in red",
                 fontsize=10)
    fig.savefig(args.out, dpi=130)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
