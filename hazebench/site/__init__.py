"""A static site of leaderboards, runs and realism reports (``hazebench site OUT``).

Every board (a leaderboard CSV), every results folder (``run.json`` + ``tuples.parquet``) and
every realism report (``realism.json``) given becomes a page; an index lists them and one
more page holds every board's rows together. It is plain HTML with one stylesheet and one
small script (``assets/``): no server, no CDN, no web fonts, so it opens from ``file://`` and
offline. Board tables sort by a click on a header (a metric best first, in the direction its
record declares) and filter by protocol, source and text; each metric cell draws its 95 %
interval as a bar. A run's page holds its provenance, the command that scores it again, its
metrics, a comparison grid and its metrics against haze.

The same inputs give the same bytes: nothing of the build's own time or place is written,
inputs are read in name order, and pages and images are named by content. The site is built
in a temporary folder beside ``OUT`` and renamed into place when complete, so a failure
leaves the last good site (or nothing) and never half a site.
"""

from __future__ import annotations

import dataclasses
import hashlib
import html
import json
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hazebench._checks import is_missing

__all__ = ["SiteError", "SiteResult", "build_site", "MARKER"]

ASSETS = Path(__file__).parent / "assets"
# a board row is a run's when these agree with the run's own row (leaderboard_row): its key, and
# when and by what it was measured (a rerun of one configuration replaces its row on the board)
IDENTITY = ("date", "git_commit", "hazebench_version")
MARKER = ".hazebench-site"  # in every site's folder: what a rebuild may replace


class SiteError(ValueError):
    """An input the site cannot be built from (named in one line), or an output folder that is
    not a site."""


@dataclasses.dataclass(frozen=True)
class SiteResult:
    """What :func:`build_site` wrote: the folder, its ``index.html``, and the names of the board,
    run and realism pages (``boards/NAME.html`` ...), with what could not be drawn and why."""

    out: Path
    index: Path
    boards: list[str]
    runs: list[str]
    realism: list[str]
    notes: list[str]


# -- reading the inputs -------------------------------------------------------------------------


@dataclasses.dataclass
class _Board:
    name: str
    path: Path
    table: Any  # the DataFrame read_leaderboard gives
    summary: str | None  # the experiment's Markdown beside it (NAME.md), if any
    keys: list[tuple[str, ...]]  # each row's key and when it was measured (IDENTITY): what links it to a run


@dataclasses.dataclass
class _Run:
    name: str
    path: Path
    tuples: Any
    record: dict[str, Any]
    key: tuple[str, ...]


@dataclasses.dataclass
class _Realism:
    name: str
    path: Path
    record: dict[str, Any]
    picture: Path | None


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _slug(text: str) -> str:
    out = "".join(c if c.isalnum() or c in "-_." else "-" for c in text.lower()).strip("-.")
    return out or "unnamed"


def _read_boards(paths: Sequence[Path]) -> list[_Board]:
    from hazebench.leaderboard import read_leaderboard, row_keys

    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            files += sorted(p.glob("*.csv"))
        elif p.is_file():
            files.append(p)
        else:
            raise SiteError(f"{p}: no such leaderboard file or folder")
    boards, names = [], set()
    for f in files:
        md = f.with_suffix(".md")
        try:
            table = read_leaderboard(f)
            summary = md.read_text(encoding="utf-8") if md.is_file() else None
        except (ValueError, OSError) as exc:  # UnicodeDecodeError is a ValueError
            msg = _one_line(exc)
            raise SiteError(msg if str(f) in msg else f"{f}: {msg}") from None
        name, k = _slug(f.stem), 2
        while name in names:  # two folders' boards of one name
            name, k = f"{_slug(f.stem)}-{k}", k + 1
        names.add(name)
        boards.append(_Board(name, f, table, summary, row_keys(table, extra=IDENTITY)))
    return boards


