"""Published hazy / clear pairs as evaluation data (hazebench.pairs, evaluate --layout): the
layouts, the SOTS crop, unmatched images listed, and pinned scores on RESIDE SOTS-indoor."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from hazebench.cli import main
from hazebench.harness import evaluate
from hazebench.pairs import PairsError, centre_crop, match_pairs, open_pairs
from tests.support import require_shared_root

SOTS = "synthetic_pairs/sots_indoor"


def _write(path, rgb):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def _scene(seed, size=(48, 64)):
    """A clear image and a hazy one made from it (grey airlight 0.8, t from a ramp)."""
    rng = np.random.default_rng(seed)
    clear = rng.integers(0, 256, (*size, 3), dtype=np.uint8)
    clear = cv2.GaussianBlur(clear, (5, 5), 0)
    t = np.linspace(0.9, 0.3, size[1])[None, :, None]
    hazy = np.rint(clear * t + 255 * 0.8 * (1 - t)).astype(np.uint8)
    return clear, hazy


def _read_rgb(path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB).astype(np.float32) / 255


def _independent_dcp_scores(pairs) -> tuple[list[float], list[float]]:
    """DCP's dehazed SSIM and PSNR on (hazy path, clear path) pairs, outside the harness: the
    images read with OpenCV here, dehazed by DCP's own function, SSIM by scikit-image at Wang's
    settings (float64) and PSNR written out. The harness scores in float32 with its own
    filters: the two agree within TOL_HARNESS_VS_SKIMAGE."""
    skimage = pytest.importorskip("skimage.metrics")
    from baselines.dcp import DarkChannelPrior

    ssims, psnrs = [], []
    for hazy_path, clear_path in pairs:
        hazy, clear = _read_rgb(hazy_path), _read_rgb(clear_path)
        dehazed = np.clip(DarkChannelPrior().predict(hazy).dehazed, 0, 1)
        ssims.append(skimage.structural_similarity(dehazed, clear, channel_axis=2, data_range=1.0,
                                                   gaussian_weights=True, sigma=1.5, use_sample_covariance=False))
        mse = float(np.mean((dehazed.astype(np.float64) - clear.astype(np.float64)) ** 2))
        psnrs.append(10 * np.log10(1.0 / mse))
    return ssims, psnrs


# the harness's float32 SSIM against skimage's float64 one (tests.support: TOL_SSIM_F32_MEAN is
# 2e-6 for one image), with DCP's float32 guided filter between; PSNR to 1e-4 dB
TOL_HARNESS_VS_SKIMAGE = 1e-5


@pytest.fixture
def nh_haze(tmp_path):
    """An NH-HAZE-style folder: NN_hazy.png beside NN_GT.png, with strays that fit no pair."""
    root = tmp_path / "NH-HAZE"
    for k in range(1, 5):
        clear, hazy = _scene(k)
        _write(root / f"{k:02d}_hazy.png", hazy)
        _write(root / f"{k:02d}_GT.png", clear)
    _write(root / "05_hazy.png", _scene(5)[1])  # no ground truth
    _write(root / "06_GT.png", _scene(6)[0])  # no hazy image
    _write(root / "readme.png", _scene(7)[0])  # fits no pattern
    (root / "notes.txt").write_text("not an image")
    return root


def test_sots_indoor_gives_six_pairs_and_the_pinned_scores(tmp_path):
    """The done-when of issue 16: dcp on the SOTS-indoor pairs of ../shared/data, every score
    checked against an independent computation (:func:`_independent_dcp_scores`)."""
    root = require_shared_root() / SOTS
    out = tmp_path / "res"
    res = CliRunner().invoke(main, ["evaluate", "--model", "dcp", "--data", str(root), "--layout",
                                                    "sots", "--out", str(out), "--no-leaderboard"])
    assert res.exit_code == 0, res.output + res.stderr
    assert "6 pairs" in res.output
    rec = json.loads((out / "run.json").read_text())
    d = rec["dataset"]
    assert (d["set"], d["layout"], d["pairs"], d["unmatched"], rec["protocol"]["name"]) == (
        "sots_indoor", "sots", 6, [], "pairs")
    agg = rec["aggregates"]
    assert agg["ssim_dehazed"]["n"] == 6
    assert agg["depth_rmse"]["n"] == 0 and agg["ssim_transmission"]["n"] == 0  # nothing published to score

    import pandas as pd

    tuples = pd.read_parquet(out / "tuples.parquet").set_index("tuple_id")
    ids = sorted(tuples.index)
    ssims, psnrs = _independent_dcp_scores([(root / f"hazy/{i}.png", root / f"gt/{i.split('_')[0]}.png") for i in ids])
    np.testing.assert_allclose(tuples.loc[ids, "ssim_dehazed"], ssims, atol=TOL_HARNESS_VS_SKIMAGE)
    np.testing.assert_allclose(tuples.loc[ids, "psnr_dehazed"], psnrs, atol=1e-4)
    assert agg["ssim_dehazed"]["mean"] == pytest.approx(np.mean(ssims), abs=TOL_HARNESS_VS_SKIMAGE)
    assert agg["psnr_dehazed"]["mean"] == pytest.approx(np.mean(psnrs), abs=1e-4)
    # the two hazy images of scene 1400 are one frame for the bootstrap
    assert tuples.loc[["1400_1", "1400_10"], "frame"].nunique() == 1


def test_an_nh_haze_folder_lists_what_matches_nothing(nh_haze, tmp_path):
    out = tmp_path / "res"
    board = tmp_path / "boards" / "nh.csv"
    res = CliRunner().invoke(main, ["evaluate", "--model", "dcp", "--data", str(nh_haze), "--layout",
                                                    "nh-haze", "--out", str(out), "--leaderboard", str(board)])
    assert res.exit_code == 0, res.output + res.stderr
    rec = json.loads((out / "run.json").read_text())
    assert rec["dataset"]["pairs"] == 4 and rec["aggregates"]["ssim_dehazed"]["n"] == 4
    unmatched = rec["dataset"]["unmatched"]
    assert len(unmatched) == 3
    for name in ("05_hazy.png", "06_GT.png", "readme.png"):
        assert any(u.startswith(name) for u in unmatched) and name in res.stderr
    assert "notes.txt" not in res.stderr  # not an image: not a candidate
    # the scores against an independent computation (DCP's airlight no longer flips on ties
    # between machines: tests/test_same_world.py)
    pairs = [(nh_haze / f"{k:02d}_hazy.png", nh_haze / f"{k:02d}_GT.png") for k in range(1, 5)]
    ssims, _ = _independent_dcp_scores(pairs)
    assert rec["aggregates"]["ssim_dehazed"]["mean"] == pytest.approx(np.mean(ssims), abs=TOL_HARNESS_VS_SKIMAGE)
    from hazebench.leaderboard import read_leaderboard

    row = read_leaderboard(board).iloc[0]
    assert row["data_set"] == "NH-HAZE (nh-haze layout, 4 pairs)" and row["protocol"] == "pairs"
    assert int(row["n_tuples"]) == 4


def test_every_layout_matches_its_names(tmp_path):
    clear, hazy = _scene(1)
    # O-HAZE in hazy/ and GT/ subfolders, I-HAZE in one folder
    _write(tmp_path / "o/hazy/01_outdoor_hazy.jpg", hazy)
    _write(tmp_path / "o/GT/01_outdoor_GT.jpg", clear)
    _write(tmp_path / "i/02_indoor_hazy.jpg", hazy)
    _write(tmp_path / "i/02_indoor_GT.jpg", clear)
    # SOTS outdoor: ID_A_beta.jpg to gt/ID.png; SOTS indoor ID_k.png
    _write(tmp_path / "s/hazy/0001_0.8_0.2.jpg", hazy)
    _write(tmp_path / "s/hazy/0001_1.png", hazy)
    _write(tmp_path / "s/gt/0001.png", clear)
    # HSTS: synthetic/ to original/; same-name: hazy/ to GT/
    _write(tmp_path / "h/synthetic/0586.jpg", hazy)
    _write(tmp_path / "h/original/0586.jpg", clear)
    _write(tmp_path / "n/hazy/a.png", hazy)
    _write(tmp_path / "n/GT/a.png", clear)
    cases = {("o", "o-haze"): ["01_outdoor"], ("i", "i-haze"): ["02_indoor"], ("s", "sots"): ["0001_0.8_0.2", "0001_1"],
             ("h", "hsts"): ["0586"], ("n", "same-name"): ["a"]}
    for (folder, layout), ids in cases.items():
        m = match_pairs(tmp_path / folder, layout)
        assert [p.tuple_id for p in m.pairs] == ids and m.unmatched == [], (layout, m)
    s = match_pairs(tmp_path / "s", "sots")
    assert {p.scene for p in s.pairs} == {"0001"}


def test_sots_crops_a_larger_ground_truth_about_its_centre(tmp_path):
    """FFA-Net's convention (torchvision's CenterCrop to the hazy size): offsets
    int(round((H - h) / 2)), Python's round, half to even."""
    big = np.arange(61 * 83 * 3, dtype=np.uint32).reshape(61, 83, 3) % 251
    big = big.astype(np.uint8)
    assert np.array_equal(centre_crop(big, (50, 70)), big[6:56, 6:76])  # 5.5 -> 6, 6.5 -> 6
    assert np.array_equal(centre_crop(big, (51, 70)), big[5:56, 6:76])  # 5.0
    clear, _ = _scene(3, size=(60, 80))
    inner = clear[5:55, 5:75]
    _, hazy = _scene(3, size=(60, 80))
    _write(tmp_path / "hazy/0007_0.9_0.1.png", hazy[5:55, 5:75])
    _write(tmp_path / "gt/0007.png", clear)
    sample = open_pairs(tmp_path, "sots")["test"][0]
    assert np.array_equal(np.rint(sample.clear * 255).astype(np.uint8), inner)
    assert sample.depth is None and sample.transmission is None and sample.airlight is None


