"""The harness: scores, the run record, bad predictions, the bootstrap and paired comparison.

The registry is tested in test_registry.py, leaderboards in test_leaderboard.py, the metric
records in test_metric_records.py."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from hazebench import open_dataset
from hazebench.cli import main
from hazebench.harness import PredictionError, bootstrap_ci, compare, evaluate, load_results
from hazebench.leaderboard import read_leaderboard
from hazebench.metrics import depth_metrics, psnr, ssim
from hazebench.models import ModelError, Prediction
from hazebench.protocol import load_protocol
from tests.support import generate_rooms, small_rooms_dataset, small_rooms_protocol

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A small rooms dataset: 4 test frames x 2 draws at 96 x 128, scored at the protocol's
    sizes (input 512 x 512, depth 480 x 640)."""
    return small_rooms_dataset(tmp_path_factory.mktemp("harness"), train=2, test=4, frames_per_shard=2)


class ConstantDepth:
    name = "constant-depth"

    def __init__(self, value=3.0, scale_free=False):
        self.value, self.scale_free = value, scale_free

    def predict(self, hazy):
        return Prediction(depth=np.full(hazy.shape[:2], self.value, np.float32), depth_scale_free=self.scale_free)


class Broken:
    """Returns one configurable kind of bad prediction for tuple index >= 1."""

    name = "broken"

    def __init__(self, kind):
        self.kind, self.calls = kind, 0

    def predict(self, hazy):
        self.calls += 1
        if self.calls == 1:
            return Prediction(dehazed=hazy)
        if self.kind == "shape":
            return Prediction(dehazed=hazy[:-1])
        if self.kind == "nan":
            out = hazy.copy()
            out[5, 5, 1] = np.nan
            return Prediction(dehazed=out)
        if self.kind == "range":
            return Prediction(transmission=np.full(hazy.shape[:2], 1.5, np.float32))
        if self.kind == "dtype":
            return Prediction(dehazed=(hazy * 255).astype(np.uint8))
        if self.kind == "type":
            return {"dehazed": hazy}
        return Prediction()


# -- the numbers -----------------------------------------------------------------------------


def test_hazy_baseline_scores_match_independent_computation(data, tmp_path):
    """The identity model's SSIM and PSNR equal the metric applied by hand to the hazy and
    clear images at the protocol's sizes (bilinear resize to 512 x 512 for both)."""
    result = evaluate("hazy", data, out=tmp_path / "hazy")
    ds = open_dataset(data)
    view = ds["test"]
    assert len(result.tuples) == len(view) == 8
    for i, row in result.tuples.iterrows():
        s = view[i]
        hazy = np.clip(cv2.resize(s.hazy, (512, 512), interpolation=cv2.INTER_LINEAR), 0, 1)
        clear = np.clip(cv2.resize(s.clear, (512, 512), interpolation=cv2.INTER_LINEAR), 0, 1)
        assert row.tuple_id == s.tuple_id
        assert row.ssim_dehazed == pytest.approx(ssim(hazy, clear, data_range=1.0), abs=1e-12)
        assert row.psnr_dehazed == pytest.approx(psnr(hazy, clear, data_range=1.0), abs=1e-9)
        assert row.beta == s.beta and row.airlight == pytest.approx(float(s.airlight[0]), abs=1e-7)
    # what it does not predict is empty, never zero
    assert result.tuples.ssim_transmission.isna().all() and result.tuples.depth_rmse.isna().all()
    agg = result.record["aggregates"]
    assert agg["ssim_dehazed"]["mean"] == pytest.approx(result.tuples.ssim_dehazed.mean(), abs=1e-12)
    assert agg["depth_rmse"]["n"] == 0 and math.isnan(agg["depth_rmse"]["mean"])


def test_metric_depth_is_scored_at_640x480_against_the_ground_truth(data, tmp_path):
    result = evaluate("x", data, model=ConstantDepth(3.0), out=tmp_path / "c")
    s = open_dataset(data)["test"][0]
    gt = cv2.resize(s.depth, (640, 480), interpolation=cv2.INTER_LINEAR)  # stored at 96 x 128 here
    ref = depth_metrics(np.full((480, 640), 3.0, np.float32), gt)
    row = result.tuples.iloc[0]
    assert row.depth_rmse == pytest.approx(ref.rmse, rel=1e-9) and row.depth_delta1 == pytest.approx(ref.delta1)
    assert row.depth_scaling == "none" and result.record["model"]["depth_scaling"] == "none"


