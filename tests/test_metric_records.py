"""The metric records: one per metric, and the harness, leaderboard and pictures read them.

Also: a depth panel of a comparison grid is scaled by exactly the factor behind its label's
number, on frames with missing (zero) depth; and no module imports another's private names.
"""

from __future__ import annotations

import ast
import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from hazebench import leaderboard, report, results, scoring
from hazebench.contract import check_prediction
from hazebench.generate import generate
from hazebench.harness import evaluate
from hazebench.metrics import records
from hazebench.metrics.records import METRIC_RECORDS, METRICS, OUTPUTS, Metric, Pair, headline, metric_record
from hazebench.models import Prediction, load_model
from hazebench.protocol import load_protocol
from hazebench.sources import FolderSource
from hazebench.sources.rooms import render_room

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def holed(tmp_path_factory):
    """Two rendered rooms at 96 x 128 whose depth misses its top 30 rows and a block (0 = no
    measurement, as raw Kinect depth), hazed by the folder protocol (4 draws each, depth
    scored at the frames' own size); DCP (scale-free depth) and the hazy baseline scored."""
    tmp = tmp_path_factory.mktemp("records")
    folder = tmp / "rgbd"
    folder.mkdir()
    for i in range(2):
        rgb, depth = render_room(1, i, (96, 128))
        depth = depth.copy()
        depth[:30] = 0
        depth[60:80, 10:50] = 0
        np.save(folder / f"f{i}_rgb.npy", rgb)
        np.save(folder / f"f{i}_depth.npy", depth)
    generate(load_protocol("folder"), FolderSource(folder), tmp / "data", workers=1)
    dcp = evaluate("dcp", tmp / "data", out=tmp / "dcp", limit=4)
    hazy = evaluate("hazy", tmp / "data", out=tmp / "hazy", limit=4)
    return tmp / "data", dcp, hazy


def _patched(monkeypatch, name: str, **changes) -> Metric:
    """Swap metric ``name``'s record for a changed one everywhere the table is read."""
    table = tuple(dataclasses.replace(m, **changes) if m.name == name else m for m in METRIC_RECORDS)
    for module in (records, results, scoring):
        monkeypatch.setattr(module, "METRIC_RECORDS", table)
    monkeypatch.setattr(records, "_BY_NAME", {m.name: m for m in table})
    return records.metric_record(name)


# -- the table ---------------------------------------------------------------------------------


def test_every_reported_metric_has_exactly_one_record(holed):
    _, dcp, _ = holed
    assert len(set(METRICS)) == len(METRICS) == len(METRIC_RECORDS)
    assert list(dcp.record["aggregates"]) == list(METRICS)
    other = {"model", "tuple_id", "split", "frame", "draw", "airlight", "beta", "hazy_sha256", "depth_scaling",
             "depth_scale_factor", "depth_shift", "depth_n_valid"}
    assert [c for c in dcp.tuples.columns if c not in other] == list(METRICS)
    for m in METRICS:  # four leaderboard columns per metric, each once
        for c in (m, f"{m}_ci_low", f"{m}_ci_high", f"{m}_n"):
            assert leaderboard.COLUMNS.count(c) == 1, c
    assert {m.output for m in METRIC_RECORDS} == set(OUTPUTS)
    assert [headline(o).name for o in OUTPUTS] == ["ssim_dehazed", "ssim_transmission", "airlight_abs_error",
                                                   "depth_rmse"]


