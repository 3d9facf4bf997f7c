"""``cap``: Zhu, Mai and Shao's colour attenuation prior (IEEE TIP 2015).

The scene depth is modelled linearly in HSV value ``v`` and saturation ``s`` with the
published coefficients, ``d = 0.121779 + 0.959710 v - 0.780245 s`` (the paper's theta0..2,
fitted on 500 training images; its noise term is left out). Then, as the paper:

- a 15 x 15 minimum filter on ``d`` against white objects, then guided-filter refinement
  (grey guide). The paper gives no radius or eps; radius 60 is DCP's (a window wider than
  the 15-pixel min filter, so its blocks vanish), and eps 1e-3 rather than DCP's 1e-4 since
  ``d`` varies over a wider range than a transmission map and needs less edge fidelity;
- ``t = exp(-beta d)`` with beta = 1;
- airlight: among the 0.1 % farthest pixels (largest ``d``), the input pixel of highest
  intensity;
- ``J = (I - A) / min(max(t, 0.1), 0.9) + A``, clipped to [0, 1] (the paper bounds t to
  [0.1, 0.9]).

Depth is ``d`` (in units of 1 / beta: scale-free), floored at 1e-3 so it stays positive.
"""

from __future__ import annotations

import cv2
import numpy as np

from hazebench.baselines.dcp import PriorModel, PriorResult, brightest_airlight, check_params
from hazebench.baselines.guided_filter import guided_filter

THETA = (0.121779, 0.959710, -0.780245)


def colour_attenuation_prior(
    hazy: np.ndarray, *, patch: int = 15, beta: float = 1.0, top: float = 0.001, radius: int = 60, eps: float = 1e-3
) -> PriorResult:
    """Dehaze an H x W x 3 float image in [0, 1] with the colour attenuation prior. Parameters
    out of range raise ``ValueError`` naming them."""
    check_params("cap", patch=(patch, 0, 1001), beta=(beta, 0.0, 100.0), top=(top, 0.0, 1.0),
                 radius=(radius, 0, 10_000), eps=(eps, 0.0, 1e6))
    img = np.ascontiguousarray(hazy, dtype=np.float32)
    v = np.maximum(np.maximum(img[..., 0], img[..., 1]), img[..., 2])
    lo = np.minimum(np.minimum(img[..., 0], img[..., 1]), img[..., 2])
    s = np.where(v > 0, (v - lo) / np.maximum(v, np.float32(1e-6)), np.float32(0.0))
    d = np.float32(THETA[0]) + np.float32(THETA[1]) * v + np.float32(THETA[2]) * s
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (patch, patch))
    d_min = cv2.erode(d, kernel, borderType=cv2.BORDER_REPLICATE)
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    d_ref = np.maximum(guided_filter(grey, d_min, radius=radius, eps=eps), np.float32(1e-3))
    t = np.clip(np.exp(-np.float32(beta) * d_ref), 0.0, 1.0)
    a = brightest_airlight(img, d_ref, top)
    t_bounded = np.clip(t, np.float32(0.1), np.float32(0.9))
    dehazed = np.clip((img - a) / t_bounded[..., None] + a, 0.0, 1.0)
    return PriorResult(dehazed, t, a, d_ref)


class ColourAttenuationPrior(PriorModel):
    """Zhu et al.'s colour attenuation prior; all four outputs, depth up to scale."""

    name = "cap"
    method = staticmethod(colour_attenuation_prior)
