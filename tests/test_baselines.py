"""The classical baselines: dark channel prior, colour attenuation prior, guided filter."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy import ndimage

from hazebench import physics
from hazebench.baselines.cap import ColourAttenuationPrior, colour_attenuation_prior
from hazebench.baselines.dcp import DarkChannelPrior, brightest_airlight, dark_channel, dark_channel_prior
from hazebench.baselines.guided_filter import box_mean, guided_filter
from hazebench.baselines.identity import Hazy
from hazebench.metrics import ssim
from tests.support import SHARED_DATA, load_nyu_frame, require_shared


def _pattern():
    """A fixed smooth colour pattern (no randomness) for pinned outputs."""
    yy, xx = np.mgrid[0:40, 0:48]
    return np.stack([0.5 + 0.4 * np.sin(xx / 5.0), 0.6 + 0.3 * np.cos(yy / 7.0), 0.55 + 0.2 * np.sin((xx + yy) / 9.0)],
                    axis=-1).astype(np.float32)


# -- building blocks against independent implementations ----------------------------------------


def test_dark_channel_matches_scipy_minimum_filter():
    img = np.random.default_rng(0).random((37, 53, 3)).astype(np.float32)
    ref = ndimage.minimum_filter(img.min(axis=2), size=15, mode="nearest")
    np.testing.assert_array_equal(dark_channel(img, 15), ref)


def _airlight_by_stable_sort(img, score, top):
    """The stated tie rule written the slow, obvious way: a stable sort by descending score
    (equal scores keep row-major order), the first n; then the first of the highest R + G + B."""
    flat = score.reshape(-1)
    n = max(1, int(round(top * flat.size)))
    chosen = np.sort(np.argsort(-flat, kind="stable")[:n])
    best = max(chosen, key=lambda i: (sum(float(v) for v in img.reshape(-1, 3)[i]), -i))
    return img.reshape(-1, 3)[best]


@pytest.mark.parametrize("seed", range(6))
def test_airlight_ties_follow_the_stated_rule(seed):
    """8-bit images and min filters tie many scores at the 0.1 % boundary (and many pixels for
    the brightest): the choice must follow the documented rule, not the selection algorithm's
    order (NumPy's partition orders ties by the CPU's SIMD path)."""
    rng = np.random.default_rng(seed)
    img = (rng.integers(0, 6, (60, 80, 3)) * 40 / 255).astype(np.float32)  # 6 levels: ties everywhere
    score = dark_channel(img, 3)
    for top in (0.001, 0.01, 0.1):
        np.testing.assert_array_equal(brightest_airlight(img, score, top), _airlight_by_stable_sort(img, score, top))


def test_airlight_takes_the_first_of_equally_bright_pixels():
    img = np.zeros((4, 5, 3), np.float32)
    img[1, 2] = [0.75, 0.25, 0.5]  # R + G + B = 1.5 (exactly, in binary)
    img[3, 0] = [0.5, 0.5, 0.5]  # 1.5 as well, later in row-major order
    score = np.ones((4, 5), np.float32)  # every pixel ties for the top
    np.testing.assert_array_equal(brightest_airlight(img, score, 1.0), [0.75, 0.25, 0.5])


def test_box_mean_matches_a_direct_window_mean():
    img = np.random.default_rng(1).random((12, 15)).astype(np.float32)
    r = 2
    ref = np.empty_like(img)
    for i in range(12):
        for j in range(15):
            ref[i, j] = img[max(0, i - r) : i + r + 1, max(0, j - r) : j + r + 1].mean()
    np.testing.assert_allclose(box_mean(img, r), ref, atol=1e-6)


def test_guided_filter_properties():
    rng = np.random.default_rng(2)
    guide = rng.random((30, 30)).astype(np.float32)
    # a constant input stays constant
    np.testing.assert_allclose(
        guided_filter(guide, np.full((30, 30), 0.3, np.float32), radius=4, eps=1e-3), 0.3, atol=1e-5
    )
    # with a tiny eps, filtering the guide by itself returns the guide (a ~ 1, b ~ 0)
    np.testing.assert_allclose(guided_filter(guide, guide, radius=4, eps=1e-8), guide, atol=1e-3)
    # a large eps turns it into a box mean of the box mean
    smooth = guided_filter(guide, guide, radius=4, eps=1e6)
    np.testing.assert_allclose(smooth, box_mean(box_mean(guide, 4), 4), atol=1e-4)


# -- DCP -------------------------------------------------------------------------------------


def test_dcp_leaves_a_haze_free_image_nearly_unchanged():
    """An image that satisfies the prior exactly (one channel zero at every pixel): dark channel
    0, so t = 1 and the image comes back."""
    rng = np.random.default_rng(3)
    img = rng.random((120, 160, 3)).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), 3)
    zero = rng.integers(0, 3, (120 // 8, 160 // 8)).repeat(8, 0).repeat(8, 1)
    for c in range(3):
        img[..., c][zero == c] = 0
    r = dark_channel_prior(img)
    assert r.dark_channel.max() == 0
    assert r.transmission.min() > 0.99
    assert ssim(r.dehazed, img, data_range=1.0) > 0.99


def test_dcp_nearly_unchanged_with_a_small_dark_channel():
    """A clear image whose dark channel is small but not zero (0.03): the estimated haze is
    thin, so the result stays close to the input, but not equal to it."""
    rng = np.random.default_rng(4)
    img = cv2.GaussianBlur(rng.random((120, 160, 3)).astype(np.float32), (0, 0), 3)
    zero = rng.integers(0, 3, (120 // 8, 160 // 8)).repeat(8, 0).repeat(8, 1)
    for c in range(3):
        img[..., c][zero == c] = 0.03
    r = dark_channel_prior(img)
    assert 0.9 < r.transmission.mean() < 0.99
    assert 0.95 < ssim(r.dehazed, img, data_range=1.0) < 0.999


def _reference_dcp(hazy):
    """The dark channel prior written out independently, in float64, from He et al.'s papers:
    scipy minimum filters; the airlight as the highest-intensity pixel among the 0.1 % with the
    brightest dark channel; the guided filter with He's cumulative-sum box filter."""
    img = hazy.astype(np.float64)

    def dark(x):
        return ndimage.minimum_filter(x.min(axis=2), size=15, mode="nearest")

    def boxsum(x, r):  # He's boxfilter.m: cumulative sums, windows clipped at the borders
        c = np.cumsum(np.pad(x, ((1, 0), (1, 0))), 0).cumsum(1)
        h, w = x.shape
        i0, i1 = np.clip(np.arange(h) - r, 0, h), np.clip(np.arange(h) + r + 1, 0, h)
        j0, j1 = np.clip(np.arange(w) - r, 0, w), np.clip(np.arange(w) + r + 1, 0, w)
        return c[i1][:, j1] - c[i0][:, j1] - c[i1][:, j0] + c[i0][:, j0]

    def gf(guide, p, r, eps):
        n = boxsum(np.ones_like(guide), r)
        mean = lambda x: boxsum(x, r) / n  # noqa: E731
        mi, mp = mean(guide), mean(p)
        a = (mean(guide * p) - mi * mp) / (mean(guide * guide) - mi * mi + eps)
        b = mp - a * mi
        return mean(a) * guide + mean(b)

    d = dark(img)
    n = max(1, int(round(0.001 * d.size)))
    cand = np.argsort(-d.ravel(), kind="stable")[:n]
    pix = img.reshape(-1, 3)[np.sort(cand)]
    a = pix[np.argmax(pix.mean(axis=1))]
    t = 1 - 0.95 * dark(img / a)
    grey = img @ np.array([0.299, 0.587, 0.114])
    t = np.clip(gf(grey, t, 60, 1e-4), 0, 1)
    j = np.clip((img - a) / np.maximum(t, 0.1)[..., None] + a, 0, 1)
    return a, t, j


