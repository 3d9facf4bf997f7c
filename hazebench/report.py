"""Pictures of results: comparison grids (like the paper's Figs. 3 and 5) and haze-density plots.

The grid is drawn with OpenCV (no extra dependency); the plots need matplotlib (the ``plots``
extra).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from hazebench import _io, run_record
from hazebench._checks import finite_values
from hazebench.bootstrap import bootstrap_ci
from hazebench.contract import check_prediction
from hazebench.metrics.records import headline, metric_record
from hazebench.models import load_model, params_text
from hazebench.results import load_results, weights_sha256
from hazebench.scoring import depth_as_scored, unit_at

__all__ = ["comparison_grid", "select_tuples", "haze_density_plot", "realism_histograms", "KINDS"]

KINDS = ("dehazed", "transmission", "depth")
_LABEL_H = 22


def select_tuples(results: Sequence, *, ids: Sequence[str] | None = None, random: int | None = None, seed: int = 0,
                  best_worst: bool = False, kind: str = "dehazed") -> list[str]:
    """Tuple ids for the grid's rows: given ``ids``, ``random`` of them drawn with ``seed``, or
    per model its best and its worst tuple on the kind's headline metric
    (:func:`hazebench.metrics.records.headline`)."""
    common = set.intersection(*(set(t.tuple_id) for t, _ in results))
    if ids:
        missing = [i for i in ids if i not in common]
        if missing:
            raise ValueError(f"tuple(s) {missing} are not in every results folder")
        return list(ids)
    ordered = [i for i in results[0][0].tuple_id if i in common]
    if best_worst:
        record = headline(kind)
        metric = record.name
        chosen: list[str] = []
        for t, _ in results:
            t = t[t.tuple_id.isin(common)].dropna(subset=[metric])
            if t.empty:
                continue
            low, high = t.loc[t[metric].idxmin()].tuple_id, t.loc[t[metric].idxmax()].tuple_id
            best, worst = (low, high) if record.lower_is_better else (high, low)
            chosen += [i for i in (best, worst) if i not in chosen]
        return chosen
    n = min(random or 3, len(ordered))
    rng = np.random.Generator(np.random.PCG64(seed))
    return [ordered[i] for i in sorted(rng.choice(len(ordered), n, replace=False))]


def _check_same_data(results, result_dirs) -> None:
    """Runs drawn or plotted together must be on the same tuples of the same data."""
    seen = {(r["dataset"]["fingerprint"], r["dataset"]["split"]) for _, r in results}
    if len(seen) > 1:
        detail = "; ".join(f"{d}: {r['protocol']['name']} v{r['protocol']['version']}, dataset "
                           f"{r['dataset']['fingerprint'][:8]}, split {r['dataset']['split']}"
                           for d, (_, r) in zip(result_dirs, results))
        raise ValueError(f"the results come from different data or splits ({detail})")


def _run_labels(results, result_dirs) -> list[str]:
    """Each run's model name, with its results folder where two runs share a name (two
    checkpoints of one network, an ablation)."""
    names = [r["model"]["name"] + (f" {params_text(r['model'].get('params'))}" if r["model"].get("params") else "")
             for _, r in results]
    return [f"{n} ({Path(d).name})" if names.count(n) > 1 else n for n, d in zip(names, result_dirs)]


def _label(panel: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((_LABEL_H, panel.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text, (4, _LABEL_H - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, panel])


def _u8(rgb: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(rgb, 0, 1) * 255).astype(np.uint8)


def _grey(t: np.ndarray) -> np.ndarray:
    """A map in [0, 1] as an RGB picture: grey, or in colour for a transmission per channel."""
    return _u8(t) if t.ndim == 3 else cv2.cvtColor(_u8(t), cv2.COLOR_GRAY2RGB)


def _colour(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    norm = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    return cv2.cvtColor(cv2.applyColorMap(_u8(norm), cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)


def _colour_bar(height: int, lo: float, hi: float) -> np.ndarray:
    bar = np.full((height, 64, 3), 255, np.uint8)
    ramp = np.linspace(1, 0, height - 2 * _LABEL_H)[:, None].repeat(14, 1)
    bar[_LABEL_H:height - _LABEL_H, 4:18] = cv2.cvtColor(cv2.applyColorMap(_u8(ramp), cv2.COLORMAP_TURBO),
                                                         cv2.COLOR_BGR2RGB)
    for frac in (0.0, 0.5, 1.0):
        y = int(_LABEL_H + (1 - frac) * (height - 2 * _LABEL_H - 1))
        cv2.putText(bar, f"{lo + frac * (hi - lo):.1f}m", (20, min(height - 4, y + 4)), cv2.FONT_HERSHEY_SIMPLEX,
                    0.36, (0, 0, 0), 1, cv2.LINE_AA)
    return bar


def comparison_grid(result_dirs: Sequence[str | Path], out: str | Path, *, kind: str = "dehazed",
                    ids: Sequence[str] | None = None, random: int | None = None, seed: int = 0,
                    best_worst: bool = False, panel: tuple[int, int] = (192, 256)) -> Path:
    """A PNG grid: one row per tuple; columns hazy input, each model, ground truth.

    Each model is rebuilt from its run record (spec and weights) and run again on the chosen
    tuples at the protocol's input size; panels show ``kind`` (dehazed image, transmission in
    grey, or depth with one colour scale per row and a colour bar in metres), labelled with the
    model's name and the tuple's SSIM (or depth RMSE) from the per-tuple results. A depth panel
    is the depth that number scored: at the protocol's depth scoring size, and for a scale-free
    prediction multiplied by the same median scale factor (over valid ground-truth pixels).
    """
    if kind not in KINDS:
        raise ValueError(f"unknown kind {kind!r}; valid: {', '.join(KINDS)}")
    results = [load_results(d) for d in result_dirs]
    _check_same_data(results, result_dirs)
    rec0 = results[0][1]
    if run_record.scored_pairs(rec0) and kind != "dehazed":
        raise ValueError(f"published pairs ({rec0['dataset']['set']}) have no {kind} ground truth: draw --kind dehazed")
    ds = run_record.open_scored(rec0)
    split = rec0["dataset"]["split"]
    view = ds.split(split)
    index = {t: i for i, t in enumerate(view.rows.tuple_id)}
    chosen = select_tuples(results, ids=ids, random=random, seed=seed, best_worst=best_worst, kind=kind)
    if not chosen:
        why = (f"no model predicts {kind}" if best_worst and set.intersection(*(set(t.tuple_id) for t, _ in results))
               else "the results share no tuple")
        raise ValueError(f"no rows to draw: {why}")
    record = headline(kind)
    metric, metric_name = record.name, record.label
    scoring = ds.protocol.scoring
    in_size = scoring.input_size
    models = []
    for (t, rec), label in zip(results, _run_labels(results, result_dirs)):
        r = run_record.RunRecord(rec)
        w = r.weights
        if w["path"] is not None and w["sha256"] is not None:
            if weights_sha256(w["path"]) != w["sha256"]:  # a file, or a folder (a pretrained model's)
                raise ValueError(f"{w['path']} is missing or changed since it was evaluated (results "
                                 f"{label}): the panels would not be the model that was scored")
        model = load_model(r.model_spec, weights=w["path"], params=r.model_params)
        models.append((model, t.set_index("tuple_id"), label, r.depth_options))
    ph, pw = panel
    rows = []
    for tid in chosen:
        sample = view[index[tid]]
        # as evaluate feeds it (published pairs: as they are)
        hazy_in = sample.hazy if in_size is None else unit_at(sample.hazy, in_size, scoring.image_resize)
        preds = []
        for model, table, label, depth_options in models:
            p = check_prediction(model.name, tid, model.predict(hazy_in), in_size or sample.hazy.shape[:2],
                                 scale_free=bool(getattr(model, "depth_scale_free", False)))
            preds.append((label, p, table.loc[tid, metric] if tid in table.index else math.nan, depth_options))
        fit = lambda a: cv2.resize(a, (pw, ph), interpolation=cv2.INTER_AREA)  # noqa: E731
        haze = f"  beta {sample.beta:.2f}" if sample.beta is not None else ""
        cells = [_label(fit(_u8(sample.hazy)), f"hazy  {sample.tuple_id}{haze}")]
        if kind == "depth":
            lo, hi = float(np.min(sample.depth)), float(np.max(sample.depth))
        for name, p, value, depth_options in preds:
            text = f"{name}  {metric_name} {value:.3f}" if np.isfinite(value) else f"{name}  (no {kind})"
            if kind == "dehazed":
                img = _u8(p.dehazed) if p.dehazed is not None else np.zeros((ph, pw, 3), np.uint8)
            elif kind == "transmission":
                img = _grey(p.transmission) if p.transmission is not None else np.zeros((ph, pw, 3), np.uint8)
            else:
                if p.depth is None and p.disparity is None:
                    img = np.zeros((ph, pw, 3), np.uint8)
                else:  # what the label's number scored
                    d, _, factor = depth_as_scored(sample, p, scoring, depth_options)
                    if np.isfinite(factor):
                        text += (" (median-scaled)" if depth_options.alignment(p) == "median"
                                 else " (scale-and-shift aligned)")
                    img = _colour(d, lo, hi)
            cells.append(_label(fit(img), text))
        if kind == "dehazed":  # kind is one of KINDS, checked above
            truth = _u8(sample.clear)
        elif kind == "transmission":
            truth = _grey(sample.transmission)
        else:
            truth = _colour(sample.depth, lo, hi)
        cells.append(_label(fit(truth), "ground truth"))
        row = np.hstack(cells)
        if kind == "depth":
            row = np.hstack([row, _colour_bar(row.shape[0], lo, hi)])
        rows.append(row)
    grid = np.vstack(rows)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    if not ok:  # pragma: no cover
        raise OSError(f"cannot encode {out}")
    _io.atomic_write_bytes(out, buf.tobytes())
    return out


def parameter_plot(result_dirs: Sequence[str | Path], out: str | Path, *, parameter: str,
                   metric: str = "ssim_dehazed") -> list[Path]:
    """``metric`` (mean and 95 % bootstrap interval, frames resampled) against a model parameter
    set with ``--set``, one line per model (and its other parameters), from runs on the same data:
    a sweep's picture. Writes ``out`` (.png) and the same as .svg."""
    plt = _pyplot()
    results = [load_results(d) for d in result_dirs]
    _check_same_data(results, result_dirs)
    record = metric_record(metric)
    lines: dict[str, list[tuple[float, float, float, float]]] = {}
    for d, (t, rec) in zip(result_dirs, results):
        params = run_record.RunRecord(rec).model_params
        if parameter not in params or not isinstance(params[parameter], int | float):
            raise ValueError(f"{d}: run without a numeric --set {parameter}=... (its parameters: "
                             f"{params_text(params) or 'none'})")
        x = float(params.pop(parameter))
        if metric not in t or t[metric].isna().all():
            raise ValueError(f"{d}: no {metric!r}")
        sel = t[t[metric].notna()]
        m, lo, hi = bootstrap_ci(record.capped(sel[metric].to_numpy(dtype=float)), groups=sel["frame"].to_numpy())
        label = run_record.RunRecord(rec).model_name + (f" ({params_text(params)})" if params else "")
        lines.setdefault(label, []).append((x, m, lo, hi))
    fig, ax = plt.subplots(figsize=(5.5, 3.8), constrained_layout=True)
    for label, pts in lines.items():
        xs, ms, los, his = map(np.array, zip(*sorted(pts)))
        line, = ax.plot(xs, ms, marker="o", label=label)
        ax.fill_between(xs, los, his, color=line.get_color(), alpha=0.2)
    ax.set_xlabel(parameter)
    ax.set_ylabel(metric)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    protocol = results[0][1]["protocol"]
    ax.set_title(f"{metric} against {parameter}: {protocol['name']} v{protocol['version']}, "
                 f"{results[0][1]['dataset']['split']} split (95% intervals)", fontsize=9)
    return _save_figure(fig, plt, Path(out))


