"""The haze options beyond the paper (hazebench.haze): off, they make the bytes hazebench made
before they existed; on, the seed alone fixes every draw, the physics holds per pixel, and each
model agrees with values from outside the project."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pandas as pd
import pytest

from hazebench import haze, open_dataset
from hazebench.dataset import DatasetError
from hazebench.protocol import Protocol, ProtocolError, builtin_protocols, load_protocol, recorded_protocol
from hazebench.sources import RoomsSource
from tests.support import check_shared_frames, generate_rooms, small_rooms_protocol

PAPER_HAZE = """[haze]
draws_per_frame = 2
airlight = [0.5, 1.0]
airlight_channels = "grey"
beta = [0.4, 1.6]
depth_normalisation = "scene-max"
size = "native"
"""

# Each option on its own, as a [haze] table (tables of the option after the keys).
OPTIONS = {
    "metric-beta": PAPER_HAZE.replace('"scene-max"', '"metric"').replace("[0.4, 1.6]", "[0.05, 0.4]"),
    "visibility": PAPER_HAZE.replace('"scene-max"', '"metric"').replace("beta = [0.4, 1.6]",
                                                                         "visibility = [3.0, 30.0]"),
    "tint": PAPER_HAZE.replace('"grey"', '"tint"\nairlight_tint = [-0.2, 0.2]'),
    "temperature": PAPER_HAZE.replace('"grey"', '"temperature"\nairlight_temperature = [3000.0, 10000.0]'),
    "beta-ratio": PAPER_HAZE + "beta_channel_ratio = [[0.8, 1.0], [1.0, 1.0], [1.0, 1.3]]\n",
    "heterogeneity": PAPER_HAZE + "[haze.heterogeneity]\namplitude = 0.5\ncorrelation_length = 0.5\noctaves = 3\n",
    "gamma": PAPER_HAZE + "[haze.camera]\ngamma = [0.7, 1.4]\n",
    "gaussian": PAPER_HAZE + '[haze.camera]\nnoise = "gaussian"\nnoise_sigma = [0.01, 0.03]\n',
    "poisson-gaussian": PAPER_HAZE + '[haze.camera]\nnoise = "poisson-gaussian"\nnoise_sigma = [0.005, 0.01]\n'
                                     "noise_gain = [0.01, 0.02]\n",
    "jpeg": PAPER_HAZE + "[haze.camera]\njpeg_quality = [30, 95]\n",
}
SIZE = (48, 64)


def variant(tmp_path, haze_table: str, *, name="variant", seed=None, **kw):
    """The small rooms protocol with another [haze] table (and protocol seed)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    path = small_rooms_protocol(tmp_path, name=name, size=SIZE, **kw)
    text = re.sub(r"\[haze\].*?(?=\[scoring\])", lambda m: haze_table + "\n", path.read_text(), flags=re.S)
    if seed is not None:
        text = re.sub(r"^seed = 7$", f"seed = {seed}", text, flags=re.M)
    path.write_text(text)
    return load_protocol(path)


def frames(n=3):
    src = RoomsSource(seed=1, size=SIZE)
    return [src.read(i) for i in range(n)]


# -- off: the bytes of before -------------------------------------------------------------------

# First computed at commit aa21f45, before the options existed (the /tmp/pin.py of issue 15's
# work: small_rooms_protocol(train=3, test=2, draws=2, size=(48, 64)), frames_per_shard=2), and
# re-recorded with the same script for rooms v3 (issue 22: the frames' colours now the same on
# every CPU, so these pins are too; the draws are unchanged): the dataset fingerprint (pixel
# checksums and draws, independent of library versions), then the sha256 of manifest.parquet
# and of dataset.json's file list, which hold for deflate 0.9.0, h5py 3.16.0, pyarrow 26.0.1
# and OpenCV 5.1.0. The HDF5 file lists re-recorded for dataset formats 4 and 5 (issue 27:
# images and depth stored as differences, then as gradient residuals); the fingerprints and
# manifests stayed as they were.
BEFORE = {
    ("hdf5", "grey"): ("624f86d35cd4235b", "6d16a5507c515dec", "6a7e34f757acf9f0"),
    ("hdf5", "rgb"): ("6a85f5335b993a7c", "5028308044c2e5b0", "e87f2cf7557d6135"),
    ("png", "grey"): ("624f86d35cd4235b", "7d9537bbd51e1d44", "fafad40f794f571b"),
    ("png", "rgb"): ("6a85f5335b993a7c", "f506497776fa2487", "e5714d0224335d4c"),
}