def _read_runs(paths: Sequence[Path]) -> list[_Run]:
    import pandas as pd

    from hazebench.leaderboard import leaderboard_row, row_keys
    from hazebench.results import load_results

    folders: list[Path] = []
    for p in paths:
        if (p / "run.json").is_file():
            folders.append(p)
        elif p.is_dir():
            found = sorted(r.parent for r in p.rglob("run.json"))
            if not found:
                raise SiteError(f"{p}: no results folder in it (no run.json)")
            folders += found
        else:
            raise SiteError(f"{p}: no such results folder")
    runs, seen = [], set()
    for folder in folders:  # (its page is rendered in build_site, where what it reads is checked too)
        try:
            raw = (folder / "run.json").read_bytes()
            tuples, record = load_results(folder)
            row = leaderboard_row(record)
        except (ValueError, OSError, KeyError, TypeError) as exc:
            what = f"a key is missing ({exc})" if isinstance(exc, KeyError) else _one_line(exc)
            raise SiteError(f"{folder}: not a readable results folder: {what}") from None
        name = f"{_slug(record['model']['name'])}-{hashlib.sha256(raw).hexdigest()[:10]}"
        if name in seen:  # the very same run.json twice (a folder given twice)
            continue
        seen.add(name)
        runs.append(_Run(name, folder, tuples, record, row_keys(pd.DataFrame([row]), extra=IDENTITY)[0]))
    return runs


def _read_realism(paths: Sequence[Path]) -> list[_Realism]:
    reports = []
    for p in paths:
        path = p / "realism.json" if p.is_dir() else p
        try:
            raw = path.read_bytes()
            record = json.loads(raw)
            if not isinstance(record, dict) or "rows" not in record or "hazebench_realism" not in record:
                raise ValueError("not a realism report of hazebench realism")
        except (ValueError, OSError) as exc:
            raise SiteError(f"{path}: cannot be read: {_one_line(exc)}") from None
        source = record.get("source", {})
        kind = source.get("kind", "source") if isinstance(source, dict) else "source"
        picture = path.with_name("realism.png")
        reports.append(_Realism(f"{_slug(str(kind))}-{hashlib.sha256(raw).hexdigest()[:10]}", path, record,
                                picture if picture.is_file() else None))
    return reports


# -- pieces of pages ------------------------------------------------------------------------------


def _e(value: Any) -> str:
    return html.escape("" if value is None else str(value), quote=True)


def _text(v) -> str:
    return "" if is_missing(v) else str(v)


def _page(title: str, body: str, *, depth: int) -> str:
    up = "../" * depth
    from hazebench import __version__

    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
        f"<title>{_e(title)} - hazebench</title>\n"
        f"<link rel=\"stylesheet\" href=\"{up}assets/site.css\">\n"
        f"<script src=\"{up}assets/site.js\" defer></script>\n</head>\n<body>\n"
        f"<header class=\"top\"><a class=\"home\" href=\"{up}index.html\">hazebench</a>"
        f"<nav><a href=\"{up}index.html#boards\">boards</a><a href=\"{up}all.html\">all rows</a>"
        f"<a href=\"{up}index.html#runs\">runs</a><a href=\"{up}index.html#realism\">realism</a></nav></header>\n"
        f"<main>\n{body}\n</main>\n"
        f"<footer>Built by hazebench {_e(__version__)} from leaderboards, run records and realism reports; "
        "every number is theirs, as written.</footer>\n</body>\n</html>\n"
    )


def _ci_bar(v: float, lo, hi, scale: tuple[float, float]) -> str:
    """The value and its 95 % interval on the column's common scale, as a small SVG."""
    a, b = scale
    width, height = 90, 8

    def x(t: float) -> float:
        return 0.0 if b <= a else round((t - a) / (b - a) * (width - 2) + 1, 1)

    parts = [f'<rect class="axis" x="0" y="2" width="{width}" height="4"/>']
    if not is_missing(lo) and not is_missing(hi):
        parts.append(f'<rect class="band" x="{x(lo)}" y="1" width="{max(x(hi) - x(lo), 1.0):.1f}" height="6"/>')
    parts.append(f'<line x1="{x(v)}" x2="{x(v)}" y1="0" y2="{height}"/>')
    return (f'<svg class="ci" width="{width}" height="{height}" viewBox="0 0 {width} {height}" '
            f'aria-hidden="true">{"".join(parts)}</svg>')