def test_scale_free_depth_is_median_scaled_and_says_so(data, tmp_path):
    result = evaluate("x", data, model=ConstantDepth(0.01, scale_free=True), out=tmp_path / "s")
    row = result.tuples.iloc[0]
    s = open_dataset(data)["test"][0]
    gt = cv2.resize(s.depth, (640, 480), interpolation=cv2.INTER_LINEAR)
    assert row.depth_scaling == "median"
    assert row.depth_scale_factor == pytest.approx(np.median(gt) / 0.01, rel=1e-6)
    ref = depth_metrics(np.full((480, 640), np.median(gt), np.float32), gt)
    assert row.depth_rmse == pytest.approx(ref.rmse, rel=1e-5)


def test_dcp_predicts_everything(data, tmp_path):
    result = evaluate("dcp", data, out=tmp_path / "dcp")
    t = result.tuples
    for column in (
        "ssim_dehazed", "psnr_dehazed", "ssim_transmission", "airlight_abs_error", "depth_rmse", "depth_delta3"
    ):
        assert t[column].notna().all(), column
    assert (t.depth_scaling == "median").all()
    assert set(result.record["model"]["outputs"]) == {"dehazed", "transmission", "airlight", "depth"}


def test_run_record_says_what_was_measured(data, tmp_path):
    result = evaluate("hazy", data, out=tmp_path / "r", limit=3)
    rec = json.loads((tmp_path / "r" / "run.json").read_text())
    ds = open_dataset(data)
    assert rec["dataset"]["fingerprint"] == ds.fingerprint and rec["dataset"]["tuples_scored"] == 3
    assert rec["protocol"]["name"] == "small" and rec["model"]["name"] == "hazy"
    assert rec["model"]["weights"] == {"path": None, "sha256": None, "name": None}
    for key in ("hazebench_version", "git_commit", "date", "machine", "seconds_per_image"):
        assert key in rec
    assert rec["machine"]["cpu_count"] >= 1
    tuples, record = load_results(tmp_path / "r")
    assert len(tuples) == 3 and record == rec
    assert {"tuple_id", "frame", "draw", "airlight", "beta", "model"} <= set(tuples.columns)
    assert result.out == tmp_path / "r"


def test_predict_batch_is_used_when_asked(data, tmp_path):
    class Batcher:
        name = "batcher"
        sizes: list[int] = []

        def predict(self, hazy):  # pragma: no cover - must not be called
            raise AssertionError("predict_batch expected")

        def predict_batch(self, images):
            self.sizes.append(len(images))
            return [Prediction(dehazed=h) for h in images]

    b = Batcher()
    result = evaluate("b", data, model=b, batch_size=3, out=tmp_path / "b")
    assert b.sizes == [3, 3, 2] and len(result.tuples) == 8


@pytest.mark.parametrize(
    "kind,match",
    [
        ("shape", r"model 'broken', tuple 00002_1: dehazed must have shape \(512, 512, 3\), got \(511, 512, 3\)"),
        ("nan", r"model 'broken', tuple 00002_1: dehazed has 1 non-finite value"),
        ("range", r"tuple 00002_1: transmission must lie in \[0, 1\], got values in \[1.5, 1.5\]"),
        ("dtype", r"tuple 00002_1: dehazed must be floating point, got dtype uint8"),
        ("type", r"tuple 00002_1: predict\(\) must return a hazebench.models.Prediction, got dict"),
        ("empty", r"tuple 00002_1: the prediction is empty"),
    ],
)
def test_bad_predictions_name_the_model_and_tuple(data, tmp_path, kind, match):
    with pytest.raises(PredictionError, match=match):
        evaluate("x", data, model=Broken(kind), out=tmp_path / kind)
    assert not (tmp_path / kind / "run.json").exists()


# -- bootstrap and paired comparison -------------------------------------------------------------


