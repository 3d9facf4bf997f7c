"""The paper's experiments as commands: ``hazebench experiment table3|table4|table5``.

Each table is a list of entries, each a model to train (or not) and score. An experiment
trains every entry on the dataset's ``train`` split with one schedule (the paper's by default;
smaller ones for a quick look), scores it on the ``test`` split, writes every run's row to the
experiment's leaderboard (``OUT/TABLE.csv`` and ``.parquet``, the entries' names as models) and
the table in the paper's layout, our number with its 95 % interval beside the paper's
(``OUT/TABLE.md``, the paper's from ``protocols/reported/lee2020.toml``: measured on NYU, so
only lee2020 data makes them comparable).

- ``table3``: Table III's ablation of the joint network: the baseline without decoder D (so
  without depth and consistency losses), with decoder D but no consistency loss, and the whole
  network.
- ``table4``: Table IV's dehazing comparison among the models hazebench has: DCP (no
  training), AOD-Net and the joint network, each trained here.
- ``table5``: Table V's depth comparison: the RGB-only regressor (Ma and Karaman's ResNet-50
  with up-projection, as the paper's) and the joint network, each trained here.

An interrupted experiment is run again with the same command: finished runs (a results folder
with its ``run.json``) are kept, an interrupted training resumes.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["EXPERIMENTS", "Entry", "run_experiment", "paper_table"]


@dataclasses.dataclass(frozen=True)
class Entry:
    """One row of a table: ``label`` (the paper's row, as in protocols/reported/lee2020.toml),
    the registered model that scores it, and how to build its training task (None: no
    training)."""

    label: str
    model: str
    task: Callable[[dict[str, Any]], Any] | None


def _joint(**kw):
    def make(opts):
        from hazebench.baselines.joint.losses import LossWeights
        from hazebench.baselines.joint.model import JointTask

        weights = LossWeights(consistency=0.0) if kw.get("no_consistency") else LossWeights()
        return JointTask(opts.get("variant", "paper"), weights, opts.get("encoder_weights"),
                         depth_decoder=kw.get("depth_decoder", True))
    return make


def _aodnet(opts):
    from hazebench.baselines.aodnet import AODNetTask

    return AODNetTask()


def _rgbdepth(opts):
    from hazebench.baselines.rgbdepth import RGBDepthTask

    return RGBDepthTask("resnet50", "upproj", opts.get("rgbdepth_encoder_weights"))


EXPERIMENTS: dict[str, dict[str, Any]] = {
    "table3": {
        "title": "Table III: ablation of the joint network",
        "metrics": ("ssim_dehazed", "ssim_transmission", "depth_rmse"),
        "entries": (Entry("joint-baseline", "joint", _joint(depth_decoder=False)),
                    Entry("joint-no-consistency", "joint", _joint(no_consistency=True)),
                    Entry("joint", "joint", _joint())),
    },
    "table4": {
        "title": "Table IV: dehazing",
        "metrics": ("ssim_dehazed", "ssim_transmission"),
        "entries": (Entry("dcp", "dcp", None), Entry("aodnet", "aodnet", _aodnet), Entry("joint", "joint", _joint())),
    },
    "table5": {
        "title": "Table V: depth",
        "metrics": ("depth_rmse", "depth_rel", "depth_delta1", "depth_delta2", "depth_delta3"),
        "entries": (Entry("rgbdepth", "rgbdepth", _rgbdepth), Entry("joint", "joint", _joint())),
    },
}


def run_experiment(name: str, data: str | os.PathLike, out: str | os.PathLike, *, train_overrides: dict[str, Any],
                   options: dict[str, Any] | None = None, on_message: Callable[[str], None] = print) -> Path:
    """Train, score and tabulate experiment ``name`` (:data:`EXPERIMENTS`) on the dataset at
    ``data`` into the folder ``out``; returns the leaderboard CSV.

    ``train_overrides``: :class:`hazebench.train.TrainConfig` fields for every training
    (epochs, size, ...; empty: each task's paper schedule). ``options``: ``variant`` of the joint
    network (default "paper") and ``encoder_weights`` (DenseNet-201) and
    ``rgbdepth_encoder_weights`` (ResNet-50) for ImageNet initialisation.
    """
    from hazebench import _io
    from hazebench.harness import evaluate
    from hazebench.leaderboard import leaderboard_row, read_leaderboard, update_leaderboard
    from hazebench.results import load_results
    from hazebench.train import TrainConfig, train

    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; valid: {', '.join(EXPERIMENTS)}")
    spec, options, out = EXPERIMENTS[name], dict(options or {}), Path(out)
    board = out / f"{name}.csv"
    for entry in spec["entries"]:
        results = out / "results" / entry.label
        weights = None
        if entry.task is not None:
            task = entry.task(options)
            run = out / "runs" / entry.label
            if not (results / "run.json").exists():
                resume = (run / "last.pt").exists()
                on_message(f"{name}: training {entry.label}{' (resumed)' if resume else ''} -> {run}")
                train(task, data, run, TrainConfig.for_task(task, **train_overrides), resume=resume,
                      on_epoch=lambda row, label=entry.label: on_message(
                          f"  {label} epoch {row['epoch']}: total {row['total']:.4f} (val {row['val_total']:.4f}), "
                          f"{row['seconds']:.0f} s"))
            weights = str(run / "best.pt")
        if (results / "run.json").exists():
            record = load_results(results)[1]
            on_message(f"{name}: {entry.label} already scored ({results})")
        else:
            on_message(f"{name}: scoring {entry.label}")
            record = evaluate(entry.model, data, weights=weights, out=results).record
        row = leaderboard_row(record)
        row["model"] = entry.label
        update_leaderboard(board, row)
    md = out / f"{name}.md"
    _io.atomic_write_bytes(md, paper_table(name, read_leaderboard(board)).encode())
    on_message(f"{name}: {board} (and .parquet), {md}")
    return board


def paper_table(name: str, board) -> str:
    """The experiment's table in the paper's layout, Markdown: one row per entry, for each metric
    our mean [95 % interval] and the paper's number."""
    from hazebench.leaderboard import reported_rows

    spec = EXPERIMENTS[name]
    paper = {r["model"]: r for r in reported_rows("lee2020")}
    measured = board[board["source"] == "measured"]
    protocols = sorted({f"{p} v{int(v)}" for p, v in zip(measured["protocol"], measured["protocol_version"])})
    head = ["", *[f"{m} (ours)" for m in spec["metrics"]], *[f"{m} (paper)" for m in spec["metrics"]]]
    lines = [f"# {spec['title']}", "",
             f"Ours: {', '.join(protocols) or 'no runs'}, test split, 95 % bootstrap intervals over frames. The "
             "paper's: NYU-Depth V2 under lee2020 (Lee et al. 2020), comparable only on lee2020 data.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for entry in spec["entries"]:
        rows = measured[measured["model"] == entry.label]
        ours = []
        for m in spec["metrics"]:
            if len(rows) and not _missing(rows.iloc[-1][m]):
                r = rows.iloc[-1]
                ours.append(f"{r[m]:.4f} [{r[m + '_ci_low']:.4f}, {r[m + '_ci_high']:.4f}]")
            else:
                ours.append("-")
        theirs = [f"{paper[entry.label][m]:.4f}" if entry.label in paper and not _missing(paper[entry.label][m])
                  else "-" for m in spec["metrics"]]
        lines.append("| " + " | ".join([entry.label, *ours, *theirs]) + " |")
    return "\n".join(lines) + "\n"


def _missing(v) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))
