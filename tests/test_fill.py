"""The haze's depth where none was measured (issue 29): the sky rule, the guided fill, and the
Foggy Cityscapes pieces (beta levels, the dark-channel airlight), each against an independent
computation or the real NYU frames."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from hazebench import haze
from hazebench.fill import fill_depth, sky_mask
from hazebench.protocol import load_protocol
from tests.support import NYU_DENSE, load_nyu_frame, require_shared


def test_sky_is_the_missing_region_that_reaches_the_top_row():
    d = np.ones((6, 7), np.float32)
    d[0, :] = 0
    d[1, 2:5] = 0  # joined to the top row
    d[4, 1] = 0  # an interior hole: not sky
    d[3, 6] = 0
    d[2, 6] = 1
    sky = sky_mask(d)
    expected = np.zeros_like(d, bool)
    expected[0, :] = True
    expected[1, 2:5] = True
    np.testing.assert_array_equal(sky, expected)
    assert not sky_mask(np.ones((3, 3))).any()
    with pytest.raises(ValueError, match=r"depth must be an H x W map, got shape \(2, 3, 1\)"):
        sky_mask(np.zeros((2, 3, 1)))


def test_sky_mask_matches_scipys_labelling():
    """Against ``scipy.ndimage.label`` (4-connectivity, its default cross) on random holes,
    dense enough that regions touch corner to corner (which 4-connectivity keeps apart), and
    on a diagonal staircase from the top row, which only 8-connectivity would join."""
    rng = np.random.default_rng(3)
    for density in (0.3, 0.45, 0.6):
        d = np.where(rng.random((41, 57)) < density, 0.0, 2.0)
        labels, _ = ndimage.label(d <= 0)
        want = np.isin(labels, np.unique(labels[0][labels[0] > 0]))
        np.testing.assert_array_equal(sky_mask(d), want)
    stairs = np.ones((5, 5))
    stairs[np.arange(5), np.arange(5)] = 0  # (0, 0), (1, 1), ...: corners touch, edges do not
    want = np.zeros((5, 5), bool)
    want[0, 0] = True
    np.testing.assert_array_equal(sky_mask(stairs), want)


def test_the_fill_keeps_what_was_measured_and_reproduces_a_constant():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    depth = np.full((37, 53), 2.5, np.float32)
    keep = rng.random(depth.shape) < 0.2
    filled = fill_depth(rgb, np.where(keep, depth, 0))
    np.testing.assert_allclose(filled, 2.5, rtol=1e-12)  # weights renormalise: a constant stays one
    ramp = (1 + np.arange(53, dtype=np.float32)[None, :] * 0.1).repeat(37, axis=0)
    punched = np.where(keep, ramp, 0).astype(np.float32)
    out = fill_depth(rgb, punched)
    np.testing.assert_array_equal(out[keep], ramp[keep])  # measured pixels, bit for bit
    assert out.dtype == np.float32 and (out > 0).all()
    assert np.array_equal(fill_depth(rgb, punched), out)  # deterministic
    with pytest.raises(ValueError, match="no measured pixel"):
        fill_depth(rgb, np.zeros((37, 53), np.float32))


@pytest.mark.parametrize("shape,where", [((7, 9), (3, 4)), ((10, 1), (2, 0)), ((1, 10), (0, 7)),
                                         ((4, 64), (1, 3)), ((352, 1216), (340, 10))])
def test_one_measured_region_fills_every_shape(shape, where):
    """Whatever the shape (one row, one column, odd, wide), the pyramid goes on to 1 x 1: no
    empty block is pulled in as depth 0 (found in review: 7 x 9 with one pixel gave 0.887)."""
    d = np.zeros(shape, np.float32)
    d[where] = 2.0
    if shape == (352, 1216):
        d[300:, :200] = 2.0  # depth only at the lower left, as KITTI's LiDAR leaves it
    rgb = np.full((*shape, 3), 90, np.uint8)
    np.testing.assert_array_equal(fill_depth(rgb, d), np.full(shape, 2.0, np.float32))


def test_the_fill_on_real_kinect_holes_beats_nearest_neighbour():
    """NYU frame #4 with its own raw Kinect holes punched into its in-painted depth: the guided
    fill's error against NYU's colourisation fill is that of benchmarks/fill.py (0.12 m RMSE over
    frames #1 and #4, 2026-12-21) and below nearest-neighbour filling's, the obvious alternative."""
    import cv2

    require_shared()
    rgb, dense = load_nyu_frame(4)
    raw = cv2.imread(str(NYU_DENSE / "nyu_0004_depth_raw_u16_0.1mm.png"), cv2.IMREAD_UNCHANGED)
    keep = raw > 0
    punched = np.where(keep, dense, 0).astype(np.float32)
    ours = fill_depth(rgb, punched)
    idx = ndimage.distance_transform_edt(~keep, return_distances=False, return_indices=True)
    nearest = punched[tuple(idx)]
    err = {name: float(np.sqrt(np.mean((f[~keep].astype(np.float64) - dense[~keep]) ** 2)))
           for name, f in (("ours", ours), ("nearest", nearest))}
    assert err["ours"] < err["nearest"] and err["ours"] < 0.2, err


def independent_dark_channel_airlight(rgb: np.ndarray) -> np.ndarray:
    """Sakaridis et al.'s rule written again with scipy: the 15 x 15 minimum of the channels'
    minimum, its brightest 0.1 % (odd count), the median-grey pixel's colour."""
    dark = ndimage.minimum_filter(rgb.min(axis=2), size=15, mode="nearest")
    n = max(1, int(0.001 * dark.size))
    n += 1 - n % 2
    order = sorted(range(dark.size), key=lambda i: -int(dark.flat[i]))[:n]  # stable: ties in index order
    colours = rgb.reshape(-1, 3)[order].astype(np.float64)
    grey = 0.2989 * colours[:, 0] + 0.5870 * colours[:, 1] + 0.1140 * colours[:, 2]
    pick = order[sorted(range(n), key=lambda k: grey[k])[n // 2]]
    return np.maximum(rgb.reshape(-1, 3)[pick].astype(np.float64), 1.0) / 255.0


def test_the_dark_channel_airlight_is_foggy_cityscapes_rule():
    rng = np.random.default_rng(4)
    for shape in ((64, 80, 3), (31, 47, 3)):
        rgb = rng.integers(0, 256, shape, dtype=np.uint8)
        rgb[5:25, 10:40] = rng.integers(180, 256, (20, 30, 3))  # a bright, hazy-looking patch
        np.testing.assert_array_equal(haze.dark_channel_airlight(rgb), independent_dark_channel_airlight(rgb))
    require_shared()
    rgb, _ = load_nyu_frame(70)
    np.testing.assert_array_equal(haze.dark_channel_airlight(rgb), independent_dark_channel_airlight(rgb))


def test_foggy_cityscapes_draws_each_beta_level_and_the_frames_airlight():
    p = load_protocol("foggy-cityscapes")
    assert [haze.draw_haze(p, 7, k).beta for k in range(3)] == [0.005, 0.01, 0.02]
    d = haze.draw_haze(p, 7, 0)
    assert np.isnan(d.airlight).all()  # not drawn: the frame's own
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (40, 60, 3), dtype=np.uint8)
    depth = np.full((40, 60), 30.0, np.float32)
    depth[:8] = 0  # the sky
    with pytest.raises(ValueError, match="for_frame"):
        haze.render(p, d, rgb, depth)
    done = haze.for_frame(p, d, rgb)
    np.testing.assert_array_equal(done.airlight, haze.dark_channel_airlight(rgb))
    hazy8, t = haze.render(p, done, rgb, depth)
    np.testing.assert_allclose(t[:8], np.exp(-0.005 * 1000.0))  # the sky at 1000 m
    np.testing.assert_allclose(t[8:], np.exp(-0.005 * 30.0))
    expected = np.rint(rgb * t[..., None] + 255 * done.airlight * (1 - t[..., None]))
    np.testing.assert_array_equal(hazy8, expected.astype(np.uint8))


def test_a_manifest_claiming_another_airlight_is_refused_on_reading(tmp_path):
    """The estimated airlight is checked against the clear image it came from."""
    import json

    import cv2
    import pandas as pd

    from hazebench import open_dataset
    from hazebench.dataset import DatasetError
    from hazebench.generate import generate
    from hazebench.sources import CityscapesSource

    require_shared()
    rgb, depth = load_nyu_frame(4)
    root = tmp_path / "cs"
    stem = "bonn_000000_000019"
    for kind, name, img in (("leftImg8bit", f"{stem}_leftImg8bit.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)),
                            ("disparity", f"{stem}_disparity.png",
                             np.rint(0.209313 * 2262.52 / (depth * 10) * 256 + 1).astype(np.uint16))):
        (root / kind / "test" / "bonn").mkdir(parents=True)
        cv2.imwrite(str(root / kind / "test" / "bonn" / name), img)
    (root / "camera" / "test" / "bonn").mkdir(parents=True)
    (root / "camera" / "test" / "bonn" / f"{stem}_camera.json").write_text(
        json.dumps({"extrinsic": {"baseline": 0.209313}, "intrinsic": {"fx": 2262.52}}))
    out = tmp_path / "foggy"
    generate(load_protocol("foggy-cityscapes"), CityscapesSource(root), out, workers=1)
    ds = open_dataset(out)
    assert [round(s.beta, 3) for s in ds["test"]] == [0.005, 0.01, 0.02]
    m = pd.read_parquet(out / "manifest.parquet")
    assert (m[["airlight_r", "airlight_g", "airlight_b"]].to_numpy() == haze.dark_channel_airlight(rgb)).all()
    import h5py

    from hazebench import _io, store

    m.loc[0, "airlight_g"] = 0.5  # edited, in the shard too, and every checksum updated with it
    m.to_parquet(out / "manifest.parquet", index=False)
    shard = out / m.file.iat[0]
    with h5py.File(shard, "r+") as f:
        f["airlight"][0, 1] = 0.5
    info = json.loads((out / "dataset.json").read_text())
    info["files"][m.file.iat[0]] = store.file_entry(shard)
    info["manifest"]["sha256"] = _io.sha256_file(out / "manifest.parquet")
    info["fingerprint"] = store.dataset_fingerprint(m)
    (out / "dataset.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=r"tuple 00000_0 has airlight .* but its clear image gives"):
        open_dataset(out)["test"][0]