@pytest.mark.parametrize("fmt,channels", sorted(BEFORE))
def test_options_off_make_the_bytes_of_before(tmp_path, fmt, channels):
    import hashlib

    path = small_rooms_protocol(tmp_path, train=3, test=2, draws=2, size=(48, 64))
    path.write_text(path.read_text().replace('airlight_channels = "grey"', f'airlight_channels = "{channels}"'))
    generate_rooms(load_protocol(path), tmp_path / "d", fmt=fmt, frames_per_shard=2)
    info = json.loads((tmp_path / "d/dataset.json").read_text())
    files = hashlib.sha256(json.dumps(sorted(info["files"].items())).encode()).hexdigest()
    fingerprint, manifest, data = BEFORE[(fmt, channels)]
    assert info["fingerprint"][:16] == fingerprint
    assert (info["manifest"]["sha256"][:16], files[:16]) == (manifest, data), (
        "the pixels are those of before, but a file's bytes are not: has a library version changed?")


def test_paper_haze_is_the_physics_function():
    p = load_protocol("rooms")
    f = frames(1)[0]
    from hazebench import physics

    for draw in range(3):
        d = haze.draw_haze(p, f.index, draw)
        got = haze.render(p, d, f.rgb, f.depth)
        want = physics.quantised_haze(f.rgb, f.depth, airlight=d.airlight, beta=d.beta)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


@pytest.mark.parametrize("option", ["paper", "metric-beta", "beta-ratio", "heterogeneity"])
def test_a_frames_transmission_maker_is_transmission_to_the_bit(tmp_path, option):
    """``frame_transmission`` (a dataset's reader makes it once a frame) gives each draw the very
    array ``transmission`` gives; the paper's haze shares the checked depth, every other haze
    is ``transmission`` itself."""
    p = load_protocol("rooms") if option == "paper" else variant(tmp_path, OPTIONS[option])
    f = frames(1)[0]
    of = haze.frame_transmission(p, f.depth)
    for draw in range(3):
        d = haze.draw_haze(p, f.index, draw)
        assert of(d, f.depth).tobytes() == haze.transmission(p, d, f.depth).tobytes()


# -- on: seeds, independence, physics ------------------------------------------------------------


@pytest.mark.parametrize("option", sorted(OPTIONS))
def test_the_seed_alone_fixes_each_option(tmp_path, option):
    p = variant(tmp_path, OPTIONS[option])
    again = variant(tmp_path / "again", OPTIONS[option], name="again")
    other = variant(tmp_path / "other", OPTIONS[option], name="other", seed=99)
    f = frames(1)[0]
    a, b, c = (haze.render(q, haze.draw_haze(q, 0, 1), f.rgb, f.depth) for q in (p, again, other))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    # a fresh draw of the same tuple is another draw, and reproducible
    fresh = [haze.render(p, haze.draw_haze(p, 0, 1, fresh=(5, 0)), f.rgb, f.depth)[0] for _ in range(2)]
    assert np.array_equal(*fresh) and not np.array_equal(fresh[0], a[0])


