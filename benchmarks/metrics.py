"""Time hazebench's metrics against the obvious alternatives, in the same run.

    python benchmarks/metrics.py [--repeat N]      (needs the test extra: scikit-image)

- SSIM (wang2004) on a 512 x 512 x 3 pair and a 480 x 640 map, float32 and float64,
  against ``skimage.metrics.structural_similarity`` with Wang's settings on the same
  arrays; the score difference is printed beside the times.
- ``depth_metrics`` on a 480 x 640 frame against a plain numpy implementation of the
  same definitions, and the harness's path for a prediction known up to scale (the median
  scale factor, the scaling, the metrics) against the same in plain numpy (``np.median``).

Prints median milliseconds and the ratio (alternative / ours). Ours and the alternative are
timed in turn within every round (``_timing.paired_ms``), so that the machine's load falls on
both alike. Numbers drift with the machine; the ratios are the claim.
"""

from __future__ import annotations

import argparse

import numpy as np
from _timing import paired_ms
from skimage.metrics import structural_similarity

from hazebench.metrics import depth_metrics, median_scale_factor, ssim


def skimage_wang(x, y):
    return structural_similarity(
        x, y, data_range=1.0, channel_axis=-1 if x.ndim == 3 else None,
        gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
    )


def plain_numpy_depth(pred, gt, min_depth=1e-3, max_depth=10.0):
    valid = np.isfinite(gt) & (gt >= min_depth) & (gt <= max_depth)
    g = gt[valid].astype(np.float64)
    p = np.clip(pred[valid].astype(np.float64), min_depth, max_depth)
    thresh = np.maximum(g / p, p / g)
    return {
        "rmse": np.sqrt(np.mean((p - g) ** 2)),
        "rel": np.mean(np.abs(p - g) / g),
        "sq_rel": np.mean((p - g) ** 2 / g),
        "log10": np.mean(np.abs(np.log10(p) - np.log10(g))),
        "rmse_log": np.sqrt(np.mean((np.log(p) - np.log(g)) ** 2)),
        "delta1": np.mean(thresh < 1.25),
        "delta2": np.mean(thresh < 1.25**2),
        "delta3": np.mean(thresh < 1.25**3),
    }


def plain_numpy_median_scaled(pred, gt, min_depth=1e-3, max_depth=10.0):
    valid = np.isfinite(gt) & (gt >= min_depth) & (gt <= max_depth) & (pred > 0)
    factor = np.median(gt[valid].astype(np.float64)) / np.median(pred[valid].astype(np.float64))
    return plain_numpy_depth(pred * pred.dtype.type(factor), gt, min_depth, max_depth)  # scaled as ours is


_OWN: dict = {}  # the harness's own copy of a prediction (its resize), which it scales in place


def median_scaled(pred, gt):
    """What the harness does with a prediction known up to scale (hazebench.scoring._depth_inputs):
    the factor, the prediction multiplied by it in its own dtype (float32) into the copy the
    harness has made of it anyway, the metrics."""
    own = _OWN.get((pred.shape, pred.dtype))
    if own is None:  # once, not in every timed call
        own = _OWN[(pred.shape, pred.dtype)] = np.empty_like(pred)
    return depth_metrics(np.multiply(pred, pred.dtype.type(median_scale_factor(pred, gt)), out=own), gt)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args()
    rng = np.random.default_rng(0)

    rows = []
    for label, shape in (("ssim 512x512x3", (512, 512, 3)), ("ssim 480x640 map", (480, 640))):
        x = rng.random(shape)
        y = np.clip(x + 0.1 * rng.standard_normal(shape), 0, 1)
        for dtype in (np.float32, np.float64):
            a, b = x.astype(dtype), y.astype(dtype)
            ours, theirs = paired_ms([lambda a=a, b=b: ssim(a, b, data_range=1.0),
                                      lambda a=a, b=b: skimage_wang(a, b)], args.repeat)
            # agreement with skimage in float64, whatever dtype was timed
            diff = abs(ssim(a, b, data_range=1.0) - float(skimage_wang(x, y)))
            rows.append((f"{label} {np.dtype(dtype).name}", "skimage (Wang settings)", ours, theirs, f"{diff:.1e}"))

    gt = rng.uniform(0.7, 9.5, (480, 640)).astype(np.float32)
    pred = (gt * rng.lognormal(0, 0.2, gt.shape)).astype(np.float32)
    ours, theirs = paired_ms([lambda: depth_metrics(pred, gt), lambda: plain_numpy_depth(pred, gt)], args.repeat)
    ref = plain_numpy_depth(pred, gt)
    got = depth_metrics(pred, gt)
    diff = max(abs(getattr(got, k) - v) for k, v in ref.items())
    rows.append(("depth_metrics 480x640", "plain numpy", ours, theirs, f"{diff:.1e}"))
    up_to_scale = (pred * 0.37).astype(np.float32)
    ours, theirs = paired_ms([lambda: median_scaled(up_to_scale, gt),
                              lambda: plain_numpy_median_scaled(up_to_scale, gt)], args.repeat)
    ref, got = plain_numpy_median_scaled(up_to_scale, gt), median_scaled(up_to_scale, gt)
    diff = max(abs(getattr(got, k) - v) for k, v in ref.items())
    rows.append(("+ median scaling 480x640", "plain numpy (np.median)", ours, theirs, f"{diff:.1e}"))

    header = f"{'case':<26} {'alternative':<24} {'ours ms':>8} {'alt ms':>8} {'ratio':>6}  {'|diff|':>8}"
    print(header)
    print("-" * len(header))
    for case, alt, o, t, d in rows:
        print(f"{case:<26} {alt:<24} {o:8.2f} {t:8.2f} {t / o:5.1f}x  {d:>8}")


if __name__ == "__main__":
    main()