# the validation curves a training log holds (hazebench.train: val_total, then the scores)
CURVES = (("val_ssim_dehazed", "dehazed SSIM"), ("val_ssim_transmission", "transmission SSIM"),
          ("val_airlight_abs_error", "airlight error"), ("val_depth_rmse", "depth RMSE (m)"),
          ("val_total", "validation loss"))


def learning_curves(logs: dict[str, str | Path], out: str | Path, *, title: str,
                    select: str | None = None, budget: int | None = None) -> list[Path]:
    """One panel per validation curve the training logs hold (``log.csv`` of
    :func:`hazebench.train.train`: dehazed and transmission SSIM, airlight error, depth RMSE,
    the loss) against epoch, one line per log (``logs``: label -> path, e.g. one per training
    seed), the epoch ``select`` chose (best.pt) marked on each line, and ``budget``, an epoch
    budget to read the curves against, as a dashed line; writes ``out`` (.png) and the same as
    .svg. So a reader sees whether the budget ran past the plateau."""
    import pandas as pd

    plt = _pyplot()
    tables = {label: pd.read_csv(path) for label, path in logs.items()}
    panels = [(c, name) for c, name in CURVES if any(c in t and t[c].notna().any() for t in tables.values())]
    if not panels:
        raise ValueError(f"the training logs {', '.join(map(str, logs.values()))} hold no validation curve")
    fig, axes = plt.subplots(1, len(panels), figsize=(3.3 * len(panels), 2.9), squeeze=False)
    for ax, (column, name) in zip(axes[0], panels):
        for k, (label, t) in enumerate(tables.items()):
            if column not in t or not t[column].notna().any():
                continue
            # one colour per log in every panel, also where another log has no such curve
            line, = ax.plot(t["epoch"], t[column], marker="o", ms=3, label=label, color=f"C{k}")
            if select and select in t and t[select].notna().any():
                from hazebench.train import best_epoch

                e = best_epoch(t, select)
                ax.plot([e], [t.loc[t.epoch == e, column].iloc[0]], marker="*", ms=11, color=line.get_color())
        if budget is not None:
            ax.axvline(budget, color="0.4", ls="--", lw=0.8, label=f"epoch {budget}")
        ax.set_xlabel("epoch")
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title + (f" (star: the epoch best.pt keeps, by {select})" if select else ""), fontsize=9)
    fig.tight_layout()
    return _save_figure(fig, plt, Path(out))


