"""How much a set of clear RGB-D frames looks like real indoor photographs, as haze sees them.

SSIM's response to haze, and whether a prior such as the dark channel has anything to hold on
to, follow a few statistics of the clear image: how much local contrast it has (SSIM's
contrast-structure term stays near 1 where the local variance is far below C2 = 0.03^2), how
dark and how saturated it is, and how its depth is laid out (t = exp(-beta d / max d)).
:func:`frame_statistics` measures them on one frame, :func:`hazy_input_ssim` hazes frames
with a protocol's haze and scores the hazy input as the ``hazy`` baseline is scored, and
:func:`reference_frames` reads the real indoor frames of the ``shared/data`` folder that every
rendered source is judged against (``hazebench realism``, ``benchmarks/realism.py``).

Every statistic is computed at 512 x 512 (the protocols' input size), on the image brought
there with bilinear interpolation, in [0, 1]:

- ``local_std_mean`` / ``local_std_median``: standard deviation in an 11 x 11 Gaussian window
  (sigma 1.5, SSIM's window), per channel; mean and median over pixels and channels;
- ``low_contrast_share``: share of those (pixel, channel) values below 0.03 = sqrt(C2);
- ``gradient_mean``: mean Sobel gradient magnitude of the BT.601 luma (3 x 3 Sobel / 8, so a
  ramp of slope s per pixel gives s);
- ``intensity_mean``: mean over pixels and channels;
- ``saturation_mean``: mean HSV saturation, (max - min) / max per pixel (0 where max = 0);
- ``dark_channel_mean`` / ``dark_share``: He et al.'s dark channel (minimum over the channels,
  then over a 15 x 15 patch), its mean and the share of pixels below 0.1;
- ``depth_mean_over_max``: mean over max of the measured (> 0) depth, at native resolution.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from hazebench import physics
from hazebench.dataset import resize_unit
from hazebench.metrics.image import ssim

__all__ = [
    "STATISTICS", "STATISTIC_LABELS", "RealFrame", "frame_statistics", "hazy_input_ssim",
    "reference_frames", "trim_black_border", "summarise", "haze_draws",
]

SIZE = (512, 512)
STATISTIC_LABELS = {
    "local_std_mean": "local std (11 x 11 Gaussian, sigma 1.5), mean",
    "local_std_median": "local std, median",
    "low_contrast_share": "share of local std < 0.03 (= sqrt(C2))",
    "gradient_mean": "mean Sobel gradient magnitude (luma)",
    "intensity_mean": "mean intensity",
    "saturation_mean": "mean HSV saturation",
    "dark_channel_mean": "dark channel (15 x 15), mean",
    "dark_share": "share of dark channel < 0.1",
    "depth_mean_over_max": "mean depth / max depth",
}
STATISTICS = tuple(STATISTIC_LABELS)
_C2_STD = 0.03
_DARK = 0.1


def _unit(rgb: np.ndarray) -> np.ndarray:
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be H x W x 3 uint8, got shape {rgb.shape} and dtype {rgb.dtype}")
    x = rgb.astype(np.float32) / np.float32(255)
    return resize_unit(x, SIZE, cv2.INTER_LINEAR)


def frame_statistics(rgb: np.ndarray, depth: np.ndarray | None = None) -> dict[str, float]:
    """The statistics of the module docstring for one clear frame.

    Parameters
    ----------
    rgb : (H, W, 3) uint8
        The clear image, RGB order.
    depth : (H, W) float array of metres, optional
        0 marks a missing measurement. Without it ``depth_mean_over_max`` is NaN.

    Returns
    -------
    dict
        Statistic name -> value, in the order of :data:`STATISTICS`.
    """
    x = _unit(rgb)
    mu = cv2.GaussianBlur(x, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)
    mu2 = cv2.GaussianBlur(x * x, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)
    local_std = np.sqrt(np.maximum(mu2 - mu * mu, 0.0, dtype=np.float32))[5:-5, 5:-5]  # SSIM's valid part
    luma = x @ np.array([0.299, 0.587, 0.114], np.float32)
    gx = cv2.Sobel(luma, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REFLECT) / 8
    gy = cv2.Sobel(luma, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REFLECT) / 8
    hi = np.maximum(np.maximum(x[..., 0], x[..., 1]), x[..., 2])
    lo = np.minimum(np.minimum(x[..., 0], x[..., 1]), x[..., 2])
    saturation = np.divide(hi - lo, hi, out=np.zeros_like(hi), where=hi > 0)
    dark = cv2.erode(lo, np.ones((15, 15), np.uint8), borderType=cv2.BORDER_REPLICATE)
    ratio = float("nan")
    if depth is not None:
        d = np.asarray(depth, np.float64)
        if d.shape != rgb.shape[:2]:
            raise ValueError(f"depth must be {rgb.shape[:2]} like the image, got shape {d.shape}")
        measured = d[d > 0]
        if measured.size:
            ratio = float(measured.mean() / measured.max())
    return {
        "local_std_mean": float(local_std.mean(dtype=np.float64)),
        "local_std_median": float(np.median(local_std)),
        "low_contrast_share": float((local_std < _C2_STD).mean()),
        "gradient_mean": float(np.sqrt(gx * gx + gy * gy).mean(dtype=np.float64)),
        "intensity_mean": float(x.mean(dtype=np.float64)),
        "saturation_mean": float(saturation.mean(dtype=np.float64)),
        "dark_channel_mean": float(dark.mean(dtype=np.float64)),
        "dark_share": float((dark < _DARK).mean()),
        "depth_mean_over_max": ratio,
    }


def haze_draws(protocol, n: int) -> list[tuple[np.ndarray, float]]:
    """``n`` (airlight, beta) pairs from ``protocol``'s haze distribution: those of its tuples
    ``(i, 0)`` for ``i < n`` (:func:`hazebench.generate.draw_parameters`). Every frame hazed by
    :func:`hazy_input_ssim` meets all of them, so two sets of frames meet the same haze."""
    from hazebench.generate import draw_parameters

    if n < 1:
        raise ValueError(f"the number of haze draws must be >= 1, got {n}")
    return [draw_parameters(protocol, i, 0) for i in range(n)]


def hazy_input_ssim(frames: Iterable[tuple[np.ndarray, np.ndarray]], protocol, *, draws: int = 10) -> np.ndarray:
    """SSIM of the hazy input against the clear image, for each frame under each of the same
    ``draws`` haze draws (:func:`haze_draws`).

    The haze is made as ``generate`` makes it (8-bit, at the frame's resolution), then scored
    as the ``hazy`` baseline is: both images brought to the protocol's ``image_score_size``
    with its ``image_resize`` and compared with its SSIM flavour. Depth must be dense: a
    missing pixel would be left clear.

    Returns
    -------
    numpy.ndarray
        (n_frames, draws) SSIM values.
    """
    from hazebench.harness import _resize

    params = haze_draws(protocol, draws)
    sc = protocol.scoring
    out = []
    for k, (rgb, depth) in enumerate(frames):
        if not np.all(np.asarray(depth) > 0):
            raise ValueError(f"frame {k}: depth has missing pixels; hazy-input SSIM needs dense depth")
        clear = _resize(rgb.astype(np.float32) / np.float32(255), sc.image_score_size, sc.image_resize)
        row = []
        for air, beta in params:
            hazy8, _ = physics.quantised_haze(rgb, depth, airlight=air, beta=beta)
            hazy = _resize(hazy8.astype(np.float32) / np.float32(255), sc.image_score_size, sc.image_resize)
            row.append(ssim(hazy, clear, data_range=1.0, flavour=sc.ssim_flavour))
        out.append(row)
    return np.asarray(out, np.float64).reshape(-1, draws)


def summarise(stats: Sequence[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Per statistic: mean, min, max, median and count over frames (NaNs left out)."""
    out = {}
    for name in STATISTICS:
        v = np.array([s[name] for s in stats], np.float64)
        v = v[np.isfinite(v)]
        if v.size == 0:
            out[name] = {"mean": float("nan"), "min": float("nan"), "max": float("nan"), "median": float("nan"), "n": 0}
        else:
            out[name] = {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max()),
                         "median": float(np.median(v)), "n": int(v.size)}
    return out


