"""Other tools' image-metric conventions as named flavours (issue 16, part 2): each against the
code it reproduces where that installs from PyPI, or against an independent implementation of
its published definition where it does not (MATLAB; BasicSR, whose package needs torchvision)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage
from skimage import data as skdata
from skimage.color import rgb2ycbcr
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from hazebench.metrics import FLAVOURS, SSIMFlavour, psnr, ssim, ssim_map
from hazebench.metrics.image import (
    _adaptive_avg_pool,
    _gaussian_kernel,
    _gaussian_kernel_float32,
    _luma_bt601,
    _to_8bit,
    adaptive_pool_size,
)
from tests.support import TOL_SSIM_F32_MEAN, TOL_SSIM_F64_TIGHT

NEW = ("dehazeformer", "y-bt601", "matlab", "uint8")


def _natural(shape) -> np.ndarray:
    """skimage's astronaut (512 x 512 RGB) tiled and cropped to ``shape``, float64 in [0, 1]."""
    img = skdata.astronaut() / 255.0
    reps = (-(-shape[0] // 512), -(-shape[1] // 512), 1)
    img = np.tile(img, reps)[: shape[0], : shape[1]]
    return img if len(shape) == 3 else img[..., 1]


def _output(clear: np.ndarray, seed=0, noise=0.03) -> np.ndarray:
    """What a dehazing model might return: a little blurred, faded and noisy."""
    rng = np.random.default_rng(seed)
    sigma = (0.8, 0.8, 0)[: clear.ndim]
    out = 0.85 * ndimage.gaussian_filter(clear, sigma) + 0.08 + noise * rng.standard_normal(clear.shape)
    return np.clip(out, 0, 1)


def _noisy_pair(shape, seed=0):
    rng = np.random.default_rng(seed)
    x = ndimage.gaussian_filter(rng.random(shape), (2, 2, 0)[: len(shape)])
    x = (x - x.min()) / (x.max() - x.min())
    return x, np.clip(x + 0.08 * rng.standard_normal(shape), 0, 1)


def test_every_flavour_says_where_it_comes_from():
    for fl in FLAVOURS.values():
        assert fl.reproduces and fl.provenance, fl.name
    for name in NEW:
        assert FLAVOURS[name].provenance.count("http") + FLAVOURS[name].provenance.count("github.com") >= 1


def test_a_flavour_with_an_unknown_option_is_refused():
    with pytest.raises(ValueError, match=r"flavour 'x': pool must be one of \('none', 'wang2009', 'adaptive-avg'\)"):
        SSIMFlavour("x", "gaussian", 11, 1.5, False, "bilinear", "nothing")
    with pytest.raises(ValueError, match=r"colour must be one of"):
        SSIMFlavour("x", "gaussian", 11, 1.5, False, "none", "nothing", colour="grey")


@pytest.mark.parametrize("flavour", sorted(FLAVOURS))
def test_identical_images_have_infinite_psnr(flavour):
    x = _natural((40, 48, 3)).astype(np.float32)
    assert psnr(x, x, data_range=1.0, flavour=flavour) == math.inf


def test_psnr_moves_only_where_the_tool_changes_the_pair():
    x = _natural((64, 80, 3)).astype(np.float32)
    y = _output(x).astype(np.float32)
    base = psnr(x, y, data_range=1.0)
    for name, fl in FLAVOURS.items():
        if not fl.converts:
            assert psnr(x, y, data_range=1.0, flavour=name) == base, name
    assert psnr(x, y, data_range=1.0, flavour="y-bt601") != base
    assert psnr(x, y, data_range=1.0, flavour="uint8") != base


# -- DehazeFormer: adaptive average pooling, then pytorch-msssim --------------------------------


@pytest.mark.parametrize("size,expected", [
    ((512, 512), (256, 256)), ((480, 640), (240, 320)), ((460, 620), (230, 310)),
    ((640, 640), (320, 320)),  # 2.5 rounds to 2 (Python's round), where wang2009's MATLAB round takes 3
    ((896, 1200), (224, 300)),  # 3.5 rounds to 4
    ((255, 300), (255, 300)), ((100, 90), (100, 90)),  # r = max(1, ...)
    ((481, 643), (240, 321)),  # int() truncates: the windows overlap
])
def test_pool_size_is_dehazeformers(size, expected):
    """IDKiro/DehazeFormer test.py (commit 7a6d600): down_ratio = max(1, round(min(H, W) / 256)),
    pooled to (int(H / down_ratio), int(W / down_ratio))."""
    assert adaptive_pool_size(*size) == expected


@pytest.mark.parametrize("shape", [(512, 512, 3), (481, 643, 3), (700, 900), (37, 29, 2)])
def test_adaptive_pool_matches_torch(shape):
    torch = pytest.importorskip("torch", reason="torch is not installed (the nets extra)")
    img = np.random.default_rng(1).random(shape)
    ours = _adaptive_avg_pool(img)
    t = torch.from_numpy(img if img.ndim == 3 else img[..., None]).permute(2, 0, 1)[None]
    ref = torch.nn.functional.adaptive_avg_pool2d(t, adaptive_pool_size(*shape[:2]))[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(ours, ref if img.ndim == 3 else ref[..., 0], rtol=0, atol=1e-13)


def _dehazeformer_reference(x: np.ndarray, y: np.ndarray, own_window: bool = True) -> float:
    """DehazeFormer's test.py with the pip-installed pytorch-msssim: ssim(adaptive_avg_pool2d(output,
    (int(H / r), int(W / r))), adaptive_avg_pool2d(target, ...), data_range=1, size_average=False),
    r = max(1, round(min(H, W) / 256)); on float64 tensors, with pytorch-msssim's own window (as
    DehazeFormer calls it) or, ``own_window=False``, with the exact Gaussian given as ``win``."""
    torch = pytest.importorskip("torch", reason="torch is not installed (the nets extra)")
    msssim = pytest.importorskip("pytorch_msssim", reason="pytorch-msssim is not installed (pip install -e '.[test]')")

    def tensor(a):
        return torch.from_numpy(a if a.ndim == 3 else a[..., None]).permute(2, 0, 1)[None]

    h, w = x.shape[:2]
    r = max(1, round(min(h, w) / 256))
    size = (int(h / r), int(w / r))
    pooled = [torch.nn.functional.adaptive_avg_pool2d(tensor(a), size) for a in (x, y)]
    kw = {}
    if not own_window:
        channels = pooled[0].shape[1]
        kw["win"] = torch.from_numpy(_gaussian_kernel(11, 1.5)).to(pooled[0].dtype)[None, None, None].repeat(
            channels, 1, 1, 1)
    return msssim.ssim(*pooled, data_range=1, size_average=False, **kw).item()


def test_the_window_is_pytorch_msssims_bit_for_bit():
    """pytorch-msssim builds its window in float32 (taps summing to 1 - 3.1e-8); the flavour uses
    the same float32 values, so that it reproduces its numbers and not only its definition."""
    gauss = pytest.importorskip("pytorch_msssim.ssim", reason="pytorch-msssim is not installed (pip install -e "
                                "'.[test]')")._fspecial_gauss_1d
    for size, sigma in ((11, 1.5), (7, 1.0), (9, 2.0)):
        np.testing.assert_array_equal(_gaussian_kernel_float32(size, sigma), gauss(size, sigma).numpy().ravel())


@pytest.mark.parametrize("shape", [(512, 512, 3), (480, 640, 3), (481, 643, 3), (300, 257, 3), (480, 640)])
def test_dehazeformer_matches_pytorch_msssim(shape):
    x = _natural(shape)
    y = _output(x)
    ours = ssim(x, y, data_range=1.0, flavour="dehazeformer")
    assert abs(ours - _dehazeformer_reference(x, y)) < TOL_SSIM_F64_TIGHT
    # the harness scores float32 images: within float32's ~1e-6 of the float64 score (DehazeFormer
    # itself computes in float32, without centring: its own float32 error is of that order too)
    ours32 = ssim(x.astype(np.float32), y.astype(np.float32), data_range=1.0, flavour="dehazeformer")
    assert abs(ours32 - ours) < TOL_SSIM_F32_MEAN
    assert psnr(x, y, data_range=1.0, flavour="dehazeformer") == psnr(x, y, data_range=1.0)  # the full image


def test_dehazeformer_on_noisy_pairs_and_what_its_float32_window_moves():
    x, y = _noisy_pair((300, 257, 3))
    ours = ssim(x, y, data_range=1.0, flavour="dehazeformer")
    assert abs(ours - _dehazeformer_reference(x, y)) < TOL_SSIM_F64_TIGHT
    # with the exact Gaussian, as wang2004 (no pooling at 300 x 257), the number moves by ~1e-6
    exact = _dehazeformer_reference(x, y, own_window=False)
    assert abs(exact - ssim(x, y, data_range=1.0)) < TOL_SSIM_F64_TIGHT
    assert 1e-7 < abs(exact - ours) < 1e-5


def test_dehazeformer_refuses_what_pools_below_the_window():
    x = _natural((20, 3000, 3))  # r = max(1, round(20 / 256)) = 1: scored as it is
    ssim(x, _output(x), data_range=1.0, flavour="dehazeformer")
    with pytest.raises(ValueError, match=r"10 x 10 pixels \(after its pooling\) are smaller than the 11 x 11 window"):
        ssim(np.zeros((10, 10)), np.zeros((10, 10)), data_range=1.0, flavour="dehazeformer")


# -- the BT.601 luma (BasicSR's test_y_channel=True) ---------------------------------------------


def test_bt601_luma_of_pure_colours():
    """BasicSR's rgb2ycbcr (basicsr/utils/color_util.py, commit 4ee21a8) and MATLAB's rgb2ycbcr:
    Y = 16 + 65.481 R + 128.553 G + 24.966 B for R, G, B in [0, 1]: black 16, white 235, and the
    primaries 16 plus each coefficient, in 8-bit units."""
    colours = np.array([[[0, 0, 0], [1, 1, 1], [1, 0, 0], [0, 1, 0], [0, 0, 1]]], dtype=np.float64)
    luma = _luma_bt601(colours, 1.0, "x", "y-bt601") * 255
    np.testing.assert_allclose(luma[0], [16.0, 235.0, 81.481, 144.553, 40.966], rtol=0, atol=1e-12)
    np.testing.assert_allclose(_luma_bt601(colours * 255, 255.0, "x", "y-bt601"), luma, rtol=0, atol=1e-12)


@pytest.mark.parametrize("shape", [(96, 120, 3), (480, 640, 3)])
def test_y_bt601_matches_skimage_on_its_luma(shape):
    """skimage.color.rgb2ycbcr (BT.601, Y in [16, 235]) is an implementation of the same formula
    independent of ours; BasicSR then scores Y in [0, 255] with data range 255: PSNR as
    10 log10(255^2 / MSE), SSIM with Wang's Gaussian window over the valid region."""
    x = _natural(shape)
    y = _output(x)
    yx, yy = rgb2ycbcr(x)[..., 0], rgb2ycbcr(y)[..., 0]
    assert abs(psnr(x, y, data_range=1.0, flavour="y-bt601") - peak_signal_noise_ratio(yx, yy, data_range=255)) < 1e-10
    ref = structural_similarity(yx, yy, data_range=255, gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
    assert abs(ssim(x, y, data_range=1.0, flavour="y-bt601") - ref) < TOL_SSIM_F64_TIGHT
    assert ssim_map(x, y, data_range=1.0, flavour="y-bt601").shape == (shape[0] - 10, shape[1] - 10)
    x32, y32 = x.astype(np.float32), y.astype(np.float32)
    assert abs(ssim(x32, y32, data_range=1.0, flavour="y-bt601") - ref) < TOL_SSIM_F32_MEAN
    ref_psnr = peak_signal_noise_ratio(yx, yy, data_range=255)
    assert abs(psnr(x32, y32, data_range=1.0, flavour="y-bt601") - ref_psnr) < 1e-4  # the luma in float32


def test_y_bt601_matches_basicsr_where_it_installs():
    """BasicSR's own calculate_psnr / calculate_ssim (BGR images in [0, 255], test_y_channel=True,
    crop_border=0). basicsr 1.4.2, PyPI's latest, needs torchvision and imports
    torchvision.transforms.functional_tensor, removed in torchvision 0.17 (BasicSR issues #533,
    #663), so it does not import beside a current torch; checked once by hand against its metric
    files loaded alone from its sdist: PSNR to 3e-8 dB, SSIM to 3e-9 (it takes the luma in float32)."""
    metrics = pytest.importorskip("basicsr.metrics.psnr_ssim",
                                  reason="basicsr is not installed (it needs torchvision; see the docstring)")
    x = _natural((96, 120, 3))
    y = _output(x)
    bgr_x, bgr_y = x[..., ::-1] * 255, y[..., ::-1] * 255
    ref_psnr = metrics.calculate_psnr(bgr_x, bgr_y, crop_border=0, test_y_channel=True)
    ref_ssim = metrics.calculate_ssim(bgr_x, bgr_y, crop_border=0, test_y_channel=True)
    assert abs(psnr(x, y, data_range=1.0, flavour="y-bt601") - ref_psnr) < 1e-6
    assert abs(ssim(x, y, data_range=1.0, flavour="y-bt601") - ref_ssim) < 1e-6


def test_y_bt601_leaves_grey_alone_and_wants_rgb():
    t = _natural((64, 64))
    u = _output(t)
    assert ssim(t, u, data_range=1.0, flavour="y-bt601") == ssim(t, u, data_range=1.0)
    with pytest.raises(ValueError, match=r"flavour 'y-bt601' scores the luma of RGB images: x must be H x W x 3"):
        ssim(np.zeros((20, 20, 4)), np.zeros((20, 20, 4)), data_range=1.0, flavour="y-bt601")


# -- MATLAB's ssim -------------------------------------------------------------------------------


def _matlab_reference(a: np.ndarray, b: np.ndarray, data_range: float) -> float:
    """MATLAB's ssim(A, ref) with its defaults, written here from its documentation and R2014a's
    ssim.m, with scipy.ndimage in place of imfilter: one N-D Gaussian (N = ndims(A), so an RGB
    image is a 3-D volume), sigma 1.5, 2 ceil(3 sigma) + 1 = 11 taps a side, taps below eps times
    the largest set to 0 and the rest normalised to sum 1; every filter with replicated borders
    (mode="nearest"); Eq. 13 with C1 = (0.01 L)^2, C2 = (0.03 L)^2; the mean of the whole map.
    MATLAB itself cannot be installed, and the values its pages print are for its own sample
    images (pout.tif: 0.94068 in the ssim page; peppers.png: 0.9845 in MATLAB Answers 2142916),
    which are not redistributed, so this independent implementation is the reference."""
    radius = 1.5
    half = math.ceil(3 * radius)
    grid = np.meshgrid(*[np.arange(-half, half + 1)] * a.ndim, indexing="ij")
    g = np.exp(-sum(c.astype(np.float64) ** 2 for c in grid) / (2 * radius * radius))
    g[g < np.finfo(np.float64).eps * g.max()] = 0
    g /= g.sum()

    def f(v):
        return ndimage.correlate(v, g, mode="nearest")

    mx, my = f(a), f(b)
    sx, sy, sxy = f(a * a) - mx * mx, f(b * b) - my * my, f(a * b) - mx * my
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    return float(np.mean((2 * mx * my + c1) * (2 * sxy + c2) / ((mx * mx + my * my + c1) * (sx + sy + c2))))


@pytest.mark.parametrize("shape", [(64, 80), (64, 80, 3), (7, 9, 3), (5, 30), (40, 30, 5), (128, 96, 3)])
def test_matlab_matches_an_independent_replicate_padded_filter(shape):
    x = _natural(shape) if shape[-1] != 5 else np.random.default_rng(3).random(shape)
    y = _output(x)
    ref = _matlab_reference(x, y, 1.0)
    assert abs(ssim(x, y, data_range=1.0, flavour="matlab") - ref) < TOL_SSIM_F64_TIGHT
    x32, y32 = x.astype(np.float32), y.astype(np.float32)
    assert abs(ssim(x32, y32, data_range=1.0, flavour="matlab") - ref) < TOL_SSIM_F32_MEAN
    assert ssim_map(x, y, data_range=1.0, flavour="matlab").shape == x.shape  # the whole image, borders too
    u8x, u8y = np.round(x * 255).astype(np.uint8), np.round(y * 255).astype(np.uint8)  # MATLAB: double(), L = 255
    ref8 = _matlab_reference(u8x.astype(np.float64), u8y.astype(np.float64), 255.0)
    assert abs(ssim(u8x, u8y, data_range=255, flavour="matlab") - ref8) < TOL_SSIM_F32_MEAN


def test_matlab_scores_rgb_as_one_volume_not_channel_by_channel():
    """With 'DataFormat', 'SSC' MATLAB scores each channel as a 2-D image (the mean of those is
    what MATLAB Answers 2142916 contrasts with the default); the default mixes the channels."""
    x = _natural((64, 64, 3))
    y = _output(x)
    per_channel = np.mean([_matlab_reference(x[..., c], y[..., c], 1.0) for c in range(3)])
    volume = ssim(x, y, data_range=1.0, flavour="matlab")
    assert abs(volume - _matlab_reference(x, y, 1.0)) < TOL_SSIM_F64_TIGHT
    assert abs(volume - per_channel) > 1e-4


# -- 8-bit rounding ------------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(96, 120, 3), (64, 64)])
def test_uint8_matches_skimage_on_rounded_images(shape):
    """The pair as DehazeFormer's write_img (np.round(x * 255).astype('uint8')) or BasicSR's
    tensor2img saves it, scored by skimage on those uint8 arrays."""
    x = _natural(shape)
    y = _output(x)
    x8, y8 = np.round(x * 255).astype(np.uint8), np.round(y * 255).astype(np.uint8)
    assert abs(psnr(x, y, data_range=1.0, flavour="uint8") - peak_signal_noise_ratio(x8, y8, data_range=255)) < 1e-10
    ref = structural_similarity(x8, y8, data_range=255, channel_axis=-1 if x.ndim == 3 else None,
                                gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
    assert abs(ssim(x, y, data_range=1.0, flavour="uint8") - ref) < TOL_SSIM_F64_TIGHT  # float64 in: float64
    x32, y32 = x.astype(np.float32), y.astype(np.float32)  # as the harness scores: uint8, in float32
    assert abs(ssim(x32, y32, data_range=1.0, flavour="uint8") - ref) < TOL_SSIM_F32_MEAN
    assert psnr(x32, y32, data_range=1.0, flavour="uint8") == peak_signal_noise_ratio(x8, y8, data_range=255)
    assert ssim(x8, y8, data_range=255, flavour="uint8") == ssim(x8, y8, data_range=255)  # already 8-bit


def test_uint8_rounds_halves_to_even_and_refuses_what_is_out_of_range():
    v = np.array([[0.5, 1.5, 2.5, 254.5, 255.0]]) / 255
    np.testing.assert_array_equal(_to_8bit(v, 1.0, "x", "uint8"), [[0, 2, 2, 254, 255]])
    with pytest.raises(ValueError, match=r"flavour 'uint8' rounds to 8 bits: y must lie in \[0, data_range=1\]"):
        psnr(np.zeros((16, 16)), np.full((16, 16), -0.2), data_range=1.0, flavour="uint8")


# -- maps ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("flavour", NEW)
def test_a_per_channel_transmission_is_scored_plane_by_plane(flavour):
    """A per-channel transmission's planes are no colours: no luma, no mixing across them."""
    from hazebench.metrics.records import Pair, metric_record

    t_true = np.stack([_natural((64, 64))] * 3, axis=2) ** np.array([1.0, 1.3, 1.7])
    t_pred = np.repeat(_output(t_true[..., 1])[..., None], 3, axis=2)
    got = metric_record("ssim_transmission").score(Pair(t_pred, t_true, flavour))
    planes = [ssim(t_pred[..., c], t_true[..., c], data_range=1.0, flavour=flavour) for c in range(3)]
    # uint8 scores all three planes in one float32 pass, centred on their common mean: ~1e-7 apart
    assert got == pytest.approx(np.mean(planes), abs=TOL_SSIM_F32_MEAN if flavour == "uint8" else 1e-12)
    if FLAVOURS[flavour].colour != "channels":  # as one colour image it would score otherwise
        assert abs(ssim(t_pred, t_true, data_range=1.0, flavour=flavour) - got) > 1e-4


# -- the harness: evaluate --flavour, compare-flavours, the leaderboard ----------------------------


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from tests.support import small_rooms_dataset

    return small_rooms_dataset(tmp_path_factory.mktemp("flavours"), train=1, test=3, draws=1)


def test_score_flavours_is_score_tuple_in_the_protocols_flavour(dataset):
    from hazebench.contract import check_prediction
    from hazebench.dataset import open_dataset
    from hazebench.models import load_model
    from hazebench.scoring import score_flavours, score_tuple, unit_at

    ds = open_dataset(dataset)
    sc = ds.protocol.scoring
    sample = ds.split("test")[0]
    pred = check_prediction("dcp", sample.tuple_id, load_model("dcp").predict(
        unit_at(sample.hazy, sc.input_size, sc.image_resize)), sc.input_size)
    row = score_tuple(sample, pred, sc)
    by_flavour = score_flavours(sample, pred, sc, list(FLAVOURS))
    assert set(by_flavour) == set(FLAVOURS)
    for metric, value in by_flavour[sc.ssim_flavour].items():
        assert value == row[metric]  # the same numbers, not merely close
    assert by_flavour["matlab"]["ssim_dehazed"] != row["ssim_dehazed"]


def test_evaluate_in_another_flavour_is_recorded_and_a_row_of_its_own(dataset, tmp_path, monkeypatch):
    import json

    from click.testing import CliRunner

    from hazebench.cli import main
    from hazebench.leaderboard import read_leaderboard

    monkeypatch.chdir(tmp_path)
    board = tmp_path / "board.csv"
    runner = CliRunner()
    base = ["evaluate", "--model", "hazy", "--data", str(dataset), "--leaderboard", str(board)]
    res = runner.invoke(main, base)
    assert res.exit_code == 0, res.output
    res = runner.invoke(main, base + ["--flavour", "dehazeformer"])
    assert res.exit_code == 0, res.output
    assert "image metrics in flavour dehazeformer: DehazeFormer's test.py" in res.output
    default = json.loads((tmp_path / "results" / "hazy_small_test" / "run.json").read_text())
    other = json.loads((tmp_path / "results" / "hazy_small_test_flavour-dehazeformer" / "run.json").read_text())
    assert default["flavour"] == "wang2004" and other["flavour"] == "dehazeformer"
    assert other["protocol"] == default["protocol"]  # the protocol is the same; only the flavour differs
    assert other["aggregates"]["ssim_dehazed"]["mean"] != default["aggregates"]["ssim_dehazed"]["mean"]
    assert other["aggregates"]["psnr_dehazed"]["mean"] == default["aggregates"]["psnr_dehazed"]["mean"]
    rows = read_leaderboard(board)
    assert sorted(rows["flavour"]) == ["", "dehazeformer"]  # the protocol's own is ""
    res = runner.invoke(main, base)  # a rerun replaces its own row, the other flavour's stays
    assert res.exit_code == 0, res.output
    assert len(read_leaderboard(board)) == 2
    # a results folder of one flavour is not overwritten by another
    res = runner.invoke(main, base + ["--flavour", "matlab", "--out", "results/hazy_small_test"])
    assert res.exit_code != 0 and "flavour 'wang2004' there, 'matlab' now" in res.output, res.output
    res = runner.invoke(main, ["compare", "results/hazy_small_test", "results/hazy_small_test_flavour-dehazeformer"])
    assert res.exit_code != 0 and "different image-metric flavours (wang2004, dehazeformer)" in res.output, res.output
    res = runner.invoke(main, base + ["--flavour", "matlab2019"])
    assert res.exit_code != 0 and "unknown image-metric flavour 'matlab2019'; valid: 'wang2004'" in res.output


def test_a_board_written_before_flavours_still_loads_and_keeps_its_rows(dataset, tmp_path):
    """A board without the flavour column (both files, as written before it) reads with "" there,
    and a rerun of the same configuration replaces its row instead of adding one."""
    import pandas as pd

    from hazebench.harness import evaluate
    from hazebench.leaderboard import leaderboard_row, read_leaderboard, update_leaderboard

    record = evaluate("hazy", dataset, out=tmp_path / "run").record
    board = tmp_path / "old.csv"
    update_leaderboard(board, leaderboard_row(record))
    old = pd.read_parquet(board.with_suffix(".parquet")).drop(columns="flavour")
    old.to_parquet(board.with_suffix(".parquet"), index=False)
    pd.read_parquet(board.with_suffix(".parquet")).to_csv(board, index=False)
    df = read_leaderboard(board)
    assert list(df["flavour"]) == [""]
    assert list(df.columns).index("flavour") == list(df.columns).index("split") + 1
    update_leaderboard(board, leaderboard_row(record))
    assert len(read_leaderboard(board)) == 1
    other = evaluate("hazy", dataset, out=tmp_path / "run-y", flavour="y-bt601").record
    update_leaderboard(board, leaderboard_row(other))
    assert list(read_leaderboard(board)["flavour"]) == ["", "y-bt601"]


def test_shards_carry_the_flavour_into_the_merge(dataset, tmp_path):
    from hazebench.harness import evaluate
    from hazebench.results import merge_results

    out = tmp_path / "sharded"
    for k in (1, 2):
        evaluate("hazy", dataset, out=out, shard=f"{k}/2", flavour="uint8")
    merged = merge_results([out])
    whole = evaluate("hazy", dataset, out=tmp_path / "whole", flavour="uint8")
    assert merged.record["flavour"] == whole.record["flavour"] == "uint8"
    assert merged.record["aggregates"] == whole.record["aggregates"]


def test_compare_flavours_runs_the_model_once_and_shows_the_spread(dataset, tmp_path, monkeypatch):
    import pandas as pd
    from click.testing import CliRunner

    from hazebench.cli import main
    from hazebench.flavours import compare_flavours
    from hazebench.harness import evaluate

    calls = []
    from hazebench.baselines.dcp import DarkChannelPrior

    class Counted(DarkChannelPrior):
        def predict(self, hazy):
            calls.append(1)
            return super().predict(hazy)

    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where compare_flavours' temporary run goes
    cmp = compare_flavours("dcp", dataset, model=Counted(), limit=2)
    assert len(calls) == 2  # one prediction per tuple, scored in all 8 flavours
    assert list(cmp.table["flavour"]) == list(FLAVOURS)
    assert cmp.default == "wang2004" and cmp.metrics == ["ssim_dehazed", "psnr_dehazed", "ssim_transmission"]
    run = evaluate("dcp", dataset, out=tmp_path / "dcp", limit=2)  # what evaluate reports is the default's row
    base = cmp.table.set_index("flavour").loc["wang2004"]
    for m in cmp.metrics:
        assert base[m] == run.record["aggregates"][m]["mean"]
        assert base[f"{m}_minus_default"] == 0
    other = cmp.table.set_index("flavour").loc["wang2009"]
    assert other["ssim_dehazed_minus_default"] == pytest.approx(other["ssim_dehazed"] - base["ssim_dehazed"])
    assert not (tmp_path / "results").exists() and not list(tmp_path.glob("hazebench-flavours-*"))

    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(main, ["compare-flavours", "--model", "hazy", "--data", str(dataset), "--limit", "2",
                                    "--flavour", "uint8", "--flavour", "dehazeformer", "--out", "fl.csv"])
    assert res.exit_code == 0, res.output
    assert "wang2004 (default)" in res.output and "ssim_dehazed: " in res.output and " .. " in res.output
    assert "ssim_transmission" not in res.output  # hazy predicts no transmission
    table = pd.read_csv(tmp_path / "fl.csv")
    assert list(table["flavour"]) == ["wang2004", "uint8", "dehazeformer"] and set(table["n_tuples"]) == {2}
    assert not (tmp_path / "results").exists()  # nothing but the table is written
    res = CliRunner().invoke(main, ["compare-flavours", "--model", "hazy", "--data", str(dataset),
                                    "--flavour", "ms-ssim"])
    assert res.exit_code != 0 and "unknown flavour(s) 'ms-ssim'; valid: 'wang2004'" in res.output


@pytest.mark.parametrize("shape", [(64, 80, 3), (57, 41)])
def test_float64_maps_made_in_bands_of_rows_match_the_independent_implementations(shape, monkeypatch):
    """float64 maps are made a band of rows at a time (hazebench.metrics.image._BAND_BYTES); with
    bands of 8 rows, fewer than the window's 10 rows of overlap, every band boundary of every
    flavour must still give skimage's map (wang2004, skimage-default) and MATLAB's (the reference
    above), top and bottom rows included."""
    from hazebench.metrics import image

    monkeypatch.setattr(image, "_BAND_BYTES", 1024)  # the 8-row minimum
    x = _natural(shape)
    y = _output(x)
    channel_axis = -1 if len(shape) == 3 else None
    _, ref = structural_similarity(x, y, data_range=1.0, channel_axis=channel_axis, gaussian_weights=True,
                                   sigma=1.5, use_sample_covariance=False, full=True)
    np.testing.assert_allclose(ssim_map(x, y, data_range=1.0), ref[5:-5, 5:-5], rtol=0, atol=TOL_SSIM_F64_TIGHT)
    _, ref = structural_similarity(x, y, data_range=1.0, channel_axis=channel_axis, full=True)
    np.testing.assert_allclose(ssim_map(x, y, data_range=1.0, flavour="skimage-default"), ref[3:-3, 3:-3],
                               rtol=0, atol=TOL_SSIM_F64_TIGHT)
    assert abs(ssim(x, y, data_range=1.0, flavour="matlab") - _matlab_reference(x, y, 1.0)) < TOL_SSIM_F64_TIGHT


def test_matlab_keeps_a_single_channel_axis_and_takes_any_integer_type():
    """MATLAB's replicated border rows are added to any image as it is: an H x W x 1 map stays
    H x W x 1, and uint32 images are scored (as their float64 values, within float32's error)."""
    x = _natural((40, 36))
    y = _output(x)
    grey = ssim_map(x, y, data_range=1.0, flavour="matlab")
    single = ssim_map(x[..., None], y[..., None], data_range=1.0, flavour="matlab")
    assert single.shape == (40, 36, 1)
    np.testing.assert_allclose(single[..., 0], grey, rtol=0, atol=1e-12)
    xu, yu = np.rint(x * 1000).astype(np.uint32), np.rint(y * 1000).astype(np.uint32)
    ref = _matlab_reference(xu.astype(np.float64), yu.astype(np.float64), 1000.0)
    assert abs(ssim(xu, yu, data_range=1000, flavour="matlab") - ref) < TOL_SSIM_F32_MEAN


def test_float64_keeps_its_digits_far_from_zero():
    """Values near 1e6 (a 10-unit range): the float64 map against one from scipy's filter on the
    pair centred first, the means shifted back (summing x + y before centring lost ~1e-11)."""
    rng = np.random.default_rng(8)
    x = 1e6 + rng.standard_normal((40, 40))
    y = x + 0.5 * rng.standard_normal((40, 40))
    c = 1e6
    k = np.exp(-((np.arange(11) - 5.0) ** 2) / (2 * 1.5**2))
    k /= k.sum()

    def blur(a):
        return ndimage.correlate1d(ndimage.correlate1d(a, k, axis=0), k, axis=1)[5:-5, 5:-5]

    xs, ys = x - c, y - c
    mx, my = blur(xs), blur(ys)
    vx, vy, cov = blur(xs * xs) - mx * mx, blur(ys * ys) - my * my, blur(xs * ys) - mx * my
    mx, my = mx + c, my + c
    c1, c2 = (0.01 * 10) ** 2, (0.03 * 10) ** 2
    ref = (2 * mx * my + c1) * (2 * cov + c2) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    np.testing.assert_allclose(ssim_map(x, y, data_range=10.0), ref, rtol=0, atol=1e-13)