@pytest.mark.parametrize("option", sorted(OPTIONS))
def test_an_option_never_moves_the_papers_draws(tmp_path, option):
    """Each option draws from its own child stream: the paper's alpha and beta of a tuple are
    the same with it on (except what the option replaces)."""
    paper = variant(tmp_path / "paper", PAPER_HAZE, name="paper")
    p = variant(tmp_path, OPTIONS[option])
    for draw in range(4):
        a, b = haze.draw_haze(paper, 3, draw), haze.draw_haze(p, 3, draw)
        if option not in ("tint", "temperature"):
            assert np.array_equal(a.airlight, b.airlight)
        if option == "visibility":
            assert b.beta == pytest.approx(3.912 / b.visibility, rel=1e-4)
        elif option != "metric-beta":
            assert a.beta == b.beta


def test_visibility_is_where_contrast_falls_to_two_percent(tmp_path):
    """Koschmieder: beta V = -ln 0.02 = 3.912, so an object at the visibility distance keeps
    2 % of its contrast (t = 0.02), whatever V was drawn."""
    p = variant(tmp_path, OPTIONS["visibility"])
    assert -math.log(0.02) == pytest.approx(3.912, abs=5e-4)
    for draw in range(5):
        d = haze.draw_haze(p, 0, draw)
        assert 3.0 <= d.visibility <= 30.0
        depth = np.full((4, 5), d.visibility, np.float32).astype(np.float64).astype(np.float32)
        t = haze.transmission(p, d, depth)
        assert t == pytest.approx(0.02 ** (float(depth[0, 0]) / d.visibility), rel=1e-12)


@pytest.mark.parametrize("option", ["metric-beta", "visibility", "tint", "temperature", "beta-ratio", "heterogeneity"])
def test_the_stored_haze_is_the_scattering_model_per_pixel(tmp_path, option):
    """Every stored hazy pixel is round(255 (J t + A (1 - t))) per channel, with t computed
    here from the manifest's draws: exp(-beta d) for metric depth, exp(-beta d / max d) for
    the paper's, per channel where beta is, times the field where the haze is not homogeneous."""
    p = variant(tmp_path, OPTIONS[option], train=2, test=1)
    generate_rooms(p, tmp_path / "d", frames_per_shard=2)
    ds = open_dataset(tmp_path / "d")
    m = ds.manifest
    for split in ds.splits:
        view = ds[split]
        for i in range(len(view)):
            s, r = view[i], view.rows.iloc[i]
            depth = s.depth.astype(np.float64)
            air = np.array([r.airlight_r, r.airlight_g, r.airlight_b])
            betas = np.array([r.beta_r, r.beta_g, r.beta_b]) if "beta_r" in m else np.full(3, r.beta)
            field = haze.beta_field(p, haze.draw_haze(p, s.frame, s.draw), depth.shape)
            scale = depth.max() if p.haze.depth_normalisation == "scene-max" else 1.0
            tau = depth / scale * (1.0 if field is None else field)
            t = np.exp(-tau[..., None] * betas)
            clear8 = np.rint(s.clear.astype(np.float64) * 255)
            value = 255.0 * (clear8 / 255.0 * t + air * (1 - t))
            hazy8 = np.rint(s.hazy.astype(np.float64) * 255)
            near_half = np.abs(value - np.floor(value) - 0.5) < 1e-6
            assert np.array_equal(hazy8[~near_half], np.rint(value)[~near_half])
            stored_t = s.transmission if s.transmission.ndim == 3 else s.transmission[..., None]
            np.testing.assert_allclose(stored_t, t if "beta_r" in m else t[..., :1], rtol=1e-6, atol=1e-7)
            if option in ("metric-beta", "visibility"):
                np.testing.assert_allclose(s.transmission, np.exp(-r.beta * depth), rtol=1e-6)