# -- the real reference frames -----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RealFrame:
    """One real indoor frame: its file, the RGB image and the depth (metres, 0 = missing) where
    there is one; ``dense`` says whether the depth has no holes (in-painted)."""

    name: str
    rgb: np.ndarray
    depth: np.ndarray | None
    dense: bool


# depth encodings named in the file names (shared/data/SOURCES.md): metres = value / scale
_DEPTH_UNITS = (("_0.1mm", 10000.0), ("_div5000", 5000.0), ("_mm", 1000.0), ("_f32_m", 1.0))


def _depth_scale(name: str) -> float:
    for tag, scale in _DEPTH_UNITS:
        if tag in name:
            return scale
    raise ValueError(f"{name}: no depth unit in the file name (one of {[t for t, _ in _DEPTH_UNITS]})")


def _read_rgb(path: Path) -> np.ndarray:
    if path.suffix == ".npy":
        rgb = np.load(path, allow_pickle=False)
    else:
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"{path}: not a readable image")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"{path}: expected an H x W x 3 uint8 image, got {rgb.shape} {rgb.dtype}")
    return rgb


def _read_depth(path: Path) -> np.ndarray:
    if path.suffix == ".npy":
        raw = np.load(path, allow_pickle=False)
    else:
        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise ValueError(f"{path}: not a readable depth image")
    return (raw.astype(np.float64) / _depth_scale(path.name)).astype(np.float32)


