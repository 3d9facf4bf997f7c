"""SSIM (Eq. 8) in its flavours, and PSNR: properties, outside values, differential tests."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from skimage import data as skdata
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from hazebench import physics
from hazebench.metrics import FLAVOURS, psnr, ssim, ssim_map
from hazebench.metrics.image import _wang2009_downsample
from tests.support import (
    TOL_SSIM_F32_MAP,
    TOL_SSIM_F32_MEAN,
    TOL_SSIM_F64,
    TOL_SSIM_F64_TIGHT,
)


def skimage_wang(x, y, data_range, full=False):
    """skimage with Wang's settings, the independent implementation the issue names."""
    return structural_similarity(
        x,
        y,
        data_range=data_range,
        channel_axis=-1 if x.ndim == 3 else None,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        full=full,
    )


def _pair(shape, seed=0, noise=0.1):
    rng = np.random.default_rng(seed)
    x = rng.random(shape)
    y = np.clip(x + noise * rng.standard_normal(shape), 0, 1)
    return x, y


# -- differential: skimage -------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(64, 80), (512, 512, 3), (37, 101, 3), (11, 11)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_wang2004_matches_skimage_on_random_images(shape, seed):
    x, y = _pair(shape, seed)
    ref = skimage_wang(x, y, 1.0)
    ours = ssim(x, y, data_range=1.0)
    assert abs(ours - ref) < TOL_SSIM_F64
    assert abs(ours - ref) < TOL_SSIM_F64_TIGHT


def test_wang2004_map_matches_skimage_map_over_valid_region():
    x, y = _pair((60, 70, 3), 3)
    _, ref_map = skimage_wang(x, y, 1.0, full=True)
    ours = ssim_map(x, y, data_range=1.0)
    assert ours.shape == (50, 60, 3)
    np.testing.assert_allclose(ours, ref_map[5:-5, 5:-5], atol=TOL_SSIM_F64_TIGHT)


def test_wang2004_matches_skimage_on_real_nyu_frames(nyu_frame):
    """Clear frame against its synthesized hazy version, and the transmission map against a
    noisy copy: the two kinds of input the harness scores."""
    rgb, depth = nyu_frame
    clear = rgb / 255.0
    hazy, t = physics.synthesize_haze(clear, depth, airlight=0.8, beta=1.0)
    hazy = hazy.astype(np.float64)
    assert abs(ssim(clear, hazy, data_range=1.0) - skimage_wang(clear, hazy, 1.0)) < TOL_SSIM_F64_TIGHT

    t64 = t.astype(np.float64)
    t_noisy = np.clip(t64 + 0.05 * np.random.default_rng(0).standard_normal(t.shape), 0, 1)
    assert abs(ssim(t64, t_noisy, data_range=1.0) - skimage_wang(t64, t_noisy, 1.0)) < TOL_SSIM_F64_TIGHT


def test_wang2004_float32_path_agrees_with_skimage_float64(nyu_frame):
    rgb, depth = nyu_frame
    clear = rgb / 255.0
    hazy, _ = physics.synthesize_haze(clear, depth, airlight=0.9, beta=1.6)
    ref = skimage_wang(clear, hazy.astype(np.float64), 1.0)
    ours = ssim(clear.astype(np.float32), hazy, data_range=1.0)
    assert abs(ours - ref) < TOL_SSIM_F32_MEAN
    _, ref_map = skimage_wang(clear, hazy.astype(np.float64), 1.0, full=True)
    ours_map = ssim_map(clear.astype(np.float32), hazy, data_range=1.0)
    assert ours_map.dtype == np.float32
    np.testing.assert_allclose(ours_map, ref_map[5:-5, 5:-5], atol=TOL_SSIM_F32_MAP)