def test_every_records_direction_is_what_its_metric_does():
    """Each record's ``better`` is read off the metric itself: a perfect prediction scores
    better, by the record's direction, than one degraded a little, which scores better than one
    degraded a lot (images, maps and airlight by noise and offset; depth by a growing error,
    all pixels well inside 1.25 of the truth for the small one and beyond 1.25^3 for the large)."""
    from hazebench.metrics import depth_metrics

    rng = np.random.default_rng(0)
    img = rng.uniform(0.2, 0.8, (48, 64, 3))
    grey = img.mean(axis=2)
    gt = rng.uniform(1.0, 8.0, (48, 64))
    air = np.array([0.7, 0.72, 0.75])
    made = {  # output -> (perfect, slightly off, far off), each as the record's score takes it
        "dehazed": [Pair(np.clip(img + e * rng.standard_normal(img.shape), 0, 1), img) for e in (0.0, 0.02, 0.2)],
        "transmission": [Pair(np.clip(grey + e * rng.standard_normal(grey.shape), 0, 1), grey)
                         for e in (0.0, 0.02, 0.2)],
        "airlight": [Pair(air + e, air) for e in (0.0, 0.02, 0.2)],
        "depth": [depth_metrics(gt * f, gt) for f in (1.0, 1.05, 2.5)],
    }
    for m in METRIC_RECORDS:
        perfect, near, far = (m.score(x) for x in made[m.output])
        order = [perfect, near, far] if m.lower_is_better else [-perfect, -near, -far]
        if m.name.startswith("depth_delta"):  # a threshold count: the small error still scores perfect
            assert order[0] == order[1] < order[2], (m.name, perfect, near, far)
        else:
            assert order[0] <= order[1] < order[2], (m.name, perfect, near, far)


def test_a_cap_counts_values_above_it_at_the_cap_and_pooling_follows_the_protocol():
    """PSNR of identical images is infinite: its record caps it (100 dB, as its docs say);
    every record pools over pixels exactly when it is a depth metric under a pixel-pooled
    protocol, a root metric pooling its squares."""
    psnr = metric_record("psnr_dehazed")
    assert psnr.cap == 100.0 and [m.name for m in METRIC_RECORDS if m.cap is not None] == ["psnr_dehazed"]  # docs
    img = np.full((8, 8, 3), 0.5)
    assert psnr.score(Pair(img, img)) == math.inf
    assert psnr.capped(np.array([math.inf, 20.0])).tolist() == [psnr.cap, 20.0]
    assert all(m.cap is None or m.capped(np.array([math.inf]))[0] == m.cap for m in METRIC_RECORDS)
    assert all(m.pools_pixels("pixel-pooled") == (m.output == "depth") for m in METRIC_RECORDS)
    assert not any(m.pools_pixels("image-mean") for m in METRIC_RECORDS)
    assert all(m.pools_squares == m.name.startswith(("depth_rmse",)) for m in METRIC_RECORDS)


def test_docs_define_every_metric():
    text = (ROOT / "docs" / "metrics.md").read_text()
    for m in METRIC_RECORDS:
        assert f"`{m.name}`" in text, m.name


def test_unknown_metric_and_bad_record():
    with pytest.raises(ValueError, match=r"unknown metric 'ssim'; valid: ssim_dehazed, psnr_dehazed"):
        metric_record("ssim")
    with pytest.raises(ValueError, match=r"unknown output 'haze'"):
        headline("haze")
    with pytest.raises(ValueError, match=r"metric 'x': better must be one of"):
        Metric("x", "dehazed", "", "up", "X", float)
    with pytest.raises(ValueError, match=r"metric 'x': pooling must be one of"):
        Metric("x", "dehazed", "", "higher", "X", float, pooling="median")


def test_a_new_metric_is_one_entry_and_its_function(holed, monkeypatch):
    """An entry appended to the table is scored per tuple and aggregated, with no other change."""
    data, dcp, _ = holed
    mae = Metric("mae_dehazed", "dehazed", "mean |J_pred - J|", "lower", "MAE",
                 lambda p: float(np.mean(np.abs(p.pred.astype(np.float64) - p.truth))))
    table = (*METRIC_RECORDS, mae)
    for module in (records, results, scoring):
        monkeypatch.setattr(module, "METRIC_RECORDS", table)
    from hazebench import open_dataset

    ds = open_dataset(data)
    sample = ds["test"][0]
    dehazed = np.full((512, 512, 3), 0.5, np.float32)
    row = scoring.score_tuple(sample, Prediction(dehazed=dehazed), ds.protocol.scoring)
    clear = scoring.unit_at(sample.clear, (512, 512), "bilinear")
    assert row["mae_dehazed"] == float(np.mean(np.abs(0.5 - clear.astype(np.float64))))
    tuples = dcp.tuples.assign(mae_dehazed=[0.1, 0.2, 0.3, 0.4])
    assert results.aggregate(tuples)["mae_dehazed"]["mean"] == pytest.approx(0.25)


