"""The realism report: its statistics against independent computations, the reference frames of
../shared/data, the "inside" rules, the report, its table and picture, and `hazebench realism`."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from numpy.lib.stride_tricks import sliding_window_view

from hazebench import realism
from hazebench.cli import main
from hazebench.protocol import load_protocol
from tests.support import require_shared_root

# float32 filters (OpenCV) against float64 numpy on values in [0, 1]
TOL_STAT = 1e-5
# a share of pixels against one thresholded in float64: a value within float32 rounding of the
# threshold may fall on the other side (one pixel of 502 x 502 x 3 is 1.3e-6)
TOL_SHARE = 1e-4

PROTOCOL = load_protocol("rooms")


def _smooth_rgb(seed: int, shape=(512, 512)) -> np.ndarray:
    """Blurred noise with a calm half and a busy half, so that local std crosses 0.03."""
    rng = np.random.default_rng(seed)
    x = rng.normal(0.0, 1.0, shape + (3,)).astype(np.float32)
    x = cv2.GaussianBlur(x, (0, 0), 2.0)
    x[:, : shape[1] // 2] *= 0.05
    x[:, shape[1] // 2:] *= 0.6
    return np.clip(np.rint(255 * (0.5 + 0.5 * x)), 0, 255).astype(np.uint8)


# -- the statistics -------------------------------------------------------------------------


def test_local_std_against_a_numpy_gaussian_window():
    """Local std in the 11 x 11, sigma 1.5 window, in float64 numpy over every window lying
    inside the image (SSIM's valid part, which no border rule touches): the separable Gaussian
    as two passes of 11-tap dot products."""
    rgb = _smooth_rgb(0)
    x = rgb.astype(np.float64) / 255
    g = np.exp(-((np.arange(11) - 5) ** 2) / (2 * 1.5**2))
    g /= g.sum()

    def window_mean(a):  # (512, 512, 3) -> (502, 502, 3)
        a = sliding_window_view(a, 11, axis=0) @ g
        return sliding_window_view(a, 11, axis=1) @ g

    std = np.sqrt(np.maximum(window_mean(x * x) - window_mean(x) ** 2, 0))
    assert std.shape == (502, 502, 3)
    s = realism.frame_statistics(rgb)
    assert 0.1 < (std < 0.03).mean() < 0.9  # the image exercises the threshold
    assert s["local_std_mean"] == pytest.approx(std.mean(), abs=TOL_STAT)
    assert s["local_std_median"] == pytest.approx(np.median(std), abs=TOL_STAT)
    assert s["low_contrast_share"] == pytest.approx((std < 0.03).mean(), abs=TOL_SHARE)


def test_constant_image():
    s = realism.frame_statistics(np.full((48, 64, 3), 128, np.uint8))
    assert s["local_std_mean"] == s["local_std_median"] == 0.0
    assert s["low_contrast_share"] == 1.0
    assert s["gradient_mean"] == 0.0
    assert s["saturation_mean"] == 0.0
    assert s["intensity_mean"] == pytest.approx(128 / 255, abs=1e-7)
    assert s["dark_channel_mean"] == pytest.approx(128 / 255, abs=1e-7)
    assert s["dark_share"] == 0.0
    assert np.isnan(s["depth_mean_over_max"])


def test_ramp_gradient_is_its_slope():
    """A triangle wave 0, 1, ..., 255, 255, ..., 0 across 512 columns has slope s = 1/255 at
    every pixel but four: the two borders (reflected) and the two at the peak, where the
    central difference sees half the slope. The mean is s (508 + 4 / 2) / 512."""
    x = np.concatenate([np.arange(256), np.arange(255, -1, -1)]).astype(np.uint8)
    img = np.repeat(np.repeat(x[None, :, None], 512, 0), 3, 2)
    s = 1 / 255
    assert realism.frame_statistics(img)["gradient_mean"] == pytest.approx(s * 510 / 512, rel=1e-6)
    assert realism.frame_statistics(img.transpose(1, 0, 2))["gradient_mean"] == pytest.approx(s * 510 / 512, rel=1e-6)


def test_pure_red():
    s = realism.frame_statistics(np.full((30, 40, 3), (255, 0, 0), np.uint8))
    assert s["saturation_mean"] == 1.0
    assert s["dark_channel_mean"] == 0.0 and s["dark_share"] == 1.0
    assert s["intensity_mean"] == pytest.approx(1 / 3)


def test_saturation_and_intensity_against_numpy():
    rgb = _smooth_rgb(1)
    x = rgb.astype(np.float64) / 255
    hi, lo = x.max(axis=2), x.min(axis=2)
    sat = np.where(hi > 0, (hi - lo) / np.where(hi > 0, hi, 1), 0)
    s = realism.frame_statistics(rgb)
    assert s["saturation_mean"] == pytest.approx(sat.mean(), abs=TOL_STAT)
    assert s["intensity_mean"] == pytest.approx(x.mean(), abs=TOL_STAT)


def test_dark_channel_against_a_brute_force_min_filter():
    """Minimum over the channels, then over every 15 x 15 patch (edges replicated), in numpy
    (a rectangle's minimum is the minimum over its columns of the minima over its rows)."""
    rgb = _smooth_rgb(2)
    rgb[100:300, 50:400] //= 6  # a dark region, so both sides of 0.1 occur
    lo = (rgb.astype(np.float32) / np.float32(255)).min(axis=2)
    rows = sliding_window_view(np.pad(lo, 7, mode="edge"), 15, axis=0).min(axis=-1)
    dark = sliding_window_view(rows, 15, axis=1).min(axis=-1)
    assert dark.shape == (512, 512)
    s = realism.frame_statistics(rgb)
    assert 0.05 < (dark < 0.1).mean() < 0.95
    assert s["dark_channel_mean"] == pytest.approx(dark.mean(dtype=np.float64), abs=1e-7)
    assert s["dark_share"] == (dark < 0.1).mean()


def test_depth_mean_over_max_ignores_missing_pixels():
    rgb = np.zeros((4, 5, 3), np.uint8)
    depth = np.zeros((4, 5), np.float32)
    depth[0, :3] = [1.0, 2.0, 4.0]
    assert realism.frame_statistics(rgb, depth)["depth_mean_over_max"] == pytest.approx((7 / 3) / 4)
    assert np.isnan(realism.frame_statistics(rgb, np.zeros((4, 5)))["depth_mean_over_max"])
    with pytest.raises(ValueError, match=r"depth must be \(4, 5\) like the image"):
        realism.frame_statistics(rgb, np.ones((5, 4)))
    with pytest.raises(ValueError, match="rgb must be H x W x 3 uint8"):
        realism.frame_statistics(rgb.astype(np.float32))


def test_trim_black_border():
    rgb = np.full((40, 50, 3), 120, np.uint8)
    rgb[:3], rgb[-2:], rgb[:, :4], rgb[:, -1] = 5, 5, 5, 5
    depth = np.arange(40 * 50, dtype=np.float32).reshape(40, 50)
    out, d = realism.trim_black_border(rgb, depth)
    assert out.shape == (35, 45, 3) and np.all(out == 120)
    np.testing.assert_array_equal(d, depth[3:38, 4:49])


# -- the reference frames -------------------------------------------------------------------


@pytest.fixture(scope="module")
def reference():
    return list(realism.reference_frames(require_shared_root()))


def test_reference_frames_of_shared_data(reference):
    assert len(reference) == 16
    assert sum(f.depth is not None for f in reference) == 11
    assert sum(f.dense for f in reference) == 5
    for f in reference:
        assert f.rgb.dtype == np.uint8 and f.rgb.ndim == 3
        if f.depth is not None:
            assert f.depth.shape == f.rgb.shape[:2] and f.depth.dtype == np.float32
            assert 0.3 < np.median(f.depth[f.depth > 0]) < 10, f"{f.name}: depth not in metres"


def test_reference_frames_trim_the_bts_border(reference):
    """SOURCES.md: unidepth_demo_rgb.png is near-black outside rows 7:474 and cols 7:632."""
    root = require_shared_root()
    (uni,) = [f for f in reference if f.name.endswith("unidepth_demo_rgb.png")]
    raw = cv2.cvtColor(cv2.imread(str(root / uni.name), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert raw.shape == (480, 640, 3) and uni.rgb.shape == (467, 625, 3)
    np.testing.assert_array_equal(uni.rgb, raw[7:474, 7:632])
    assert uni.depth.shape == (467, 625)


def test_reference_frames_of_an_empty_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="no real indoor frames"):
        list(realism.reference_frames(tmp_path))


# -- the rules ------------------------------------------------------------------------------


def test_within_reference_rule():
    ref = [0.0, 0.5, 1.0, float("nan")]  # NaNs (unmeasured frames) are left out
    assert realism.reference_bounds(ref) == (-0.1, 1.1)
    assert realism.within_reference(-0.1, ref) and realism.within_reference(1.1, ref)
    assert realism.within_reference(0.3, ref)
    assert not realism.within_reference(-0.1001, ref) and not realism.within_reference(1.1001, ref)
    assert not realism.within_reference(float("nan"), ref)
    assert realism.within_reference(1.0, ref, widen=0) and not realism.within_reference(1.0001, ref, widen=0)
    assert realism.within_reference(1.4, ref, widen=0.5)
    assert realism.within_reference(2.0, [2.0])  # one reference value: a point
    with pytest.raises(ValueError, match="no finite reference values"):
        realism.within_reference(0.5, [float("nan")])
    with pytest.raises(ValueError, match="widen must be a finite number >= 0"):
        realism.within_reference(0.5, ref, widen=-0.1)


def test_close_to_reference_rule():
    ref = [0.78, 0.82]
    lo, hi = realism.ssim_bounds(ref)
    assert (lo, hi) == pytest.approx((0.76, 0.84))
    assert realism.close_to_reference(0.839, ref) and realism.close_to_reference(0.761, ref)
    assert not realism.close_to_reference(0.8401, ref) and not realism.close_to_reference(0.7599, ref)
    assert not realism.close_to_reference(float("nan"), ref)
    with pytest.raises(ValueError, match="tol must be"):
        realism.close_to_reference(0.8, ref, tol=-1)


# -- the report -----------------------------------------------------------------------------


def _candidate_frames():
    """Two small frames: one with dense depth, one with a hole (no hazy-input SSIM)."""
    rgb = _smooth_rgb(3, (96, 128))
    yy, xx = np.mgrid[0:96, 0:128]
    depth = (1.0 + xx / 40 + yy / 80).astype(np.float32)
    holed = depth.copy()
    holed[:10, :10] = 0
    return [("dense", rgb, depth), ("holed", rgb[::-1].copy(), holed)]


class _F:
    def __init__(self, name, rgb, depth):
        self.name, self.rgb, self.depth = name, rgb, depth


@pytest.fixture(scope="module")
def report(reference):
    return realism.realism_report([_F(*f) for f in _candidate_frames()], reference, PROTOCOL, draws=2)


def test_report_measures_both_sets_alike(report, reference):
    assert report.draws == 2 and report.protocol == "rooms"
    expected_haze = [(tuple(a), b) for a, b in realism.haze_draws(PROTOCOL, 2)]
    assert [(tuple(a), b) for a, b in report.haze] == expected_haze
    ref = report.reference
    assert ref.names == tuple(f.name for f in reference)
    assert ref.statistics[3] == realism.frame_statistics(reference[3].rgb, reference[3].depth)
    dense = [f for f in reference if f.dense]
    assert ref.ssim_names == tuple(f.name for f in dense)
    assert ref.hazy_ssim.shape == (5, 2)
    np.testing.assert_array_equal(ref.hazy_ssim[-1:], realism.hazy_input_ssim([(dense[-1].rgb, dense[-1].depth)],
                                                                             PROTOCOL, draws=2))
    cand = report.candidate
    assert cand.names == ("dense", "holed") and cand.ssim_names == ("dense",) and cand.hazy_ssim.shape == (1, 2)
    assert (len(cand), cand.n_depth, cand.n_dense) == (2, 2, 1)


def test_report_rows_follow_the_rules(report):
    rows = report.rows()
    assert [r["name"] for r in rows] == list(realism.STATISTICS) + ["hazy_input_ssim"]
    for r in rows:
        ref = report.reference.values(r["name"])
        cand_mean = np.nanmean(report.candidate.values(r["name"]))
        assert r["candidate"]["mean"] == pytest.approx(cand_mean)
        rule = realism.close_to_reference if r["name"] == "hazy_input_ssim" else realism.within_reference
        assert r["inside"] is rule(cand_mean, ref)
    assert rows[-1]["reference"]["n"] == 5 and rows[-1]["candidate"]["n"] == 1
    assert rows[-2]["reference"]["n"] == 11  # depth_mean_over_max: frames with depth only


def test_a_set_against_itself_is_inside_everywhere(report):
    same = realism.RealismReport(report.reference, report.reference, report.protocol, report.protocol_version,
                                 report.haze)
    assert all(r["inside"] is True for r in same.rows())


def test_format_table_and_frames(report):
    table = realism.format_table(report)
    lines = table.splitlines()
    assert lines[0].startswith("reference: 16 frames (11 with depth, 5 dense); candidate: 2 frames")
    assert "reference mean [min, max]" in lines[1] and "inside?" in lines[1]
    body = lines[3:-1]
    assert len(body) == len(realism.ROWS)
    for line, row in zip(body, report.rows()):
        assert line.startswith(row["label"])
        assert line.endswith({True: "yes", False: "NO", None: "n/a"}[row["inside"]])
        ref = row["reference"]
        assert f"{ref['mean']:.4f} [{ref['min']:.4f}, {ref['max']:.4f}]" in line
    assert body[-1].startswith("hazy-input SSIM")
    listing = realism.format_frames(report)
    assert len(listing.splitlines()) == 2 + 16 + 2 + 1
    assert "candidate  holed" in listing and listing.splitlines()[-2].rstrip().endswith("-")  # no SSIM for holes


def test_as_dict_is_strict_json(report):
    d = json.loads(json.dumps(report.as_dict(), allow_nan=False))
    assert d["protocol"] == {"name": "rooms", "version": PROTOCOL.version}
    assert len(d["reference"]["frames"]) == 16 and len(d["candidate"]["hazy_input_ssim"]) == 1
    sots = [f for f in d["reference"]["frames"] if "sots" in f["name"]]
    assert sots and all(f["depth_mean_over_max"] is None and f["depth"] is False for f in sots)


def test_measure_frames_names_a_bad_frame():
    with pytest.raises(ValueError, match="frame 1: rgb must be H x W x 3 uint8"):
        realism.measure_frames([(np.zeros((8, 8, 3), np.uint8), None), (np.zeros((8, 8)), None)], PROTOCOL, draws=1)
    with pytest.raises(ValueError, match="number of haze draws must be >= 1"):
        realism.measure_frames([], PROTOCOL, draws=0)


# -- hazebench realism ----------------------------------------------------------------------


def _rgbd_folder(root):
    root.mkdir()
    for name, rgb, depth in _candidate_frames():
        cv2.imwrite(str(root / f"{name}_rgb.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(root / f"{name}_depth.png"), np.rint(depth * 1000).astype(np.uint16))
    return root


@pytest.mark.slow
def test_cli_on_a_folder_source(tmp_path):
    shared = require_shared_root()
    folder = _rgbd_folder(tmp_path / "mine")
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["realism", "--source", "folder", "--folder", str(folder), "--depth-scale",
                                       "1000", "--reference", str(shared), "--draws", "1", "--out", str(out),
                                       "--per-frame"])
    assert result.exit_code == 0, result.output
    text = result.stdout
    assert "2 frames of the folder source" in text
    for label in realism.ROW_LABELS.values():
        assert label in text
    assert "candidate  holed" in text  # the per-frame listing
    assert "realism folder [" in result.stderr  # progress on stderr
    record = json.loads((out / "realism.json").read_text())
    assert record["frames"] == [0, 1] and record["source"]["kind"] == "folder"
    assert record["protocol"]["name"] == "folder" and len(record["haze"]) == 1
    assert len(record["rows"]) == len(realism.ROWS) and len(record["candidate"]["hazy_input_ssim"]) == 1
    png = out / "realism.png"
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        assert "(no picture: plots need matplotlib" in text and not png.exists()
    else:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        img = cv2.imread(str(png), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[0] > 300 and img.shape[1] > 600


def _tiny_reference(root):
    """A reference folder in the shared layout with one dense frame (nyu/X_rgb + X_depth_mm)."""
    (root / "nyu" / "a").mkdir(parents=True)
    name, rgb, depth = _candidate_frames()[0]
    cv2.imwrite(str(root / "nyu" / "a" / "one_rgb.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(root / "nyu" / "a" / "one_depth_u16_mm.png"), np.rint(depth * 1000).astype(np.uint16))
    return root


def test_realism_frame_choice():
    """The frames `hazebench realism` measures: the rooms protocol's test split (160..199) by
    default, --start and --limit otherwise, cut at the source's end."""
    folder_protocol = load_protocol("folder")
    assert realism.realism_frames(PROTOCOL, "rooms", 10**6, None, 40)[0] == tuple(range(160, 200))
    assert realism.realism_frames(PROTOCOL, "rooms", 10**6, 5, 3)[0] == (5, 6, 7)
    assert realism.realism_frames(folder_protocol, "folder", 3, None, 40)[0] == (0, 1, 2)
    # another source's protocol
    assert realism.realism_frames(folder_protocol, "rooms", 100, None, 4)[0] == (0, 1, 2, 3)
    assert realism.realism_frames(PROTOCOL, "rooms", 10**6, 999_998, 40)[0] == (999_998, 999_999)


def test_cli_errors(tmp_path, monkeypatch):
    run = CliRunner().invoke
    folder = _rgbd_folder(tmp_path / "mine")
    base = ["realism", "--source", "folder", "--folder", str(folder), "--depth-scale", "1000"]

    r = run(main, base + ["--reference", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and r.output.strip().splitlines() == [
        f"hazebench: error: reference folder not found: {tmp_path / 'nowhere'} (the shared/data folder of real "
        "indoor frames: pass --reference DIR or set HAZEBENCH_SHARED_DATA)"]
    monkeypatch.setenv("HAZEBENCH_SHARED_DATA", str(tmp_path / "elsewhere"))
    r = run(main, base + ["--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and f"reference folder not found: {tmp_path / 'elsewhere'}" in r.output
    r = run(main, base + ["--limit", "0"])
    assert r.exit_code == 2 and "Invalid value for '--limit': 0 is not in the range x>=1" in r.output
    ref = _tiny_reference(tmp_path / "ref")
    r = run(main, base + ["--start", "2", "--reference", str(ref)])
    assert r.exit_code == 2 and "--start 2 is beyond the source's 2 frames" in r.output
    r = run(main, base + ["--draws", "0", "--reference", str(ref)])
    assert r.exit_code == 2 and "'--draws'" in r.output
    r = run(main, ["realism", "--source", "rooms", "--protocol", "lee2020", "--reference", str(ref)])
    assert r.exit_code == 2 and "protocol 'lee2020' has no [rooms] table" in r.output
    assert not (tmp_path / "o").exists()


def test_hazy_input_ssim_is_what_evaluate_gives_the_hazy_baseline(tmp_path):
    """Differential: the realism report's hazy-input SSIM of frame 0 under the protocol's first
    draw equals the per-tuple ``ssim_dehazed`` that ``evaluate`` records for the ``hazy`` model
    on tuple 00000_0 of a generated dataset (same haze, same resizes, same SSIM)."""
    import pandas as pd

    from hazebench.harness import evaluate
    from hazebench.sources import RoomsSource
    from tests.support import small_rooms_dataset, small_rooms_protocol

    data = small_rooms_dataset(tmp_path, train=2, test=1)
    proto = load_protocol(small_rooms_protocol(tmp_path, train=2, test=1))
    res = evaluate("hazy", data, split="train", out=tmp_path / "hazy")
    tuples = pd.read_parquet(res.out / "tuples.parquet").set_index("tuple_id")
    frame = RoomsSource(seed=proto.rooms.seed, size=proto.rooms.size).read(0)
    ours = realism.hazy_input_ssim([(frame.rgb, frame.depth)], proto, draws=1)[0, 0]
    assert ours == pytest.approx(tuples.loc["00000_0", "ssim_dehazed"], abs=1e-7)