def test_bootstrap_ci():
    values = np.random.default_rng(0).normal(0.8, 0.05, 400)
    mean, lo, hi = bootstrap_ci(values)
    assert mean == pytest.approx(values.mean()) and lo < mean < hi
    # the interval of a mean of 400 draws with sd 0.05 is about +-1.96 * 0.05 / 20
    assert hi - lo == pytest.approx(2 * 1.96 * 0.05 / 20, rel=0.2)
    assert bootstrap_ci(values) == (mean, lo, hi), "deterministic"
    mean, lo, hi = bootstrap_ci(np.array([0.5]))
    assert mean == 0.5 and math.isnan(lo) and math.isnan(hi), "one frame: no interval"
    assert all(math.isnan(v) for v in bootstrap_ci(np.array([])))


def test_compare_is_paired(data, tmp_path):
    evaluate("hazy", data, out=tmp_path / "a")
    evaluate("dcp", data, out=tmp_path / "b")
    rows = {r["metric"]: r for r in compare(tmp_path / "a", tmp_path / "b")}
    ta, tb = load_results(tmp_path / "a")[0], load_results(tmp_path / "b")[0]
    diff = (ta.ssim_dehazed - tb.ssim_dehazed).mean()
    assert rows["ssim_dehazed"]["mean_a_minus_b"] == pytest.approx(diff, abs=1e-12)
    assert rows["ssim_dehazed"]["n"] == 8 and "depth_rmse" not in rows  # hazy has no depth
    result = CliRunner().invoke(main, ["compare", str(tmp_path / "a"), str(tmp_path / "b")])
    assert result.exit_code == 0, result.output
    assert re.search(r"ssim_dehazed\s+-?\d\.\d{4}\s+\[", result.output)


def test_compare_refuses_different_data(data, tmp_path):
    """Same tuple ids, other haze (another protocol seed): pairing them would be meaningless."""
    proto_path = small_rooms_protocol(tmp_path, train=2, test=4, name="other")
    proto_path.write_text(proto_path.read_text().replace("seed = 7", "seed = 8"))
    proto = load_protocol(proto_path)
    generate_rooms(proto, tmp_path / "other", frames_per_shard=2)
    evaluate("hazy", data, out=tmp_path / "a")
    evaluate("hazy", tmp_path / "other", out=tmp_path / "b")
    with pytest.raises(ModelError, match=r"scored on different data: tuples with the same id have different hazy"):
        compare(tmp_path / "a", tmp_path / "b")


def test_compare_without_a_common_metric(data, tmp_path):
    evaluate("hazy", data, out=tmp_path / "a")
    evaluate("x", data, model=ConstantDepth(), out=tmp_path / "b")
    with pytest.raises(ModelError, match=r"no metric in common"):
        compare(tmp_path / "a", tmp_path / "b")
    result = CliRunner().invoke(main, ["compare", str(tmp_path / "a"), str(tmp_path / "b")])
    assert result.exit_code == 2 and "no metric in common" in result.output


def test_cluster_bootstrap_resamples_frames():
    """Two frames with four identical draws each: resampling tuples would pretend there are 8
    independent values; resampling frames knows there are 2."""
    values = np.array([0.0] * 4 + [1.0] * 4)
    frames = np.array([0] * 4 + [1] * 4)
    _, lo_t, hi_t = bootstrap_ci(values)
    _, lo_f, hi_f = bootstrap_ci(values, groups=frames)
    assert (lo_f, hi_f) == (0.0, 1.0) and hi_t - lo_t < 1.0


def test_pooled_bootstrap_weights():
    values, n = np.array([1.0, 3.0]), np.array([1.0, 3.0])
    assert bootstrap_ci(values, weights=n)[0] == pytest.approx((1 + 9) / 4)
    assert bootstrap_ci(values, weights=n, root=True)[0] == pytest.approx(math.sqrt((1 + 27) / 4))


def test_pixel_pooled_depth_follows_the_protocol(data, tmp_path):
    from hazebench.harness import aggregate

    result = evaluate("x", data, model=ConstantDepth(3.0), out=tmp_path / "c")
    t = result.tuples
    pooled = aggregate(t, depth_aggregation="pixel-pooled")["depth_rmse"]["mean"]
    assert pooled == pytest.approx(math.sqrt((t.depth_n_valid * t.depth_rmse**2).sum() / t.depth_n_valid.sum()))
    assert result.record["aggregates"]["depth_rmse"]["mean"] == pytest.approx(t.depth_rmse.mean())  # image-mean