def test_transmission_planes_follow_the_channel_ratios(tmp_path):
    p = variant(tmp_path, OPTIONS["beta-ratio"])
    f = frames(1)[0]
    d = haze.draw_haze(p, 0, 0)
    r = d.beta_rgb / d.beta
    assert 0.8 <= r[0] <= 1.0 and r[1] == 1.0 and 1.0 <= r[2] <= 1.3
    t = haze.transmission(p, d, f.depth)
    assert t.shape == (*SIZE, 3)
    # -ln t_c / -ln t_g = r_c, pixel by pixel
    far = f.depth > 0.2 * f.depth.max()
    np.testing.assert_allclose(np.log(t[..., 0][far]) / np.log(t[..., 1][far]), r[0], rtol=1e-9)
    np.testing.assert_allclose(np.log(t[..., 2][far]) / np.log(t[..., 1][far]), r[2], rtol=1e-9)


def test_the_heterogeneity_field_has_its_amplitude_and_length(tmp_path):
    p = variant(tmp_path, OPTIONS["heterogeneity"])
    shape = (120, 160)
    d = haze.draw_haze(p, 0, 0)
    m = haze.beta_field(p, d, shape)
    assert m.min() >= 0.5 - 1e-12 and m.max() <= 1.5 + 1e-12
    assert min(1.5 - m.max(), m.min() - 0.5) < 1e-12  # |n| reaches 1 at one end
    assert np.array_equal(m, haze.beta_field(p, haze.draw_haze(p, 0, 0), shape))
    assert not np.array_equal(m, haze.beta_field(p, haze.draw_haze(p, 0, 1), shape))
    n = haze.perlin_field((256, 256), correlation_length=0.25, octaves=1, rng=np.random.default_rng(0))
    # Perlin noise is 0 on its lattice (every 64 pixels here) and correlated well within a cell
    assert np.abs(n).max() == pytest.approx(1.0)

    def corr(lag):
        a, b = n[:, :-lag].ravel(), n[:, lag:].ravel()
        return float(np.corrcoef(a, b)[0, 1])

    assert corr(2) > 0.95 and corr(64) < 0.3


def test_blackbody_airlight_matches_plancks_law():
    """Kim et al.'s Planckian-locus fit against the chromaticity of Planck's spectrum integrated
    here with Wyman, Sloan and Shirley's analytic CIE 1931 colour-matching functions (JCGT
    2(2), 2013, the multi-lobe fit); and CIE illuminant A (a 2856 K black body, x = 0.44757,
    y = 0.40745, CIE 15:2004 Table T.3)."""

    def lobe(lam, mu, s1, s2):
        return np.exp(-0.5 * ((lam - mu) / np.where(lam < mu, s1, s2)) ** 2)

    lam = np.arange(360.0, 831.0)
    xbar = 1.056 * lobe(lam, 599.8, 37.9, 31.0) + 0.362 * lobe(lam, 442.0, 16.0, 26.7) - 0.065 * lobe(
        lam, 501.1, 20.4, 26.2)
    ybar = 0.821 * lobe(lam, 568.8, 46.9, 40.5) + 0.286 * lobe(lam, 530.9, 16.3, 31.1)
    zbar = 1.217 * lobe(lam, 437.0, 11.8, 36.0) + 0.681 * lobe(lam, 459.0, 26.0, 13.8)
    for kelvin in (1700, 2000, 2856, 4000, 5000, 6500, 10000, 20000):
        spectrum = (lam * 1e-9) ** -5 / np.expm1(1.4388e-2 / (lam * 1e-9 * kelvin))
        xyz = np.array([(spectrum * c).sum() for c in (xbar, ybar, zbar)])
        x, y = haze.planckian_xy(kelvin)
        assert (x, y) == pytest.approx(tuple(xyz[:2] / xyz.sum()), abs=4e-3 if kelvin < 2500 else 1.5e-3)
    assert haze.planckian_xy(2856) == pytest.approx((0.44757, 0.40745), abs=1e-3)
    rgb = haze.blackbody_rgb(6500)
    assert rgb.max() == 1.0 and rgb.min() > 0.95  # the locus passes close to D65's white
    warm, cold = haze.blackbody_rgb(3000), haze.blackbody_rgb(10000)
    assert warm[0] == 1 and warm[2] < 0.7 and cold[2] == 1 and cold[0] < 0.9
    with pytest.raises(ValueError, match="1667"):
        haze.blackbody_rgb(1000)