@pytest.mark.parametrize("index", [1, 70])
def test_dcp_matches_an_independent_float64_implementation(index):
    require_shared()
    rgb, depth = load_nyu_frame(index)
    hazy, _ = physics.synthesize_haze(rgb / 255.0, depth, airlight=0.85, beta=1.0)
    a, t, j = _reference_dcp(hazy)
    r = dark_channel_prior(hazy)
    np.testing.assert_allclose(r.airlight, a, atol=1e-6)
    np.testing.assert_allclose(r.transmission, t, atol=1e-4)
    np.testing.assert_allclose(r.dehazed, j, atol=2e-3)


@pytest.mark.parametrize("index", [1, 4, 70, 73])
@pytest.mark.parametrize("method", [dark_channel_prior, colour_attenuation_prior], ids=["dcp", "cap"])
def test_priors_recover_known_haze(method, index):
    """Haze synthesized from a real NYU frame's depth: the estimated transmission correlates
    with the true one, the airlight is close, the scale-free depth correlates with the true
    depth, and the dehazed image is closer to the clear one than the hazy input (CAP; DCP
    over-corrects bright walls on some frames)."""
    require_shared()
    rgb, depth = load_nyu_frame(index)
    clear = (rgb / 255.0).astype(np.float32)
    hazy, t_true = physics.synthesize_haze(clear, depth, airlight=0.8, beta=1.2)
    r = method(hazy)
    assert np.corrcoef(r.transmission.ravel(), t_true.ravel())[0, 1] > 0.4
    assert np.abs(r.airlight - 0.8).max() < 0.15
    assert np.corrcoef(r.depth.ravel(), depth.ravel())[0, 1] > 0.4
    if method is colour_attenuation_prior:
        assert ssim(r.dehazed, clear, data_range=1.0) > ssim(hazy, clear, data_range=1.0)