def test_bad_folders_are_named(tmp_path, nh_haze):
    with pytest.raises(PairsError, match="needs the subfolders hazy/haze/ and gt/clear"):
        open_pairs(nh_haze, "sots")
    with pytest.raises(PairsError, match="unknown layout 'reside'"):
        open_pairs(nh_haze, "reside")
    (tmp_path / "empty/hazy").mkdir(parents=True)
    (tmp_path / "empty/GT").mkdir()
    with pytest.raises(PairsError, match="holds no 'same-name' pairs"):
        open_pairs(tmp_path / "empty", "same-name")
    clear, hazy = _scene(1)
    _write(tmp_path / "two/hazy/x.png", hazy)
    _write(tmp_path / "two/GT/x.png", clear[:40])
    with pytest.raises(PairsError, match="pair x: x.png is 64 x 48 but x.png is 64 x 40"):
        open_pairs(tmp_path / "two", "same-name")
    res = CliRunner().invoke(main, ["evaluate", "--model", "dcp", "--data", str(tmp_path / "two"),
                                                    "--layout", "same-name", "--no-leaderboard",
                                                    "--out", str(tmp_path / "r")])
    assert res.exit_code != 0 and "a pair must be one size" in res.stderr and "Traceback" not in res.stderr


def test_the_pairs_protocol_generates_nothing(tmp_path):
    from hazebench.generate import GenerateError, generate
    from hazebench.protocol import load_protocol
    from hazebench.sources import RoomsSource

    with pytest.raises(GenerateError, match="no haze to generate"):
        generate(load_protocol("pairs"), RoomsSource(seed=1, size=(32, 32)), tmp_path / "x")


