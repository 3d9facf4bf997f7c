r"""Image-quality metrics: SSIM (the paper's Eq. 8) and PSNR, in named flavours.

hazebench scores with one SSIM, ``flavour="wang2004"``: the index of Wang, Bovik,
Sheikh and Simoncelli (2004), the paper's reference [23], computed exactly as the
authors' ``ssim_index.m``:

.. math::

    \mathrm{SSIM}(x, y) = \frac{(2\mu_x\mu_y + C_1)(2\sigma_{xy} + C_2)}
                               {(\mu_x^2 + \mu_y^2 + C_1)(\sigma_x^2 + \sigma_y^2 + C_2)},
    \qquad C_1 = (0.01 L)^2,\; C_2 = (0.03 L)^2

with local statistics under an 11 x 11 Gaussian window (sigma 1.5, normalised to sum
1), population (co)variances, the map kept only where the window fits (5 pixels cut
from every side), and its mean reported. ``L`` is ``data_range``. A colour image is
scored per channel and the channel scores averaged.

The other flavours reproduce the numbers that other tools print: each is a whole
image-metric convention (what is done to the pair first, such as rounding to 8 bits,
taking the BT.601 luma or average-pooling, then the SSIM and the PSNR), with the tool,
file and commit or page it comes from in :data:`FLAVOURS`; see ``docs/metrics.md``.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import threading

import cv2
import numpy as np

from hazebench import _checks

__all__ = ["SSIMFlavour", "FLAVOURS", "ssim", "ssim_map", "psnr", "wang2009_factor", "adaptive_pool_size"]

K1 = 0.01
K2 = 0.03
_CV_MAX_CHANNELS = 128
POOLS = ("none", "wang2009", "adaptive-avg")
PADDINGS = ("valid", "replicate")
COLOURS = ("channels", "y-bt601", "volume")
# ITU-R BT.601 luma of R, G, B in [0, 1], in 8-bit units: Y = 16 + 65.481 R + 128.553 G + 24.966 B,
# in [16, 235] (MATLAB's rgb2ycbcr, BasicSR's rgb2ycbcr / bgr2ycbcr, skimage.color.rgb2ycbcr)
_BT601_OFFSET = 16.0
_BT601_Y = (65.481, 128.553, 24.966)


@dataclasses.dataclass(frozen=True)
class SSIMFlavour:
    """How one tool computes its image metrics: SSIM, and PSNR where the tool's differs.

    A flavour is applied to both images of a pair, in this order: ``quantise``, then
    ``colour`` (the luma), which PSNR shares; then, for SSIM only, ``pool``, and the
    windowed statistics with ``window``, ``size``, ``sigma``, ``sample_covariance``,
    ``padding`` and ``colour`` (MATLAB's volume).

    Attributes
    ----------
    name : str
        The flavour's name, as passed to ``ssim(..., flavour=name)`` and
        ``hazebench evaluate --flavour``.
    window : {"gaussian", "uniform", "global"}
        Local window, or ``"global"`` for one set of statistics over the whole image.
    size : int
        Window side in pixels (odd); with ``padding="valid"`` the map loses
        ``size // 2`` pixels on every side.
    sigma : float
        Gaussian standard deviation in pixels (``"gaussian"`` only).
    sample_covariance : bool
        Divide (co)variances by N - 1 instead of N, N = ``size ** 2``.
    pool : {"none", "wang2009", "adaptive-avg"}
        SSIM of a smaller image: ``"wang2009"`` is Wang's 2009 ``ssim.m`` (average-filter
        and keep every f-th pixel, ``f = max(1, round(min(H, W) / 256))``, MATLAB's round);
        ``"adaptive-avg"`` is DehazeFormer's ``F.adaptive_avg_pool2d`` to
        ``(int(H / r), int(W / r))``, ``r = max(1, round(min(H, W) / 256))`` with Python's
        round (:func:`adaptive_pool_size`). PSNR is never pooled.
    reproduces : str
        Which tool's numbers this flavour reproduces.
    provenance : str
        Where its definition was read: repository, file and commit, or documentation page.
    padding : {"valid", "replicate"}
        ``"valid"``: the map only where the window fits. ``"replicate"``: MATLAB's
        ``imfilter(..., 'replicate')``, the map the size of the image, borders included.
    colour : {"channels", "y-bt601", "volume"}
        How an H x W x C image is scored: ``"channels"``, each channel alone and their
        scores averaged; ``"y-bt601"``, the BT.601 luma of an RGB image only (PSNR too);
        ``"volume"``, MATLAB's default for an M x N x 3 array, one grey volume filtered with
        the Gaussian along the channel axis as well (replicated at both ends).
    quantise : bool
        Round both images to 8 bits first, ``rint(255 x / L)`` (halves to even, as numpy and
        BasicSR's ``tensor2img``), and score those with ``L = 255`` (SSIM and PSNR).
    float32_window : bool
        The Gaussian's taps rounded to float32 as pytorch-msssim builds its window (in float32,
        whatever the images' type): they sum to 1 - 3.1e-8, which moves SSIM by up to ~6e-6 on
        natural images with dark regions, more than float32 arithmetic does.
    """

    name: str
    window: str
    size: int
    sigma: float
    sample_covariance: bool
    pool: str
    reproduces: str
    provenance: str = ""
    padding: str = "valid"
    colour: str = "channels"
    quantise: bool = False
    float32_window: bool = False

    def __post_init__(self) -> None:
        for field, allowed in (("pool", POOLS), ("padding", PADDINGS), ("colour", COLOURS)):
            if getattr(self, field) not in allowed:
                raise ValueError(f"flavour {self.name!r}: {field} must be one of {allowed}, "
                                 f"got {getattr(self, field)!r}")

    @property
    def converts(self) -> bool:
        """Whether the pair itself is changed before either metric (8-bit rounding, luma)."""
        return self.quantise or self.colour == "y-bt601"


FLAVOURS: dict[str, SSIMFlavour] = {
    f.name: f
    for f in (
        SSIMFlavour(
            "wang2004", "gaussian", 11, 1.5, False, "none",
            "Wang's ssim_index.m (2003/2004); skimage with gaussian_weights=True, sigma=1.5, "
            "use_sample_covariance=False; BasicSR's calculate_ssim on RGB; pytorch-msssim up to its "
            "float32 window (see dehazeformer)",
            "https://ece.uwaterloo.ca/~z70wang/research/ssim/ssim_index.m (Wang, 2003)",
        ),
        SSIMFlavour(
            "skimage-default", "uniform", 7, 0.0, True, "none",
            "skimage.metrics.structural_similarity with its default arguments",
            "scikit-image skimage/metrics/_structural_similarity.py (0.19 onwards)",
        ),
        SSIMFlavour(
            "wang2009", "gaussian", 11, 1.5, False, "wang2009",
            "Wang's ssim.m (2009), which first downsamples by round(min(H, W) / 256)",
            "https://ece.uwaterloo.ca/~z70wang/research/ssim/ssim.m (Wang, 2009)",
        ),
        SSIMFlavour(
            "global", "global", 0, 0.0, False, "none",
            "Eq. 8 of the paper evaluated once over the whole image (its most literal reading)",
            "Lee et al., ICRA 2020, Eq. 8",
        ),
        SSIMFlavour(
            "dehazeformer", "gaussian", 11, 1.5, False, "adaptive-avg",
            "DehazeFormer's test.py: pytorch_msssim.ssim of the pair average-pooled "
            "(F.adaptive_avg_pool2d) to a short side of about 256; PSNR on the full image",
            "github.com/IDKiro/DehazeFormer test.py @ 7a6d6000b011fcbb8313a15626e90f1aebd64cbc; "
            "pytorch-msssim 1.0.0 pytorch_msssim/ssim.py (github.com/VainF/pytorch-msssim)",
            float32_window=True,
        ),
        SSIMFlavour(
            "y-bt601", "gaussian", 11, 1.5, False, "none",
            "BasicSR's calculate_psnr / calculate_ssim with test_y_channel=True, crop_border=0: "
            "PSNR and SSIM of the BT.601 luma (the super-resolution and many dehazing repositories)",
            "github.com/XPixelGroup/BasicSR basicsr/metrics/psnr_ssim.py @ 6846f1689f0d736e332f6454f3a24b98eac731d4, "
            "basicsr/metrics/metric_util.py @ 3e5dc543f443752fcb591096c26c9a6d24584996, "
            "basicsr/utils/color_util.py @ 4ee21a85adf7d572a455afd82c17d2fc36331162",
            colour="y-bt601",
        ),
        SSIMFlavour(
            "matlab", "gaussian", 11, 1.5, False, "none",
            "MATLAB's ssim(A, ref) with its defaults (Image Processing Toolbox, R2014a on): Gaussian "
            "sigma 1.5, 11 taps, replicate padding, the whole map averaged, an RGB image as one 3-D volume",
            "https://www.mathworks.com/help/images/ref/ssim.html; MATLAB Answers 2142916 (R2023b: no "
            "DataFormat is 'SSS', three spatial dimensions); ssim.m of R2014a (getGaussianWeightingFilter, "
            "imfilter(..., 'conv', 'replicate'))",
            padding="replicate", colour="volume",
        ),
        SSIMFlavour(
            "uint8", "gaussian", 11, 1.5, False, "none",
            "PSNR and SSIM (wang2004) of the pair rounded to 8 bits, as scored from saved PNG files or "
            "after BasicSR's tensor2img",
            "github.com/XPixelGroup/BasicSR basicsr/utils/img_util.py @ 323cc143d4813648c9c1b21008d545f2be4bf811 "
            "(tensor2img: (x * 255.0).round()); DehazeFormer utils/common.py write_img (np.round(x * 255))",
            quantise=True,
        ),
    )
}


def _flavour(name) -> SSIMFlavour:
    try:
        return FLAVOURS[name]
    except (KeyError, TypeError):
        valid = ", ".join(repr(k) for k in FLAVOURS)
        raise ValueError(f"unknown SSIM flavour {name!r}; valid flavours: {valid}") from None


def _gaussian_kernel(size: int, sigma: float) -> np.ndarray:
    # The same taps as MATLAB's fspecial('gaussian', size, sigma) and scipy.ndimage's
    # gaussian_filter(sigma, truncate=3.5): exp(-x^2 / (2 sigma^2)), normalised to sum 1.
    x = np.arange(size, dtype=np.float64) - (size - 1) / 2
    k = np.exp(-(x * x) / (2.0 * sigma * sigma))
    return k / k.sum()


def _gaussian_kernel_float32(size: int, sigma: float) -> np.ndarray:
    """pytorch-msssim's window (``_fspecial_gauss_1d``): in float32, coordinates ``c``, taps
    ``exp(-c^2 / (2 sigma^2))``, divided by their sum, every step correctly rounded (as torch's
    float32 exp is on these taps); returned as float64 holding those float32 values."""
    c = np.arange(size, dtype=np.float32) - np.float32(size // 2)
    arg = -(c * c) / np.float32(2 * sigma**2)
    # float64 then rounded: float32's correctly rounded result (numpy's own float32 exp is off by an
    # ulp on two of the 11 taps)
    taps = np.exp(arg.astype(np.float64)).astype(np.float32)
    total = np.float32(taps.astype(np.float64).sum())
    return (taps.astype(np.float64) / np.float64(total)).astype(np.float32).astype(np.float64)


def _check_pair(x, y, data_range, check_values: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
    """The pair as arrays, after every check of the public functions. ``check_values=False``:
    the caller knows both finite and within ``[0, data_range]`` (the harness's checked
    prediction against a dataset's truth), so their values are not looked at again (four
    reductions a pair, some 0.4 ms at 512 x 512 x 3); dtypes, shapes and ``data_range`` are
    checked all the same."""
    x = np.asarray(x)
    y = np.asarray(y)
    for arr, name in ((x, "x"), (y, "y")):
        if arr.dtype.kind not in "fiu":
            raise ValueError(f"{name} must be a real-valued array, got dtype {arr.dtype}")
    if x.shape != y.shape:
        kind = lambda a: "colour" if a.ndim == 3 else "grey" if a.ndim == 2 else f"{a.ndim}-D"  # noqa: E731
        raise ValueError(
            f"x and y must have the same shape, got x {x.shape} ({kind(x)}) and y {y.shape} ({kind(y)})"
        )
    if x.ndim not in (2, 3) or x.size == 0:
        raise ValueError(f"images must be H x W (grey) or H x W x C (colour), got shape {x.shape}")
    data_range = _checks.real_scalar(data_range, "data_range")
    if data_range <= 0:
        raise ValueError(f"data_range must be > 0, got {data_range!r}")
    if not check_values:
        return x, y, data_range
    ranges = []
    for arr, name in ((x, "x"), (y, "y")):
        lo, hi = _checks.finite_range(arr, name)
        if hi - lo > data_range * (1 + 1e-6):
            raise ValueError(
                f"{name} spans {hi - lo:.6g} (values in [{lo:.6g}, {hi:.6g}]), "
                f"more than data_range={data_range:.6g}: data_range must be the range the values can take "
                "(1 for images in [0, 1], 255 for 8-bit)"
            )
        ranges.append((lo, hi))
    # the opposite slip: [0, 1] images with the 8-bit range inflate SSIM and PSNR (0.78 -> 0.99)
    if (x.dtype.kind == "f" and y.dtype.kind == "f" and data_range >= 2
            and all(0 <= lo and hi <= 1 for lo, hi in ranges)):
        raise ValueError(
            f"x and y are floating-point images within [0, 1] but data_range={data_range:.6g}: "
            "pass data_range=1 (the range the values can take, not that of 8-bit images)"
        )
    return x, y, data_range


def _work_dtype(x: np.ndarray, y: np.ndarray):
    # float64 input is scored in float64 (agrees with skimage to ~1e-15); anything else in
    # float32, centred first so that E[x^2] - E[x]^2 does not cancel (see _local_ssim).
    return np.float64 if np.float64 in (x.dtype, y.dtype) else np.float32


def wang2009_factor(h: int, w: int) -> int:
    """ssim.m's ``f = max(1, round(min(M, N) / 256))`` with MATLAB's round (halves away from
    zero; Python's ``round`` would take 640 / 256 = 2.5 to 2, MATLAB takes it to 3)."""
    return max(1, math.floor(min(h, w) / 256 + 0.5))


def _wang2009_downsample(img: np.ndarray) -> np.ndarray:
    """ssim.m's ``imfilter(img, ones(f)/f^2, 'symmetric', 'same')`` then ``img(1:f:end, 1:f:end)``."""
    h, w = img.shape[:2]
    f = wang2009_factor(h, w)
    if f == 1:
        return img
    # MATLAB centres an even-sized kernel at floor((f + 1) / 2) (1-based), so sample i of
    # the output averages rows i - c + 1 .. i - c + f with c that centre; 'symmetric'
    # mirrors the edge sample too, like numpy's "symmetric". Keeping every f-th sample
    # of that means taking non-overlapping f x f blocks of the padded image.
    c = (f + 1) // 2
    pad = ((c - 1, f - c), (c - 1, f - c)) + ((0, 0),) * (img.ndim - 2)
    p = np.pad(img.astype(np.float64, copy=False), pad, mode="symmetric")
    nh, nw = -(-h // f), -(-w // f)
    p = p[: nh * f, : nw * f]
    blocks = p.reshape((nh, f, nw, f) + img.shape[2:])
    return blocks.mean(axis=(1, 3))



def adaptive_pool_size(h: int, w: int) -> tuple[int, int]:
    """DehazeFormer's SSIM size: ``(int(H / r), int(W / r))`` with ``r = max(1, round(min(H, W) /
    256))`` and Python's round (halves to even: a 640-pixel short side gives 2, MATLAB's 3)."""
    r = max(1, round(min(h, w) / 256))
    return int(h / r), int(w / r)


def _adaptive_avg_pool(img: np.ndarray) -> np.ndarray:
    """``torch.nn.functional.adaptive_avg_pool2d(img, adaptive_pool_size(H, W))`` in float64:
    output pixel i averages input rows ``floor(i H / h) .. ceil((i + 1) H / h) - 1`` (windows
    overlap by a pixel where h does not divide H), and the same along the columns."""
    size = adaptive_pool_size(*img.shape[:2])
    if size == img.shape[:2]:
        return img
    out = img.astype(np.float64, copy=False)
    for axis, n_out in enumerate(size):
        n = out.shape[axis]
        if n_out == n:
            continue
        if n % n_out == 0:  # equal, disjoint blocks
            k = n // n_out
            out = out.reshape(out.shape[:axis] + (n_out, k) + out.shape[axis + 1:]).mean(axis=axis + 1)
            continue
        i = np.arange(n_out)
        start, stop = (i * n) // n_out, -((-(i + 1) * n) // n_out)  # exact integer floor and ceil
        zero = np.zeros_like(np.take(out, [0], axis=axis))
        csum = np.concatenate([zero, np.cumsum(out, axis=axis)], axis=axis)
        count = (stop - start).reshape((-1,) + (1,) * (out.ndim - axis - 1))
        out = (np.take(csum, stop, axis=axis) - np.take(csum, start, axis=axis)) / count
    return out


def _pooled(img: np.ndarray, fl: SSIMFlavour) -> np.ndarray:
    if fl.pool == "wang2009":
        return _wang2009_downsample(img)
    if fl.pool == "adaptive-avg":
        return _adaptive_avg_pool(img)
    return img


def _to_8bit(img: np.ndarray, data_range: float, name: str, flavour: str) -> np.ndarray:
    """``rint(255 img / L)`` (halves to even), values in [0, L] required: uint8, or float64
    holding those integers for float64 input (scored in float64, as float64 input always is)."""
    lo, hi = float(img.min()), float(img.max())
    if lo < 0 or hi > data_range * (1 + 1e-6):
        raise ValueError(f"flavour {flavour!r} rounds to 8 bits: {name} must lie in [0, data_range={data_range:.6g}], "
                         f"got values in [{lo:.6g}, {hi:.6g}]")
    if img.dtype == np.uint8 and data_range == 255:
        return img
    q = np.rint(img.astype(np.float64, copy=False) * (255.0 / data_range))
    np.clip(q, 0, 255, out=q)
    return q if img.dtype == np.float64 else q.astype(np.uint8)


def _luma_bt601(img: np.ndarray, data_range: float, name: str, flavour: str) -> np.ndarray:
    """The BT.601 luma of an RGB image in its own units (``L`` for 1 in [0, 1]), in
    ``[16 L / 255, 235 L / 255]``; a grey image as it is (as BasicSR's ``to_y_channel``)."""
    if img.ndim == 2:
        return img
    if img.shape[2] != 3:
        raise ValueError(f"flavour {flavour!r} scores the luma of RGB images: {name} must be H x W x 3 or grey, "
                         f"got shape {img.shape}")
    f = img.astype(np.float64, copy=False)
    r, g, b = _BT601_Y
    luma = (_BT601_OFFSET * data_range + r * f[..., 0] + g * f[..., 1] + b * f[..., 2]) / 255.0
    return luma if img.dtype == np.float64 else luma.astype(np.float32)  # scored as its input would be


def _converted(x: np.ndarray, y: np.ndarray, data_range: float, fl: SSIMFlavour):
    """The pair as the flavour scores it with both metrics: 8-bit rounding, then the luma."""
    if fl.quantise:
        x = _to_8bit(x, data_range, "x", fl.name)
        y = _to_8bit(y, data_range, "y", fl.name)
        data_range = 255.0
    if fl.colour == "y-bt601":
        x = _luma_bt601(x, data_range, "x", fl.name)
        y = _luma_bt601(y, data_range, "y", fl.name)
    return x, y, data_range


def _channel_mixing(k: np.ndarray, channels: int) -> np.ndarray:
    """The 1-D Gaussian ``k`` along the channel axis with replicated ends, as a C x C matrix
    (row c: the weight of each channel in channel c's window), for MATLAB's 3-D filter."""
    r = len(k) // 2
    m = np.zeros((channels, channels))
    for c in range(channels):
        for j, w in enumerate(k):
            m[c, min(max(c + j - r, 0), channels - 1)] += w
    return m

class _Workspace(threading.local):
    """Scratch arrays reused between calls of the same shape, one set per thread.

    Fresh multi-megabyte temporaries cost a page fault per 4 KiB on first touch, which
    at 512 x 512 x 3 costs more than the filtering itself. The sets of the most recently
    used shapes are kept while they are small enough together not to matter (a harness
    alternates colour images and grey maps: keeping one shape re-faulted both each time).
    """

    MAX_BYTES = 64 * 1024 * 1024  # all sets together; larger images get fresh arrays

    def __init__(self) -> None:
        self.sets: collections.OrderedDict[tuple, list[np.ndarray]] = collections.OrderedDict()

    def get(self, shape, dtype, n: int, purpose: str = "") -> list[np.ndarray]:
        """``n`` arrays of ``shape`` and ``dtype``; ``purpose`` keeps sets of one shape apart (a
        band's arrays and the map can have the same shape)."""
        key = (purpose, tuple(shape), np.dtype(dtype))
        size = math.prod(shape) * np.dtype(dtype).itemsize
        if n * size > self.MAX_BYTES:
            return [np.empty(shape, dtype) for _ in range(n)]
        arrays = self.sets.pop(key, [])
        if len(arrays) < n:
            arrays = [np.empty(shape, dtype) for _ in range(n)]
        self.sets[key] = arrays  # most recent last
        total = sum(len(a) * a[0].nbytes for a in self.sets.values())
        while total > self.MAX_BYTES:
            _, old = self.sets.popitem(last=False)
            total -= len(old) * old[0].nbytes
        return arrays[:n]


_workspace = _Workspace()


_BAND_BYTES = 4 * 1024 * 1024  # a band's arrays together (measured on 2026-12-21: 2, 4, 8, 16 MB; 4 the quickest)


def _local_ssim(x: np.ndarray, y: np.ndarray, fl: SSIMFlavour, data_range: float, dtype) -> np.ndarray:
    """The SSIM map over the region where the window fits (``padding="valid"``) or over the
    whole image (``"replicate"``), per channel (or, ``colour="volume"``, per voxel).

    The map is made a band of rows at a time, each band's scratch arrays small enough to stay
    in the cache together (with whole-image arrays every element-wise step was a trip to
    memory: at 512 x 512 x 3 the map took 1.1-1.3x as long in float32, about 2x in float64,
    measured 2026-12-21). A band is filtered with the
    window's ``r = size // 2`` rows of the image above and below it, so its rows are the very
    numbers a whole-image filtering gives; for ``"replicate"`` the image's top and bottom rows
    get their border from ``r`` rows replicated once. In float32 the ``"valid"`` map of the
    boards' sizes (512 and 640 pixels wide, grey or colour) is the whole-image map to the bit; at
    other widths, and with ``"replicate"``, a few pixels' last bit can differ, as whole-image maps
    already differed between OpenCV on one thread and on two (OpenCV cuts a large array's
    element-wise work into stripes, and a stripe boundary inside a vector block rounds the pixels
    there on another path). float64 pairs are scored by
    :func:`_band_sum_difference` (four filterings), other pairs by :func:`_band_statistics`.

    Returns a view into scratch memory that the next call on this thread overwrites:
    callers reduce it or copy it. ``x`` and ``y`` must not be scratch arrays themselves
    (no public function passes them).
    """
    valid = fl.padding == "valid"
    half = fl.size // 2 if valid else 0
    h, w = x.shape[:2]
    if valid and (h < fl.size or w < fl.size):
        pooled = " (after its pooling)" if fl.pool != "none" else ""
        raise ValueError(
            f"images of {h} x {w} pixels{pooled} are smaller than the {fl.size} x {fl.size} window of "
            f"flavour {fl.name!r}"
        )
    if fl.window == "gaussian":
        k = (_gaussian_kernel_float32 if fl.float32_window else _gaussian_kernel)(fl.size, fl.sigma)
    else:
        k = np.full(fl.size, 1.0 / fl.size)
    # MATLAB's 3-D Gaussian is separable: the same taps along the channels, replicated at the ends
    mixing = _channel_mixing(k, x.shape[2]).astype(dtype) if fl.colour == "volume" and x.ndim == 3 else None
    k = k.astype(dtype)
    border = cv2.BORDER_REFLECT if valid else cv2.BORDER_REPLICATE  # valid: the border is cropped, any will do
    # SSIM's variances and covariance do not change when both images are shifted by the
    # same constant, so centre them: in float32 this keeps E[x^2] - E[x]^2 from cancelling
    # away the variance of a bright, flat region. The means are shifted back.
    shift = 0.5 * (float(x.mean()) + float(y.mean()))
    r = fl.size // 2
    if not valid:  # the border rows a whole-image filtering would make (np.pad: any dtype, shape kept)
        rows_pad = ((r, r), (0, 0)) + ((0, 0),) * (x.ndim - 2)
        x = np.pad(x, rows_pad, mode="edge")
        y = np.pad(y, rows_pad, mode="edge")
    formula = _band_sum_difference if dtype == np.float64 and not fl.float32_window else _band_statistics
    n_arrays = (7 if formula is _band_sum_difference else 8) + (mixing is not None)
    rows_out = x.shape[0] - 2 * r  # rows of the map
    rows = _BAND_BYTES // (n_arrays * x[0].size * np.dtype(dtype).itemsize) - 2 * r
    rows = min(rows_out, max(8, rows))
    n_bands = -(-rows_out // rows)
    rows = -(-rows_out // n_bands)  # bands of even height: no sliver of a last band
    out = _workspace.get((rows_out,) + x.shape[1:], dtype, 1, "map")[0]
    band = _workspace.get((rows + 2 * r,) + x.shape[1:], dtype, n_arrays, "band")

    ddepth = cv2.CV_64F if dtype == np.float64 else cv2.CV_32F

    def blur(a: np.ndarray, dst: np.ndarray) -> None:
        # Separable filtering. cv2 writes into `dst` (same shape and type), reshaped to its
        # 2-D-plus-channels view; for a volume, into scratch, then mixed along the channels.
        if mixing is None:
            cv2.sepFilter2D(a, ddepth, k, k, dst=dst.reshape(a.shape), borderType=border)
            return
        spread = band[-1][: len(dst)]
        cv2.sepFilter2D(a, ddepth, k, k, dst=spread.reshape(a.shape), borderType=border)
        channels = len(mixing)
        if channels <= 4:  # OpenCV's per-pixel matrix product, some 15x faster than numpy's here
            cv2.transform(spread, mixing, dst=dst)
        else:
            np.matmul(spread.reshape(-1, channels), mixing.T, out=dst.reshape(-1, channels))

    for top in range(0, rows_out, rows):
        n = min(rows, rows_out - top) + 2 * r  # input rows of this band
        formula(x[top : top + n], y[top : top + n], [a[:n] for a in band], out[top : top + n - 2 * r],
                blur=blur, r=r, shift=shift, fl=fl, k=k, mixing=mixing, data_range=data_range, dtype=dtype)
    return out[:, half : w - half]


def _band_statistics(x, y, scratch, out, *, blur, r, shift, fl, k, mixing, data_range, dtype) -> None:
    """One band of the map from the five local statistics (means, variances, covariance): ``x``
    and ``y`` the band's rows with ``r`` rows of context above and below, ``out`` its
    ``len(x) - 2 r`` rows of the map."""
    xs, ys, tmp, mu_x, mu_y, var_x, var_y, cov = scratch[:8]
    shift = dtype(shift)
    np.subtract(x, shift, out=xs, casting="unsafe")
    np.subtract(y, shift, out=ys, casting="unsafe")
    # In place on whole, contiguous arrays from here on, with OpenCV's element-wise
    # kernels (faster than numpy's at these sizes). cv2's scalar arguments apply to the
    # first channel only, so constants go in through addWeighted's gamma or numpy.
    mul, sub = cv2.multiply, cv2.subtract
    blur(mul(xs, xs, dst=tmp), var_x)
    blur(mul(ys, ys, dst=tmp), var_y)
    blur(mul(xs, ys, dst=tmp), cov)
    blur(xs, mu_x)
    blur(ys, mu_y)
    n = len(x) - r  # the band's own rows from here on
    tmp, mu_x, mu_y, var_x, var_y, cov = (a[r:n] for a in (tmp, mu_x, mu_y, var_x, var_y, cov))
    sub(var_x, mul(mu_x, mu_x, dst=tmp), dst=var_x)
    sub(var_y, mul(mu_y, mu_y, dst=tmp), dst=var_y)
    sub(cov, mul(mu_x, mu_y, dst=tmp), dst=cov)
    if fl.float32_window:
        # A window whose weights sum to S != 1: centring by s is no longer free. Exactly, with B the
        # filter, B(x) = B(x - s) + s S and B(xy) - B(x) B(y) = [the centred one] + s (1 - S) (B(x - s)
        # + B(y - s)) + s^2 S (1 - S): put that back, so the numbers are the uncentred window's.
        # (S: the 1-D taps' sum, once per filtered axis.)
        total = float(np.sum(k, dtype=np.float64)) ** (2 if mixing is None else 3)
        lack = 1.0 - total
        s64 = float(shift)
        a, b = dtype(s64 * lack), dtype(s64 * s64 * total * lack)
        var_x += 2 * a * mu_x + b
        var_y += 2 * a * mu_y + b
        cov += a * (mu_x + mu_y) + b
        shift = dtype(s64 * total)
    if fl.sample_covariance:
        norm = dtype(fl.size**2 / (fl.size**2 - 1))
        var_x *= norm
        var_y *= norm
        cov *= norm
    mu_x += shift
    mu_y += shift
    c1 = float((K1 * data_range) ** 2)
    c2 = float((K2 * data_range) ** 2)
    # numerator (2 mu_x mu_y + C1)(2 cov + C2), into cov; 2a as a + a, rounded exactly as the
    # denominator's a + b, so that identical images give exactly 1
    cv2.addWeighted(cov, 1.0, cov, 1.0, c2, dst=cov)
    cv2.addWeighted(mul(mu_x, mu_y, dst=tmp), 1.0, tmp, 1.0, c1, dst=tmp)
    mul(cov, tmp, dst=cov)
    # denominator (mu_x^2 + mu_y^2 + C1)(var_x + var_y + C2), into var_x
    cv2.addWeighted(var_x, 1.0, var_y, 1.0, c2, dst=var_x)
    mul(mu_x, mu_x, dst=tmp)
    mul(mu_y, mu_y, dst=mu_y)
    cv2.addWeighted(tmp, 1.0, mu_y, 1.0, c1, dst=tmp)
    mul(var_x, tmp, dst=var_x)
    cv2.divide(cov, var_x, dst=out)


def _band_sum_difference(x, y, scratch, out, *, blur, r, shift, fl, k, mixing, data_range, dtype) -> None:
    r"""One band of the map, as :func:`_band_statistics`, in float64 from the sum ``u = x + y``
    and the difference ``v = x - y`` of the pair: four filterings where the five statistics
    take five.

    With :math:`\bar a` the window's weighted mean (weights summing to 1) and
    :math:`V(a) = \overline{a^2} - \bar a^2`, the means and (co)variances enter SSIM only as
    :math:`4\mu_x\mu_y = \bar u^2 - \bar v^2`, :math:`2(\mu_x^2 + \mu_y^2) = \bar u^2 + \bar v^2`,
    :math:`4\sigma_{xy} = V(u) - V(v)` and :math:`2(\sigma_x^2 + \sigma_y^2) = V(u) + V(v)`, so

    .. math::

        \mathrm{SSIM} = \frac{(\bar u^2 - \bar v^2 + 2C_1)(V(u) - V(v) + 2C_2)}
                              {(\bar u^2 + \bar v^2 + 2C_1)(V(u) + V(v) + 2C_2)}.

    ``u`` is centred by twice the pair's mean first (``V`` does not change under a shift; ``v``
    needs none). Identical images give ``v = 0`` and exactly 1. Agrees with skimage's float64
    score to ~1e-16. (Not for float32: the boards' numbers were scored by the five statistics.)"""
    us, vs, tmp, mu_u, mu_v, var_u, var_v = scratch[:7]
    # each centred before the sum: x + y rounded first loses digits far from zero (values ~1e6)
    np.subtract(x, shift, out=us, casting="unsafe")
    np.subtract(y, shift, out=tmp, casting="unsafe")
    np.subtract(us, tmp, out=vs)
    np.add(us, tmp, out=us)
    mul, sub, blend = cv2.multiply, cv2.subtract, cv2.addWeighted
    blur(mul(us, us, dst=tmp), var_u)
    blur(mul(vs, vs, dst=tmp), var_v)
    blur(us, mu_u)
    blur(vs, mu_v)
    n = len(x) - r  # the band's own rows from here on
    tmp, mu_u, mu_v, var_u, var_v = (a[r:n] for a in (tmp, mu_u, mu_v, var_u, var_v))
    sub(var_u, mul(mu_u, mu_u, dst=tmp), dst=var_u)
    mul(mu_v, mu_v, dst=mu_v)  # the difference's mean squared
    sub(var_v, mu_v, dst=var_v)
    if fl.sample_covariance:
        norm = fl.size**2 / (fl.size**2 - 1)
        var_u *= norm
        var_v *= norm
    np.add(mu_u, 2 * shift, out=mu_u)
    mul(mu_u, mu_u, dst=mu_u)  # the sum's mean squared, uncentred
    c1 = 2 * (K1 * data_range) ** 2
    c2 = 2 * (K2 * data_range) ** 2
    blend(mu_u, 1.0, mu_v, -1.0, c1, dst=tmp)  # 4 mu_x mu_y + 2 C1
    blend(mu_u, 1.0, mu_v, 1.0, c1, dst=mu_u)  # 2 (mu_x^2 + mu_y^2) + 2 C1
    blend(var_u, 1.0, var_v, -1.0, c2, dst=mu_v)  # 4 cov + 2 C2
    blend(var_u, 1.0, var_v, 1.0, c2, dst=var_u)  # 2 (var_x + var_y) + 2 C2
    mul(tmp, mu_v, dst=tmp)
    mul(mu_u, var_u, dst=mu_u)
    cv2.divide(tmp, mu_u, dst=out)


def _ssim_formula(mu_x, mu_y, var_x, var_y, cov, data_range, dtype):
    c1 = dtype((K1 * data_range) ** 2)
    c2 = dtype((K2 * data_range) ** 2)
    num = (2 * mu_x * mu_y + c1) * (2 * cov + c2)
    den = (mu_x * mu_x + mu_y * mu_y + c1) * (var_x + var_y + c2)
    return num / den


def _global_ssim(x: np.ndarray, y: np.ndarray, data_range: float) -> np.ndarray:
    """Eq. 8 once over the whole image, per channel, as a 1 x 1 (x C) map."""
    axes = (0, 1)
    xf = x.astype(np.float64, copy=False)
    yf = y.astype(np.float64, copy=False)
    mu_x = xf.mean(axis=axes, keepdims=True)
    mu_y = yf.mean(axis=axes, keepdims=True)
    dx = xf - mu_x
    dy = yf - mu_y
    var_x = (dx * dx).mean(axis=axes, keepdims=True)
    var_y = (dy * dy).mean(axis=axes, keepdims=True)
    cov = (dx * dy).mean(axis=axes, keepdims=True)
    return _ssim_formula(mu_x, mu_y, var_x, var_y, cov, data_range, np.float64)


def _ssim_map_view(x, y, data_range, flavour, check_values: bool = True) -> np.ndarray:
    """The SSIM map; for the windowed flavours a view into this thread's scratch memory.
    ``check_values``: as :func:`_check_pair`."""
    fl = _flavour(flavour)
    x, y, data_range = _check_pair(x, y, data_range, check_values)
    if fl.converts:
        x, y, data_range = _converted(x, y, data_range, fl)
    if fl.window == "global":
        return _global_ssim(x, y, data_range)
    dtype = _work_dtype(x, y)
    if fl.pool != "none":
        x = _pooled(x, fl)
        y = _pooled(y, fl)
    if x.ndim == 3 and x.shape[2] > _CV_MAX_CHANNELS:
        if fl.colour == "volume":  # its channels are not independent
            raise ValueError(f"flavour {fl.name!r} filters along the channels too: at most {_CV_MAX_CHANNELS} "
                             f"channels, got {x.shape[2]}")
        # OpenCV filters at most 128 channels at once; channels are scored independently.
        step = _CV_MAX_CHANNELS
        return np.concatenate(
            [np.array(_local_ssim(x[..., i : i + step], y[..., i : i + step], fl, data_range, dtype))
             for i in range(0, x.shape[2], step)],
            axis=2,
        )
    return _local_ssim(x, y, fl, data_range, dtype)


def ssim_map(x, y, *, data_range, flavour: str = "wang2004") -> np.ndarray:
    """Local SSIM values over the region where the window fits (all of it for ``"matlab"``).

    Parameters
    ----------
    x, y : (H, W) or (H, W, C) real arrays
        The two images, same shape. Colour channels last.
    data_range : float
        The range the pixel values can take: 1 for images in [0, 1], 255 for 8-bit.
        Never guessed from the data.
    flavour : str
        One of :data:`FLAVOURS` (default ``"wang2004"``).

    Returns
    -------
    numpy.ndarray
        The SSIM map, ``(H - 2r, W - 2r[, C])`` with ``r = size // 2`` (5 for the Gaussian
        flavours, 3 for ``"skimage-default"``); for ``"wang2009"`` and ``"dehazeformer"`` at
        the pooled size; ``(H - 10, W - 10)`` for ``"y-bt601"`` on colour (the luma's map);
        ``(H, W[, C])`` for ``"matlab"``; ``(1, 1[, C])`` for ``"global"``. Its mean is
        :func:`ssim`. float64 when an input is float64 and always for ``"global"``, float32
        otherwise.

    Raises
    ------
    ValueError
        Shapes that differ (colour against grey included), arrays that are not 2-D or
        3-D, NaN or inf, ``data_range <= 0`` or smaller than the spread of the values,
        images smaller than the window (after pooling), an unknown flavour; for
        ``"uint8"`` values outside ``[0, data_range]``, for ``"y-bt601"`` colour images
        that are not RGB (3 channels).
    """
    return np.array(_ssim_map_view(x, y, data_range, flavour))


def ssim(x, y, *, data_range, flavour: str = "wang2004", check_values: bool = True) -> float:
    """Mean structural similarity of two images (the paper's Eq. 8).

    The mean of :func:`ssim_map`; for colour images, the mean of the per-channel scores
    (every channel's map has the same size, so this is also the mean over the map).

    Parameters
    ----------
    x, y : (H, W) or (H, W, C) real arrays
        The two images, same shape. Colour channels last.
    data_range : float
        The range the pixel values can take (1 for [0, 1], 255 for 8-bit). Explicit,
        because a guessed range changes the constants C1 and C2 and the score with them.
    flavour : str
        ``"wang2004"`` (default, hazebench's definition) or another tool's convention:
        ``"skimage-default"``, ``"wang2009"``, ``"global"``, ``"dehazeformer"``,
        ``"y-bt601"``, ``"matlab"``, ``"uint8"``; see :data:`FLAVOURS` and
        ``docs/metrics.md``.
    check_values : bool
        Check that both images are finite and that their spread fits ``data_range`` (four
        reductions, some 0.4 ms at 512 x 512 x 3). ``False`` only where the caller has made
        sure of that (as the harness has, for a checked prediction against a dataset's truth):
        the score is the same; values that are not would give a meaningless one.

    Returns
    -------
    float
        SSIM in [-1, 1]; 1 only for identical images.

    Raises
    ------
    ValueError
        As :func:`ssim_map` (with ``check_values=False`` all but the checks of the values:
        NaN, inf, a spread beyond ``data_range``).

    References
    ----------
    .. [1] Z. Wang, A. C. Bovik, H. R. Sheikh, E. P. Simoncelli, "Image quality
       assessment: from error visibility to structural similarity", IEEE TIP 13(4),
       600-612, 2004.

    Notes
    -----
    With ``flavour="wang2004"`` this equals ``skimage.metrics.structural_similarity(x, y,
    data_range=..., channel_axis=-1 (colour), gaussian_weights=True, sigma=1.5,
    use_sample_covariance=False)``: to ~1e-15 for float64 input of ordinary magnitude; float32
    and integer input are scored in float32, within ~1e-6 of the float64 score (~4e-6 of
    skimage's float32 one). (Far from zero, e.g. values near 1e6, skimage's own
    E[x^2] - E[x]^2 loses digits that hazebench keeps by centring first.)

    The other flavours agree with the code they reproduce to 1e-6 or better
    (``tests/test_flavours.py``): ``"dehazeformer"`` with ``adaptive_avg_pool2d`` and
    ``pytorch_msssim.ssim``, ``"y-bt601"`` with BasicSR's published formulas and
    ``skimage.color.rgb2ycbcr``, ``"matlab"`` with a 3-D ``scipy.ndimage`` filter in
    replicate mode (MATLAB itself cannot be installed), ``"uint8"`` with skimage on uint8.
    """
    return float(np.mean(_ssim_map_view(x, y, data_range, flavour, check_values), dtype=np.float64))


def psnr(x, y, *, data_range, flavour: str = "wang2004", check_values: bool = True) -> float:
    r"""Peak signal-to-noise ratio in decibels.

    .. math:: \mathrm{PSNR} = 10 \log_{10}\!\left(L^2 / \mathrm{MSE}\right)

    with the mean squared error over all pixels and channels, accumulated in float64 (float32
    pairs through OpenCV, which agrees to ~1e-7 relative). A flavour changes PSNR only where
    its tool changes the pair first: ``"uint8"`` scores ``rint(255 x / L)`` with ``L = 255``,
    ``"y-bt601"`` the BT.601 luma of RGB images; every other flavour is this PSNR.

    Parameters
    ----------
    x, y : (H, W) or (H, W, C) real arrays
        Same shape.
    data_range : float
        L, the range the values can take (1 for [0, 1], 255 for 8-bit).
    flavour : str
        One of :data:`FLAVOURS` (default ``"wang2004"``), as for :func:`ssim`.
    check_values : bool
        As for :func:`ssim`.

    Returns
    -------
    float
        PSNR in dB; ``inf`` for identical images.

    Raises
    ------
    ValueError
        As :func:`ssim_map` (shapes, non-finite values, data_range, the flavour and what it
        needs of the values).
    """
    fl = _flavour(flavour)
    x, y, data_range = _check_pair(x, y, data_range, check_values)
    if fl.converts:
        x, y, data_range = _converted(x, y, data_range, fl)
    if x.dtype == np.float32 and y.dtype == np.float32:
        # OpenCV sums the squared float32 differences in double: same MSE to ~1e-7 relative
        mse = cv2.norm(np.ascontiguousarray(x), np.ascontiguousarray(y), cv2.NORM_L2SQR) / x.size
    else:
        diff = x.astype(np.float64) - y.astype(np.float64)
        mse = float(np.mean(diff * diff))
    if mse == 0.0:
        return math.inf
    return 10.0 * math.log10(data_range * data_range / mse)
