"""Depth alignment (none, median, least-squares scale and shift in disparity), evaluation crops
(Eigen's NYU crop, Garg's KITTI crop) and the depth cap: the maths, the scoring, and what runs
record (evaluate --depth-align / --depth-crop / --depth-cap). No transformers needed."""

from __future__ import annotations

import dataclasses
import json
import math
import types

import click
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from hazebench.cli import main
from hazebench.harness import evaluate
from hazebench.leaderboard import COLUMNS, KEY, leaderboard_row, read_leaderboard, update_leaderboard
from hazebench.metrics import depth_metrics
from hazebench.metrics.depth import DEPTH_CROPS, crop_mask, median_scale, scale_shift_align, scale_shift_fit
from hazebench.models import ModelError, Prediction
from hazebench.protocol import load_protocol
from hazebench.results import merge_results
from hazebench.scoring import DEPTH_ALIGNMENTS, DepthOptions, depth_as_scored, score_tuple
from tests.support import small_rooms_dataset

# float64 alignment of float64 maps: rounding only
TOL_F64 = 1e-12


def _truth(shape=(48, 64), seed=0):
    return np.random.default_rng(seed).uniform(0.5, 9.0, shape)


# -- the fit ------------------------------------------------------------------------------------------


def test_scale_shift_fit_by_hand():
    """Three pixels, ground truth 1, 2, 4 m (disparities d = 1, 1/2, 1/4), prediction p = 0, 1, 3.
    By hand: mean p = 4/3, mean d = 7/12, sum (p - mean p)^2 = 14/3,
    sum (p - mean p)(d - mean d) = -13/12, so s = -13/56 and t = 7/12 + (13/56)(4/3) = 25/28."""
    gt = np.array([[1.0, 2.0, 4.0]])
    p = np.array([[0.0, 1.0, 3.0]])
    s, t = scale_shift_fit(p, gt)
    assert s == pytest.approx(-13 / 56, abs=TOL_F64) and t == pytest.approx(25 / 28, abs=TOL_F64)
    # the same as numpy's least squares on [p 1] [s t]' = 1/g
    want, *_ = np.linalg.lstsq(np.stack([p.ravel(), np.ones(3)], axis=1), 1 / gt.ravel(), rcond=None)
    assert (s, t) == pytest.approx(tuple(want), abs=TOL_F64)


@pytest.mark.parametrize("a, b", [(2.5, -0.3), (0.01, 7.0), (-3.0, 1.0), (2.0, 1e4)])
def test_an_affine_function_of_true_disparity_aligns_to_the_ground_truth_exactly(a, b):
    """Exact to rounding, a large offset too (sums about the means: no cancellation)."""
    gt = _truth()
    depth, s, t = scale_shift_align(a / gt + b, gt, max_depth=10.0)
    assert s == pytest.approx(1 / a, rel=TOL_F64) and t == pytest.approx(-b / a, abs=1e-10)
    np.testing.assert_allclose(depth, gt, rtol=1e-10)
    m = depth_metrics(depth, gt)
    assert m.rmse < 1e-9 and m.delta1 == 1.0


def test_only_valid_pixels_are_fitted():
    """Pixels without ground truth (0), or beyond the range, do not move the fit."""
    gt = _truth()
    p = 2.0 / gt + 0.5
    gt_holed = gt.copy()
    gt_holed[:10] = 0.0
    gt_holed[10:12] = 50.0  # beyond max_depth
    p_holed = p.copy()
    p_holed[:12] = 1e6  # nonsense where nothing is scored
    assert scale_shift_fit(p_holed, gt_holed) == pytest.approx(scale_shift_fit(p, gt), rel=1e-12)


def test_a_constant_prediction_fits_the_mean_true_disparity():
    gt = _truth()
    s, t = scale_shift_fit(np.full(gt.shape, 3.0), gt)
    assert s == 0.0 and t == pytest.approx(np.mean(1 / gt), rel=1e-12)