def _board_metrics(df) -> list[Any]:
    from hazebench.metrics.records import METRIC_RECORDS

    return [m for m in METRIC_RECORDS if m.in_table and m.name in df.columns and df[m.name].notna().any()]


def _filters(table_id: str, df, *, text: str = "model, weights, data ...") -> str:
    def select(field: str, label: str, values) -> str:
        opts = "".join(f'<option value="{_e(v)}">{_e(v)}</option>' for v in sorted(set(map(str, values))))
        return (f'<label>{label} <select data-filter="{field}" name="{field}"><option value="">all</option>{opts}'
                "</select></label>")

    return (f'<form class="filters" data-for="{table_id}">{select("protocol", "protocol", df["protocol"])}'
            f'{select("source", "source", df["source"])}'
            f'<label>text <input type="search" data-filter="text" name="text" placeholder="{_e(text)}"></label>'
            '<span class="count"></span></form>')


def _board_table(df, keys: list[tuple[str, ...]], table_id: str, run_links: dict[tuple[str, ...], str], *, up: str,
                 board_col=None) -> str:
    from hazebench.leaderboard import data_label, depth_scaling_label, int_text, row_label

    metrics = _board_metrics(df)
    scales = {}
    for m in metrics:
        vals = [float(v) for c in (m.name, f"{m.name}_ci_low", f"{m.name}_ci_high") if c in df.columns
                for v in df[c].tolist() if not is_missing(v)]
        scales[m.name] = (min(vals), max(vals))
    head = ["<thead><tr>"]
    if board_col is not None:
        head.append('<th data-type="text">board</th>')
    head += [f'<th data-type="text">{h}</th>' for h in ("model", "source", "protocol", "data", "weights", "split")]
    head.append('<th data-type="number" class="num">n</th>')
    for m in metrics:
        arrow = "\u2191" if m.better == "higher" else "\u2193"
        head.append(f'<th data-type="number" data-metric="{_e(m.name)}" data-better="{_e(m.better)}" class="num" '
                    f'title="{_e(m.name)}: {_e(m.scores)} ({m.better} is better)">{_e(m.output)} {_e(m.label)} '
                    f"{arrow}</th>")
    head.append('<th data-type="text">depth scaling</th></tr></thead>')
    rows = []
    for i, (key, (_, r)) in enumerate(zip(keys, df.iterrows())):
        reported = r["source"] != "measured"
        label = _e(row_label(r))
        if key in run_links:
            label = f'<a href="{up}runs/{run_links[key]}.html">{label}</a>'
        source = (f'<span class="badge paper">paper</span> {_e(_text(r.get("reference")))}'
                  if reported else '<span class="badge">measured</span>')
        weights = r.get("weights_sha256")
        cells = []
        if board_col is not None:
            cells.append(f'<td><a href="{up}boards/{_e(board_col[i])}.html">{_e(board_col[i])}</a></td>')
        src_class = "src ref" if reported else "src"  # a paper's reference: room to wrap
        cells += [f"<td>{label}</td>", f'<td class="{src_class}" data-value="{_e(r["source"])}">{source}</td>',
                  f"<td>{_e(r['protocol'])} v{_e(int_text(r['protocol_version']))}</td>",
                  f'<td title="{_e(_text(r.get("dataset_fingerprint")))}">{_e(data_label(r))}</td>',
                  f'<td title="{_e(_text(r.get("weights")))}">'
                  f'{_e(str(weights)[:8] if isinstance(weights, str) and weights else "")}</td>',
                  f"<td>{_e(r['split'])}</td>", f'<td class="num">{_e(int_text(r["n_tuples"]))}</td>']
        for m in metrics:
            v = r.get(m.name)
            if is_missing(v):
                cells.append('<td class="metric" data-value=""></td>')
                continue
            lo, hi = r.get(f"{m.name}_ci_low"), r.get(f"{m.name}_ci_high")
            interval = "" if is_missing(lo) else f"95 % interval [{lo:.4f}, {hi:.4f}]"
            cells.append(f'<td class="metric" data-value="{float(v)!r}" title="{_e(interval)}">{float(v):.4f}'
                         f"{_ci_bar(float(v), lo, hi, scales[m.name])}</td>")
        cells.append(f"<td>{_e(depth_scaling_label(r))}</td>")
        cls = ' class="reported"' if reported else ""
        rows.append(f'<tr{cls} data-protocol="{_e(r["protocol"])}" data-source="{_e(r["source"])}">'
                    + "".join(cells) + "</tr>")
    return (f'<div class="wide"><table class="board" id="{table_id}">' + "".join(head) + "<tbody>\n"
            + "\n".join(rows) + "\n</tbody></table></div>")