def test_a_model_predicting_depth_is_scored_on_images_only(nh_haze, tmp_path):
    class Everything:
        name = "everything"

        def predict(self, hazy):
            from hazebench.models import Prediction

            h, w = hazy.shape[:2]
            return Prediction(dehazed=hazy, transmission=np.full((h, w), 0.5, np.float32), airlight=0.8,
                              depth=np.ones((h, w), np.float32))

    res = evaluate("everything", nh_haze, layout="nh-haze", out=tmp_path / "r", model=Everything())
    assert res.tuples["ssim_dehazed"].notna().all()
    assert res.tuples[["ssim_transmission", "airlight_abs_error", "depth_rmse"]].isna().all().all()


def test_show_draws_pairs_and_plot_says_there_is_no_beta(nh_haze, tmp_path):
    evaluate("dcp", nh_haze, layout="nh-haze", out=tmp_path / "r")
    runner = CliRunner()
    res = runner.invoke(main, ["show", str(tmp_path / "r"), "--out", str(tmp_path / "grid.png"), "--random", "2"])
    assert res.exit_code == 0, res.output
    assert cv2.imread(str(tmp_path / "grid.png")) is not None
    res = runner.invoke(main, ["show", str(tmp_path / "r"), "--out", str(tmp_path / "g2.png"), "--kind", "depth"])
    assert res.exit_code != 0 and "have no depth ground truth" in res.output
    res = runner.invoke(main, ["plot", str(tmp_path / "r"), "--out", str(tmp_path / "p.png")])
    assert res.exit_code != 0 and "no beta or airlight to plot against" in res.output


