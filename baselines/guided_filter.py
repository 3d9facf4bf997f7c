"""He, Sun and Tang's guided filter (ECCV 2010 / TPAMI 2013), grey guide, O(1) box filters."""

from __future__ import annotations

import cv2
import numpy as np


def _inverse_counts(shape: tuple[int, int], radius: int) -> np.ndarray:
    """1 / (number of window pixels inside the image), which factorises into rows x columns."""
    def counts(n):
        i = np.arange(n)
        return (np.minimum(i + radius, n - 1) - np.maximum(i - radius, 0) + 1).astype(np.float32)

    return np.float32(1.0) / np.outer(counts(shape[0]), counts(shape[1]))


def box_mean(img: np.ndarray, radius: int, inv_counts: np.ndarray | None = None) -> np.ndarray:
    """Mean over the (2r + 1)^2 window, counting only pixels inside the image near borders,
    as He's reference code does (``boxfilter(I) ./ boxfilter(ones)``)."""
    k = (2 * radius + 1, 2 * radius + 1)
    sums = cv2.boxFilter(img, -1, k, normalize=False, borderType=cv2.BORDER_CONSTANT)
    if inv_counts is None:
        inv_counts = _inverse_counts(img.shape[:2], radius)
    return sums * (inv_counts if img.ndim == 2 else inv_counts[..., None])


def guided_filter(guide: np.ndarray, src: np.ndarray, *, radius: int, eps: float) -> np.ndarray:
    r"""Edge-preserving smoothing of ``src`` steered by the grey ``guide`` (both H x W float32).

    .. math:: q = \bar a\, I + \bar b, \quad a = \frac{\mathrm{cov}(I, p)}{\mathrm{var}(I) + \epsilon},
              \quad b = \bar p - a \bar I

    with every bar a box mean of radius ``radius``.
    """
    guide = guide.astype(np.float32, copy=False)
    src = src.astype(np.float32, copy=False)
    inv = _inverse_counts(guide.shape, radius)
    mean_i = box_mean(guide, radius, inv)
    mean_p = box_mean(src, radius, inv)
    var_i = box_mean(cv2.multiply(guide, guide), radius, inv) - cv2.multiply(mean_i, mean_i)
    cov_ip = box_mean(cv2.multiply(guide, src), radius, inv) - cv2.multiply(mean_i, mean_p)
    a = cov_ip / (var_i + np.float32(eps))
    b = mean_p - cv2.multiply(a, mean_i)
    return cv2.add(cv2.multiply(box_mean(a, radius, inv), guide), box_mean(b, radius, inv))
