"""He, Sun and Tang's guided filter (ECCV 2010 / TPAMI 2013), grey guide, O(1) box filters."""

from __future__ import annotations

import cv2
import numpy as np


def box_mean(img: np.ndarray, radius: int) -> np.ndarray:
    """Mean over the (2r + 1)^2 window, counting only pixels inside the image near borders,
    as He's reference code does (``boxfilter(I) ./ boxfilter(ones)``)."""
    k = (2 * radius + 1, 2 * radius + 1)
    sums = cv2.boxFilter(img, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    ones = np.ones(img.shape[:2], img.dtype)
    counts = cv2.boxFilter(ones, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    return sums / (counts if img.ndim == 2 else counts[..., None])


def guided_filter(guide: np.ndarray, src: np.ndarray, *, radius: int, eps: float) -> np.ndarray:
    r"""Edge-preserving smoothing of ``src`` steered by the grey ``guide`` (both H x W float32).

    .. math:: q = \bar a\, I + \bar b, \quad a = \frac{\mathrm{cov}(I, p)}{\mathrm{var}(I) + \epsilon},
              \quad b = \bar p - a \bar I

    with every bar a box mean of radius ``radius``.
    """
    guide = guide.astype(np.float32, copy=False)
    src = src.astype(np.float32, copy=False)
    mean_i = box_mean(guide, radius)
    mean_p = box_mean(src, radius)
    var_i = box_mean(guide * guide, radius) - mean_i * mean_i
    cov_ip = box_mean(guide * src, radius) - mean_i * mean_p
    a = cov_ip / (var_i + np.float32(eps))
    b = mean_p - a * mean_i
    return box_mean(a, radius) * guide + box_mean(b, radius)
