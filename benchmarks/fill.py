"""How well the haze's depth fill guesses depth it is not given, on real NYU frames.

    python benchmarks/fill.py [--reference ../shared/data]      (needs the test extra: scipy)

The NYU labeled frames of ``../shared/data`` with dense (in-painted) depth are the truth. Holes
are punched into them four ways, and each fill's error is measured on the punched pixels only:

- **Kinect holes**: frames #1 and #4, the pixels where their own raw Kinect depth has none
  (the holes NYU's colourisation in-painting filled; what a real sensor leaves);
- **blobs**: 40 discs of radius 5-30 pixels per frame (occlusions, dark or shiny surfaces);
- **sparse**: 16 % of the pixels kept at random (KITTI's annotated maps keep about that);
- **rows**: every 4th row, half its pixels (a LiDAR's scan lines).

Fills compared: hazebench's guided push-pull (:func:`hazebench.fill.fill_depth`), the same
without colour guidance (``colour_scale=inf``), and nearest-neighbour filling (each hole takes
its nearest measured pixel, ``scipy.ndimage.distance_transform_edt``), the obvious
alternative. Prints RMSE (m), Rel and milliseconds per frame; the fixed seed makes the holes
the same every run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from hazebench import realism
from hazebench.fill import fill_depth
from hazebench.sources.folder import read_depth_file, read_rgb_file


def nearest_fill(depth: np.ndarray) -> np.ndarray:
    missing = depth <= 0
    idx = ndimage.distance_transform_edt(missing, return_distances=False, return_indices=True)
    return depth[tuple(idx)]


def frames(root: Path) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray | None]]:
    """(name, rgb, dense depth, raw depth or None) of every labeled frame with RGB and dense depth."""
    folder = root / "nyu" / "labeled_dense"
    out = []
    for rgb_path in sorted(folder.glob("nyu_*_rgb*")):
        stem = rgb_path.name.split("_rgb")[0]
        dense = sorted(folder.glob(f"{stem}_depth_filled_*"))
        if not dense:
            continue
        pick = next((p for p in dense if p.suffix == ".npy"), dense[0])
        depth = read_depth_file(pick, 10000.0)
        raw = folder / f"{stem}_depth_raw_u16_0.1mm.png"
        out.append((stem, read_rgb_file(rgb_path), depth, read_depth_file(raw, 10000.0) if raw.exists() else None))
    return out


def holes(kind: str, depth: np.ndarray, raw: np.ndarray | None, rng: np.random.Generator) -> np.ndarray | None:
    """The pixels kept (True) for one way of punching holes; None where the frame has no raw depth."""
    h, w = depth.shape
    if kind == "Kinect holes":
        return None if raw is None else raw > 0
    if kind == "blobs":
        keep = np.ones((h, w), bool)
        yy, xx = np.ogrid[:h, :w]
        for _ in range(40):
            y, x, r = rng.integers(0, h), rng.integers(0, w), rng.integers(5, 31)
            keep &= (yy - y) ** 2 + (xx - x) ** 2 > r * r
        return keep
    if kind == "sparse":
        return rng.random((h, w)) < 0.16
    keep = np.zeros((h, w), bool)
    keep[::4] = rng.random((len(range(0, h, 4)), w)) < 0.5
    return keep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=Path, default=realism.default_reference_root())
    args = ap.parse_args()
    found = frames(args.reference)
    fills = {"guided push-pull (hazebench)": fill_depth,
             "push-pull, no colour": lambda rgb, d: fill_depth(rgb, d, colour_scale=np.inf),
             "nearest neighbour": lambda rgb, d: nearest_fill(d)}
    print(f"{len(found)} NYU frames with dense depth: {', '.join(n for n, *_ in found)}")
    print(f"{'holes':<13} {'fill':<30} {'frames':>6} {'filled %':>9} {'RMSE m':>8} {'Rel':>7} {'ms':>6}")
    for kind in ("Kinect holes", "blobs", "sparse", "rows"):
        rng = np.random.default_rng(0)
        masks = [(rgb, d, holes(kind, d, raw, rng)) for _, rgb, d, raw in found]
        masks = [(rgb, d, m) for rgb, d, m in masks if m is not None]
        for name, fill in fills.items():
            sq = rel = n = ms = 0.0
            for rgb, d, keep in masks:
                punched = np.where(keep, d, 0).astype(np.float32)
                t0 = time.perf_counter()
                out = fill(rgb, punched)
                ms += 1e3 * (time.perf_counter() - t0)
                err = out[~keep].astype(np.float64) - d[~keep]
                sq, rel, n = sq + float(np.sum(err * err)), rel + float(np.sum(np.abs(err) / d[~keep])), n + err.size
            share = 100 * n / sum(m.size for _, _, m in masks)
            print(f"{kind:<13} {name:<30} {len(masks):>6} {share:>8.1f}% {np.sqrt(sq / n):>8.4f} {rel / n:>7.4f} "
                  f"{ms / len(masks):>6.0f}")


if __name__ == "__main__":
    main()