def _ms(seconds) -> str:
    return "unknown" if not isinstance(seconds, int | float) or is_missing(seconds) else f"{1e3 * seconds:.1f} ms"


# -- pages --------------------------------------------------------------------------------------


def _board_page(board: _Board, run_links) -> str:
    df = board.table
    measured = int((df["source"] == "measured").sum())
    body = [f"<h1>{_e(board.name)}</h1>",
            f'<p class="lede">{len(df)} rows ({measured} measured here, {len(df) - measured} reported by papers) from '
            f"<code>{_e(board.path.name)}</code>. Click a column's header to sort (a metric: best first; again: the "
            "other way); the bar under each number is its 95 % interval on the column's scale. A model's name links "
            "to its run where the run's folder was given.</p>",
            _filters("board", df), _board_table(df, board.keys, "board", run_links, up="../")]
    if board.summary:
        body.append(f"<h2>The experiment's table ({_e(board.path.with_suffix('.md').name)})</h2>"
                    f"<pre>{_e(board.summary)}</pre>")
    return _page(board.name, "\n".join(body), depth=1)


def _all_page(boards: list[_Board], run_links) -> str:
    import pandas as pd

    tables = [b.table for b in boards]
    df = pd.concat(tables, ignore_index=True) if tables else pd.DataFrame(columns=["protocol", "source"])
    names = [b.name for b in boards for _ in range(len(b.table))]
    body = ["<h1>Every board's rows</h1>",
            '<p class="lede">All rows of all boards, to filter across them: a protocol, a source, any text.</p>']
    if len(df):
        body += [_filters("all", df), _board_table(df, [k for b in boards for k in b.keys], "all", run_links, up="",
                                                    board_col=names)]
    else:
        body.append('<p class="note">No boards were given.</p>')
    return _page("all rows", "\n".join(body), depth=0)


def _facts(pairs: list[tuple[str, Any]]) -> str:
    return '<dl class="facts">' + "".join(f"<dt>{_e(k)}</dt><dd>{v}</dd>" for k, v in pairs) + "</dl>"