def test_jobs_of_a_pairs_run_merge_onto_the_sets_board(nh_haze, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    for k in (1, 2):
        res = runner.invoke(main, ["evaluate", "--model", "dcp", "--data", str(nh_haze), "--layout", "nh-haze",
                                   "--out", "parts", "--shard", f"{k}/2"])
        assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["merge", "parts"])
    assert res.exit_code == 0, res.output
    assert "NH-HAZE (nh-haze layout" in res.output
    from hazebench.leaderboard import read_leaderboard

    row = read_leaderboard(tmp_path / "leaderboards" / "pairs-NH-HAZE.csv").iloc[0]
    assert row["data_set"] == "NH-HAZE (nh-haze layout, 4 pairs)" and int(row["n_tuples"]) == 4


# -- issue 23, finding 5: links and ambiguous folders are said, not silently taken or dropped ----


def _same_name_folder(root, n=2):
    for k in range(1, n + 1):
        clear, hazy = _scene(k)
        _write(root / f"hazy/{k}.png", hazy)
        _write(root / f"GT/{k}.png", clear)
    return root


def test_symbolic_links_that_loop_or_leave_the_folder_are_listed_not_followed(tmp_path):
    root = _same_name_folder(tmp_path / "set")
    (root / "hazy/a.png").symlink_to(root / "hazy/b.png")
    (root / "hazy/b.png").symlink_to(root / "hazy/a.png")
    outside = tmp_path / "outside.png"
    _write(outside, _scene(9)[1])
    (root / "hazy/out.png").symlink_to(outside)
    (root / "GT/inside.png").symlink_to(root / "GT/1.png")  # a link within the folder is an image like another
    m = match_pairs(root, "same-name")
    assert [p.tuple_id for p in m.pairs] == ["1", "2"]
    said = "\n".join(m.unmatched)
    assert "hazy/a.png: a symbolic link that leads nowhere" in said and "hazy/b.png: a symbolic link that" in said
    assert "hazy/out.png: a symbolic link out of the folder: not followed" in said
    assert "GT/inside.png: no hazy image of inside" in said


def test_two_ground_truth_folders_are_refused_not_picked(tmp_path):
    root = _same_name_folder(tmp_path / "set")
    (root / "clear").mkdir()
    with pytest.raises(PairsError, match=r"holds both .*/ and .*/: which is meant is not clear"):
        match_pairs(root, "same-name")