def test_temperature_and_tint_airlights(tmp_path):
    p = variant(tmp_path, OPTIONS["temperature"])
    paper = variant(tmp_path / "paper", PAPER_HAZE, name="paper")
    for draw in range(4):
        d, a = haze.draw_haze(p, 2, draw), haze.draw_haze(paper, 2, draw)
        assert 3000 <= d.temperature <= 10000
        np.testing.assert_allclose(d.airlight, a.airlight[0] * haze.blackbody_rgb(d.temperature), rtol=1e-15)
    p = variant(tmp_path / "tint", OPTIONS["tint"], name="tint")
    for draw in range(4):
        d, a = haze.draw_haze(p, 2, draw), haze.draw_haze(paper, 2, draw)
        ratio = d.airlight / a.airlight[0]
        assert np.all((ratio >= 0.8 - 1e-12) & (ratio <= 1.2 + 1e-12) | (d.airlight == 1.0))
        unclipped = d.airlight[d.airlight < 1]
        assert len(set(unclipped.tolist())) == len(unclipped)


def test_camera_effects_change_the_image_never_the_transmission(tmp_path):
    f = frames(1)[0]
    paper = variant(tmp_path / "paper", PAPER_HAZE, name="paper")
    base, base_t = haze.render(paper, haze.draw_haze(paper, 0, 0), f.rgb, f.depth)
    for option in ("gamma", "gaussian", "poisson-gaussian", "jpeg"):
        p = variant(tmp_path / option, OPTIONS[option], name=option)
        d = haze.draw_haze(p, 0, 0)
        img, t = haze.render(p, d, f.rgb, f.depth)
        before, t0 = haze.render(p, d, f.rgb, f.depth, with_camera=False)
        assert np.array_equal(before, base) and np.array_equal(t, base_t) and np.array_equal(t0, base_t)
        assert not np.array_equal(img, base)
        value = haze.composite(f.rgb, t, d.airlight) / 255.0
        if option == "gamma":
            want = np.rint(np.clip(value**d.gamma, 0, 1) * 255)
            assert np.abs(img - want).max() <= 1 and (img != want).mean() < 1e-3
        elif option == "jpeg":
            assert 30 <= d.jpeg_quality <= 95
            assert np.array_equal(img, haze.jpeg(base, d.jpeg_quality))
        else:
            residual = img.astype(np.float64) / 255 - value
            inside = (value > 0.05) & (value < 0.95)  # away from clipping
            sd = np.sqrt(d.noise_gain * value + d.noise_sigma**2)
            z = residual[inside] / sd[inside]
            # quantisation adds 1/255 uniform: var 1/(12 255^2) on top of the noise's
            quant = (1 / 255) ** 2 / 12
            assert np.var(residual[inside]) == pytest.approx(np.mean(sd[inside] ** 2) + quant, rel=0.15)
            assert abs(float(np.mean(z))) < 0.1


def test_metric_depth_refuses_an_optical_depth_beyond_the_bound(tmp_path):
    p = variant(tmp_path, PAPER_HAZE.replace('"scene-max"', '"metric"').replace("[0.4, 1.6]", "[19.0, 20.0]"))
    d = haze.draw_haze(p, 0, 0)
    with pytest.raises(ValueError, match="optical depth at the deepest pixel"):
        haze.transmission(p, d, np.full((4, 4), 10.0, np.float32))


# -- datasets made with the options ----------------------------------------------------------------


