"""One record per metric the harness reports, and the function behind each.

A record says what a metric is called (its column in ``tuples.parquet``, ``run.json`` and
the leaderboards), which prediction it scores, what it scores, which way is better, the cap
its per-tuple values are counted at in means, and how it pools over a split. The harness
(per-tuple scores, aggregates, ``hazebench compare``), the leaderboard (columns, ranking) and
the pictures (labels, best and worst rows, plots) all read these records, so a new metric is
one entry in :data:`METRIC_RECORDS` plus its function.

Pure numpy; never imports torch.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from hazebench.bootstrap import pooled_mean
from hazebench.metrics.depth import AGGREGATIONS, DepthMetrics
from hazebench.metrics.image import FLAVOURS, psnr, ssim

__all__ = ["Metric", "Pair", "METRIC_RECORDS", "METRICS", "FLAVOURED", "OUTPUTS", "POOLINGS", "PSNR_CAP_DB",
           "metric_record", "headline", "aggregate_depth_metrics"]

OUTPUTS = ("dehazed", "transmission", "airlight", "depth")
DIRECTIONS = ("higher", "lower")
# "tuple-mean": always the mean over tuples. "pixel-mean" / "pixel-rms": the mean over tuples,
# or, under a protocol with depth_aggregation = "pixel-pooled", pooled over all valid pixels
# (weighted by each tuple's valid-pixel count; "pixel-rms" pools squares: sqrt(sum n v^2 / sum n)).
POOLINGS = ("tuple-mean", "pixel-mean", "pixel-rms")
PSNR_CAP_DB = 100.0  # identical images have infinite PSNR; means count them as 100 dB


@dataclasses.dataclass(frozen=True)
class Pair:
    """A prediction and its ground truth as they are scored (images and maps at the protocol's
    scoring size; airlight as RGB triples), with the image-metric flavour they are scored in
    (the protocol's ``ssim_flavour``, or ``evaluate --flavour``)."""

    pred: np.ndarray
    truth: np.ndarray
    flavour: str = "wang2004"
    # both known finite and within [0, 1] (the harness's checked prediction against a dataset's
    # truth): the image metrics do not validate the values again
    checked: bool = False


@dataclasses.dataclass(frozen=True)
class Metric:
    """What one metric is and how it is computed, pooled and ranked.

    Attributes
    ----------
    name : str
        The column in per-tuple results, aggregates and leaderboards.
    output : {"dehazed", "transmission", "airlight", "depth"}
        The prediction it scores; a model that does not predict it leaves the metric empty (NaN).
    scores : str
        What it scores, in one line (for documentation and tables).
    better : {"higher", "lower"}
        Which way is better.
    label : str
        A short name for pictures ("SSIM", "RMSE").
    score : callable
        The metric of one tuple from its prepared inputs: a :class:`Pair` for images, maps and
        airlight; the tuple's :class:`~hazebench.metrics.DepthMetrics` for depth (computed once
        for all depth metrics).
    cap : float, optional
        Per-tuple values above it count as ``cap`` in means and comparisons (PSNR: 100 dB).
    pooling : {"tuple-mean", "pixel-mean", "pixel-rms"}
        How it pools over a split (see :data:`POOLINGS`).
    in_table : bool
        Shown by default in ``hazebench leaderboard show``.
    flavoured : bool
        Its value depends on the image-metric flavour (:data:`hazebench.metrics.FLAVOURS`):
        ``evaluate --flavour`` changes it and ``hazebench compare-flavours`` scores it in each.
    """

    name: str
    output: str
    scores: str
    better: str
    label: str
    score: Callable[[Any], float]
    cap: float | None = None
    pooling: str = "tuple-mean"
    in_table: bool = True
    flavoured: bool = False

    def __post_init__(self) -> None:
        if self.output not in OUTPUTS:
            raise ValueError(f"metric {self.name!r}: output must be one of {OUTPUTS}, got {self.output!r}")
        if self.better not in DIRECTIONS:
            raise ValueError(f"metric {self.name!r}: better must be one of {DIRECTIONS}, got {self.better!r}")
        if self.pooling not in POOLINGS:
            raise ValueError(f"metric {self.name!r}: pooling must be one of {POOLINGS}, got {self.pooling!r}")

    @property
    def lower_is_better(self) -> bool:
        return self.better == "lower"

    def capped(self, values: np.ndarray) -> np.ndarray:
        """``values`` with anything above the cap counted as the cap (``values`` itself when
        the metric has no cap)."""
        return values if self.cap is None else np.minimum(values, self.cap)

    def pools_pixels(self, depth_aggregation: str) -> bool:
        """Whether a split's value is pooled over valid pixels (weighted by each tuple's
        ``depth_n_valid``) under a protocol's ``depth_aggregation``, rather than a mean over tuples."""
        return self.pooling != "tuple-mean" and depth_aggregation == "pixel-pooled"

    @property
    def pools_squares(self) -> bool:
        """Pixel pooling of a root metric pools its squares: ``sqrt(sum(n v^2) / sum(n))``."""
        return self.pooling == "pixel-rms"


def _ssim(p: Pair) -> float:
    return ssim(p.pred, p.truth, data_range=1.0, flavour=p.flavour, check_values=not p.checked)


def _psnr(p: Pair) -> float:
    return psnr(p.pred, p.truth, data_range=1.0, flavour=p.flavour, check_values=not p.checked)


def _ssim_of_map(p: Pair) -> float:
    """A map's SSIM in the pair's flavour. The planes of a per-channel transmission are no
    colours: a flavour that takes the luma or filters across channels (``y-bt601``, ``matlab``)
    scores each plane alone and averages them, as every other flavour does anyway."""
    fl = FLAVOURS.get(p.flavour)
    if p.truth.ndim == 3 and fl is not None and fl.colour != "channels":
        return float(np.mean([ssim(p.pred[..., c], p.truth[..., c], data_range=1.0, flavour=p.flavour,
                                   check_values=not p.checked)
                              for c in range(p.truth.shape[2])]))
    return _ssim(p)


def _airlight_abs_error(p: Pair) -> float:
    return float(np.mean(np.abs(p.pred - p.truth)))


def _depth(field: str) -> Callable[[DepthMetrics], float]:
    def get(m: DepthMetrics) -> float:
        return getattr(m, field)

    get.__name__ = f"depth_{field}"
    return get


def _depth_record(field: str, scores: str, better: str, label: str, pooling: str = "pixel-mean",
                  in_table: bool = True) -> Metric:
    return Metric(f"depth_{field}", "depth", scores, better, label, _depth(field), pooling=pooling,
                  in_table=in_table)


METRIC_RECORDS: tuple[Metric, ...] = (
    Metric("ssim_dehazed", "dehazed", "SSIM of the dehazed image against the clear one (RGB, data range 1, "
           "the protocol's flavour) at image_score_size", "higher", "SSIM", _ssim, flavoured=True),
    Metric("psnr_dehazed", "dehazed", "PSNR of the dehazed image against the clear one (dB, data range 1, "
           "the protocol's flavour) at image_score_size", "higher", "PSNR", _psnr, cap=PSNR_CAP_DB, flavoured=True),
    Metric("ssim_transmission", "transmission", "SSIM of the predicted against the true transmission at "
           "image_score_size (the protocol's flavour, the map as a grey image; where beta is per channel, "
           "against each of its planes: the planes' mean)", "higher", "SSIM", _ssim_of_map, flavoured=True),
    Metric("airlight_abs_error", "airlight", "mean over R, G, B of |A_pred - A_true|", "lower", "|dA|",
           _airlight_abs_error),
    _depth_record("rmse", "sqrt(mean((p - g)^2)) over valid pixels, metres", "lower", "RMSE", "pixel-rms"),
    _depth_record("rel", "mean(|p - g| / g) (the paper's Rel)", "lower", "Rel"),
    _depth_record("sq_rel", "mean((p - g)^2 / g)", "lower", "SqRel", in_table=False),
    _depth_record("log10", "mean(|log10 p - log10 g|)", "lower", "log10", in_table=False),
    _depth_record("rmse_log", "sqrt(mean((ln p - ln g)^2))", "lower", "RMSElog", "pixel-rms", in_table=False),
    _depth_record("delta1", "fraction with max(p / g, g / p) < 1.25", "higher", "d1"),
    _depth_record("delta2", "fraction with max(p / g, g / p) < 1.25^2", "higher", "d2"),
    _depth_record("delta3", "fraction with max(p / g, g / p) < 1.25^3", "higher", "d3"),
)
METRICS: tuple[str, ...] = tuple(m.name for m in METRIC_RECORDS)
# the metrics whose value depends on the image-metric flavour (dehazed SSIM and PSNR, transmission SSIM)
FLAVOURED: tuple[Metric, ...] = tuple(m for m in METRIC_RECORDS if m.flavoured)
_BY_NAME = {m.name: m for m in METRIC_RECORDS}
if len(_BY_NAME) != len(METRIC_RECORDS):  # pragma: no cover - a table edit gone wrong
    raise RuntimeError("two metric records share a name")


def metric_record(name: str) -> Metric:
    """The record of metric ``name``.

    Raises
    ------
    ValueError
        An unknown name; the message lists the valid ones.
    """
    try:
        return _BY_NAME[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown metric {name!r}; valid: {', '.join(METRICS)}") from None


def headline(output: str) -> Metric:
    """The metric that stands for an output: the first record that scores it (pictures label
    panels with it; a run lists an output as predicted when it has values)."""
    for m in METRIC_RECORDS:
        if m.output == output:
            return m
    raise ValueError(f"unknown output {output!r}; valid: {', '.join(OUTPUTS)}")


def aggregate_depth_metrics(per_image, *, how: str = "image-mean") -> DepthMetrics:
    """Combine per-image depth metrics (:func:`hazebench.metrics.depth_metrics`) over a test
    set by the rule the harness scores a split with: each metric's declared ``pooling``
    (:data:`METRIC_RECORDS`) under the protocol setting ``how``, and the bootstrap's own point
    statistic (:func:`hazebench.bootstrap.pooled_mean`).

    Parameters
    ----------
    per_image : iterable of DepthMetrics
    how : {"image-mean", "pixel-pooled"}
        ``"image-mean"`` (default): every metric is the mean of the per-image values, each image
        weighing the same (sparse-to-dense, BTS, AdaBins). ``"pixel-pooled"``: every metric as
        if all valid pixels of all images formed one image, so large valid areas weigh more
        (DenseDepth); the root metrics pool their squares, so pooled RMSE is
        ``sqrt(sum(n_i rmse_i^2) / sum(n_i))``, not a mean of RMSEs.

    Returns
    -------
    DepthMetrics
        With ``n_valid`` the total number of pixels scored.

    Raises
    ------
    ValueError
        No image, or an unknown ``how``.
    """
    items = list(per_image)
    if how not in AGGREGATIONS:
        raise ValueError(f"unknown aggregation {how!r}; valid: {', '.join(map(repr, AGGREGATIONS))}")
    if not items:
        raise ValueError("no per-image depth metrics to aggregate")
    n = np.array([m.n_valid for m in items], dtype=np.float64)
    values = {}
    for f in dataclasses.fields(DepthMetrics):
        if f.name == "n_valid":
            continue
        record = metric_record(f"depth_{f.name}")
        v = np.array([getattr(m, f.name) for m in items], dtype=np.float64)
        pooled = record.pools_pixels(how)
        values[f.name] = pooled_mean(v, n if pooled else None, root=pooled and record.pools_squares)
    return DepthMetrics(**values, n_valid=int(n.sum()))