def _run_page(run: _Run, images: list[tuple[str, str]], notes: list[str], boards_with: list[str]) -> str:
    from hazebench.metrics.records import METRIC_RECORDS
    from hazebench.models import params_text
    from hazebench.run_record import RunRecord

    rec = RunRecord(run.record)
    r, d, p = run.record, rec.dataset, rec.protocol
    m = r.get("machine", {})
    w = rec.weights
    facts = [
        ("model", f"{_e(rec.model_name)} (<code>{_e(rec.model_spec)}</code>)"),
        ("parameters", _e(params_text(rec.model_params) or "none")),
        ("weights", "none" if not w.get("path")
         else f"{_e(rec.weights_name)}<br><code>sha256 {_e(w.get('sha256'))}</code>"),
        ("protocol", f"{_e(p['name'])} v{_e(p['version'])}<br><code>sha256 {_e(p.get('sha256'))}</code>"),
        ("data", f"<code>{_e(d.get('path'))}</code>" + (f" ({_e(rec.data_set)})" if rec.data_set else "")),
        ("dataset fingerprint", f"<code>{_e(d.get('fingerprint'))}</code>"),
        ("scored tuples' fingerprint", f"<code>{_e(rec.scored_fingerprint)}</code>"),
        ("split", f"{_e(rec.split)}: {_e(rec.tuples_scored)} of {_e(d.get('tuples_in_split'))} tuples scored"),
        ("image-metric flavour", _e(rec.flavour) + ("" if rec.in_own_flavour else " (not the protocol's own)")),
        ("depth scoring", _e(", ".join(f"{k} {v}" for k, v in rec.depth_options.as_dict().items() if v is not None))),
        ("depth scaling", _e(rec.depth_scaling)),
        ("time per image", f"model {_ms(r.get('seconds_per_image'))}, harness on top "
                           f"{_ms(r.get('harness_seconds_per_image'))}"
                           + (f" ({_e(r['timing'])})" if r.get("timing") else "")),
        ("hazebench", f"{_e(r.get('hazebench_version'))}, commit <code>{_e(r.get('git_commit'))}</code>"),
        ("date", _e(r.get("date"))),
        ("machine", _e(f"{m.get('processor')}, {m.get('cpu_count')} cores, {m.get('platform')}")),
        ("results folder", f"<code>{_e(run.path)}</code>"),
    ]
    metric_rows = []
    for rec_m in METRIC_RECORDS:
        a = rec.aggregates.get(rec_m.name)
        if not a or is_missing(a.get("mean")):
            continue
        ci = "" if is_missing(a.get("ci_low")) else f"[{a['ci_low']:.4f}, {a['ci_high']:.4f}]"
        metric_rows.append(f"<tr><td>{_e(rec_m.name)}</td><td class=\"num\">{a['mean']:.4f}</td><td>{ci}</td>"
                           f"<td class=\"num\">{_e(a.get('n'))}</td><td>{_e(rec_m.better)}</td>"
                           f"<td>{_e(rec_m.scores)}</td></tr>")
    body = [f"<h1>{_e(rec.model_name)} on {_e(p['name'])} / {_e(rec.split)}</h1>",
            "<h2>Score it again</h2>", f"<pre>{_e(rec.command())}</pre>",
            "<h2>Provenance</h2>", _facts(facts),
            "<h2>Metrics</h2>",
            "<table><thead><tr><th>metric</th><th class=\"num\">mean</th><th>95 % interval</th><th class=\"num\">n</th>"
            "<th>better</th><th>what it scores</th></tr></thead><tbody>" + "".join(metric_rows) + "</tbody></table>"]
    if boards_with:
        body.append("<p>On the boards: " + ", ".join(f'<a href="../boards/{_e(b)}.html">{_e(b)}</a>'
                                                      for b in boards_with) + ".</p>")
    if images:
        body.append("<h2>Pictures</h2>")
        body += [f'<figure><img src="{_e(run.name)}/{_e(f)}" alt="{_e(cap)}"><figcaption>{_e(cap)}</figcaption>'
                 "</figure>" for f, cap in images]
    body += [f'<p class="note">{_e(n)}</p>' for n in notes]
    return _page(f"{rec.model_name} run", "\n".join(body), depth=1)


def _realism_page(rep: _Realism) -> str:
    rec = rep.record
    src = rec.get("source", {})
    rows = []
    for row in rec.get("rows", []):
        ref, cand = row.get("reference") or {}, row.get("candidate") or {}
        bounds = row.get("bounds")
        inside = row.get("inside")
        verdict = "" if inside is None else ("inside" if inside else "outside")

        def num(v):
            return "" if v is None else f"{v:.4g}"

        rows.append(f"<tr><td>{_e(row.get('label'))}</td><td class=\"num\">{num(ref.get('mean'))}</td>"
                    f"<td class=\"num\">{num(ref.get('min'))} to {num(ref.get('max'))}</td>"
                    f"<td class=\"num\">{num(cand.get('mean'))}</td>"
                    f"<td>{'' if not bounds else f'{num(bounds[0])} to {num(bounds[1])}'}</td>"
                    f"<td>{_e(row.get('rule'))}</td><td>{verdict}</td></tr>")
    protocol = rec.get("protocol", {})
    body = [f"<h1>Realism: {_e(src.get('kind') if isinstance(src, dict) else src)} against real indoor frames</h1>",
            f'<p class="lede">{len(rec.get("frames", []))} frames of the source beside the real frames of '
            f"<code>{_e(rec.get('reference_root'))}</code>, under {_e(protocol.get('name'))} "
            f"v{_e(protocol.get('version'))}'s haze ({len(rec.get('haze', []))} draws). A candidate mean is inside "
            "when it falls in the reference's widened range (or, for the hazy-input SSIM, near its mean).</p>",
            "<table><thead><tr><th>statistic</th><th class=\"num\">real mean</th><th class=\"num\">real range</th>"
            "<th class=\"num\">source mean</th><th>accepted</th><th>rule</th><th></th></tr></thead><tbody>"
            + "".join(rows) + "</tbody></table>",
            _facts([("source", f"<code>{_e(json.dumps(src, sort_keys=True))}</code>"),
                    ("hazebench", f"{_e(rec.get('hazebench_version'))}, commit "
                                  f"<code>{_e(rec.get('git_commit'))}</code>"),
                    ("date", _e(rec.get("date"))), ("report", f"<code>{_e(rep.path)}</code>")])]
    if rep.picture is not None:
        body.append(f'<figure><img src="{_e(rep.name)}.png" alt="realism histograms"><figcaption>Each statistic, '
                    "the real frames against the source's.</figcaption></figure>")
    return _page("realism", "\n".join(body), depth=1)