def test_float32_keeps_precision_on_bright_flat_images():
    """E[x^2] - E[x]^2 cancels in float32 when the mean is large and the variance tiny;
    centring first keeps the float32 score within ~2e-9 of the float64 one here (without
    centring it is off by ~2e-7, and the map by ~5e-4)."""
    rng = np.random.default_rng(5)
    x = 0.95 + 0.002 * rng.standard_normal((128, 128))
    y = 0.95 + 0.002 * rng.standard_normal((128, 128))
    ref = skimage_wang(x, y, 1.0)
    assert abs(ssim(x.astype(np.float32), y.astype(np.float32), data_range=1.0) - ref) < 3e-8
    _, ref_map = skimage_wang(x, y, 1.0, full=True)
    ours_map = ssim_map(x.astype(np.float32), y.astype(np.float32), data_range=1.0)
    np.testing.assert_allclose(ours_map, ref_map[5:-5, 5:-5], atol=2e-5)


@pytest.mark.parametrize(
    "view",
    [
        lambda a: a[::2],
        lambda a: a[:, ::3],
        lambda a: a.transpose(1, 0, 2),
        lambda a: a[::-1, ::-1],
        lambda a: np.asfortranarray(a),
        lambda a: a[..., ::2],
    ],
    ids=["row-stride", "col-stride", "transposed", "reversed", "fortran", "channel-stride"],
)
def test_non_contiguous_layouts_match_skimage(view):
    x, y = _pair((70, 90, 3), 23)
    xv, yv = view(x), view(y)
    assert abs(ssim(xv, yv, data_range=1.0) - skimage_wang(xv, yv, 1.0)) < TOL_SSIM_F64_TIGHT


@pytest.mark.parametrize("channels", [1, 2, 4, 5, 130])
def test_channel_counts_match_skimage(channels):
    """Any number of channels, including more than OpenCV's 128 per call."""
    x, y = _pair((24, 26, channels), 24)
    assert abs(ssim(x, y, data_range=1.0) - skimage_wang(x, y, 1.0)) < TOL_SSIM_F64_TIGHT


def test_uint8_input_with_data_range_255_matches_skimage():
    x, y = _pair((64, 64, 3), 4)
    xu = (x * 255).round().astype(np.uint8)
    yu = (y * 255).round().astype(np.uint8)
    ref = skimage_wang(xu.astype(np.float64), yu.astype(np.float64), 255)
    assert abs(ssim(xu, yu, data_range=255) - ref) < TOL_SSIM_F32_MEAN


@pytest.mark.parametrize("shape", [(64, 80), (96, 64, 3)])
def test_skimage_default_flavour_matches_skimage_defaults(shape):
    x, y = _pair(shape, 7)
    ref = structural_similarity(x, y, data_range=1.0, channel_axis=-1 if len(shape) == 3 else None)
    assert abs(ssim(x, y, data_range=1.0, flavour="skimage-default") - ref) < TOL_SSIM_F64_TIGHT


def test_skimage_default_flavour_on_real_frame(nyu_frame):
    rgb, depth = nyu_frame
    clear = rgb / 255.0
    hazy = physics.synthesize_haze(clear, depth, airlight=0.6, beta=0.5)[0].astype(np.float64)
    ref = structural_similarity(clear, hazy, data_range=1.0, channel_axis=-1)
    assert abs(ssim(clear, hazy, data_range=1.0, flavour="skimage-default") - ref) < TOL_SSIM_F64_TIGHT


# -- values computed by others ---------------------------------------------------------------


def _camera_pair():
    """skimage's test images: ``camera`` and the noisy copy its test suite builds
    (``np.random.seed(5)``; sigma 20; clip to [0, 255]; uint8)."""
    cam = skdata.camera()
    if hashlib.md5(cam.tobytes()).hexdigest() != "9a8aea882f041e0c476138dda6b1d15f":
        pytest.skip("skimage ships a different camera image than the one the reference values were computed on")
    state = np.random.get_state()
    try:
        np.random.seed(5)
        noisy = np.clip(cam + 20.0 * np.random.randn(*cam.shape), 0, 255).astype(cam.dtype)
    finally:
        np.random.set_state(state)
    return cam, noisy


