"""Scores with exact, documented definitions (see ``docs/metrics.md``).

Pure numpy/OpenCV; never imports torch.
"""

from hazebench.metrics.depth import (
    AGGREGATIONS,
    DepthMetrics,
    depth_metrics,
    median_scale,
    median_scale_factor,
)
from hazebench.metrics.image import FLAVOURS, SSIMFlavour, psnr, ssim, ssim_map
from hazebench.metrics.records import aggregate_depth_metrics

__all__ = [
    "AGGREGATIONS",
    "DepthMetrics",
    "FLAVOURS",
    "SSIMFlavour",
    "aggregate_depth_metrics",
    "depth_metrics",
    "median_scale",
    "median_scale_factor",
    "psnr",
    "ssim",
    "ssim_map",
]