def test_the_aligned_disparity_is_clamped_at_one_over_the_cap():
    """An aligned disparity below 1/cap (a depth beyond the cap, or at or past infinity) is the
    cap: Ranftl et al.'s disparity_cap. The default cap is max_depth."""
    gt = np.array([[1.0, 2.0, 4.0, 8.0]])
    p = 1 / gt
    p_far = p.copy()
    p_far[0, 3] = -5.0  # s = 1, t = 0 is no longer the fit, but the far pixel must come out at the cap
    depth, s, t = scale_shift_align(p_far, gt, cap=5.0)
    assert s * -5.0 + t < 1 / 5.0 and depth[0, 3] == pytest.approx(5.0, rel=1e-15)
    depth, _, _ = scale_shift_align(p_far, gt, max_depth=9.0)
    assert depth[0, 3] == pytest.approx(9.0, rel=1e-15)
    assert depth.max() <= 9.0 + 1e-12


def test_fit_errors():
    gt = _truth()
    with pytest.raises(ValueError, match="no valid ground-truth pixel"):
        scale_shift_fit(np.ones_like(gt), np.zeros_like(gt))
    with pytest.raises(ValueError, match="non-finite"):
        scale_shift_fit(np.full(gt.shape, np.nan), gt)
    with pytest.raises(ValueError, match="same shape"):
        scale_shift_fit(np.ones((2, 2)), gt)
    for cap in (0.0, 1e-4, math.inf):
        with pytest.raises(ValueError, match="cap"):
            scale_shift_align(1 / gt, gt, cap=cap)


# -- crops -----------------------------------------------------------------------------------------


def test_eigen_crop_is_nyus_45_471_41_601():
    """BTS, AdaBins and ZoeDepth: eval_mask[45:471, 41:601] on the 480 x 640 frame."""
    m = crop_mask((480, 640), "eigen")
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    assert (rows[0], rows[-1], cols[0], cols[-1]) == (45, 470, 41, 600)
    assert m.sum() == 426 * 560 == 238_560
    assert m[45:471, 41:601].all()
    # at half size the bounds scale with the frame (integer floor)
    half = crop_mask((240, 320), "eigen")
    assert half.sum() == (235 - 22) * (300 - 20) and half[22:235, 20:300].all()


def test_garg_crop_fractions():
    """monodepth2 / BTS / ZoeDepth: [int(0.40810811 h):int(0.99189189 h), int(0.03594771 w):int(0.96405229 w)];
    at KITTI's 375 x 1242: rows 153 to 370, columns 44 to 1196; at NYU's 480 x 640: 195:476, 23:616."""
    m = crop_mask((375, 1242), "garg")
    rows, cols = np.flatnonzero(m.any(axis=1)), np.flatnonzero(m.any(axis=0))
    assert (rows[0], rows[-1], cols[0], cols[-1]) == (153, 370, 44, 1196)
    assert m.sum() == 218 * 1153 == 251_354
    assert crop_mask((480, 640), "garg").sum() == (476 - 195) * (616 - 23)


def test_crop_errors():
    assert crop_mask((3, 4), "none").all()
    with pytest.raises(ValueError, match="unknown depth crop 'nyu'"):
        crop_mask((480, 640), "nyu")
    with pytest.raises(ValueError, match="two positive integers"):
        crop_mask((480,), "eigen")
    for crop in DEPTH_CROPS:  # every crop the options offer makes a mask, and only "none" keeps all
        mask = crop_mask((480, 640), crop)
        assert mask.shape == (480, 640) and mask.any() and (mask.all() == (crop == "none"))


# -- options -----------------------------------------------------------------------------------------


