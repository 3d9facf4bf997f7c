"""How depth is scored beyond the protocol: the alignments, evaluation crops and depth cap
that ``evaluate --depth-align/--depth-crop/--depth-cap`` offer, declared once.

The command line, the scorer (:mod:`hazebench.scoring`) and the crop masks
(:func:`hazebench.metrics.depth.crop_mask`) all read the names and bounds here; the module
imports nothing but the standard library, so the CLI reads it without loading numpy or OpenCV.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

__all__ = ["DEPTH_ALIGNMENTS", "DEPTH_CROPS", "EIGEN_NYU", "GARG", "DepthOptions", "ALIGN_HELP", "CROP_HELP"]

DEPTH_ALIGNMENTS = ("auto", "none", "median", "scale-shift")
DEPTH_CROPS = ("none", "eigen", "garg")

# Eigen et al.'s NYU crop as BTS, AdaBins and ZoeDepth write it, at the 480 x 640 frame:
# eval_mask[45:471, 41:601] = 1 (isl-org/ZoeDepth zoedepth/utils/misc.py, compute_metrics):
# (first row, end row, frame height), (first column, end column, frame width)
EIGEN_NYU = ((45, 471, 480), (41, 601, 640))
# Garg et al.'s KITTI crop, fractions of the frame: eval_mask[int(0.40810811 h):int(0.99189189 h),
# int(0.03594771 w):int(0.96405229 w)] (the same file; monodepth2's evaluate_depth.py, BTS, AdaBins)
GARG = ((0.40810811, 0.99189189), (0.03594771, 0.96405229))

ALIGN_HELP = ("Depth alignment before scoring: auto = metric depth as it is, depth up to scale median-scaled, "
              "relative disparity by least-squares scale and shift in disparity; or one of them for every prediction.")
CROP_HELP = (f"Score depth inside an evaluation crop: eigen = NYU [{EIGEN_NYU[0][0]}:{EIGEN_NYU[0][1]}, "
             f"{EIGEN_NYU[1][0]}:{EIGEN_NYU[1][1]}] at {EIGEN_NYU[0][2]} x {EIGEN_NYU[1][2]}, "
             "garg = KITTI's fractions.")


@dataclasses.dataclass(frozen=True)
class DepthOptions:
    """How depth is scored beyond the protocol: alignment, evaluation crop and depth cap.

    Attributes
    ----------
    align : {"auto", "none", "median", "scale-shift"}
        ``"auto"`` (default): each prediction as it says, metric depth as it is, a scale-free
        depth (``depth_scale_free``) median-scaled, a relative disparity (``disparity``) by
        scale and shift. ``"none"``: as predicted (a scale-free depth or a disparity cannot be
        scored so). ``"median"``: every depth median-scaled, metric ones too (a disparity
        cannot be). ``"scale-shift"``: every prediction aligned by least squares in disparity
        (:func:`hazebench.metrics.depth.scale_shift_align`), a depth first inverted as
        ``1 / max(depth, min_depth)``, as Ranftl et al. align every method they compare.
    crop : {"none", "eigen", "garg"}
        Ground-truth pixels outside the crop (:func:`hazebench.metrics.depth.crop_mask`, at
        ``depth_score_size``) count as missing: neither fitted nor scored.
    cap : float, optional
        Metres: the scored depth is ``min(depth, cap)`` after alignment (for scale-shift, the
        aligned disparity clamped at ``1 / cap`` before it is inverted, as Ranftl et al.); the
        ground truth's valid range stays the protocol's ``depth_range``. None (default): no cap
        beyond that range's upper end, to which the metrics clip every prediction anyway.
    """

    align: str = "auto"
    crop: str = "none"
    cap: float | None = None

    def __post_init__(self):
        if self.align not in DEPTH_ALIGNMENTS:
            raise ValueError(f"unknown depth alignment {self.align!r}; valid: {', '.join(map(repr, DEPTH_ALIGNMENTS))}")
        if self.crop not in DEPTH_CROPS:
            raise ValueError(f"unknown depth crop {self.crop!r}; valid: {', '.join(map(repr, DEPTH_CROPS))}")
        if self.cap is not None:
            cap = self.cap
            if isinstance(cap, bool) or not isinstance(cap, int | float) or not (math.isfinite(cap) and cap > 0):
                raise ValueError(f"the depth cap must be a positive number of metres, got {cap!r}")
            object.__setattr__(self, "cap", float(cap))

    def as_dict(self) -> dict[str, Any]:
        """``{"align", "crop", "cap"}``, as run records hold them."""
        return {"align": self.align, "crop": self.crop, "cap": self.cap}

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> DepthOptions:
        """The options a run record holds (``depth_scoring``); the defaults for a record written
        before they existed."""
        return cls(**(d or {}))

    def tag(self) -> str:
        """What names a results folder with these options: ``""`` for the defaults, else e.g.
        ``"_align-scale-shift_crop-eigen_cap10"``."""
        return ((f"_align-{self.align}" if self.align != "auto" else "")
                + (f"_crop-{self.crop}" if self.crop != "none" else "")
                + (f"_cap{self.cap:g}" if self.cap is not None else ""))

    def describe(self) -> str:
        """The crop and cap in words, ``""`` for none: ``"crop eigen, cap 10 m"``."""
        return ", ".join(([f"crop {self.crop}"] if self.crop != "none" else [])
                         + ([f"cap {self.cap:g} m"] if self.cap is not None else []))

    def alignment(self, pred) -> str:
        """How a checked prediction's depth is aligned: ``"none"``, ``"median"`` or
        ``"scale-shift"``.

        Raises
        ------
        ValueError
            An alignment the prediction cannot be scored with (``none`` for a scale-free depth
            or a disparity, ``median`` for a disparity).
        """
        if pred.disparity is not None:
            if self.align in ("auto", "scale-shift"):
                return "scale-shift"
            raise ValueError(f"a relative disparity is known only up to scale and shift: it is scored with depth "
                             f"alignment 'scale-shift' (or 'auto'), not {self.align!r}")
        if self.align == "auto":
            return "median" if pred.depth_scale_free else "none"
        if self.align == "none" and pred.depth_scale_free:
            raise ValueError("a depth known only up to scale cannot be scored with depth alignment 'none': "
                             "use 'median', 'scale-shift' or 'auto'")
        return self.align