def test_infinite_psnr_counts_as_the_cap():
    from hazebench.harness import PSNR_CAP_DB, aggregate

    t = pd.DataFrame({m: [math.nan] * 3 for m in ("ssim_dehazed",)})
    for m in ("psnr_dehazed", "ssim_transmission", "airlight_abs_error") + tuple(
            f"depth_{k}" for k in ("rmse", "rel", "sq_rel", "log10", "rmse_log", "delta1", "delta2", "delta3")):
        t[m] = math.nan
    t["psnr_dehazed"] = [math.inf, math.inf, 20.0]
    t["frame"] = [0, 1, 2]
    a = aggregate(t)["psnr_dehazed"]
    assert a["n"] == 3 and a["mean"] == pytest.approx((2 * PSNR_CAP_DB + 20) / 3)


def test_model_level_scale_free_flag_is_honoured(data, tmp_path):
    class RelDepth:
        name = "rel-depth"
        depth_scale_free = True

        def predict(self, hazy):
            return Prediction(depth=np.full(hazy.shape[:2], 0.01, np.float32))

    result = evaluate("x", data, model=RelDepth(), out=tmp_path / "r")
    assert (result.tuples.depth_scaling == "median").all()


# -- a model as a stranger writes it ---------------------------------------------------------------


def test_readme_example_model_is_scored(data, tmp_path):
    """The ten-line example in the README, run as a stranger would: file.py:attr."""
    text = README.read_text()
    code = re.search(r"```python\n(# my_model\.py\n.*?)```", text, re.S).group(1)
    assert len(code.strip().splitlines()) <= 12
    command = re.search(r"hazebench evaluate --model my_model\.py:(\w+) --data demo", text).group(1)
    (tmp_path / "my_model.py").write_text(code)
    result = CliRunner().invoke(main, ["evaluate", "--model", f"{tmp_path / 'my_model.py'}:{command}",
                                       "--data", str(data),
                                       "--out", str(tmp_path / "res"), "--leaderboard", str(tmp_path / "lb.csv")])
    assert result.exit_code == 0, result.output
    assert "ssim_dehazed" in result.output
    board = read_leaderboard(tmp_path / "lb.csv")
    assert list(board[board.source == "measured"].model) == ["stretch"]


# -- the CLI -----------------------------------------------------------------------------------


def test_cli_evaluate_bad_model_fails_with_one_line(data, tmp_path):
    f = tmp_path / "bad.py"
    f.write_text("import numpy as np\nfrom hazebench.models import Prediction\n"
                 "class Bad:\n    name = 'bad'\n    def predict(self, hazy):\n"
                 "        return Prediction(dehazed=np.full(hazy.shape, np.nan, np.float32))\n")
    result = CliRunner().invoke(main, ["evaluate", "--model", f"{f}:Bad", "--data", str(data), "--no-leaderboard",
                                       "--out", str(tmp_path / "r")])
    assert result.exit_code == 2
    assert "hazebench: error: model 'bad', tuple 00002_0: dehazed has 786432 non-finite value(s)" in result.output


# -- found in review ---------------------------------------------------------------------------


class OracleOnDrawZero:
    """The exact clear image for draw 0 (infinite PSNR), the hazy input for draw 1."""

    name = "oracle0"

    def __init__(self, data):
        self.split = open_dataset(data).split("test", size="input")
        self.i = 0

    def predict(self, hazy):
        s = self.split[self.i]
        self.i += 1
        return Prediction(dehazed=s.clear if s.draw == 0 else hazy)


def test_compare_caps_infinite_psnr_instead_of_dropping_tuples(data, tmp_path):
    from hazebench.harness import PSNR_CAP_DB

    evaluate("x", data, model=OracleOnDrawZero(data), out=tmp_path / "a")
    evaluate("hazy", data, out=tmp_path / "b")
    row = {r["metric"]: r for r in compare(tmp_path / "a", tmp_path / "b")}["psnr_dehazed"]
    ta, tb = load_results(tmp_path / "a")[0], load_results(tmp_path / "b")[0]
    expected = (np.minimum(ta.psnr_dehazed, PSNR_CAP_DB) - tb.psnr_dehazed).mean()
    assert row["n"] == 8 and row["mean_a_minus_b"] == pytest.approx(expected) and expected > 30