def test_depth_options():
    d = DepthOptions()
    assert d.as_dict() == {"align": "auto", "crop": "none", "cap": None} and d.tag() == "" and d.describe() == ""
    o = DepthOptions("scale-shift", "eigen", 10)
    assert o.cap == 10.0 and isinstance(o.cap, float)
    assert o.tag() == "_align-scale-shift_crop-eigen_cap10" and o.describe() == "crop eigen, cap 10 m"
    assert DepthOptions.from_dict(None) == d and DepthOptions.from_dict(o.as_dict()) == o
    for bad, match in (({"align": "least-squares"}, "unknown depth alignment"),
                       ({"crop": "kitti"}, "unknown depth crop"), ({"cap": 0}, "positive"),
                       ({"cap": -1.0}, "positive"), ({"cap": math.nan}, "positive"), ({"cap": True}, "positive"),
                       ({"cap": "10"}, "positive")):
        with pytest.raises(ValueError, match=match):
            DepthOptions(**bad)
    for align in DEPTH_ALIGNMENTS:  # every alignment offered is accepted and recorded as given
        assert DepthOptions(align).as_dict()["align"] == align
    # every alignment and crop evaluate offers is one DepthOptions accepts
    params = {p.name: p for p in main.commands["evaluate"].params}
    for align in params["depth_align"].type.choices:
        assert DepthOptions(align=align).align == align
    for crop in params["depth_crop"].type.choices:
        assert DepthOptions(crop=crop).crop == crop
    # evaluate parses every alignment and crop that DepthOptions accepts, and refuses others
    evaluate = main.commands["evaluate"]
    for flag, values, wrong in (("--depth-align", DEPTH_ALIGNMENTS, "least-squares"),
                                ("--depth-crop", DEPTH_CROPS, "kitti")):
        for value in values:
            ctx = evaluate.make_context("evaluate", ["--model", "dcp", "--data", "d", flag, value])
            assert ctx.params[flag[2:].replace("-", "_")] == value
        with pytest.raises(click.BadParameter, match=wrong):
            evaluate.make_context("evaluate", ["--model", "dcp", "--data", "d", flag, wrong])


def test_which_alignment_each_prediction_gets():
    metric, free, disp = (Prediction(depth=np.ones((2, 2), np.float32)),
                          Prediction(depth=np.ones((2, 2), np.float32), depth_scale_free=True),
                          Prediction(disparity=np.ones((2, 2), np.float32)))
    table = {"auto": ("none", "median", "scale-shift"), "none": ("none", ValueError, ValueError),
             "median": ("median", "median", ValueError), "scale-shift": ("scale-shift",) * 3}
    for align, want in table.items():
        for pred, w in zip((metric, free, disp), want):
            if w is ValueError:
                with pytest.raises(ValueError, match="cannot be scored|known only up to scale and shift"):
                    DepthOptions(align).alignment(pred)
            else:
                assert DepthOptions(align).alignment(pred) == w


# -- scoring one tuple ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scoring():
    """The rooms protocol's scoring, depth scored at each sample's own size (no resize)."""
    return dataclasses.replace(load_protocol("rooms").scoring, depth_score_size=None)


def _sample(gt):
    return types.SimpleNamespace(depth=gt.astype(np.float32), clear=np.zeros((*gt.shape, 3), np.float32),
                                 transmission=None, airlight=None)


def test_a_disparity_exactly_affine_in_the_truth_scores_zero_error(scoring):
    gt = _truth((480, 640)).astype(np.float32)
    pred = Prediction(disparity=(0.7 / gt.astype(np.float64) - 0.05).astype(np.float32))
    row = score_tuple(_sample(gt), pred, scoring)
    assert row["depth_scaling"] == "scale-shift"
    assert row["depth_scale_factor"] == pytest.approx(1 / 0.7, rel=1e-5)
    assert row["depth_shift"] == pytest.approx(0.05 / 0.7, rel=1e-4)
    assert row["depth_rmse"] < 1e-4 and row["depth_delta1"] == 1.0 and row["depth_n_valid"] == gt.size


def test_defaults_leave_the_scores_as_they_were(scoring):
    """DepthOptions() is no option at all: metric depth scored as it is (depth_metrics of the
    prediction), a scale-free one median-scaled; the shift stays empty."""
    gt = _truth((60, 80), seed=1).astype(np.float32)
    d = np.random.default_rng(2).uniform(0.3, 12, gt.shape).astype(np.float32)
    for pred in (Prediction(depth=d), Prediction(depth=d * 0.1, depth_scale_free=True)):
        a, b = score_tuple(_sample(gt), pred, scoring), score_tuple(_sample(gt), pred, scoring, DepthOptions())
        assert a == pytest.approx(b, nan_ok=True) and math.isnan(a["depth_shift"])
    want = depth_metrics(d, gt)
    assert score_tuple(_sample(gt), Prediction(depth=d), scoring)["depth_rmse"] == want.rmse
    # the scale-free one as it was scored before the options: median-scaled, then the metrics
    scaled = depth_metrics(median_scale(d * 0.1, gt), gt)
    row = score_tuple(_sample(gt), Prediction(depth=d * 0.1, depth_scale_free=True), scoring)
    assert row["depth_scaling"] == "median" and row["depth_rmse"] == pytest.approx(scaled.rmse, rel=1e-6)