def test_a_realistic_dataset_reads_back_and_guards_its_draws(tmp_path):
    """rooms-realistic's haze, shrunk: per-channel transmission in HDF5 (recomputed) and PNG
    (stored as 16-bit RGB) agree; every draw is in the manifest; an edited draw is refused."""
    text = builtin_protocols()["rooms-realistic"].read_text()
    haze_table = text[text.index("[haze]"):text.index("[scoring]")]
    p = variant(tmp_path, haze_table, train=2, test=1)
    for fmt in ("hdf5", "png"):
        generate_rooms(p, tmp_path / fmt, fmt=fmt, frames_per_shard=2)
    a, b = open_dataset(tmp_path / "hdf5"), open_dataset(tmp_path / "png")
    assert a.fingerprint == b.fingerprint
    for col in haze.EXTRA_COLUMNS:
        assert col in a.manifest
    for i in range(len(a["train"])):
        sa, sb = a["train"][i], b["train"][i]
        assert sa.transmission.shape == (*SIZE, 3)
        assert np.array_equal(sa.hazy, sb.hazy)
        assert np.abs(sa.transmission - sb.transmission).max() <= 0.5 / 65535 + 1e-7
    m = pd.read_parquet(tmp_path / "hdf5/manifest.parquet")
    m.loc[0, "jpeg_quality"] += 1
    m.to_parquet(tmp_path / "hdf5/manifest.parquet", index=False)
    info = json.loads((tmp_path / "hdf5/dataset.json").read_text())
    from hazebench import store
    from hazebench.store import file_entry

    info["manifest"].update(file_entry(tmp_path / "hdf5/manifest.parquet"))
    info["fingerprint"] = store.dataset_fingerprint(m)
    (tmp_path / "hdf5/dataset.json").write_text(json.dumps(info))
    with pytest.raises(DatasetError, match="jpeg_quality"):
        open_dataset(tmp_path / "hdf5")