def _index_page(boards: list[_Board], runs: list[_Run], reports: list[_Realism], gallery: list[tuple[str, str]]) -> str:
    from hazebench.run_record import RunRecord

    body = ["<h1>hazebench results</h1>",
            '<p class="lede">Leaderboards, the runs behind them and realism reports, as hazebench wrote them. Every '
            "number links back to the protocol, data and weights it was measured with.</p>",
            '<h2 id="boards">Boards</h2>']
    if boards:
        body.append("<table><thead><tr><th>board</th><th>protocols</th><th class=\"num\">measured</th>"
                    "<th class=\"num\">reported</th></tr></thead><tbody>")
        for b in boards:
            measured = int((b.table["source"] == "measured").sum())
            protocols = ", ".join(sorted(set(map(str, b.table["protocol"]))))
            body.append(f'<tr><td><a href="boards/{_e(b.name)}.html">{_e(b.name)}</a></td><td>{_e(protocols)}</td>'
                        f'<td class="num">{measured}</td><td class="num">{len(b.table) - measured}</td></tr>')
        body.append('</tbody></table><p><a href="all.html">Every board\'s rows in one table</a></p>')
    else:
        body.append('<p class="note">No boards were given.</p>')
    body.append('<h2 id="runs">Runs</h2>')
    if runs:
        body.append("<table><thead><tr><th>run</th><th>model</th><th>protocol</th><th>split</th>"
                    "<th class=\"num\">tuples</th><th>date</th></tr></thead><tbody>")
        for run in runs:
            rec = RunRecord(run.record)
            body.append(f'<tr><td><a href="runs/{_e(run.name)}.html">{_e(run.name)}</a></td>'
                        f"<td>{_e(rec.model_name)}</td><td>{_e(rec.protocol['name'])} v{_e(rec.protocol['version'])}"
                        f"</td><td>{_e(rec.split)}</td><td class=\"num\">{_e(rec.tuples_scored)}</td>"
                        f"<td>{_e(run.record.get('date'))}</td></tr>")
        body.append("</tbody></table>")
    else:
        body.append('<p class="note">No results folders were given (<code>hazebench site OUT RESULTS...</code>).</p>')
    if gallery:
        body.append('<h2 id="pictures">Pictures</h2>')
        body += [f'<figure><img src="pictures/{_e(f)}" alt="{_e(cap)}"><figcaption>{_e(cap)}</figcaption></figure>'
                 for f, cap in gallery]
    body.append('<h2 id="realism">Realism</h2>')
    if reports:
        body.append("<ul>" + "".join(f'<li><a href="realism/{_e(r.name)}.html">{_e(r.name)}</a></li>'
                                     for r in reports) + "</ul>")
    else:
        body.append('<p class="note">No realism reports were given (<code>--realism DIR</code>, a folder '
                    "<code>hazebench realism</code> wrote).</p>")
    return _page("results", "\n".join(body), depth=0)


# -- pictures -----------------------------------------------------------------------------------