def test_compare_pools_depth_as_the_protocol_does(tmp_path):
    """With pixel-pooled depth, A - B is the difference of the two runs' leaderboard values."""
    proto_path = small_rooms_protocol(tmp_path, train=2, test=4, name="pooled")
    proto_path.write_text(proto_path.read_text().replace('depth_aggregation = "image-mean"',
                                                         'depth_aggregation = "pixel-pooled"'))
    assert "pixel-pooled" in proto_path.read_text()
    generate_rooms(load_protocol(proto_path), tmp_path / "d", frames_per_shard=2)
    a = evaluate("x", tmp_path / "d", model=ConstantDepth(2.0), out=tmp_path / "a")
    b = evaluate("x", tmp_path / "d", model=ConstantDepth(4.0), out=tmp_path / "b")
    rows = {r["metric"]: r for r in compare(tmp_path / "a", tmp_path / "b")}
    for m in ("depth_rmse", "depth_rel", "depth_delta1"):
        gap = a.record["aggregates"][m]["mean"] - b.record["aggregates"][m]["mean"]
        assert rows[m]["mean_a_minus_b"] == pytest.approx(gap, rel=1e-12), m
        assert rows[m]["ci_low"] <= rows[m]["mean_a_minus_b"] <= rows[m]["ci_high"]


def test_one_frame_gives_no_interval_and_no_verdict(data, tmp_path):
    evaluate("hazy", data, out=tmp_path / "a", limit=2)  # the two draws of one frame
    evaluate("dcp", data, out=tmp_path / "b", limit=2)
    row = {r["metric"]: r for r in compare(tmp_path / "a", tmp_path / "b")}["ssim_dehazed"]
    assert math.isnan(row["ci_low"]) and math.isnan(row["ci_high"])
    result = CliRunner().invoke(main, ["compare", str(tmp_path / "a"), str(tmp_path / "b")])
    assert result.exit_code == 0 and "too few frames to tell" in result.output and "better" not in result.output


def test_ground_truth_outside_the_range_leaves_depth_empty_not_an_error(data, tmp_path):
    from hazebench.harness import score_tuple

    ds = open_dataset(data)
    sample = ds["test"][0]
    far = type(sample)(**{**sample.__dict__, "depth": np.full_like(sample.depth, 25.0)})
    pred = Prediction(depth=np.full((512, 512), 3.0, np.float32), dehazed=np.zeros((512, 512, 3), np.float32))
    row = score_tuple(far, pred, ds.protocol.scoring)
    assert row["depth_n_valid"] == 0 and math.isnan(row["depth_rmse"]) and row["depth_scaling"] == "none"
    assert not math.isnan(row["ssim_dehazed"])  # the other scores stand


class Raises:
    name = "raises"

    def predict(self, hazy):
        raise RuntimeError("out of memory")


def test_a_model_that_raises_is_named_with_the_tuple(data, tmp_path):
    with pytest.raises(
        PredictionError, match=r"model 'raises', tuple 00002_0: predict failed: RuntimeError: out of memory"
    ):
        evaluate("x", data, model=Raises(), out=tmp_path / "r")


class Exits:
    name = "exits"

    def predict(self, hazy):
        raise SystemExit(0)  # a plug-in that quits the interpreter must not end the run as a success


def test_a_model_that_raises_system_exit_is_its_failure(data, tmp_path):
    with pytest.raises(PredictionError, match=r"model 'exits', tuple 00002_0: predict failed: SystemExit: 0"):
        evaluate("x", data, model=Exits(), out=tmp_path / "e")
    assert not (tmp_path / "e" / "run.json").exists()

    class Interrupted:
        name = "interrupted"

        def predict(self, hazy):
            raise KeyboardInterrupt  # the user's Ctrl-C stays a Ctrl-C

    with pytest.raises(KeyboardInterrupt):
        evaluate("x", data, model=Interrupted(), out=tmp_path / "i")


def test_file_specs_are_recorded_with_an_absolute_path(data, tmp_path, monkeypatch):
    (tmp_path / "mine.py").write_text(
        "import numpy as np\nfrom hazebench.models import Prediction\n"
        "class Mine:\n    name = 'mine'\n    def predict(self, hazy):\n        return Prediction(dehazed=hazy)\n")
    monkeypatch.chdir(tmp_path)
    rel = evaluate("mine.py:Mine", data, out=tmp_path / "a", limit=2)
    absolute = evaluate(f"{tmp_path / 'mine.py'}:Mine", data, out=tmp_path / "b", limit=2)
    assert rel.record["model"]["spec"] == absolute.record["model"]["spec"] == f"{(tmp_path / 'mine.py').resolve()}:Mine"


