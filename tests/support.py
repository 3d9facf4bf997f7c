"""Test support: tolerances and the real NYU frames in ../shared/data, read in place (never copied)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("HAZEBENCH_SHARED_DATA", REPO.parent / "shared" / "data"))
NYU_DENSE = SHARED_DATA / "nyu" / "labeled_dense"

# Tolerances, in one place.
# float64 SSIM against skimage's float64 SSIM: the same sums in another order.
TOL_SSIM_F64 = 1e-6  # the bar; we reach ~1e-15 and check that too
TOL_SSIM_F64_TIGHT = 1e-12
# float32 SSIM (OpenCV filters in float32) against skimage in float64: rounding of ~1e-7
# per value averages out in the mean; the map itself carries ~1e-5 of float32 noise.
TOL_SSIM_F32_MEAN = 2e-6
TOL_SSIM_F32_MAP = 2e-4
# float32 haze and depth against float64 formulas: a few ulps of values <= 1 (haze) or
# relative for depth.
TOL_F32 = 2e-6


def require_shared() -> Path:
    if not NYU_DENSE.is_dir():
        if os.environ.get("HAZEBENCH_REQUIRE_DATA"):  # CI sets it: a missing folder is a failure there
            pytest.fail(f"HAZEBENCH_REQUIRE_DATA is set but {NYU_DENSE} does not exist")
        pytest.skip(
            f"real NYU frames not found at {NYU_DENSE} (the ../shared/data folder beside the "
            "repository; set HAZEBENCH_SHARED_DATA to point elsewhere)"
        )
    return NYU_DENSE


def load_nyu_frame(index: int) -> tuple[np.ndarray, np.ndarray]:
    """Labeled frame ``index`` (1-based, as in SOURCES.md): RGB uint8 H x W x 3, depth float32 metres."""
    folder = require_shared()
    stem = f"nyu_{index:04d}"
    npy_rgb = folder / f"{stem}_rgb_hwc_u8.npy"
    if npy_rgb.exists():
        rgb = np.load(npy_rgb)
        depth = np.load(folder / f"{stem}_depth_filled_f32_m.npy")
    else:
        bgr = cv2.imread(str(folder / f"{stem}_rgb.png"), cv2.IMREAD_COLOR)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        raw = cv2.imread(str(folder / f"{stem}_depth_filled_u16_0.1mm.png"), cv2.IMREAD_UNCHANGED)
        depth = raw.astype(np.float32) / 10000.0  # SOURCES.md: _0.1mm = metres * 10000
    return rgb, depth.astype(np.float32)


# Frames with both RGB and in-painted depth (SOURCES.md "Caveats").
NYU_FRAMES = [1, 4, 70, 73]
