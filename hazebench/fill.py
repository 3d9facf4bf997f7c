"""Depth for the haze where a sensor measured none: the sky rule and the edge-aware fill.

Sparse (KITTI's LiDAR) and holed (stereo, Kinect, laser) depth leaves pixels without a value.
Scattering happens there all the same, so a protocol may say what depth the haze sees in them
(``[haze] sky_depth``, ``fill``); the depth stored and scored stays the measured one, 0 where
there is none.

- :func:`sky_mask`: the pixels without depth that are 4-connected to the image's top row
  through other such pixels (an open sky, and whatever else rises above the sensor's reach).
- :func:`fill_depth`: a guided push-pull. The measured depths are averaged into a pyramid of
  2 x 2 blocks, each block's mean colour kept beside its mean depth; coming back down, a pixel
  without depth takes the mean of its four nearest coarser values, weighted bilinearly and by
  how alike its colour is to each one's (``1 / (1 + |c - c'|^2 / s^2)``, ``s`` =
  :data:`COLOUR_SCALE` levels of 0-255), so that depth flows along surfaces of one colour
  rather than across edges. Measured pixels keep their value exactly.

Every operation is element-wise IEEE arithmetic in float64 in a fixed order (no library
filter, no exponential), so the filled depth, and the haze made from it, are the same bits on
every CPU. ``benchmarks/fill.py`` measures its error on the real NYU frames with holes punched
in, against the plain push-pull and nearest-neighbour filling.
"""

from __future__ import annotations

import numpy as np

__all__ = ["sky_mask", "fill_depth", "COLOUR_SCALE"]

# s: the colour difference (0-255 per channel, Euclidean) at which a parent's weight halves. Of
# 6, 12 and 25, tried once on NYU frames #4, #70 and #73 with discs, 84 % and scan lines punched
# in (2026-12-21), 25 had the lowest RMSE on the first two and tied on the third; all were
# within 8 % of each other, and all below the plain push-pull's on sparse depth
COLOUR_SCALE = 25.0


def sky_mask(depth: np.ndarray) -> np.ndarray:
    """The pixels of ``depth`` with no value (0) that are 4-connected to the top row through
    other such pixels."""
    import cv2

    missing = np.asarray(depth) <= 0
    if missing.ndim != 2:
        raise ValueError(f"depth must be an H x W map, got shape {missing.shape}")
    if not missing[0].any():
        return np.zeros_like(missing)
    # the connected regions of missing pixels (label 0: measured pixels), neighbours across edges only
    _, labels = cv2.connectedComponents(missing.view(np.uint8), connectivity=4, ltype=cv2.CV_32S)
    top = np.unique(labels[0][missing[0]])
    return np.isin(labels, top)


def _blocks(a: np.ndarray) -> tuple[np.ndarray, ...]:
    """The four 2 x 2 block members of ``a`` (its last row and column repeated to even sizes)."""
    if a.shape[0] % 2:
        a = np.concatenate([a, a[-1:]], axis=0)
    if a.shape[1] % 2:
        a = np.concatenate([a, a[:, -1:]], axis=1)
    return a[0::2, 0::2], a[1::2, 0::2], a[0::2, 1::2], a[1::2, 1::2]


def _parents(n_fine: int, n_coarse: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For each fine index along one axis: its two nearest coarse indices and their bilinear
    weights (pixel centres: fine i sits at coarse (i + 0.5) / 2 - 0.5), clamped at the ends."""
    i = np.arange(n_fine)
    lo = np.where(i % 2 == 0, i // 2 - 1, i // 2)
    w_lo = np.where(i % 2 == 0, 0.25, 0.75)
    hi = lo + 1
    return np.clip(lo, 0, n_coarse - 1), np.clip(hi, 0, n_coarse - 1), w_lo, 1.0 - w_lo


def fill_depth(rgb: np.ndarray, depth: np.ndarray, *, colour_scale: float = COLOUR_SCALE) -> np.ndarray:
    """``depth`` (H x W, metres, 0 = none) with every 0 filled from the measured pixels, guided
    by ``rgb`` (H x W x 3 uint8; see the module docstring). Returns float32; measured pixels keep
    their value (as float32). ``colour_scale=inf`` is the plain push-pull.

    Raises
    ------
    ValueError
        No measured pixel, or shapes that differ.
    """
    depth = np.asarray(depth)
    rgb = np.asarray(rgb)
    if rgb.shape[:2] != depth.shape or rgb.ndim != 3:
        raise ValueError(f"the guide is {rgb.shape}, the depth {depth.shape}: an H x W x 3 image of the depth's size")
    valid = depth > 0
    if valid.all():
        return depth.astype(np.float32)
    if not valid.any():
        raise ValueError("the depth map has no measured pixel to fill from")
    weight = valid.astype(np.float64)
    levels = [(np.where(valid, depth, 0).astype(np.float64), weight, rgb.astype(np.float64))]
    while max(levels[-1][0].shape) > 1 and (levels[-1][1] < 1).any():  # to 1 x 1: no block left empty
        d, w, g = levels[-1]
        wd, ww = _blocks(d * w), _blocks(w)
        wg, gg = _blocks(g * w[..., None]), _blocks(g)
        total = ((ww[0] + ww[1]) + ww[2]) + ww[3]
        safe = np.where(total > 0, total, 1.0)
        d_next = np.where(total > 0, (((wd[0] + wd[1]) + wd[2]) + wd[3]) / safe, 0.0)
        g_mean = (((gg[0] + gg[1]) + gg[2]) + gg[3]) / 4.0  # a block without depth: its plain colour
        g_next = np.where((total > 0)[..., None], (((wg[0] + wg[1]) + wg[2]) + wg[3]) / safe[..., None], g_mean)
        levels.append((d_next, np.minimum(total, 1.0), g_next))
    inv_s2 = 0.0 if not np.isfinite(colour_scale) else 1.0 / (colour_scale * colour_scale)
    d_up = levels[-1][0]  # the coarsest level: every block has depth (or it is 1 x 1)
    for level in range(len(levels) - 2, -1, -1):
        d, w, g = levels[level]
        g_coarse = levels[level + 1][2]
        ylo, yhi, wylo, wyhi = _parents(d.shape[0], d_up.shape[0])
        xlo, xhi, wxlo, wxhi = _parents(d.shape[1], d_up.shape[1])
        num = np.zeros(d.shape)
        den = np.zeros(d.shape)
        for ys, wy in ((ylo, wylo), (yhi, wyhi)):
            for xs, wx in ((xlo, wxlo), (xhi, wxhi)):
                diff = g - g_coarse[ys][:, xs]
                dist2 = ((diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]) + diff[..., 2] * diff[..., 2])
                k = np.outer(wy, wx) / (1.0 + dist2 * inv_s2)
                num += k * d_up[ys][:, xs]
                den += k
        pulled = num / den
        d_up = w * d + (1.0 - w) * pulled
    out = np.where(valid, depth, d_up)
    return out.astype(np.float32)