def _run_pictures(run: _Run, folder: Path) -> tuple[list[tuple[str, str]], list[str]]:
    """The run's comparison grid(s) and metric-against-haze plots into ``folder``; what could not
    be drawn goes into the notes, with why."""
    from hazebench import run_record
    from hazebench.report import comparison_grid, haze_density_plot

    images, notes = [], []
    folder.mkdir(parents=True, exist_ok=True)
    has = {m: m in run.tuples.columns and run.tuples[m].notna().any()
           for m in ("ssim_dehazed", "ssim_transmission", "depth_rmse")}
    kinds = [k for k, m in (("dehazed", "ssim_dehazed"), ("transmission", "ssim_transmission"), ("depth", "depth_rmse"))
             if has[m]]
    if run_record.scored_pairs(run.record):
        kinds = [k for k in kinds if k == "dehazed"]
    for kind in kinds:
        try:
            comparison_grid([run.path], folder / f"grid-{kind}.png", kind=kind, random=3, seed=0)
            images.append((f"grid-{kind}.png", f"{kind}: three tuples drawn with seed 0 (hazy input, the model, "
                                               "the ground truth)"))
        except Exception as exc:  # noqa: BLE001 - a missing dataset or model must not stop the site
            notes.append(f"No {kind} grid: {_one_line(exc)}")
    if not run_record.scored_pairs(run.record):
        for metric in ("ssim_dehazed", "depth_rmse"):
            if not has[metric]:
                continue
            try:
                # the PNG only: an SVG carries its drawing date, and drawing both took 1.5-1.9x the PNG alone
                haze_density_plot([run.path], folder / f"{metric}-vs-haze.png", metric=metric, formats=("png",))
            except ImportError as exc:
                notes.append(f"No plot of {metric} against haze: {exc}")
                break
            except Exception as exc:  # noqa: BLE001
                notes.append(f"No plot of {metric} against haze: {_one_line(exc)}")
                continue
            images.append((f"{metric}-vs-haze.png", f"{metric} against beta and airlight, with 95 % intervals"))
    return images, notes


# -- the build ----------------------------------------------------------------------------------


def _rendered(source: Path, what: str, render, *args) -> str:
    """``render(*args)``, a value it cannot use in ``source`` (a key missing, a number that is
    text) being one :class:`SiteError` naming the file."""
    try:
        return render(*args)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        detail = f"{type(exc).__name__} {exc}" if isinstance(exc, KeyError) else _one_line(exc)
        raise SiteError(f"{source}: {what}: {detail}") from None


def _clear_leftovers(out: Path) -> None:
    """Temporary folders of builds of ``out`` that were killed (their process is gone)."""
    for p in out.parent.glob(f".{out.name}.building-*"):
        _remove_if_orphaned(p)
    for p in out.parent.glob(f".{out.name}.old-*"):
        _remove_if_orphaned(p)


def _remove_if_orphaned(p: Path) -> None:
    pid = p.name.rsplit("-", 1)[-1]
    if not pid.isdigit() or int(pid) == os.getpid():
        return
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        shutil.rmtree(p, ignore_errors=True)
    except PermissionError:  # another user's live process
        pass