def test_wang2004_against_ipol_imdiff_reference():
    """Reference: 0.357959091663361, computed with the IPOL article's own SSIM code
    (``imdiff -m mssim``, https://www.ipol.im/pub/art/2011/g_lmii/) on skimage's current
    ``camera`` and its noisy copy, by Gregory Lee, Sep 2020; recorded in scikit-image's
    ``skimage/metrics/tests/test_structural_similarity.py``
    (``test_gaussian_structural_similarity_vs_IPOL``; PR #4913). skimage checks it to 3
    decimals; hazebench agrees to ~5e-6 and is held to 1e-5.

    skimage also recorded 0.327314295673357 from Wang's own ``ssim_index.m``
    (``test_gaussian_mssim_vs_author_ref``), but on the ``camera`` image it replaced in 0.18;
    that image is not shipped any more, so the IPOL value on the current one stands in."""
    cam, noisy = _camera_pair()
    assert ssim(cam, noisy, data_range=255) == pytest.approx(0.357959091663361, abs=1e-5)


def test_skimage_default_flavour_against_skimage_0_17_value():
    """Reference: 0.3674518327910367, skimage 0.17's result with default arguments on the
    same pair, recorded in scikit-image's test suite (``test_mssim_vs_legacy``)."""
    cam, noisy = _camera_pair()
    assert ssim(cam.astype(np.float64), noisy.astype(np.float64), data_range=255, flavour="skimage-default") == (
        pytest.approx(0.3674518327910367, abs=1e-12)
    )


# -- wang2009 and global ---------------------------------------------------------------------


def test_wang2009_equals_wang2004_below_384_pixels():
    x, y = _pair((383, 500), 8)  # round(383 / 256) = 1: no downsampling
    assert ssim(x, y, data_range=1.0, flavour="wang2009") == ssim(x, y, data_range=1.0)


@pytest.mark.parametrize("side,factor", [(383, 1), (384, 2), (640, 3), (1152, 5)])
def test_wang2009_rounds_halves_up_like_matlab(side, factor):
    """MATLAB's round(2.5) is 3 (Python's is 2): at a 640-pixel short side ssim.m uses f = 3."""
    from hazebench.metrics.image import wang2009_factor

    assert wang2009_factor(side, side + 60) == factor
    if side == 640:
        x, y = _pair((640, 700), 25)
        assert ssim_map(x, y, data_range=1.0, flavour="wang2009").shape == (214 - 10, 234 - 10)


def test_wang2009_at_512_is_skimage_on_2x2_block_means():
    """At 512 x 512, f = 2 and ssim.m's filter-then-subsample equals 2 x 2 block means."""
    x, y = _pair((512, 512, 3), 9)
    blocks = lambda a: a.reshape(256, 2, 256, 2, 3).mean(axis=(1, 3))  # noqa: E731
    ref = skimage_wang(blocks(x), blocks(y), 1.0)
    assert abs(ssim(x, y, data_range=1.0, flavour="wang2009") - ref) < TOL_SSIM_F64_TIGHT
    assert ssim_map(x, y, data_range=1.0, flavour="wang2009").shape == (246, 246, 3)