def test_a_samples_depth_changed_by_its_caller_leaves_the_next_draw_alone(tmp_path):
    """A sky rule that finds no sky leaves the depth as it is; the reader's memo of the depth the
    haze saw must then not be the array it handed out with the frame's first draw, or a caller
    who edits that sample's depth changes the next draw's transmission."""
    p = variant(tmp_path, PAPER_HAZE + 'sky_depth = "max"\n', train=2, test=1)
    generate_rooms(p, tmp_path / "d", frames_per_shard=2)
    want = [open_dataset(tmp_path / "d")["train"][i].transmission for i in (0, 1)]
    split = open_dataset(tmp_path / "d")["train"]
    assert split.rows.frame.iloc[0] == split.rows.frame.iloc[1]  # two draws of one frame
    first = split[0]
    assert np.array_equal(first.transmission, want[0])
    first.depth[: first.depth.shape[0] // 2] = 0.5  # the caller's array, the caller's business
    assert np.array_equal(split[1].transmission, want[1])


def test_the_shipped_option_protocols_load_and_round_trip():
    for name in ("lee2020-metric", "lee2020-realistic", "rooms-realistic"):
        p = load_protocol(name)
        assert Protocol.from_dict(p.as_dict()) == p
        assert recorded_protocol(p.as_dict(), name) == p
    lee, metric = load_protocol("lee2020"), load_protocol("lee2020-metric")
    assert metric.splits == lee.splits  # the frame lists live in lee2020.toml only
    assert load_protocol("rooms-realistic").haze.camera.jpeg_quality == (70, 95)


def test_a_record_from_before_the_options_still_loads():
    p = load_protocol("lee2020")
    d = p.as_dict()
    for k in ("airlight_tint", "airlight_temperature", "visibility", "beta_channel_ratio", "heterogeneity", "camera"):
        del d["haze"][k]
    assert recorded_protocol(d, "old record") == p


BAD = [
    (PAPER_HAZE + "visibility = [3.0, 30.0]\n", "needs depth_normalisation"),
    (PAPER_HAZE.replace('"scene-max"', '"metric"') + "visibility = [3.0, 30.0]\n",
     "exactly one of beta, visibility (only with metric depth) and beta_levels, got beta and visibility"),
    (PAPER_HAZE.replace("beta = [0.4, 1.6]\n", ""), "exactly one of beta, visibility"),
    (PAPER_HAZE.replace("beta = [0.4, 1.6]\n", "beta_levels = [0.5, 1.0, 2.0]\n"),
     "must be a multiple of the 3 levels"),
    (PAPER_HAZE.replace("beta = [0.4, 1.6]\n", "beta_levels = [0.5, -1.0]\n"), "haze.beta_levels"),
    (PAPER_HAZE + 'airlight_estimate = "dark-channel"\n', "exactly one of airlight (drawn) and airlight_estimate"),
    (PAPER_HAZE.replace("airlight = [0.5, 1.0]\n", 'airlight_estimate = "dark-channel"\n'),
     'airlight_channels = "rgb"'),
    (PAPER_HAZE + "sky_depth = -3\n", "haze.sky_depth"),
    (PAPER_HAZE + 'fill = "magic"\n', "must be one of 'none', 'guided'"),
    (PAPER_HAZE + "airlight_tint = [0.0, 0.1]\n", 'airlight_channels = "tint"'),
    (PAPER_HAZE.replace('"grey"', '"temperature"'), "airlight_temperature"),
    (PAPER_HAZE.replace('"grey"', '"temperature"\nairlight_temperature = [1000.0, 5000.0]'), "1667"),
    (PAPER_HAZE.replace('"grey"', '"tint"\nairlight_tint = [-1.0, 0.1]'), "airlight_tint"),
    (PAPER_HAZE + "beta_channel_ratio = [[0.8, 1.0], [1.0, 1.0]]\n", "3 ranges"),
    (PAPER_HAZE + "[haze.heterogeneity]\namplitude = 1.0\ncorrelation_length = 0.5\n", "amplitude"),
    (PAPER_HAZE + "[haze.heterogeneity]\namplitude = 0.2\ncorrelation_length = 0.5\nscale = 2\n", "unknown key"),
    (PAPER_HAZE + '[haze.camera]\nnoise = "gaussian"\n', "noise and noise_sigma"),
    (PAPER_HAZE + '[haze.camera]\nnoise = "gaussian"\nnoise_sigma = [0.0, 0.1]\nnoise_gain = [0.0, 0.1]\n',
     'noise = "poisson-gaussian"'),
    (PAPER_HAZE + '[haze.camera]\nnoise = "speckle"\nnoise_sigma = [0.0, 0.1]\n', "must be one of"),
    (PAPER_HAZE + "[haze.camera]\njpeg_quality = [0, 95]\n", "jpeg_quality"),
    (PAPER_HAZE + "[haze.camera]\n", "names no effect"),
    (PAPER_HAZE.replace('"scene-max"', '"metric"').replace("[0.4, 1.6]", "[0.4, 30.0]"), "haze.beta"),
]


@pytest.mark.parametrize("table,message", BAD, ids=[m for _, m in BAD])
def test_bad_options_are_named(tmp_path, table, message):
    with pytest.raises(ProtocolError, match=re.escape(message)):
        variant(tmp_path, table)


def test_frames_of_another_protocol(tmp_path):
    path = small_rooms_protocol(tmp_path)
    text = path.read_text()
    for frames, message in (('{ protocol = "mine", split = "test" }', "not built in"),
                            ('{ protocol = "lee2020", split = "test" }', "numbers frames of the 'nyu' source"),
                            ('{ protocol = "rooms", split = "val" }', "has no split 'val'")):
        path.write_text(re.sub(r"count = 4\nframes = .*", f"frames = {frames}", text))
        with pytest.raises(ProtocolError, match=re.escape(message)):
            load_protocol(path)
    path.write_text(re.sub(r"count = 4\nframes = .*", 'frames = { protocol = "rooms", split = "test" }', text)
                    .replace("stop = 6 }", "stop = 3 }").replace("count = 6", "count = 3"))
    assert load_protocol(path).splits["test"] == load_protocol("rooms").splits["test"]


@pytest.mark.parametrize("option", ["beta-ratio", "sky-and-fill"])
def test_shared_frames_under_haze_options(tmp_path, option):
    """A view with ``shared_frames`` gives a plain view's arrays where the transmission has a
    plane per channel, and where the haze sees another depth than the stored one (sky rule and
    fill: the memo of that depth and the shared depth side by side)."""
    table = OPTIONS["beta-ratio"] if option == "beta-ratio" else PAPER_HAZE + 'sky_depth = "max"\nfill = "guided"\n'
    p = variant(tmp_path, table, train=1, test=2)
    per_channel = option == "beta-ratio"
    assert (haze.per_channel(p), haze.needs_haze_depth(p)) == (per_channel, not per_channel)
    generate_rooms(p, tmp_path / "d", frames_per_shard=2)
    check_shared_frames(tmp_path / "d")


def test_models_score_and_train_on_a_per_channel_transmission(tmp_path):
    """A model's one-plane transmission is scored against each plane of a per-channel one (the
    channels' SSIM mean), and the joint network's loss takes such a batch."""
    from hazebench.harness import evaluate
    from hazebench.metrics import ssim

    p = variant(tmp_path, OPTIONS["beta-ratio"], train=1, test=1)
    generate_rooms(p, tmp_path / "d", frames_per_shard=2)
    res = evaluate("dcp", tmp_path / "d", out=tmp_path / "res")
    assert res.tuples["ssim_transmission"].notna().all()

    class Flat:
        name = "flat"

        def predict(self, hazy):
            from hazebench.models import Prediction

            return Prediction(transmission=np.full(hazy.shape[:2], 0.5, np.float32))

    res = evaluate("flat", tmp_path / "d", out=tmp_path / "flat", model=Flat())
    sample = open_dataset(tmp_path / "d")["test"][0]
    assert sample.transmission.ndim == 3
    from hazebench.scoring import unit_at

    truth = unit_at(sample.transmission, p.scoring.image_score_size, p.scoring.map_resize)
    want = np.mean([ssim(np.full(truth.shape[:2], 0.5, np.float32), truth[..., c], data_range=1.0,
                         flavour=p.scoring.ssim_flavour) for c in range(3)])
    assert res.tuples["ssim_transmission"].iloc[0] == pytest.approx(want, abs=1e-5)  # float32 SSIM
    pytest.importorskip("torch")
    from baselines.joint.model import JointTask
    from tests.support import task_loss_on_a_real_batch

    _, _, terms = task_loss_on_a_real_batch(JointTask("small"), tmp_path / "d")
    assert all(np.isfinite(float(v.detach())) for v in terms.values())


def test_a_resume_refuses_another_jpeg_codec(tmp_path):
    """JPEG's bytes belong to one libjpeg build: the plan records OpenCV's, and resuming a run
    made with another is refused, naming it."""
    from hazebench.generate import GenerateError
    from hazebench.store import PLAN_FILE

    p = variant(tmp_path, OPTIONS["jpeg"], train=4, test=1)

    def stop(done, total):
        if done >= 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        generate_rooms(p, tmp_path / "d", frames_per_shard=1, on_progress=stop)
    plan = json.loads((tmp_path / "d" / PLAN_FILE).read_text())
    assert plan["jpeg"] == haze.jpeg_codec()
    plan["jpeg"] = "OpenCV 0.0 imencode/imdecode"
    (tmp_path / "d" / PLAN_FILE).write_text(json.dumps(plan))
    with pytest.raises(GenerateError, match="jpeg"):
        generate_rooms(p, tmp_path / "d", frames_per_shard=1, resume=True)