# -- the readers read the records ------------------------------------------------------------------


def test_harness_reads_cap_direction_and_pooling_from_the_record(holed, monkeypatch):
    _, dcp, hazy = holed
    t = dcp.tuples.assign(psnr_dehazed=[math.inf, 20.0, math.inf, 20.0])
    assert results.aggregate(t)["psnr_dehazed"]["mean"] == 60.0
    _patched(monkeypatch, "psnr_dehazed", cap=50.0)
    assert results.aggregate(t)["psnr_dehazed"]["mean"] == 35.0
    rmse = results.aggregate(t, depth_aggregation="pixel-pooled")["depth_rmse"]["mean"]
    n = t.depth_n_valid.to_numpy(float)
    assert rmse == pytest.approx(math.sqrt((n * t.depth_rmse**2).sum() / n.sum()), rel=1e-12)
    _patched(monkeypatch, "depth_rmse", pooling="pixel-mean")
    rmse = results.aggregate(t, depth_aggregation="pixel-pooled")["depth_rmse"]["mean"]
    assert rmse == pytest.approx((n * t.depth_rmse).sum() / n.sum(), rel=1e-12)
    assert {r["metric"]: r["better"] for r in results.compare(dcp.out, hazy.out)}["ssim_dehazed"] == "higher"
    _patched(monkeypatch, "ssim_dehazed", better="lower")
    assert {r["metric"]: r["better"] for r in results.compare(dcp.out, hazy.out)}["ssim_dehazed"] == "lower"


def test_leaderboard_ranks_by_the_records_direction(monkeypatch):
    rows = pd.DataFrame(leaderboard.reported_rows("lee2020")[:3]).assign(
        source="measured", model=["a", "b", "c"], ssim_dehazed=[0.5, 0.9, 0.7])

    def order():
        return [line.split()[0] for line in leaderboard.format_table(rows, sort="ssim_dehazed").splitlines()[1:]]

    assert order() == ["b", "c", "a"]
    _patched(monkeypatch, "ssim_dehazed", better="lower")
    assert order() == ["a", "c", "b"]
    default = leaderboard.format_table(rows).splitlines()[0].split()
    assert [c for c in default if c in METRICS] == [m.name for m in METRIC_RECORDS if m.in_table]


def test_pictures_read_direction_label_and_cap_from_the_record(holed, monkeypatch, tmp_path):
    _, dcp, _ = holed
    runs = [results.load_results(dcp.out)]
    t = runs[0][0]
    best, worst = t.loc[t.ssim_dehazed.idxmax()].tuple_id, t.loc[t.ssim_dehazed.idxmin()].tuple_id
    assert report.select_tuples(runs, best_worst=True) == [best, worst]
    _patched(monkeypatch, "ssim_dehazed", better="lower", label="XSSIM")
    assert report.select_tuples(runs, best_worst=True) == [worst, best]
    texts = []
    monkeypatch.setattr(report, "_label", lambda panel, text: texts.append(text) or panel)
    report.comparison_grid([dcp.out], tmp_path / "g.png", ids=[best], panel=(48, 64))
    assert texts[1].startswith("dcp  XSSIM ")
    pytest.importorskip("matplotlib")
    seen = []
    real = report.bootstrap_ci
    monkeypatch.setattr(report, "bootstrap_ci", lambda v, **kw: seen.append(v) or real(v, **kw))
    _patched(monkeypatch, "psnr_dehazed", cap=1.0)
    report.haze_density_plot([dcp.out], tmp_path / "p.png", metric="psnr_dehazed", bins=2)
    assert seen and all((v == 1.0).all() for v in seen)


# -- pictures show what was scored ---------------------------------------------------------------


