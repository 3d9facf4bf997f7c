"""Checking a model's prediction and scoring it on one tuple.

A prediction is checked once, at the harness's boundary (shape, dtype, range, finite values),
then brought to the protocol's scoring sizes with its resize methods and scored with every
metric of :data:`hazebench.metrics.records.METRIC_RECORDS` whose output it predicts:

- dehazed image and transmission: against the clear image and the true transmission at
  ``image_score_size`` (images with ``image_resize``, maps with ``map_resize``);
- airlight: against the true RGB airlight;
- depth: at ``depth_score_size`` against the stored ground truth over the protocol's
  ``depth_range``; a scale-free prediction is first multiplied by its median scale factor
  (:func:`hazebench.metrics.median_scale_factor`, over the valid pixels), a relative disparity
  aligned by least squares in disparity (:func:`hazebench.metrics.depth.scale_shift_align`).
  :class:`DepthOptions` (``evaluate --depth-align/--depth-crop/--depth-cap``) name another
  alignment, an evaluation crop and a depth cap; their defaults are the above, uncropped and
  uncapped.

Metrics a model does not predict are NaN, never zero. :func:`depth_as_scored` is the depth
as it is scored, for pictures that must show what a number measured.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import cv2
import numpy as np

from hazebench.contract import Prediction, PredictionError, check_prediction
from hazebench.dataset import INTERPOLATION, resize_depth, resize_unit
from hazebench.depth_options import DEPTH_ALIGNMENTS, DepthOptions
from hazebench.metrics import depth_metrics, median_scale_factor
from hazebench.metrics.depth import all_valid, crop_mask, scale_shift_align, valid_depth
from hazebench.metrics.records import FLAVOURED, METRIC_RECORDS, Pair
from hazebench.protocol import ScoringSpec

# the prediction check lives with the contract (hazebench.contract), the depth options in
# hazebench.depth_options; both are here too, where they always were
__all__ = ["PredictionError", "check_prediction", "score_tuple", "depth_as_scored", "resize", "unit_at",
           "DepthOptions", "DEPTH_ALIGNMENTS", "score_flavours", "image_pairs"]


def resize(arr: np.ndarray, size: tuple[int, int], method: str) -> np.ndarray:
    """``arr`` brought to ``size = (height, width)`` with a protocol's resize method by name,
    values as they come (metres stay metres, not clipped); returned as it is at that size."""
    if arr.shape[:2] == tuple(size):
        return arr
    return cv2.resize(arr, (size[1], size[0]), interpolation=INTERPOLATION[method])


def unit_at(arr: np.ndarray, size: tuple[int, int], method: str) -> np.ndarray:
    """:func:`hazebench.dataset.resize_unit` (values kept in [0, 1]) with a protocol's resize
    method by name."""
    return resize_unit(arr, size, INTERPOLATION[method])


def depth_as_scored(sample, pred: Prediction, scoring: ScoringSpec,
                    options: DepthOptions | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """A checked prediction's depth as it is scored, with the ground truth it is scored against.

    ``options``: the run's :class:`DepthOptions` [default: ``DepthOptions()``].

    Returns
    -------
    depth : H x W float32 or float64
        The prediction at ``depth_score_size`` (``map_resize``; a depth's negative values
        clipped to 0), aligned as ``options.alignment(pred)`` says: multiplied by ``factor``
        (median), or a disparity (a depth's ``1 / max(depth, min_depth)``) mapped by ``factor``
        and its shift and inverted (scale-shift, float64), and at most ``options.cap``. Not
        aligned where no ground-truth pixel is valid (the tuple then has no depth scores).
    gt : H x W float32
        The stored ground truth at that size, missing pixels (0) kept missing, and the pixels
        outside ``options.crop`` missing too.
    factor : float
        :func:`hazebench.metrics.median_scale_factor`, or the scale of
        :func:`hazebench.metrics.depth.scale_shift_fit`, over the valid pixels of ``gt`` within
        the protocol's ``depth_range``; NaN when not aligned.

    Raises
    ------
    ValueError
        An alignment the prediction cannot be scored with (:meth:`DepthOptions.alignment`).
    """
    depth, gt, factor, _, _, _ = _depth_inputs(sample, pred, scoring, options)
    return depth, gt, factor


def _depth_inputs(sample, pred, scoring, options):
    """:func:`depth_as_scored`, the shift (NaN but for scale-shift), whether any ground-truth
    pixel is valid (checked once) and how the prediction was aligned."""
    options = options or DepthOptions()
    how = options.alignment(pred)
    gt = sample.depth
    dsize = gt.shape if scoring.depth_score_size is None else scoring.depth_score_size
    if gt.shape != dsize:  # missing ground truth (0) must stay missing, not blend in
        gt = resize_depth(gt, dsize, INTERPOLATION[scoring.map_resize])
    if options.crop != "none":  # outside the crop: missing, as depth_range's lower bound is above 0
        gt = np.where(crop_mask(gt.shape, options.crop), gt, gt.dtype.type(0))
    if pred.disparity is not None:
        depth = resize(pred.disparity, dsize, scoring.map_resize)
    else:
        depth = np.maximum(resize(pred.depth, dsize, scoring.map_resize), 0)
    lo, hi = scoring.depth_range
    # no valid ground truth is the data's fault, not the model's (e.g. a scene beyond the
    # protocol's depth range): nothing to score or scale
    has_valid = all_valid(gt, lo, hi) or bool(valid_depth(gt, lo, hi).any())
    factor = shift = math.nan
    if how == "median" and has_valid:
        factor = median_scale_factor(depth, gt, min_depth=lo, max_depth=hi)
        np.multiply(depth, np.float32(factor), out=depth)  # in place: np.maximum's copy above
    elif how == "scale-shift" and has_valid:
        disparity = depth if pred.disparity is not None else 1.0 / np.maximum(depth, np.float32(lo))
        depth, factor, shift = scale_shift_align(disparity, gt, min_depth=lo, max_depth=hi, cap=options.cap)
    if options.cap is not None:
        depth = np.minimum(depth, depth.dtype.type(options.cap))
    return depth, gt, factor, shift, has_valid, how


def image_pairs(sample, pred: Prediction, scoring: ScoringSpec, *, checked: bool = False,
                clear: np.ndarray | None = None) -> dict[str, Pair]:
    """The dehazed image and the transmission against their truths at ``image_score_size``, in the
    scoring's flavour: what the flavoured metrics (``Metric.flavoured``) score.

    ``checked``: ``pred`` came from :func:`check_prediction` and ``sample`` from a dataset, so
    every pair is finite and within [0, 1] and its metrics need not check that again
    (:class:`hazebench.metrics.records.Pair`'s ``checked``). ``clear``: ``sample.clear``
    already at that size (the harness resizes a frame's once for all its draws)."""
    # None (published pairs): each image at its own size
    img_size = scoring.image_score_size or sample.clear.shape[:2]
    flavour = scoring.ssim_flavour
    pairs: dict[str, Pair] = {}
    # samples and checked predictions hold images and transmissions in [0, 1] already
    if pred.dehazed is not None:
        truth = unit_at(sample.clear, img_size, scoring.image_resize) if clear is None else clear
        pairs["dehazed"] = Pair(unit_at(pred.dehazed, img_size, scoring.image_resize), truth, flavour, checked)
    # published pairs have no transmission, airlight or depth to score against
    if pred.transmission is not None and sample.transmission is not None:
        t_pred = unit_at(pred.transmission, img_size, scoring.map_resize)
        t_true = unit_at(sample.transmission, img_size, scoring.map_resize)
        if t_true.ndim == 3:  # per-channel beta: the one-plane prediction against each plane (SSIM's channel mean)
            t_pred = np.repeat(t_pred[..., None], t_true.shape[2], axis=2)
        pairs["transmission"] = Pair(t_pred, t_true, flavour, checked)
    return pairs


def score_flavours(sample, pred: Prediction, scoring: ScoringSpec, flavours,
                   pairs: dict[str, Pair] | None = None) -> dict[str, dict[str, float]]:
    """The metrics that depend on the image-metric flavour (``FLAVOURED``: dehazed SSIM and
    PSNR, transmission SSIM) of one tuple in each of ``flavours``: ``{flavour: {metric: value}}``,
    NaN for outputs not predicted. Under the scoring's own flavour the values are
    :func:`score_tuple`'s. ``pairs``: :func:`image_pairs` already made (the images resized once
    for both)."""
    pairs = image_pairs(sample, pred, scoring) if pairs is None else pairs
    return {f: {m.name: m.score(dataclasses.replace(pairs[m.output], flavour=f)) if m.output in pairs else math.nan
                for m in FLAVOURED}
            for f in flavours}


def score_tuple(sample, pred: Prediction, scoring: ScoringSpec, depth: DepthOptions | None = None, *,
                pairs: dict[str, Pair] | None = None) -> dict[str, float]:
    """Every metric for one tuple (NaN for outputs not predicted), with ``depth_scaling``
    (``"median"``, ``"scale-shift"``, ``"none"`` or None without depth), ``depth_scale_factor``
    and ``depth_shift`` (the alignment's, NaN where there is none) and ``depth_n_valid`` (0
    where no ground-truth pixel lies within the depth range and the crop). ``depth``: the run's
    :class:`DepthOptions` [default: ``DepthOptions()``, the scoring there was before them];
    ``pairs``: :func:`image_pairs` already made."""
    row: dict[str, Any] = {m.name: math.nan for m in METRIC_RECORDS}
    row["depth_scaling"] = None
    row["depth_scale_factor"] = math.nan
    row["depth_shift"] = math.nan
    row["depth_n_valid"] = 0
    flavour = scoring.ssim_flavour
    # output -> what its metrics score
    inputs: dict[str, Any] = dict(image_pairs(sample, pred, scoring) if pairs is None else pairs)
    if pred.airlight is not None and sample.airlight is not None:
        inputs["airlight"] = Pair(pred.airlight, sample.airlight.astype(np.float64), flavour)
    if (pred.depth is not None or pred.disparity is not None) and sample.depth is not None:
        d, gt, factor, shift, has_valid, how = _depth_inputs(sample, pred, scoring, depth)
        lo, hi = scoring.depth_range
        row["depth_scaling"] = how
        if has_valid:  # else the depth metrics stay empty and depth_n_valid (0) says why
            row["depth_scale_factor"] = factor
            row["depth_shift"] = shift
            inputs["depth"] = depth_metrics(d, gt, min_depth=lo, max_depth=hi)
            row["depth_n_valid"] = inputs["depth"].n_valid
    for m in METRIC_RECORDS:
        if m.output in inputs:
            row[m.name] = m.score(inputs[m.output])
    return row
