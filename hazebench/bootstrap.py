"""Bootstrap confidence intervals that resample whole frames.

The draws of one frame share its clear image and depth, so they are not independent:
resampling single tuples (as torchmetrics' per-image bootstrap does) would pretend there are
``draws_per_frame`` times as many independent values and give intervals that are too narrow.
Here whole clusters (frames) are resampled, the same resample for both runs of a paired
comparison. Intervals are percentile intervals with 1000 resamples and a fixed seed, so they
reproduce. Pure numpy.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["bootstrap_ci", "paired_bootstrap_ci", "pooled_mean", "BOOTSTRAP_RESAMPLES", "BOOTSTRAP_SEED"]

BOOTSTRAP_RESAMPLES = 1000
BOOTSTRAP_SEED = 0


def _cluster_sums(values, groups, weights, root):
    """Per-cluster sums of ``w v`` (``w v^2`` with ``root``) and ``w``, and the cluster count."""
    values = np.asarray(values, dtype=np.float64)
    w = np.ones_like(values) if weights is None else np.asarray(weights, dtype=np.float64)
    v = values * values if root else values
    labels = np.arange(values.size) if groups is None else np.unique(np.asarray(groups), return_inverse=True)[1]
    n_groups = int(labels.max()) + 1
    return (np.bincount(labels, weights=w * v, minlength=n_groups),
            np.bincount(labels, weights=w, minlength=n_groups), n_groups)


def _stat(num, den, root: bool):
    """The pooled statistic from sums: ``num / den``, its square root for a root metric."""
    out = num / den
    return np.sqrt(out) if root else out


def _bootstrap(sides, n_groups: int, root: bool, resamples: int, seed: int, level: float):
    """The statistic ``sum_s sign_s stat(side s)`` and its percentile interval, clusters resampled
    (the same resample for every side: a paired difference). ``sides``: (sum_wv, sum_w, sign)."""

    value = float(sum(sign * _stat(wv.sum(), w.sum(), root) for wv, w, sign in sides))
    if n_groups < 2:  # one frame: no spread to resample, and no interval to claim
        return value, math.nan, math.nan
    rng = np.random.Generator(np.random.PCG64(seed))
    idx = rng.integers(0, n_groups, (resamples, n_groups))
    stats = sum(sign * _stat(wv[idx].sum(axis=1), w[idx].sum(axis=1), root) for wv, w, sign in sides)
    alpha = (1 - level) / 2
    return value, float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha))


def pooled_mean(values: np.ndarray, weights: np.ndarray | None = None, *, root: bool = False) -> float:
    """The value :func:`bootstrap_ci` reports, without its interval: the mean of ``values``, or
    with ``weights`` ``sum(w v) / sum(w)`` (``sqrt(sum(w v^2) / sum(w))`` with ``root``); NaN
    for no values."""
    if np.asarray(values).size == 0:
        return math.nan
    wv, w, _ = _cluster_sums(values, None, weights, root)
    return float(_stat(wv.sum(), w.sum(), root))


def bootstrap_ci(values: np.ndarray, *, groups: np.ndarray | None = None, weights: np.ndarray | None = None,
                 root: bool = False, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                 level: float = 0.95) -> tuple[float, float, float]:
    """Mean of ``values`` with a percentile-bootstrap confidence interval.

    Parameters
    ----------
    values : 1-D array
        One value per tuple (NaNs must be removed first).
    groups : 1-D array, optional
        A cluster label per value (the source frame): the draws of one frame share its clear
        image and depth, so whole frames are resampled, not single tuples. Default: every value
        its own cluster.
    weights : 1-D array, optional
        Per-value weights (valid-pixel counts, for pixel-pooled depth); the statistic is then
        ``sum(w v) / sum(w)``, or ``sqrt(sum(w v^2) / sum(w))`` with ``root`` (pooled RMSE).
    resamples, seed, level
        1000 resamples, seed 0, 95 %: the interval is reproducible.

    Returns
    -------
    (mean, low, high); the interval is NaN for a single cluster (one frame says nothing about
    the spread), all three NaN for no values.
    """
    if np.asarray(values).size == 0:
        return math.nan, math.nan, math.nan
    wv, w, n_groups = _cluster_sums(values, groups, weights, root)
    return _bootstrap([(wv, w, 1.0)], n_groups, root, resamples, seed, level)


def paired_bootstrap_ci(a: np.ndarray, b: np.ndarray, *, groups: np.ndarray | None = None,
                        weights_a: np.ndarray | None = None, weights_b: np.ndarray | None = None,
                        root: bool = False, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                        level: float = 0.95) -> tuple[float, float, float]:
    """``stat(a) - stat(b)`` over the same tuples, with a paired bootstrap interval: each
    resample of clusters is applied to both sides. ``stat`` is that of :func:`bootstrap_ci`
    (with weights and ``root``, the difference of two pooled values, as the leaderboard rows
    of the two runs differ; without, the mean of the per-tuple differences)."""
    if np.asarray(a).size == 0:
        return math.nan, math.nan, math.nan
    wv_a, w_a, n_groups = _cluster_sums(a, groups, weights_a, root)
    wv_b, w_b, _ = _cluster_sums(b, groups, weights_b, root)
    return _bootstrap([(wv_a, w_a, 1.0), (wv_b, w_b, -1.0)], n_groups, root, resamples, seed, level)