def test_depth_panel_is_scaled_by_the_factor_behind_its_label(holed, monkeypatch, tmp_path):
    """On frames with missing depth (zeros), a scale-free depth panel is the depth its label's
    RMSE scored: at the scoring size and multiplied by exactly that tuple's depth_scale_factor,
    the median ratio over valid pixels. (The old panel took medians over all pixels, zeros
    included, and so was scaled unlike its number.)"""
    data, dcp, _ = holed
    from hazebench import open_dataset

    ds = open_dataset(data)
    sample = ds["test"][1]
    assert (sample.depth == 0).mean() > 0.3
    row = dcp.tuples.set_index("tuple_id").loc[sample.tuple_id]
    factor = row.depth_scale_factor
    assert row.depth_scaling == "median" and np.isfinite(factor)

    drawn, texts = [], []
    real_colour = report._colour
    monkeypatch.setattr(report, "_colour", lambda d, lo, hi: drawn.append(d) or real_colour(d, lo, hi))
    monkeypatch.setattr(report, "_label", lambda panel, text: texts.append(text) or panel)
    report.comparison_grid([dcp.out], tmp_path / "g.png", kind="depth", ids=[sample.tuple_id], panel=(48, 64))
    panel = drawn[0]  # the model's panel (the ground truth's comes after)
    assert texts[1] == f"dcp  RMSE {row.depth_rmse:.3f} (median-scaled)"

    model = load_model("dcp")
    pred = check_prediction("dcp", sample.tuple_id, model.predict(scoring.unit_at(sample.hazy, (512, 512),
                                                                                          "bilinear")), (512, 512),
                                    scale_free=bool(getattr(model, "depth_scale_free", False)))
    at_score_size = np.maximum(cv2.resize(pred.depth, (128, 96), interpolation=cv2.INTER_LINEAR), 0)
    np.testing.assert_array_equal(panel, at_score_size * np.float32(factor))
    gt = sample.depth
    valid = (gt >= 1e-3) & (gt <= 10.0) & (at_score_size > 0)  # the folder protocol's depth range
    assert factor == pytest.approx(float(np.median(gt[valid])) / float(np.median(at_score_size[valid])), rel=1e-6)
    all_pixels = float(np.median(gt) / np.median(at_score_size))
    assert abs(all_pixels / factor - 1) > 0.05, "zeros would have moved the factor"
    # and the label's number is that panel's RMSE over the valid pixels, as scored
    scored = scoring.score_tuple(sample, pred, ds.protocol.scoring)
    assert scored["depth_rmse"] == row.depth_rmse and scored["depth_scale_factor"] == factor


def test_depth_as_scored_is_what_score_tuple_scores(holed):
    data, _, _ = holed
    from hazebench import open_dataset
    from hazebench.metrics import depth_metrics

    ds = open_dataset(data)
    sample, sc = ds["test"][0], ds.protocol.scoring
    for scale_free in (False, True):
        pred = Prediction(depth=np.linspace(0.5, 4, 512 * 512, dtype=np.float32).reshape(512, 512),
                          depth_scale_free=scale_free)
        depth, gt, factor = scoring.depth_as_scored(sample, pred, sc)
        row = scoring.score_tuple(sample, pred, sc)
        m = depth_metrics(depth, gt, min_depth=sc.depth_range[0], max_depth=sc.depth_range[1])
        assert row["depth_rmse"] == m.rmse and row["depth_n_valid"] == m.n_valid
        assert math.isnan(factor) == math.isnan(row["depth_scale_factor"]) == (not scale_free)
        if scale_free:
            assert row["depth_scale_factor"] == factor


# -- module boundaries -----------------------------------------------------------------------------


def test_no_module_imports_a_private_name_of_another():
    """``from hazebench.x import _y`` only for private *modules* (``_io``, ``_checks``)."""
    offenders = []
    for path in sorted((ROOT / "hazebench").rglob("*.py")) + sorted((ROOT / "benchmarks").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("hazebench"):
                for alias in node.names:
                    name = alias.name
                    is_module = (ROOT / node.module.replace(".", "/") / f"{name}.py").exists()
                    if name.startswith("_") and not name.startswith("__") and not is_module:
                        offenders.append(f"{path.relative_to(ROOT)}: {node.module}.{name}")
    assert offenders == []


def test_the_harness_still_offers_its_names():
    """Callers (README, docs, the CLI) import these from hazebench.harness."""
    from hazebench import harness

    for name in ("evaluate", "EvaluationResult", "METRICS", "bootstrap_ci", "PredictionError", "compare",
                 "load_results", "check_prediction", "score_tuple", "aggregate", "git_commit", "PSNR_CAP_DB"):
        assert hasattr(harness, name), name
    assert harness.METRICS == METRICS