def _pyplot():
    """matplotlib's pyplot, drawing to files (the plots extra)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ImportError("plots need matplotlib: pip install 'hazebench[plots]'") from None
    return plt


FIGURE_FORMATS = ("png", "svg")


def _check_formats(formats: Sequence[str]) -> tuple[str, ...]:
    formats = tuple(formats)
    if not formats or any(f not in FIGURE_FORMATS for f in formats):
        raise ValueError(f"figure formats must be some of {', '.join(FIGURE_FORMATS)}, got {list(formats)}")
    return formats


def _save_figure(fig, plt, out: Path, formats: Sequence[str] = FIGURE_FORMATS) -> list[Path]:
    """``fig`` written as ``out`` in each of ``formats`` (checked by the caller; each file
    atomically), then closed."""
    out.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for path in (out.with_suffix(f".{f}") for f in formats):
        with _io.atomic_path(path) as tmp:
            fig.savefig(tmp, format=path.suffix[1:], dpi=110)
        written.append(path)
    plt.close(fig)
    return written


def haze_density_plot(result_dirs: Sequence[str | Path], out: str | Path, *, metric: str = "ssim_dehazed",
                      bins: int = 6, formats: Sequence[str] = FIGURE_FORMATS) -> list[Path]:
    """``metric`` against beta and against airlight, one line per model with its 95 % bootstrap
    band (frames resampled) per bin; writes ``out`` in each of ``formats`` (default .png and
    .svg) and returns the paths written."""
    formats = _check_formats(formats)
    plt = _pyplot()
    results = [load_results(d) for d in result_dirs]
    _check_same_data(results, result_dirs)
    record = metric_record(metric)
    if not any(metric in t and t[metric].notna().any() for t, _ in results):
        raise ValueError(f"none of the results has {metric!r}")
    if any(run_record.scored_pairs(rec) for _, rec in results):
        raise ValueError("published pairs (evaluate --layout) have no beta or airlight to plot against")
    labels = _run_labels(results, result_dirs)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    for ax, x in zip(axes, ("beta", "airlight")):
        lo = min(float(t[x].min()) for t, _ in results)
        hi = max(float(t[x].max()) for t, _ in results)
        edges = np.linspace(lo, hi, bins + 1)
        centres = 0.5 * (edges[1:] + edges[:-1])
        for (t, _), label in zip(results, labels):
            if metric not in t or t[metric].isna().all():
                continue
            means, lows, highs = [], [], []
            for a, b in zip(edges[:-1], edges[1:]):
                sel = t[(t[x] >= a) & ((t[x] < b) | (b == edges[-1])) & t[metric].notna()]
                vals = record.capped(sel[metric].to_numpy(dtype=float))
                m, l_, h_ = bootstrap_ci(vals, groups=sel["frame"].to_numpy()) if len(vals) else (np.nan,) * 3
                means.append(m), lows.append(l_), highs.append(h_)
            line, = ax.plot(centres, means, marker="o", label=label)
            ax.fill_between(centres, lows, highs, color=line.get_color(), alpha=0.2)
        ax.set_xlabel({"beta": "beta (haze density)", "airlight": "airlight"}[x])
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    protocol = results[0][1]["protocol"]  # the run record's, as written
    fig.suptitle(f"{metric} against haze: {protocol['name']} v{protocol['version']}, "
                 f"{results[0][1]['dataset']['split']} split (95% intervals)", fontsize=10)
    return _save_figure(fig, plt, Path(out), formats)


# -- the realism report's picture --------------------------------------------------------------


def realism_histograms(report, path: str | Path, *, bins: int = 12) -> Path:
    """The realism report's picture (``report``, a :class:`hazebench.realism.RealismReport`):
    one panel per row of its :meth:`~hazebench.realism.RealismReport.rows`, histograms of the
    candidate's and the reference's per-frame values (as shares of each set's frames, so sets
    of different sizes compare), the reference range shaded, the accepted interval dashed and
    each set's mean marked. Written as PNG to ``path`` (atomically). Needs matplotlib (the
    ``plots`` extra).

    Raises
    ------
    ImportError
        matplotlib is not installed.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise ImportError("plots need matplotlib: pip install 'hazebench[plots]'") from None
    rows = report.rows()
    ncols = 4
    nrows = -(-len(rows) // ncols)
    # fixed margins: constrained layout would double the drawing time of these 12 panels
    fig, axes = plt.subplots(nrows, ncols, figsize=(4 * ncols, 2.9 * nrows))
    fig.subplots_adjust(left=0.04, right=0.99, bottom=0.07, top=0.92, wspace=0.22, hspace=0.5)
    axes = axes.ravel()
    ref_colour, cand_colour = "tab:blue", "tab:orange"
    for ax, row in zip(axes, rows):
        ref = finite_values(report.reference.values(row["name"]))
        cand = finite_values(report.candidate.values(row["name"]))
        every = np.concatenate([ref, cand] + ([np.asarray(row["bounds"])] if row["bounds"] else []))
        if every.size:
            lo, hi = float(every.min()), float(every.max())
            if hi - lo < 1e-9:
                lo, hi = lo - 0.5e-3, hi + 0.5e-3
            edges = np.linspace(lo, hi, bins + 1)
            if ref.size:
                ax.axvspan(ref.min(), ref.max(), color=ref_colour, alpha=0.12, label="reference range")
                ax.hist(ref, edges, weights=np.full(ref.size, 1 / ref.size), color=ref_colour, alpha=0.55,
                        label=f"reference ({ref.size})")
                ax.axvline(ref.mean(), color=ref_colour, lw=1.5)
            if cand.size:
                ax.hist(cand, edges, weights=np.full(cand.size, 1 / cand.size), color=cand_colour, alpha=0.55,
                        label=f"candidate ({cand.size})")
                ax.axvline(cand.mean(), color=cand_colour, lw=1.5)
            if row["bounds"]:
                for b in row["bounds"]:
                    ax.axvline(b, color="0.3", ls="--", lw=0.8)
        verdict = {True: "inside", False: "OUTSIDE", None: "n/a"}[row["inside"]]
        ax.set_title(f"{row['name']}: {verdict}", fontsize=9,
                     color={True: "tab:green", False: "tab:red", None: "0.4"}[row["inside"]])
        ax.set_xlabel(row["label"], fontsize=7)
        ax.set_ylabel("share of frames", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axes[len(rows):]:
        ax.axis("off")
    axes[0].legend(loc="best", fontsize=7)
    fig.suptitle(f"candidate ({len(report.candidate)} frames) against the reference ({len(report.reference)} real "
                 f"frames): protocol {report.protocol} v{report.protocol_version}, {report.draws} haze draws; "
                 "shaded: reference range, dashed: accepted interval, lines: means", fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with _io.atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=100)
    finally:
        plt.close(fig)
    return path