@pytest.mark.parametrize("limit", [0, -1])
def test_error_limit_below_one(data, tmp_path, limit):
    with pytest.raises(ModelError, match=r"limit must be an integer >= 1"):
        evaluate("hazy", data, out=tmp_path / "x", limit=limit)


def test_default_results_folders_keep_partial_and_weighted_runs_apart(data, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    full = evaluate("hazy", data).out
    part = evaluate("hazy", data, limit=2).out
    assert full == Path("results/hazy_small_test") and part == Path("results/hazy_small_test_limit2")
    assert len(load_results(full)[0]) == 8  # the partial run left the full one alone


def test_atomic_writes_reach_the_disk_before_the_rename(tmp_path, monkeypatch):
    from hazebench import _io

    synced = []
    monkeypatch.setattr(_io, "_fsync", lambda p: synced.append(Path(p).name))
    _io.atomic_write_bytes(tmp_path / "a.bin", b"x")
    _io.atomic_write_bytes(tmp_path / "b.png", b"y", durable=False)
    assert synced == [_io.temp_path_for(tmp_path / "a.bin").name] and (tmp_path / "a.bin").read_bytes() == b"x"


def test_compare_verdict_reads_the_interval_the_metric_direction_way():
    """The verdict is the library's: an interval clear of 0 names the better model, whichever
    way the metric points; one that holds 0, or none, says so."""
    from hazebench.results import verdict

    names = ("a", "b")
    assert verdict(0.1, 0.05, 0.2, "higher", names) == "a better"
    assert verdict(0.1, 0.05, 0.2, "lower", names) == "b better"  # A's RMSE is higher: B is better
    assert verdict(-0.1, -0.2, -0.05, "lower", names) == "a better"
    assert verdict(0.01, -0.02, 0.03, "higher", names) == "no clear difference"
    assert verdict(0.0, math.nan, math.nan, "higher", names) == "too few frames to tell"


def test_overlapped_scoring_writes_the_sequential_runs_bytes(data, tmp_path, monkeypatch):
    """Issue 27: the scorer thread beside the model changes nothing: tuples.parquet is the
    same file, byte for byte, as a sequential run's, and the per-flavour rows come in the same
    order (DCP predicts every output, so every metric is scored)."""
    from hazebench.harness import TIMING, overlapped

    if not overlapped():
        pytest.skip("one core: evaluate never overlaps here, so there is nothing to compare")
    monkeypatch.setenv("HAZEBENCH_SEQUENTIAL", "1")
    one = evaluate("dcp", data, out=tmp_path / "sequential", flavours=["matlab", "uint8"])
    monkeypatch.delenv("HAZEBENCH_SEQUENTIAL")
    two = evaluate("dcp", data, out=tmp_path / "overlapped", flavours=["matlab", "uint8"])
    seq, ovl = (p / "tuples.parquet" for p in (tmp_path / "sequential", tmp_path / "overlapped"))
    assert seq.read_bytes() == ovl.read_bytes()
    pd.testing.assert_frame_equal(one.flavours, two.flavours)
    assert (one.record["timing"], two.record["timing"]) == (TIMING[False], TIMING[True])


def test_shared_frames_score_as_a_plain_views_samples(data, tmp_path, monkeypatch):
    """The harness reads its split with ``shared_frames`` (a frame's clear image and depth made
    once, read-only): the same tuples.parquet, byte for byte, as from samples of their own."""
    from hazebench.dataset import HazyDataset

    shared = evaluate("dcp", data, out=tmp_path / "shared")
    split = HazyDataset.split
    asked = []

    def own_arrays(self, name, **kw):
        asked.append(kw.get("shared_frames"))
        return split(self, name, **{**kw, "shared_frames": False})

    monkeypatch.setattr(HazyDataset, "split", own_arrays)
    own = evaluate("dcp", data, out=tmp_path / "own")
    assert asked == [True]  # the harness asks for shared frames
    assert (tmp_path / "shared" / "tuples.parquet").read_bytes() == (tmp_path / "own" / "tuples.parquet").read_bytes()
    assert shared.tuples["ssim_dehazed"].notna().all() and own.tuples["depth_rmse"].notna().all()


def test_the_main_thread_scores_what_a_slow_scorer_has_not_started(data, tmp_path, monkeypatch):
    """Where the main thread would wait for the scorer it scores a waiting tuple itself
    (``harness._Pending``): with a scorer slowed on purpose both threads score, the rows are
    still the sequential run's bytes, and a tuple the main thread scored that cannot be scored
    fails naming that tuple."""
    import threading
    import time

    from hazebench import harness

    if not harness.overlapped():
        pytest.skip("one core: evaluate never overlaps here, so there is nothing to compare")
    real = harness.score_tuple
    scored_by: dict[str, str] = {}

    def slow_scorer(sample, *args, **kw):
        thread = threading.current_thread().name
        scored_by[sample.tuple_id] = thread
        if thread.startswith("hazebench-scorer"):
            time.sleep(0.1)  # the scorer falls well behind the model
        return real(sample, *args, **kw)

    monkeypatch.setattr(harness, "score_tuple", slow_scorer)
    evaluate("dcp", data, out=tmp_path / "overlapped")
    overlapped_by = dict(scored_by)  # the sequential run below scores every tuple in the main thread
    assert {t.startswith("hazebench-scorer") for t in overlapped_by.values()} == {True, False}, overlapped_by
    monkeypatch.setenv("HAZEBENCH_SEQUENTIAL", "1")
    evaluate("dcp", data, out=tmp_path / "sequential")
    monkeypatch.delenv("HAZEBENCH_SEQUENTIAL")
    ovl, seq = (tmp_path / mode / "tuples.parquet" for mode in ("overlapped", "sequential"))
    assert ovl.read_bytes() == seq.read_bytes()

    last = max(overlapped_by)  # submitted last (ids are frame and draw, zero-padded): the newest
    assert not overlapped_by[last].startswith("hazebench-scorer"), overlapped_by  # waiting, so the main thread's

    def fails_on_last(sample, *args, **kw):
        if sample.tuple_id == last:
            scored_by[last] = threading.current_thread().name
            raise ValueError("no score for this one")
        return slow_scorer(sample, *args, **kw)

    monkeypatch.setattr(harness, "score_tuple", fails_on_last)
    with pytest.raises(PredictionError, match=f"tuple {last}: cannot be scored: no score for this one"):
        evaluate("dcp", data, out=tmp_path / "fails")
    assert not scored_by[last].startswith("hazebench-scorer")


def test_a_stalled_scorer_holds_a_bounded_number_of_tuples(data, tmp_path, monkeypatch):
    """While the oldest tuple is still being scored, the main thread scores newer ones and keeps
    their rows: at most twice ``_AHEAD`` tuples are held (each a full sample and prediction),
    however long the scorer stalls; the rows are all there, in order."""
    import threading
    import time

    from hazebench import harness

    if not harness.overlapped():
        pytest.skip("one core: evaluate never overlaps here")
    real = harness.score_tuple

    def stalling(sample, *args, **kw):
        if threading.current_thread().name.startswith("hazebench-scorer"):
            time.sleep(0.3)  # a stall (host CPU steal, a collection) on the scorer's side
        return real(sample, *args, **kw)

    held = []
    add = harness._Pending.add

    def counting(self, *args):
        add(self, *args)
        held.append(len(self.items))

    monkeypatch.setattr(harness, "score_tuple", stalling)
    monkeypatch.setattr(harness._Pending, "add", counting)
    monkeypatch.setattr(harness, "_AHEAD", 1)
    result = evaluate("dcp", data, out=tmp_path / "r")
    assert max(held) <= 2 * 1 + 1 and len(held) == 8, held
    assert list(result.tuples.tuple_id) == sorted(result.tuples.tuple_id)


def test_opencv_gets_its_threads_back_after_evaluations_side_by_side(data, tmp_path):
    """Two evaluations in threads (as the demo runs them): OpenCV is on one thread while any
    runs and has its own count back when both are done, whichever ends first."""
    import threading

    before = cv2.getNumThreads()
    cv2.setNumThreads(3)  # a count of its own, so that a missing restore shows
    try:
        runs = [threading.Thread(target=evaluate, args=(m, data), kwargs={"out": tmp_path / m})
                for m in ("hazy", "dcp")]
        for r in runs:
            r.start()
        for r in runs:
            r.join()
        assert cv2.getNumThreads() == 3 and (tmp_path / "dcp" / "run.json").exists()
    finally:
        cv2.setNumThreads(before)
