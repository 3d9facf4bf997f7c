r"""Depth-estimation metrics (the paper's Eq. 9 and the usual companions).

For a prediction ``p`` and ground truth ``g`` over the valid pixels ``V``:

.. math::

    \mathrm{RMSE} = \sqrt{\tfrac{1}{|V|}\textstyle\sum (p - g)^2}, \quad
    \mathrm{Rel} = \tfrac{1}{|V|}\textstyle\sum |p - g| / g, \quad
    \mathrm{SqRel} = \tfrac{1}{|V|}\textstyle\sum (p - g)^2 / g,

    \log_{10} = \tfrac{1}{|V|}\textstyle\sum |\log_{10} p - \log_{10} g|, \quad
    \mathrm{RMSE}_{\log} = \sqrt{\tfrac{1}{|V|}\textstyle\sum (\ln p - \ln g)^2}, \quad
    \delta_n = \tfrac{1}{|V|}\,\bigl|\{\max(p/g,\, g/p) < 1.25^n\}\bigr|

Choices, stated once:

- **valid pixels**: ground truth that is finite and within ``[min_depth, max_depth]``
  (inclusive). Missing measurements (0) and far-away outliers are thus excluded.
- **predictions** are clipped to ``[min_depth, max_depth]`` before scoring (as BTS and
  AdaBins do on NYU), so that a zero or negative prediction cannot make the log
  metrics infinite. A non-finite prediction is an error, not something to clip.
- ``delta_n`` uses a strict ``<``, exactly as Eq. 9.
- everything is computed in float64.

Predictions known only up to scale are median-scaled (:func:`median_scale_factor`); relative
disparities, known up to scale and shift, are aligned by least squares in disparity
(:func:`scale_shift_fit`, :func:`scale_shift_align`); a named evaluation crop
(:func:`crop_mask`) restricts the scored pixels.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np

from hazebench import _checks
from hazebench.depth_options import DEPTH_CROPS, EIGEN_NYU, GARG

__all__ = [
    "DepthMetrics",
    "depth_metrics",
    "AGGREGATIONS",
    "median_scale",
    "median_scale_factor",
    "valid_depth",
    "all_valid",
    "DEPTH_CROPS",
    "crop_mask",
    "scale_shift_fit",
    "scale_shift_align",
]

AGGREGATIONS = ("image-mean", "pixel-pooled")


@dataclasses.dataclass(frozen=True)
class DepthMetrics:
    """Depth errors of one image (or an aggregate over several).

    ``rmse`` and ``rmse_log`` in metres and log-metres; ``rel``, ``sq_rel`` (metres),
    ``log10``; ``delta1..3`` fractions in [0, 1]; ``n_valid`` the number of pixels
    scored (summed over images for an aggregate).
    """

    rmse: float
    rel: float
    sq_rel: float
    log10: float
    rmse_log: float
    delta1: float
    delta2: float
    delta3: float
    n_valid: int

    def as_dict(self) -> dict[str, float | int]:
        return dataclasses.asdict(self)


def _check_range(min_depth, max_depth) -> tuple[float, float]:
    min_depth = _checks.real_scalar(min_depth, "min_depth")
    max_depth = _checks.real_scalar(max_depth, "max_depth")
    if not 0 < min_depth < max_depth:
        raise ValueError(
            f"need 0 < min_depth < max_depth, got min_depth={min_depth!r}, max_depth={max_depth!r}"
        )
    return min_depth, max_depth


def _check_maps(pred, gt, min_depth, max_depth):
    """Validate a prediction / ground-truth pair and the valid range."""
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    for arr, name in ((pred, "pred"), (gt, "gt")):
        if arr.dtype.kind != "f":
            hint = (" (convert integer depth maps to metres first, e.g. millimetres / 1000)"
                    if arr.dtype.kind in "iu" else "")
            raise ValueError(f"{name} must be a floating-point depth map in metres, got dtype {arr.dtype}{hint}")
    if pred.shape != gt.shape:
        raise ValueError(f"pred and gt must have the same shape, got pred {pred.shape} and gt {gt.shape}")
    if pred.ndim != 2:
        raise ValueError(f"depth maps must be H x W, got shape {pred.shape}")
    min_depth, max_depth = _check_range(min_depth, max_depth)
    _checks.require_finite(pred, "pred")
    return pred, gt, min_depth, max_depth


def valid_depth(g: np.ndarray, min_depth: float, max_depth: float) -> np.ndarray:
    """The ground-truth pixels that are scored: finite and within ``[min_depth, max_depth]``
    (compared exactly, as if in float64, whatever g's float dtype)."""
    lo, hi = g.dtype.type(min_depth), g.dtype.type(max_depth)
    if float(lo) < min_depth:  # the bounds rounded outwards: take the next value inwards
        lo = np.nextafter(lo, g.dtype.type(np.inf))
    if float(hi) > max_depth:
        hi = np.nextafter(hi, g.dtype.type(-np.inf))
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(g)
        valid &= g >= lo
        valid &= g <= hi
    return valid


def all_valid(g: np.ndarray, min_depth: float, max_depth: float) -> bool:
    """Whether ``g`` has pixels and every one is valid (:func:`valid_depth`), from its minimum
    and maximum alone: two reductions where the mask takes five passes and a temporary (a NaN
    makes both NaN and the answer False; the bounds compared exactly, as :func:`valid_depth`
    does). An empty map has no valid pixel: False."""
    if g.size == 0:
        return False
    return min_depth <= float(g.min()) and float(g.max()) <= max_depth


def _no_valid_pixel(g: np.ndarray, min_depth: float, max_depth: float) -> ValueError:
    return ValueError(
        f"no valid ground-truth pixel: none of the {g.size} is finite and within "
        f"[{min_depth:g}, {max_depth:g}] m"
    )


# Pixels per step of the sums: float64 temporaries of 128 kB stay in the cache (and below
# malloc's mmap threshold), where whole-map temporaries of a 640 x 480 frame cost page
# faults; about 3x faster, and the sums agree with whole-array ones to ~1e-16.
_CHUNK = 1 << 14
_BLOCK = 4 * _CHUNK  # _sums' unit of work on dense maps: whole chunks, 512 kB a buffer


def depth_metrics(pred, gt, *, min_depth: float = 1e-3, max_depth: float = 10.0) -> DepthMetrics:
    """Depth errors of one predicted map against its ground truth.

    Parameters
    ----------
    pred : (H, W) real array
        Predicted depth in metres. Must be finite; clipped to ``[min_depth, max_depth]``.
    gt : (H, W) real array
        Ground-truth depth in metres. Pixels that are not finite or lie outside
        ``[min_depth, max_depth]`` are not scored.
    min_depth, max_depth : float
        The valid range in metres, ``0 < min_depth < max_depth``. The defaults suit NYU
        (the Kinect's range ends near 10 m).

    Returns
    -------
    DepthMetrics

    Raises
    ------
    ValueError
        Shapes that differ, maps that are not 2-D, a non-finite prediction, a range that
        is not ``0 < min_depth < max_depth``, or no valid ground-truth pixel.

    Notes
    -----
    The paper (Table V) compares with Ma and Karaman's sparse-to-dense evaluation,
    which averages these per-image values over the test set: see
    :func:`hazebench.metrics.records.aggregate_depth_metrics`.
    """
    pred, gt, min_depth, max_depth = _check_maps(pred, gt, min_depth, max_depth)
    s = _sums(pred.reshape(-1), gt.reshape(-1), min_depth, max_depth)
    if s["n"] == 0:
        raise _no_valid_pixel(gt, min_depth, max_depth)
    return _from_sums(s)


def _sums(pred: np.ndarray, gt: np.ndarray, min_depth: float, max_depth: float) -> dict[str, float]:
    """Per-pixel sums over the valid pixels from which every metric follows; they add
    across images. The prediction is clipped to the range; everything is float64.

    Each sum is taken over chunks of ``_CHUNK`` valid pixels, the chunks' sums added in order,
    so that the result does not depend on how the work is laid out. Where every pixel is valid
    (dense ground truth) the map goes through in blocks of whole chunks, each chunk's sum a row
    of one reduction: the same numbers to the bit, with a quarter of the per-chunk calls."""
    dense = all_valid(gt, min_depth, max_depth)  # else some pixel is invalid, or there are none
    return _accumulate(pred, gt, None if dense else valid_depth(gt, min_depth, max_depth), min_depth, max_depth)


def _accumulate(pred, gt, valid, min_depth: float, max_depth: float) -> dict[str, float]:
    """The sums of :func:`_sums`: in blocks of ``_BLOCK`` pixels where ``valid`` is None
    (every pixel valid), else chunk by chunk with each chunk's valid pixels gathered. Every
    operation writes into per-thread buffers (``out=``); both ways add the same chunk sums in
    the same order."""
    sums = dict.fromkeys(("sq", "sq_rel", "rel", "log_abs", "sq_log"), 0.0)
    counts = [0, 0, 0]
    n = 0
    step = _BLOCK if valid is None else _CHUNK
    bufs = _scratch(min(step, pred.size))
    for start in range(0, pred.size, step):
        g_in, p_in = gt[start : start + step], pred[start : start + step]
        if valid is not None:
            v = valid[start : start + step]
            g_in, p_in = g_in[v], p_in[v]
        k = g_in.size
        p, g, d, w, ld, r, b = (x[:k] for x in bufs)
        g[...] = g_in
        np.clip(p_in, min_depth, max_depth, out=p, dtype=np.float64)  # in float64, as the bounds are
        n += k
        np.subtract(p, g, out=d)
        np.multiply(d, d, out=w)  # diff^2
        sums["sq"] = _chunked_sum(w, sums["sq"])
        np.divide(w, g, out=w)
        sums["sq_rel"] = _chunked_sum(w, sums["sq_rel"])
        np.abs(d, out=w)
        np.divide(w, g, out=w)
        sums["rel"] = _chunked_sum(w, sums["rel"])
        np.divide(p, g, out=r)
        np.log(r, out=ld)  # ln p - ln g in one log
        np.divide(g, p, out=w)
        np.maximum(r, w, out=r)
        np.abs(ld, out=w)
        sums["log_abs"] = _chunked_sum(w, sums["log_abs"])
        np.multiply(ld, ld, out=w)
        sums["sq_log"] = _chunked_sum(w, sums["sq_log"])
        for i, t in enumerate((1.25, 1.25**2, 1.25**3)):
            counts[i] += int(np.count_nonzero(np.less(r, t, out=b)))
    return {"n": n, "sq": sums["sq"], "rel": sums["rel"], "sq_rel": sums["sq_rel"],
            "log10": sums["log_abs"] / math.log(10.0), "sq_log": sums["sq_log"], "d1": counts[0], "d2": counts[1],
            "d3": counts[2]}


_BUFFERS = threading.local()


def _scratch(n: int) -> list[np.ndarray]:
    """Six float64 buffers and one boolean of ``n`` values, kept per thread between calls (a
    fresh array costs more in page faults than an operation over it)."""
    bufs = getattr(_BUFFERS, "bufs", None)
    if bufs is None or bufs[0].size < n:
        bufs = _BUFFERS.bufs = [*(np.empty(n) for _ in range(6)), np.empty(n, dtype=bool)]
    return [x[:n] for x in bufs]


def _chunked_sum(x: np.ndarray, total: float = 0.0) -> float:
    """``total`` plus the sum of each ``_CHUNK`` values of ``x`` in turn, added one by one in
    order (``x`` holds whole chunks but for the map's last, or one gathered chunk), the full
    chunks' sums taken as the rows of one reduction."""
    full = x.size // _CHUNK * _CHUNK
    for v in x[:full].reshape(-1, _CHUNK).sum(axis=1).tolist():
        total += v
    if full < x.size:
        total += float(x[full:].sum())
    return total


def _from_sums(s: dict[str, float]) -> DepthMetrics:
    n = s["n"]
    return DepthMetrics(
        rmse=math.sqrt(s["sq"] / n),
        rel=s["rel"] / n,
        sq_rel=s["sq_rel"] / n,
        log10=s["log10"] / n,
        rmse_log=math.sqrt(s["sq_log"] / n),
        delta1=s["d1"] / n,
        delta2=s["d2"] / n,
        delta3=s["d3"] / n,
        n_valid=int(n),
    )


def median_scale_factor(pred, gt, *, min_depth: float = 1e-3, max_depth: float = 10.0) -> float:
    """The factor ``median(gt) / median(pred)`` over the valid pixels.

    For predictions known only up to scale (the dark channel's ``-ln t``, the colour
    attenuation prior's ``d``), as monocular-depth papers do before scoring. Valid pixels
    are those of :func:`depth_metrics` where the prediction is also positive; the
    prediction is *not* clipped before the median (its scale is arbitrary).

    Raises
    ------
    ValueError
        As :func:`depth_metrics`, and when no valid pixel has a positive prediction.
    """
    pred, gt, min_depth, max_depth = _check_maps(pred, gt, min_depth, max_depth)
    if all_valid(gt, min_depth, max_depth) and float(pred.min()) > 0:  # nothing to leave out: no copies
        return _median(gt.reshape(-1)) / _median(pred.reshape(-1))
    valid = valid_depth(gt, min_depth, max_depth)  # some pixel is left out here
    valid &= pred > 0
    if not valid.any():
        raise ValueError(
            f"no pixel has both a valid ground truth in [{min_depth:g}, {max_depth:g}] m and a positive prediction"
        )
    return _median(gt[valid]) / _median(pred[valid])


def _median(a: np.ndarray) -> float:
    """``float(np.median(a.astype(float64)))`` of a 1-D array of positive finite values,
    selecting in the array's own dtype (the selected values are the same) and averaging the
    two middle values in float64 as numpy does."""
    k = a.size // 2
    if a.size % 2:
        return float(_select(a, (k,))[0])
    low, high = _select(a, (k - 1, k))
    return (float(low) + float(high)) / 2.0


_SMALL = 4096  # below this many values a plain selection is as quick
_SORTED = 1 << 16  # a bin of up to this many values is sorted, a larger one selected in


def _select(a: np.ndarray, ranks) -> list:
    """The values of ranks ``ranks`` (0-based) of a 1-D array of positive finite floats, as
    ``np.partition(a, rank)[rank]`` gives them, by a radix selection.

    A positive IEEE float's bit pattern, read as an unsigned integer, orders like its value.
    So one histogram of each value's top 16 bits (65,536 bins) finds the bin that holds each rank, and only that bin's
    values are sorted or partitioned: a pass and a histogram instead of a selection over all
    values (the median scale factor of a 480 x 640 float32 map: 8 ms by ``np.partition``,
    1.7 ms so, measured once on 2026-12-20 on this project's 2-core machine).
    Other dtypes, non-native byte order, strided views and small arrays take ``np.partition``."""
    if (a.dtype not in (np.float32, np.float64) or not a.dtype.isnative or not a.flags.c_contiguous
            or a.size < _SMALL):
        part = np.partition(a, tuple(ranks))
        return [part[r] for r in ranks]
    found = _bracketed(a, ranks)
    if found is not None:
        return found
    # every value's top 16 bits, contiguous (a strided view of them took longer to count and to
    # compare than this shift takes)
    top = (a.view(np.uint32 if a.itemsize == 4 else np.uint64) >> (8 * a.itemsize - 16)).astype(np.uint16)
    counts = np.bincount(top, minlength=1 << 16)
    ends = np.cumsum(counts)
    out, members = [], {}
    for r in ranks:
        b = int(np.searchsorted(ends, r, side="right"))  # the bin of the r-th value
        if b not in members:
            members[b] = a[top == b]
            if members[b].size <= _SORTED:
                members[b].sort()
        m, i = members[b], r - int(ends[b] - counts[b])
        out.append(m[i] if m.size <= _SORTED else np.partition(m, i)[i])  # a crowded bin: select in it
    return out


_SAMPLE_STEP = 31  # every 31st value brackets the ranks: prime, so the sample walks across the columns
# of maps 512 or 640 wide (a step of 64 sampled 10 columns of a 640-wide map, and a left-right
# slope of depth biased it: the bracket missed on half the real NYU frames' maps). 31 rather than
# 61 (2026-12-21): the larger sample narrows the bracket from about 5.6 % of a map to 4 %, and
# on a map of noise, where gathering the bracket's values mispredicts a branch for each, the
# median took 0.63-0.73 ms against 0.80-0.90; on the 20 real NYU depth maps of ../shared (as
# they are, square-rooted and transposed) neither step missed, and both took the same time.
_SAMPLE_MARGIN = 4.0  # standard deviations of the sample's rank each side of the bracket


def _bracketed(a: np.ndarray, ranks) -> list | None:
    """:func:`_select`'s values by a bracket, or None where the bracket misses them.

    A deterministic sample, every ``_SAMPLE_STEP``-th value, gives two values ``lo <= hi``
    that should enclose the ranks: the sample's order statistics at the ranks' fractions, less
    and more ``_SAMPLE_MARGIN`` standard deviations of a sample quantile. One pass then counts
    the values below ``lo`` and gathers those in ``[lo, hi]``; where the counts show that the
    ranks lie among them, the values are selected among those few (about 4 % of a map), exact
    whatever the sample was. On a 480 x 640 float32 map 0.92 against the radix selection's
    1.04 ms with every 61st value (the fastest of 60 calls each, interleaved, 2026-12-21): its
    gather of the bracket's values costs most of what the histogram saves."""
    n = a.size
    sample = a[::_SAMPLE_STEP]
    m = sample.size
    margin = int(_SAMPLE_MARGIN * math.sqrt(m) / 2) + 2  # p (1 - p) <= 1 / 4
    j_lo = max(0, min(ranks) * m // n - margin)
    j_hi = min(m - 1, -(-max(ranks) * m // n) + margin)
    part = np.partition(sample, (j_lo, j_hi))
    lo, hi = part[j_lo], part[j_hi]
    under = a < lo
    below = int(np.count_nonzero(under))
    mask = a <= hi
    mask ^= under  # lo <= a <= hi, as lo <= hi
    inside = a[mask]
    if not (below <= min(ranks) and max(ranks) < below + inside.size):
        return None
    ranks_in = tuple(r - below for r in ranks)
    inside = np.partition(inside, ranks_in)
    return [inside[r] for r in ranks_in]


def median_scale(pred, gt, *, min_depth: float = 1e-3, max_depth: float = 10.0) -> np.ndarray:
    """``pred`` multiplied by :func:`median_scale_factor` (float64); see there."""
    factor = median_scale_factor(pred, gt, min_depth=min_depth, max_depth=max_depth)
    return np.asarray(pred, dtype=np.float64) * factor


# -- relative disparity, evaluation crops ----------------------------------------------------------

def crop_mask(shape: tuple[int, int], crop: str) -> np.ndarray:
    """The pixels of an H x W depth map that a named evaluation crop keeps, as a boolean mask.

    Parameters
    ----------
    shape : (int, int)
        Height and width of the map.
    crop : {"none", "eigen", "garg"}
        ``"none"``: every pixel. ``"eigen"``: Eigen et al.'s NYU crop, rows 45 to 470 and
        columns 41 to 600 of the 480 x 640 frame (``[45:471, 41:601]``, 426 x 560 = 238,560
        pixels), as BTS, AdaBins and ZoeDepth score NYU; at other sizes its bounds scale with
        the frame, ``[45 H // 480 : 471 H // 480, 41 W // 640 : 601 W // 640]`` (integer floor,
        the same bounds at 480 x 640). ``"garg"``: Garg et al.'s KITTI crop, fractions of the
        frame, ``[int(0.40810811 H) : int(0.99189189 H), int(0.03594771 W) : int(0.96405229 W)]``
        (at KITTI's 375 x 1242 rows 153 to 370 and columns 44 to 1196, 218 x 1153 = 251,354
        pixels). BTS's "Eigen crop" of KITTI, another set of fractions, is not offered.

    Raises
    ------
    ValueError
        An unknown crop name, or a shape that is not two positive integers.

    References
    ----------
    Eigen, Puhrsch, Fergus, "Depth Map Prediction from a Single Image using a Multi-Scale Deep
    Network", NIPS 2014. Garg, B.G., Carneiro, Reid, "Unsupervised CNN for Single View Depth
    Estimation: Geometry to the Rescue", ECCV 2016. The bounds as written in
    ``isl-org/ZoeDepth`` ``zoedepth/utils/misc.py`` (``compute_metrics``, from AdaBins and BTS)
    and ``nianticlabs/monodepth2`` ``evaluate_depth.py``.
    """
    if crop not in DEPTH_CROPS:
        raise ValueError(f"unknown depth crop {crop!r}; valid: {', '.join(map(repr, DEPTH_CROPS))}")
    if (len(shape) != 2 or not all(isinstance(n, int | np.integer) and not isinstance(n, bool) for n in shape)
            or min(shape) < 1):
        raise ValueError(f"a crop needs a shape of two positive integers (H, W), got {shape!r}")
    h, w = int(shape[0]), int(shape[1])
    mask = np.zeros((h, w), dtype=bool)
    if crop == "none":
        mask[:] = True
    elif crop == "eigen":
        (r0, r1, rh), (c0, c1, cw) = EIGEN_NYU
        mask[r0 * h // rh : r1 * h // rh, c0 * w // cw : c1 * w // cw] = True
    else:
        (f0, f1), (g0, g1) = GARG
        mask[int(f0 * h) : int(f1 * h), int(g0 * w) : int(g1 * w)] = True
    return mask


def scale_shift_fit(disparity, gt, *, min_depth: float = 1e-3, max_depth: float = 10.0) -> tuple[float, float]:
    r"""The least-squares scale and shift that map a relative disparity onto the ground truth's.

    .. math::

        (s, t) = \arg\min_{s,\,t} \textstyle\sum_{i \in V} \bigl(s\, p_i + t - 1 / g_i\bigr)^2

    over the valid pixels ``V`` of :func:`depth_metrics`, in float64. The solution is the one
    of Ranftl et al.'s evaluation code (the 2 x 2 normal equations), written about the means for
    accuracy: :math:`s = \sum (p_i - \bar p)(d_i - \bar d) / \sum (p_i - \bar p)^2`,
    :math:`t = \bar d - s \bar p` with :math:`d_i = 1 / g_i`. Where ``p`` is constant over ``V``
    (any ``s`` fits as well) ``s = 0`` and ``t`` is the mean true disparity; that code returns
    ``s = t = 0`` there.

    Parameters
    ----------
    disparity : (H, W) real array
        The prediction, a disparity (inverse depth) known up to scale and shift, as MiDaS, DPT
        and Depth Anything's relative models predict. Must be finite; any sign.
    gt : (H, W) real array
        Ground-truth depth in metres (valid pixels as :func:`depth_metrics`).
    min_depth, max_depth : float
        The valid range in metres.

    Returns
    -------
    (float, float)
        ``s`` and ``t``, in inverse metres per unit of ``disparity`` and inverse metres.

    Raises
    ------
    ValueError
        As :func:`depth_metrics` (shapes, dtypes, non-finite prediction, range, no valid pixel).

    References
    ----------
    Ranftl, Lasinger, Hafner, Schindler, Koltun, "Towards Robust Monocular Depth Estimation:
    Mixing Datasets for Zero-shot Cross-dataset Transfer" (MiDaS), TPAMI 2022, and their NYU
    evaluation code (gist ``ranftlr/a1c7a24ebb24ce0e2f2ace5bce917022``, ``compute_scale_and_shift``).
    """
    pred, gt, min_depth, max_depth = _check_maps(disparity, gt, min_depth, max_depth)
    pred, gt = pred.reshape(-1), gt.reshape(-1)
    # One pass in cache-sized float64 pieces (see _CHUNK), sums taken about a shift (the first
    # piece's means), close to the means, so that var and cov lose nothing to the cancellation
    # of raw moments.
    n = 0
    kp = kd = 0.0
    sp = sd = spp = spd = 0.0
    for start in range(0, pred.size, _CHUNK):
        g = gt[start : start + _CHUNK]
        valid = valid_depth(g, min_depth, max_depth)
        p = pred[start : start + _CHUNK][valid].astype(np.float64)
        if not p.size:
            continue
        d = np.reciprocal(g[valid].astype(np.float64))
        if n == 0:
            kp, kd = float(p.mean()), float(d.mean())
        p -= kp
        d -= kd
        n += p.size
        sp, sd = sp + float(p.sum()), sd + float(d.sum())
        spp, spd = spp + float(np.dot(p, p)), spd + float(np.dot(p, d))
    if n == 0:
        raise _no_valid_pixel(gt, min_depth, max_depth)
    p_mean, d_mean = kp + sp / n, kd + sd / n
    var = spp - sp * sp / n
    cov = spd - sp * sd / n
    scale = cov / var if var > 0 else 0.0
    return scale, d_mean - scale * p_mean


def scale_shift_align(disparity, gt, *, min_depth: float = 1e-3, max_depth: float = 10.0,
                      cap: float | None = None) -> tuple[np.ndarray, float, float]:
    r"""A relative disparity as metric depth: aligned in disparity by :func:`scale_shift_fit`,
    then inverted.

    .. math::

        \hat d_i = \max\bigl(s\, p_i + t,\ 1 / c\bigr), \qquad \hat g_i = 1 / \hat d_i

    with ``c`` the depth cap: the aligned disparity is clamped from below at ``1 / cap`` before it
    is inverted, so that no depth exceeds the cap and a disparity at or below zero (beyond
    infinity after the shift) becomes the cap, as Ranftl et al.'s evaluation code does
    (``depth_cap`` 10 m on NYU). Without ``cap``, ``max_depth``: the depth metrics clip every
    prediction to it anyway.

    Parameters
    ----------
    disparity, gt, min_depth, max_depth
        As :func:`scale_shift_fit`.
    cap : float, optional
        The largest depth, metres, ``cap > min_depth`` [default: ``max_depth``].

    Returns
    -------
    depth : (H, W) float64 array
        Metres, every pixel (the fit uses the valid ones only).
    scale, shift : float
        ``s`` and ``t``.

    Raises
    ------
    ValueError
        As :func:`scale_shift_fit`, and a cap that is not a finite number above ``min_depth``.
    """
    scale, shift = scale_shift_fit(disparity, gt, min_depth=min_depth, max_depth=max_depth)
    cap = float(max_depth) if cap is None else _checks.real_scalar(cap, "cap")
    if not (math.isfinite(cap) and cap > min_depth):
        raise ValueError(f"the depth cap must be a finite depth above min_depth={min_depth:g} m, got {cap!r}")
    aligned = np.asarray(disparity, dtype=np.float64) * scale + shift
    np.maximum(aligned, 1.0 / cap, out=aligned)
    return np.reciprocal(aligned, out=aligned), scale, shift