def _depth_for(rgb_path: Path) -> Path | None:
    """The depth file beside an RGB file in the shared layout: ``X_rgb*`` -> ``X_depth*``
    (``metric3d_rgb_N`` -> ``metric3d_sync_depth_N``); in-painted depth before raw."""
    stem = rgb_path.name
    m = re.match(r"(.*?)_rgb(.*)\.(png|jpg|npy)$", stem)
    if not m:
        return None
    prefix, rest = m.group(1), m.group(2)
    cands = sorted(rgb_path.parent.glob(f"{prefix}_depth*")) + sorted(rgb_path.parent.glob(f"{prefix}_sync_depth{rest}_*"))
    cands = [c for c in cands if c.suffix in (".png", ".npy")]
    cands.sort(key=lambda p: ("filled" not in p.name, p.suffix != ".npy", p.name))
    return cands[0] if cands else None


def trim_black_border(rgb: np.ndarray, depth: np.ndarray | None, *, level: int = 16):
    """Cut the near-black frame some extractors paint around NYU images (BTS blacks 7 pixels):
    whole edge rows and columns whose every value is below ``level``. Returns (rgb, depth)."""
    bright = rgb.max(axis=2) >= level
    rows, cols = np.flatnonzero(bright.mean(axis=1) > 0.05), np.flatnonzero(bright.mean(axis=0) > 0.05)
    if rows.size == 0 or cols.size == 0:
        return rgb, depth
    win = np.s_[rows[0]: rows[-1] + 1, cols[0]: cols[-1] + 1]
    return rgb[win], (depth[win] if depth is not None else None)


def reference_frames(root: str | Path) -> Iterator[RealFrame]:
    """The real indoor frames of a ``shared/data`` folder (see its ``SOURCES.md``): every RGB
    frame under ``nyu/`` (labeled, raw and sync NYU frames) with its depth where there is one,
    and the SOTS-indoor ground-truth images under ``synthetic_pairs/sots_indoor/gt`` (no depth).
    Near-black extraction borders are trimmed. Raises ``FileNotFoundError`` when none is found."""
    root = Path(root)
    rgbs = sorted(p for p in (root / "nyu").rglob("*") if re.search(r"_rgb[^/]*\.(png|jpg|npy)$", p.name))
    rgbs += sorted((root / "synthetic_pairs" / "sots_indoor" / "gt").glob("*.png"))
    if not rgbs:
        raise FileNotFoundError(f"no real indoor frames under {root} (expected nyu/**/*_rgb* and "
                                "synthetic_pairs/sots_indoor/gt/*.png, as in shared/data)")
    for p in rgbs:
        rgb = _read_rgb(p)
        dpath = _depth_for(p) if p.parent.name != "gt" else None
        depth = _read_depth(dpath) if dpath is not None else None
        if depth is not None and depth.shape != rgb.shape[:2]:
            raise ValueError(f"{dpath}: depth {depth.shape} does not match {p.name} {rgb.shape[:2]}")
        rgb, depth = trim_black_border(rgb, depth)
        yield RealFrame(str(p.relative_to(root)), rgb, depth, depth is not None and bool(np.all(depth > 0)))