PINNED = {  # outputs of this implementation on _pattern() with radius 8, to catch changes
    "dcp": (dark_channel_prior, [0.8998294, 0.896944, 0.7182942], 0.74449, 0.6446828, 0.4854612, 0.3053211),
    "cap": (colour_attenuation_prior, [0.8941799, 0.896944, 0.7052744], 0.8278084, 0.6994517, 0.5094426, 0.2001657),
}


@pytest.mark.parametrize("name", sorted(PINNED))
def test_pinned_outputs(name):
    """A fixed input gives fixed outputs."""
    method, airlight, t_mean, t_711, j_mean, d_mean = PINNED[name]
    r = method(_pattern(), radius=8)
    np.testing.assert_allclose(r.airlight, airlight, atol=1e-6)
    assert r.transmission.mean() == pytest.approx(t_mean, abs=1e-5)
    assert r.transmission[7, 11] == pytest.approx(t_711, abs=1e-5)
    assert r.dehazed.mean() == pytest.approx(j_mean, abs=1e-5)
    assert r.depth.mean() == pytest.approx(d_mean, abs=1e-5)


# -- CAP -------------------------------------------------------------------------------------


def test_cap_uses_the_published_coefficients():
    """d = 0.121779 + 0.959710 v - 0.780245 s before filtering: a flat grey image has s = 0."""
    img = np.full((40, 40, 3), 0.5, np.float32)
    r = colour_attenuation_prior(img, radius=4)
    np.testing.assert_allclose(r.depth, 0.121779 + 0.959710 * 0.5, atol=1e-5)


# -- every baseline on real hazy photographs ---------------------------------------------------


def _real_photos():
    folder = SHARED_DATA / "real_hazy"
    return (
        sorted(p for p in folder.glob("*") if p.suffix.lower() in (".png", ".jpg", ".bmp")) if folder.is_dir() else []
    )


@pytest.mark.parametrize("model", [Hazy(), DarkChannelPrior(), ColourAttenuationPrior()], ids=lambda m: m.name)
def test_baselines_on_real_hazy_photographs(model):
    require_shared()
    photos = _real_photos()
    assert len(photos) >= 10
    for path in photos:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)  # drops the alpha of RGBA files
        hazy = cv2.resize(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), (320, 240), interpolation=cv2.INTER_AREA)
        hazy = hazy.astype(np.float32) / 255
        p = model.predict(hazy)
        assert p.dehazed.shape == hazy.shape and np.isfinite(p.dehazed).all(), path.name
        assert 0 <= p.dehazed.min() and p.dehazed.max() <= 1, path.name
        if p.transmission is not None:
            assert np.isfinite(p.transmission).all() and 0 <= p.transmission.min() and p.transmission.max() <= 1
            assert np.isfinite(p.depth).all() and p.depth.min() >= 0 and p.depth_scale_free
            assert 0 <= np.min(p.airlight) and np.max(p.airlight) <= 1


def test_baseline_models_declare_what_they_predict():
    assert Hazy.outputs == ("dehazed",)
    assert DarkChannelPrior.outputs == ("dehazed", "transmission", "airlight", "depth")
    assert DarkChannelPrior.depth_scale_free and ColourAttenuationPrior.depth_scale_free
