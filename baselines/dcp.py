"""``dcp``: He, Sun and Tang's dark channel prior (CVPR 2009, TPAMI 2011).

Parameter choices, where public implementations differ (docs/references.md, section 6):

- dark channel: the minimum over colour channels, then over a 15 x 15 square patch (the
  paper's size), with ``cv2.erode`` as the min filter; borders replicate the edge.
- airlight: among the brightest 0.1 % of dark-channel pixels, the input pixel of highest
  intensity (mean of R, G, B), as the paper describes. Some code averages those pixels or
  takes a per-channel maximum instead, which gives a greyer, brighter airlight. Ties (common:
  8-bit input, min filters) go to the first pixels in row-major order, both at the 0.1 %
  boundary and for the brightest (:func:`brightest_airlight`), so every machine picks the same.
- transmission: ``t = 1 - omega * dark_channel(I / A)`` with omega = 0.95 (the paper's value,
  keeping a little haze for depth perception); each channel of A is floored at 1e-3 for the
  division, so a black airlight channel cannot divide by zero.
- refinement: the guided filter (He et al. 2013, which replaced the paper's soft matting),
  grey guide (ITU-R 601 luma), radius 60, eps 1e-4, the settings of the widely used code;
  the result is clipped to [0, 1].
- recovery: ``J = (I - A) / max(t, t0) + A`` with t0 = 0.1, clipped to [0, 1].
- depth: ``-ln(max(t, t0))``, known only up to the unknown scale beta (scale-free).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from hazebench.baselines.guided_filter import guided_filter
from hazebench.models import Model, Prediction


@dataclasses.dataclass(frozen=True)
class PriorResult:
    """What a classical prior estimates: the dehazed image, transmission, airlight (3,) and
    depth known only up to scale."""

    dehazed: np.ndarray
    transmission: np.ndarray
    airlight: np.ndarray
    depth: np.ndarray


@dataclasses.dataclass(frozen=True)
class DCPResult(PriorResult):
    dark_channel: np.ndarray


def check_params(method: str, **ranges) -> None:
    """Refuse a prior's parameter outside its range, naming it: ``name=(value, low, high)``
    means low < value <= high; an int low means a whole number >= low + 1."""
    for name, (value, lo, hi) in ranges.items():
        if isinstance(lo, int) and not isinstance(lo, bool):
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or not lo < value <= hi:
                raise ValueError(f"{method}: {name} must be a whole number in [{lo + 1}, {hi}], got {value!r}")
        elif not (isinstance(value, int | float | np.floating) and lo < float(value) <= hi):
            raise ValueError(f"{method}: {name} must lie in ({lo}, {hi}], got {value!r}")


def dark_channel(img: np.ndarray, patch: int = 15) -> np.ndarray:
    """min over a ``patch`` x ``patch`` square of the min over channels; (H, W) float32."""
    # the minimum of the three planes is ~25x faster than img.min(axis=2) (docs/references.md, section 7)
    r, g, b = cv2.split(img)
    m = cv2.min(cv2.min(r, g), b)
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (patch, patch))
    return cv2.erode(m, kernel, borderType=cv2.BORDER_REPLICATE)


def brightest_airlight(img: np.ndarray, score: np.ndarray, top: float) -> np.ndarray:
    """The airlight: among the ``top`` fraction of pixels with the highest ``score``, the input
    pixel of highest intensity. Returns (3,) float32.

    Ties are broken by a stated rule, not by the selection algorithm (NumPy's partition takes
    a SIMD path chosen by the CPU, and each orders equal scores its own way; 8-bit images and
    min filters make such ties the rule at the boundary): the candidates are the ``n`` pixels
    of highest score, where the ``n``-th highest score is shared, its first pixels in row-major
    order; among them, the pixel of highest ``R + G + B`` (summed in float64, exactly),
    equal sums going to the first in row-major order. So the airlight is the same on every
    machine."""
    flat = score.reshape(-1)
    n = max(1, int(round(top * flat.size)))
    kth = np.partition(flat, flat.size - n)[flat.size - n]  # the n-th highest score: one value, however found
    above = np.flatnonzero(flat > kth)
    ties = np.flatnonzero(flat == kth)[: n - above.size]
    candidates = np.sort(np.concatenate([above, ties]))
    pixels = img.reshape(-1, 3)[candidates].astype(np.float64)
    intensity = pixels[:, 0] + pixels[:, 1] + pixels[:, 2]
    return img.reshape(-1, 3)[candidates[int(np.argmax(intensity))]].astype(np.float32)


def dark_channel_prior(
    hazy: np.ndarray,
    *,
    patch: int = 15,
    omega: float = 0.95,
    top: float = 0.001,
    t0: float = 0.1,
    radius: int = 60,
    eps: float = 1e-4,
) -> DCPResult:
    """Dehaze an H x W x 3 float image in [0, 1] with the dark channel prior (see the module
    docstring for every parameter's meaning and choice). Parameters out of range raise
    ``ValueError`` naming them."""
    check_params("dcp", patch=(patch, 0, 1001), omega=(omega, 0.0, 1.0), top=(top, 0.0, 1.0), t0=(t0, 0.0, 1.0),
                 radius=(radius, 0, 10_000), eps=(eps, 0.0, 1e6))
    img = np.ascontiguousarray(hazy, dtype=np.float32)
    dark = dark_channel(img, patch)
    a = brightest_airlight(img, dark, top)
    inv_a = [float(1.0 / max(float(v), 1e-3)) for v in a]
    normalised = cv2.multiply(img, (*inv_a, 0.0))  # per-channel scalar
    t_raw = 1.0 - np.float32(omega) * dark_channel(normalised, patch)
    grey = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    t = np.clip(guided_filter(grey, t_raw, radius=radius, eps=eps), 0.0, 1.0)
    t_bounded = np.maximum(t, np.float32(t0))
    inv_t = np.float32(1.0) / t_bounded
    a4 = (float(a[0]), float(a[1]), float(a[2]), 0.0)  # cv2 scalars need all channels spelled out
    dehazed = cv2.add(cv2.multiply(cv2.subtract(img, a4), cv2.merge([inv_t, inv_t, inv_t])), a4)
    np.clip(dehazed, 0.0, 1.0, out=dehazed)
    depth = -np.log(t_bounded)
    return DCPResult(dehazed, t, a, depth, dark)


class PriorModel(Model):
    """A classical prior as a model: ``method(hazy, **params)`` returns dehazed, transmission,
    airlight and scale-free depth."""

    outputs = ("dehazed", "transmission", "airlight", "depth")
    depth_scale_free = True

    @staticmethod
    def method(hazy: np.ndarray, **params):  # pragma: no cover - set by subclasses
        raise NotImplementedError

    def __init__(self, **params):
        self.params = params
        self.method(np.full((16, 16, 3), 0.5, np.float32), **params)  # reject bad parameters now

    def predict(self, hazy: np.ndarray) -> Prediction:
        r = self.method(hazy, **self.params)
        return Prediction(dehazed=r.dehazed, transmission=r.transmission, airlight=r.airlight, depth=r.depth,
                          depth_scale_free=True)


class DarkChannelPrior(PriorModel):
    """He et al.'s dark channel prior; predicts all four outputs, depth up to scale."""

    name = "dcp"
    method = staticmethod(dark_channel_prior)