def build_site(out: str | os.PathLike, *, boards: Sequence[str | os.PathLike] = (),
               results: Sequence[str | os.PathLike] = (), realism: Sequence[str | os.PathLike] = (),
               pictures: bool = True, gallery: Sequence[tuple[str | os.PathLike, str]] = (),
               on_message: Callable[[str], None] | None = None) -> SiteResult:
    """Build the site into ``out`` (see the module's docstring).

    Parameters
    ----------
    out : path
        The site's folder: created, or replaced when it holds a site built before.
    boards : paths
        Leaderboard CSVs, or folders of them (``leaderboards/``).
    results : paths
        Results folders (holding ``run.json``), or folders searched for them.
    realism : paths
        Folders that ``hazebench realism`` wrote (``realism.json``), or the JSON files.
    pictures : bool
        Draw each run's comparison grids and plots (the model runs again on three tuples).
    gallery : (path, caption) pairs
        Pictures made before (the demo's grids and plot), shown on the index page.

    Raises
    ------
    SiteError
        A damaged or unreadable board, results folder or report (named in one line), or an
        ``out`` that exists and is not a hazebench site. Nothing is written then.
    """
    say = on_message or (lambda _m: None)
    given = Path(out)
    out = given.resolve()  # a symbolic link: the site it points at is the one rebuilt
    if out == Path.cwd().resolve() or out in Path.cwd().resolve().parents:
        raise SiteError(f"{given}: the site is rebuilt by replacing its folder, which cannot be the current one "
                        "or above it: give a folder of its own (e.g. site)")
    if out.exists() and (not out.is_dir() or (not (out / MARKER).is_file() and any(out.iterdir()))):
        raise SiteError(f"{given} exists and is not a site hazebench built (no {MARKER}): give a new folder, or "
                        "remove it")
    board_list = _read_boards([Path(b) for b in boards])
    runs = _read_runs([Path(r) for r in results])
    reports = _read_realism([Path(r) for r in realism])
    for path, _caption in gallery:
        if not Path(path).is_file():
            raise SiteError(f"{path}: no such picture")

    run_links = {}
    for run in runs:
        run_links.setdefault(run.key, run.name)
    boards_of_run: dict[str, list[str]] = {}
    for b in board_list:
        for key in b.keys:
            if key in run_links and b.name not in boards_of_run.setdefault(run_links[key], []):
                boards_of_run[run_links[key]].append(b.name)

    out.parent.mkdir(parents=True, exist_ok=True)
    _clear_leftovers(out)
    tmp = out.parent / f".{out.name}.building-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    notes_all: list[str] = []
    try:
        (tmp / "assets").mkdir(parents=True)
        for a in sorted(ASSETS.iterdir()):
            if a.suffix in (".css", ".js"):
                shutil.copyfile(a, tmp / "assets" / a.name)
        (tmp / "boards").mkdir()
        for b in board_list:
            page = _rendered(b.path, "not a leaderboard this site can show", _board_page, b, run_links)
            (tmp / "boards" / f"{b.name}.html").write_text(page, encoding="utf-8")
        (tmp / "all.html").write_text(_all_page(board_list, run_links), encoding="utf-8")
        (tmp / "runs").mkdir()
        for i, run in enumerate(runs):
            say(f"site: run {i + 1} of {len(runs)}, {run.name}")
            images, notes = _run_pictures(run, tmp / "runs" / run.name) if pictures else (
                [], ["This run's own grids and plots were not drawn (a site built without pictures: "
                     "`hazebench site OUT RESULTS` draws them)."])
            notes_all += [f"{run.name}: {n}" for n in notes] if pictures else []
            page = _rendered(run.path, "not a readable results folder", _run_page, run, images, notes,
                             boards_of_run.get(run.name, []))
            (tmp / "runs" / f"{run.name}.html").write_text(page, encoding="utf-8")
        (tmp / "realism").mkdir()
        for rep in reports:
            if rep.picture is not None:
                shutil.copyfile(rep.picture, tmp / "realism" / f"{rep.name}.png")
            page = _rendered(rep.path, "cannot be read as a realism report", _realism_page, rep)
            (tmp / "realism" / f"{rep.name}.html").write_text(page, encoding="utf-8")
        shown = []
        if gallery:
            (tmp / "pictures").mkdir()
            for i, (path, caption) in enumerate(gallery):
                name = f"{i + 1:02d}-{_slug(Path(path).name)}"
                shutil.copyfile(path, tmp / "pictures" / name)
                shown.append((name, caption))
        (tmp / "index.html").write_text(_index_page(board_list, runs, reports, shown), encoding="utf-8")
        (tmp / MARKER).write_text("a static site written by `hazebench site`; a rebuild replaces this folder\n")
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        if out.exists():
            out.rename(old)
        try:
            tmp.rename(out)
        except BaseException:
            if old.exists():
                old.rename(out)  # the last good site back in its place
            raise
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return SiteResult(out, out / "index.html", [b.name for b in board_list], [r.name for r in runs],
                      [r.name for r in reports], notes_all)
