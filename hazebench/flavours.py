"""One model's numbers under every image-metric flavour (``hazebench compare-flavours``).

Papers that all say "SSIM (Wang et al. 2004)" compute it differently (:data:`hazebench.metrics.
FLAVOURS`: DehazeFormer pools the pair to a short side of about 256, the super-resolution
repositories score the BT.601 luma, MATLAB pads by replication and filters RGB as a volume,
others round to 8 bits first). :func:`compare_flavours` runs a model once over a split and scores
every tuple's prediction in each flavour, so that the spread one model's number has between them
can be set beside the differences between models that a table of published numbers shows.

The model runs through :func:`hazebench.harness.evaluate` (same inputs, same checks, the same
numbers under the protocol's own flavour as ``hazebench evaluate``), into a temporary results
folder that is removed afterwards: nothing is written unless asked (``write_csv``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hazebench import run_record
from hazebench.metrics.image import FLAVOURS
from hazebench.metrics.records import FLAVOURED

__all__ = ["FlavourComparison", "compare_flavours", "summarise", "format_comparison", "write_csv"]


@dataclasses.dataclass(frozen=True)
class FlavourComparison:
    """What :func:`compare_flavours` found.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per flavour, in the order asked: ``flavour``, ``default`` (the protocol's own),
        ``reproduces``, and for each flavoured metric the model predicts (``ssim_dehazed``,
        ``psnr_dehazed``, ``ssim_transmission``) its mean over the tuples (PSNR capped at
        100 dB, as in every mean), ``<metric>_minus_default`` and ``<metric>_n``.
    tuples : pandas.DataFrame
        One row per tuple and flavour: ``tuple_id``, ``frame``, ``flavour`` and the metrics.
    default : str
        The protocol's flavour (``ssim_flavour``), the one the differences are taken from.
    record : dict
        The run record of the evaluation under the default flavour (``run.json``: model,
        protocol, data, its aggregates with their 95 % intervals).
    """

    table: Any
    tuples: Any
    default: str
    record: dict[str, Any]

    @property
    def metrics(self) -> list[str]:
        """The flavoured metrics the model predicts (columns of :attr:`table`)."""
        return [m.name for m in FLAVOURED if m.name in self.table.columns]


def summarise(tuples, default: str, flavours: Sequence[str]):
    """The per-flavour table of :class:`FlavourComparison` from its per-tuple rows."""
    import pandas as pd

    rows = []
    for f in flavours:
        sub = tuples[tuples["flavour"] == f]
        row: dict[str, Any] = {"flavour": f, "default": f == default, "reproduces": FLAVOURS[f].reproduces}
        for m in FLAVOURED:
            values = sub[m.name].to_numpy(dtype=np.float64)
            values = m.capped(values[~np.isnan(values)])
            row[m.name] = float(np.mean(values)) if values.size else math.nan
            row[f"{m.name}_n"] = int(values.size)
        rows.append(row)
    table = pd.DataFrame(rows)
    base = table[table["flavour"] == default]
    for m in FLAVOURED:
        if not table[f"{m.name}_n"].any():  # not predicted: no columns
            table = table.drop(columns=[m.name, f"{m.name}_n"])
            continue
        ref = float(base[m.name].iloc[0]) if len(base) else math.nan
        table.insert(table.columns.get_loc(m.name) + 1, f"{m.name}_minus_default", table[m.name] - ref)
    return table


def compare_flavours(
    model_spec: str,
    data,
    *,
    flavours: Sequence[str] | None = None,
    split: str = "test",
    weights: str | None = None,
    limit: int | None = None,
    params: dict[str, Any] | None = None,
    batch_size: int = 1,
    layout: str | None = None,
    set_name: str | None = None,
    model=None,
    on_progress: Callable[[int, int], None] | None = None,
) -> FlavourComparison:
    """Run a model once over a split and score every tuple in every flavour.

    Parameters
    ----------
    model_spec, data, split, weights, limit, params, batch_size, layout, set_name, model
        As :func:`hazebench.harness.evaluate`.
    flavours : sequence of str, optional
        Which flavours, in the table's order [default: all of :data:`hazebench.metrics.
        FLAVOURS`]; the protocol's own is added first when missing (the differences are from it).

    Returns
    -------
    FlavourComparison

    Raises
    ------
    ValueError
        An unknown flavour (listing the valid ones); and whatever ``evaluate`` raises.
    """
    import pandas as pd

    from hazebench.harness import evaluate

    names = list(FLAVOURS) if flavours is None else list(dict.fromkeys(flavours))
    unknown = [f for f in names if f not in FLAVOURS]
    if unknown:
        raise ValueError(f"unknown flavour(s) {', '.join(map(repr, unknown))}; valid: "
                         f"{', '.join(map(repr, FLAVOURS))}")
    with tempfile.TemporaryDirectory(prefix="hazebench-flavours-") as tmp:
        result = evaluate(model_spec, data, split=split, weights=weights, limit=limit, out=Path(tmp) / "run",
                          model=model, batch_size=batch_size, on_progress=on_progress, params=params,
                          layout=layout, set_name=set_name, flavours=names)
    record = result.record
    default = run_record.protocol_flavour(record)
    tuples = result.flavours
    if default not in names:  # the evaluation's own scores are the default's
        own = result.tuples[["tuple_id", "frame", *(m.name for m in FLAVOURED)]].assign(flavour=default)
        tuples = pd.concat([own[tuples.columns], tuples], ignore_index=True)
        names.insert(0, default)
    return FlavourComparison(summarise(tuples, default, names), tuples, default, record)


def _fmt(metric: str, v: float, signed: bool = False) -> str:
    """SSIM to 4 decimals, PSNR to 2 (differences to 3: 8-bit rounding moves it by ~0.001 dB)."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    digits = (3 if signed else 2) if metric.startswith("psnr") else 4
    return f"{v:+.{digits}f}" if signed else f"{v:.{digits}f}"


def format_comparison(cmp: FlavourComparison) -> str:
    """The table as text (flavour, each metric and its difference from the default), then one
    line per metric with the spread: lowest and highest flavour, and the default's 95 % interval
    from the run (resampling frames) for scale."""
    table = cmp.table
    metrics = cmp.metrics
    headers = ["flavour"] + [h for m in metrics for h in (m, "- default")]
    lines = []
    for r in table.itertuples(index=False):
        r = r._asdict()
        cells = [r["flavour"] + (" (default)" if r["default"] else "")]
        for m in metrics:
            cells += [_fmt(m, r[m]), "" if r["default"] else _fmt(m, r[f"{m}_minus_default"], signed=True)]
        lines.append(cells)
    widths = [max(len(h), *(len(c[i]) for c in lines)) for i, h in enumerate(headers)]
    out = ["  ".join(h.ljust(w) if i == 0 else h.rjust(w) for i, (h, w) in enumerate(zip(headers, widths)))]
    out += ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))
            for cells in lines]
    out.append("")
    for m in metrics:
        values = table[["flavour", m]].dropna()
        if values.empty:
            continue
        lo, hi = values.loc[values[m].idxmin()], values.loc[values[m].idxmax()]
        agg = cmp.record["aggregates"].get(m, {})
        ci = ""
        if agg.get("n") and not math.isnan(agg.get("ci_low", math.nan)):
            half = (agg["ci_high"] - agg["ci_low"]) / 2
            ci = (f"; the default's 95% interval: [{_fmt(m, agg['ci_low'])}, {_fmt(m, agg['ci_high'])}]"
                  + (f", the spread is {(hi[m] - lo[m]) / half:.0f}x its half-width" if half > 0 else ""))
        out.append(f"{m}: {_fmt(m, lo[m])} ({lo['flavour']}) .. {_fmt(m, hi[m])} ({hi['flavour']}), spread "
                   f"{_fmt(m, hi[m] - lo[m])}{ci}")
    return "\n".join(out)


def write_csv(cmp: FlavourComparison, path: str | os.PathLike) -> Path:
    """The table as CSV, with the model, protocol, split and tuple count of the run in every row;
    written to a temporary name and renamed, so no half-written file is left."""
    from hazebench import _io

    rec = cmp.record
    r = run_record.RunRecord(rec)
    table = cmp.table.assign(model=r.model_name, model_spec=r.model_spec, protocol=r.protocol["name"],
                             protocol_version=r.protocol["version"], split=r.split, n_tuples=r.tuples_scored,
                             dataset_fingerprint=r.scored_fingerprint)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _io.atomic_path(path) as tmp:
        table.to_csv(tmp, index=False)
    return path