def _matlab_imfilter_box_then_subsample(img, f):
    """MATLAB's ``imfilter(img, ones(f)/f^2, 'symmetric', 'same')`` then ``img(1:f:end, 1:f:end)``,
    written from MATLAB's documented definitions rather than by padding: output sample i
    correlates rows i - c .. i - c + f - 1 (c the 0-based kernel centre floor((f + 1) / 2) - 1)
    and 'symmetric' maps an index k < 0 to -k - 1 and k >= n to 2n - k - 1."""

    def taps(n):
        k = np.arange(0, n, f)[:, None] + np.arange(f)[None, :] - ((f + 1) // 2 - 1)
        return np.where(k < 0, -k - 1, np.where(k >= n, 2 * n - k - 1, k))

    rows, cols = taps(img.shape[0]), taps(img.shape[1])
    return img[rows[:, :, None, None], cols[None, None, :, :]].mean(axis=(1, 3))


@pytest.mark.parametrize("shape", [(513, 515), (769, 771), (1023, 1030)])
def test_wang2009_downsampling_matches_matlab_definition(shape):
    img = np.random.default_rng(10).random(shape)
    f = int(np.floor(min(shape) / 256 + 0.5))
    assert f in (2, 3, 4)
    ours = _wang2009_downsample(img)
    assert ours.shape == (-(-shape[0] // f), -(-shape[1] // f))
    np.testing.assert_allclose(ours, _matlab_imfilter_box_then_subsample(img, f), atol=1e-12)


def test_global_flavour_is_eq8_over_the_whole_image():
    x, y = _pair((40, 50, 3), 11)
    c1, c2 = 0.01**2, 0.03**2
    per_channel = []
    for ch in range(3):
        a, b = x[..., ch].ravel(), y[..., ch].ravel()
        cov = np.cov(a, b, bias=True)  # population (co)variances, numpy's own route
        mu_a, mu_b = a.mean(), b.mean()
        per_channel.append(
            (2 * mu_a * mu_b + c1) * (2 * cov[0, 1] + c2) / ((mu_a**2 + mu_b**2 + c1) * (cov[0, 0] + cov[1, 1] + c2))
        )
    assert ssim(x, y, data_range=1.0, flavour="global") == pytest.approx(np.mean(per_channel), abs=1e-14)
    assert ssim_map(x, y, data_range=1.0, flavour="global").shape == (1, 1, 3)


# -- properties ------------------------------------------------------------------------------


@pytest.mark.parametrize("flavour", sorted(FLAVOURS))
def test_identical_images_score_one(flavour):
    x, _ = _pair((64, 64, 3), 12)
    assert ssim(x, x, data_range=1.0, flavour=flavour) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("flavour", sorted(FLAVOURS))
def test_identical_images_score_exactly_one_in_float32_and_uint8(flavour):
    """The float32 path too (a perfect transmission map must not score 0.99999998)."""
    x, _ = _pair((60, 70, 3), 21)
    for a in (x.astype(np.float32), x[..., 0].astype(np.float32)):
        assert ssim(a, a, data_range=1.0, flavour=flavour) == 1.0
        assert ssim_map(a, a, data_range=1.0, flavour=flavour).max() <= 1.0
    u8 = (x * 255).round().astype(np.uint8)
    assert ssim(u8, u8, data_range=255, flavour=flavour) == 1.0


def test_error_unit_images_with_the_8bit_range():
    x, y = _pair((40, 40), 22)
    with pytest.raises(ValueError, match=r"within \[0, 1\] but data_range=255: pass data_range=1"):
        ssim(x, y, data_range=255)
    with pytest.raises(ValueError, match=r"pass data_range=1"):
        psnr(x, y, data_range=255)


@pytest.mark.parametrize("flavour", sorted(FLAVOURS))
def test_symmetric(flavour):
    x, y = _pair((64, 72, 3), 13)
    assert ssim(x, y, data_range=1.0, flavour=flavour) == pytest.approx(
        ssim(y, x, data_range=1.0, flavour=flavour), abs=1e-14
    )


def test_colour_is_mean_of_channels_and_map_mean_is_score():
    x, y = _pair((50, 60, 3), 14)
    per_channel = [ssim(x[..., c], y[..., c], data_range=1.0) for c in range(3)]
    assert ssim(x, y, data_range=1.0) == pytest.approx(np.mean(per_channel), abs=1e-14)
    assert ssim(x, y, data_range=1.0) == pytest.approx(ssim_map(x, y, data_range=1.0).mean(), abs=1e-14)


def test_map_is_a_copy_not_scratch_memory():
    x, y = _pair((40, 40), 15)
    first = ssim_map(x, y, data_range=1.0)
    kept = first.copy()
    ssim_map(y, x[::-1].copy(), data_range=1.0)
    np.testing.assert_array_equal(first, kept)


def test_scratch_memory_is_kept_for_alternating_shapes():
    """A harness scores colour images and grey maps in turn: both shapes' scratch arrays
    stay (no fresh pages per call), and the oldest go once the size limit is passed."""
    from hazebench.metrics.image import _Workspace

    ws = _Workspace()
    colour = ws.get((64, 64, 3), np.float32, 8)
    grey = ws.get((64, 64), np.float32, 8)
    assert ws.get((64, 64, 3), np.float32, 8)[0] is colour[0]
    assert ws.get((64, 64), np.float32, 8)[0] is grey[0]
    ws.MAX_BYTES = 8 * 64 * 64 * 3 * 4  # room for the colour set only
    ws.get((64, 64, 3), np.float32, 8)
    assert list(ws.sets) == [("", (64, 64, 3), np.dtype(np.float32))]


def test_more_noise_scores_lower():
    x, _ = _pair((64, 64), 16)
    scores = [ssim(x, _pair((64, 64), 16, noise)[1], data_range=1.0) for noise in (0.01, 0.05, 0.2)]
    assert scores[0] > scores[1] > scores[2]


# -- PSNR ------------------------------------------------------------------------------------


def test_psnr_hand_value():
    """MSE 0.01 with L = 1: 10 log10(1 / 0.01) = 20 dB."""
    assert psnr(np.zeros((4, 4)), np.full((4, 4), 0.1), data_range=1.0) == pytest.approx(20.0, abs=1e-12)


def test_psnr_matches_skimage(nyu_frame):
    rgb, depth = nyu_frame
    clear = rgb / 255.0
    hazy = physics.synthesize_haze(clear, depth, airlight=0.7, beta=0.8)[0].astype(np.float64)
    ref = peak_signal_noise_ratio(clear, hazy, data_range=1.0)
    assert psnr(clear, hazy, data_range=1.0) == pytest.approx(ref, abs=1e-10)


def test_psnr_identical_is_inf():
    x, _ = _pair((8, 8), 17)
    assert psnr(x, x, data_range=1.0) == float("inf")


# -- errors ----------------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_unchecked_values_give_the_checked_scores_to_the_bit(nyu_frame, dtype):
    """``check_values=False`` (the harness's checked pairs) skips the validation, not a digit of
    the score; a shape mismatch is still refused, and so is what a flavour needs of the values."""
    rgb, depth = nyu_frame
    clear = (rgb / 255.0).astype(dtype)
    hazy = physics.synthesize_haze(clear, depth, airlight=0.7, beta=0.8)[0].astype(dtype)
    for flavour in ("wang2004", "dehazeformer", "uint8"):
        assert ssim(clear, hazy, data_range=1.0, flavour=flavour, check_values=False) == ssim(
            clear, hazy, data_range=1.0, flavour=flavour)
        assert psnr(clear, hazy, data_range=1.0, flavour=flavour, check_values=False) == psnr(
            clear, hazy, data_range=1.0, flavour=flavour)
    with pytest.raises(ValueError, match="same shape"):
        ssim(clear, hazy[:-1], data_range=1.0, check_values=False)
    with pytest.raises(ValueError, match="same shape"):
        psnr(clear, hazy[..., 0], data_range=1.0, check_values=False)
    with pytest.raises(ValueError, match="rounds to 8 bits"):  # uint8 checks the values it rounds itself
        ssim(clear * 2, hazy, data_range=1.0, flavour="uint8", check_values=False)
    for fn in (ssim, psnr):  # what costs no pass over the values is checked all the same
        with pytest.raises(ValueError, match="data_range must be > 0"):
            fn(clear, hazy, data_range=-1.0, check_values=False)
        with pytest.raises(ValueError, match="H x W"):
            fn(clear[0, :, 0], hazy[0, :, 0], data_range=1.0, check_values=False)


def test_error_unknown_flavour_lists_valid_ones():
    x, y = _pair((20, 20), 18)
    with pytest.raises(
        ValueError, match=r"unknown SSIM flavour 'matlab2019'.*'wang2004', 'skimage-default', 'wang2009', 'global'"
    ):
        ssim(x, y, data_range=1.0, flavour="matlab2019")


def test_error_shapes_differ():
    with pytest.raises(ValueError, match=r"same shape.*\(20, 20\).*\(20, 21\)"):
        ssim(np.zeros((20, 20)), np.zeros((20, 21)), data_range=1.0)


def test_error_colour_against_grey():
    with pytest.raises(ValueError, match=r"\(20, 20, 3\) \(colour\).*\(20, 20\) \(grey\)"):
        ssim(np.zeros((20, 20, 3)), np.zeros((20, 20)), data_range=1.0)


@pytest.mark.parametrize("fn", [ssim, ssim_map, psnr])
def test_error_nan(fn):
    x, y = _pair((20, 20), 19)
    y[3, 3] = np.nan
    with pytest.raises(ValueError, match=r"y has 1 non-finite value"):
        fn(x, y, data_range=1.0)


def test_error_data_range_is_required():
    x, y = _pair((20, 20), 20)
    with pytest.raises(TypeError, match=r"data_range"):
        ssim(x, y)  # type: ignore[call-arg]


@pytest.mark.parametrize("bad", [0, -1.0, np.inf, "1"])
def test_error_bad_data_range(bad):
    x, y = _pair((20, 20), 21)
    with pytest.raises(ValueError, match=r"data_range must"):
        ssim(x, y, data_range=bad)


def test_error_data_range_smaller_than_values():
    """The classic mistake: 8-bit values scored with data_range=1."""
    x, y = _pair((20, 20), 22)
    with pytest.raises(ValueError, match=r"x spans .* more than data_range=1"):
        ssim(x * 255, y * 255, data_range=1.0)


def test_error_image_smaller_than_window():
    with pytest.raises(ValueError, match=r"10 x 30 pixels are smaller than the 11 x 11 window"):
        ssim(np.zeros((10, 30)), np.zeros((10, 30)), data_range=1.0)


def test_error_inf():
    x, y = _pair((20, 20), 26)
    x[0, 0] = np.inf
    with pytest.raises(ValueError, match=r"x has 1 non-finite value"):
        ssim(x, y, data_range=1.0)


def test_error_psnr_shapes_and_range():
    with pytest.raises(ValueError, match=r"same shape"):
        psnr(np.zeros((4, 4)), np.zeros((4, 5)), data_range=1.0)
    with pytest.raises(ValueError, match=r"data_range must be > 0"):
        psnr(np.zeros((4, 4)), np.zeros((4, 4)), data_range=0)


def test_error_not_an_image():
    with pytest.raises(ValueError, match=r"H x W \(grey\) or H x W x C"):
        ssim(np.zeros((12, 12, 3, 2)), np.zeros((12, 12, 3, 2)), data_range=1.0)
    with pytest.raises(ValueError, match=r"H x W \(grey\) or H x W x C"):
        ssim(np.zeros(30), np.zeros(30), data_range=1.0)
    with pytest.raises(ValueError, match=r"real-valued array, got dtype complex128"):
        ssim(np.zeros((30, 30), complex), np.zeros((30, 30), complex), data_range=1.0)


@pytest.mark.parametrize("shape", [(512, 512, 3), (512, 512), (480, 640, 3), (480, 640)])
@pytest.mark.parametrize("flavour", ["wang2004", "skimage-default"])
def test_float32_maps_in_bands_are_the_whole_image_maps_to_the_bit(shape, flavour, monkeypatch):
    """The boards were scored with whole-image float32 maps at these sizes: bands of rows, each
    filtered with its rows of context, must give the same bits pixel for pixel, with OpenCV on
    one thread as the harness runs it beside the model. (docs/rescore_boards.py checks every
    board row the same way.)"""
    import cv2

    from hazebench.metrics import image

    x, y = _pair(shape, 21)
    x, y = x.astype(np.float32), y.astype(np.float32)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        banded = ssim_map(x, y, data_range=1.0, flavour=flavour)
        monkeypatch.setattr(image, "_BAND_BYTES", 1 << 40)  # one band: the whole image at once
        whole = ssim_map(x, y, data_range=1.0, flavour=flavour)
    finally:
        cv2.setNumThreads(threads)
    assert np.array_equal(banded, whole)