def test_crop_restricts_the_scored_and_fitted_pixels(scoring):
    gt = _truth((480, 640), seed=3).astype(np.float32)
    disp = (1 / gt).astype(np.float32)
    outside = ~crop_mask(gt.shape, "eigen")
    disp[outside] = 123.0  # wrong everywhere outside the crop: must neither be fitted nor scored
    for crop, n in (("none", gt.size), ("eigen", 238_560), ("garg", 281 * 593)):
        row = score_tuple(_sample(gt), Prediction(disparity=disp), scoring, DepthOptions(crop=crop))
        assert row["depth_n_valid"] == n
    row = score_tuple(_sample(gt), Prediction(disparity=disp), scoring, DepthOptions(crop="eigen"))
    assert row["depth_rmse"] < 1e-4
    depth, gt_scored, _ = depth_as_scored(_sample(gt), Prediction(disparity=disp), scoring, DepthOptions(crop="eigen"))
    assert (gt_scored[outside] == 0).all() and (gt_scored[~outside] == gt[~outside]).all()


def test_the_cap_clips_the_scored_depth(scoring):
    gt = np.full((40, 50), 4.0, np.float32)
    pred = Prediction(depth=np.full(gt.shape, 9.0, np.float32))
    assert score_tuple(_sample(gt), pred, scoring)["depth_rmse"] == pytest.approx(5.0)
    row = score_tuple(_sample(gt), pred, scoring, DepthOptions(cap=6.0))
    assert row["depth_rmse"] == pytest.approx(2.0) and row["depth_scaling"] == "none"
    # median scaling first, then the cap (factor 4 / 9 brings 9 m to 4 m, under the cap)
    free = Prediction(depth=np.full(gt.shape, 9.0, np.float32), depth_scale_free=True)
    assert score_tuple(_sample(gt), free, scoring, DepthOptions(cap=3.0))["depth_rmse"] == pytest.approx(1.0)


def test_scale_shift_of_a_depth_prediction_inverts_it_first(scoring):
    """A depth (metric or up to scale) under --depth-align scale-shift: its disparity 1 / depth
    aligned; a depth 1 / (a / g + b) comes out as the truth."""
    gt = _truth((40, 50), seed=4).astype(np.float32)
    pred = Prediction(depth=(1 / (3.0 / gt.astype(np.float64) + 0.2)).astype(np.float32))
    row = score_tuple(_sample(gt), pred, scoring, DepthOptions("scale-shift"))
    assert row["depth_scaling"] == "scale-shift" and row["depth_rmse"] < 1e-4


def test_an_alignment_a_prediction_cannot_take_is_refused(scoring):
    gt = _truth((8, 8)).astype(np.float32)
    with pytest.raises(ValueError, match="scale and shift"):
        score_tuple(_sample(gt), Prediction(disparity=1 / gt), scoring, DepthOptions("median"))
    with pytest.raises(ValueError, match="up to scale"):
        score_tuple(_sample(gt), Prediction(depth=gt, depth_scale_free=True), scoring, DepthOptions("none"))


# -- what a run records ------------------------------------------------------------------------------


class Inverse:
    """A toy relative model: disparity = 2 x the image's mean brightness + 1 (not depth at all, but
    a disparity, up to scale and shift, that the harness must align)."""

    name = "inverse"
    outputs = ("depth",)

    def predict(self, image):
        return Prediction(disparity=(2.0 * image.mean(axis=2) + 1.0).astype(np.float32))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return small_rooms_dataset(tmp_path_factory.mktemp("align"), train=1, test=2, size=(48, 64))


def test_evaluate_records_the_options_in_results_and_leaderboard(data, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    board = tmp_path / "board.csv"
    runner = CliRunner()
    base = ["evaluate", "--model", "tests.test_depth_alignment:Inverse", "--data", str(data),
            "--leaderboard", str(board)]
    r = runner.invoke(main, base)
    assert r.exit_code == 0, r.output
    assert "depth scaling: scale-shift" in r.output
    r = runner.invoke(main, [*base, "--depth-crop", "eigen", "--depth-cap", "8"])
    assert r.exit_code == 0, r.output
    assert "depth scaling: scale-shift (crop eigen, cap 8 m)" in r.output
    default, opted = tmp_path / "results/inverse_small_test", tmp_path / "results/inverse_small_test_crop-eigen_cap8"
    rec = json.loads((opted / "run.json").read_text())
    assert rec["depth_scoring"] == {"align": "auto", "crop": "eigen", "cap": 8.0}
    assert json.loads((default / "run.json").read_text())["depth_scoring"] == DepthOptions().as_dict()
    tuples = pd.read_parquet(opted / "tuples.parquet")
    assert (tuples.depth_scaling == "scale-shift").all() and tuples.depth_shift.notna().all()
    assert (tuples.depth_n_valid <= 238_560).all()
    df = read_leaderboard(board)
    assert {"depth_align", "depth_crop", "depth_cap"} <= set(KEY) <= set(COLUMNS) and len(df) == 2
    row = df[df.depth_crop == "eigen"].iloc[0]
    assert (row.depth_align, row.depth_cap) == ("auto", 8.0)
    assert df[df.depth_crop == "none"].depth_cap.isna().all()
    # the same options again replace their own row
    r = runner.invoke(main, [*base, "--depth-crop", "eigen", "--depth-cap", "8"])
    assert r.exit_code == 0 and len(read_leaderboard(board)) == 2
    # a results folder of other options is refused to a run that would overwrite it
    r = runner.invoke(main, [*base, "--out", str(opted)])
    assert r.exit_code == 2 and "depth scoring" in r.output
    r = runner.invoke(main, [*base, "--depth-align", "median"])
    assert r.exit_code == 2 and "known only up to scale and shift" in r.output
    # show draws the depth each run scored, with its options
    r = runner.invoke(main, ["show", str(default), str(opted), "--kind", "depth", "--out", str(tmp_path / "g.png")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "g.png").stat().st_size > 0


def test_the_cap_must_lie_above_the_smallest_valid_depth(data, tmp_path):
    with pytest.raises(ModelError, match="smallest valid depth"):
        evaluate("dcp", data, out=tmp_path / "r", depth=DepthOptions(cap=1e-4))


def test_boards_written_before_the_options_read_as_their_defaults(data, tmp_path):
    """A board without the depth columns: its measured rows are the defaults, so a default rerun
    replaces its row; the published rows have none."""
    res = evaluate("dcp", data, out=tmp_path / "r")
    board = tmp_path / "board.csv"
    update_leaderboard(board, leaderboard_row(res.record))
    old = read_leaderboard(board).drop(columns=["depth_align", "depth_crop", "depth_cap"])
    old.to_csv(board, index=False)
    board.with_suffix(".parquet").unlink()
    df = read_leaderboard(board)
    assert list(df.columns[df.columns.get_loc("split") + 1:][:3]) == ["depth_align", "depth_crop", "depth_cap"]
    assert (df.depth_align.iloc[0], df.depth_crop.iloc[0]) == ("auto", "none") and math.isnan(df.depth_cap.iloc[0])
    update_leaderboard(board, leaderboard_row(res.record))
    assert len(read_leaderboard(board)) == 1
    rec = dict(res.record)
    del rec["depth_scoring"]  # a run record written before the options
    assert leaderboard_row(rec)["depth_align"] == "auto"


def test_jobs_carry_the_options_into_the_merge(data, tmp_path):
    opts = DepthOptions("scale-shift", "garg", 9.5)
    one = evaluate("dcp", data, out=tmp_path / "one", depth=opts)
    for k in (1, 2):
        evaluate("dcp", data, out=tmp_path / "jobs", depth=opts, shard=f"{k}/2")
    merged = merge_results([tmp_path / "jobs"])
    assert merged.record["depth_scoring"] == opts.as_dict()
    assert merged.tuples.equals(one.tuples)
    evaluate("dcp", data, out=tmp_path / "mixed", depth=opts, shard="1/2")
    with pytest.raises(ModelError, match="depth scoring"):
        evaluate("dcp", data, out=tmp_path / "mixed", shard="2/2")
