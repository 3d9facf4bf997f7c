"""Depth metrics (Eq. 9 and companions), aggregation and median scaling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hazebench.metrics import (
    DepthMetrics,
    aggregate_depth_metrics,
    depth_metrics,
    median_scale,
    median_scale_factor,
)
from tests.support import load_nyu_frame, require_shared


def reference_compute_errors(gt, pred):
    """The ``compute_errors`` of Monodepth / BTS / AdaBins (public code, the de-facto
    standard the field copies), re-typed here from its published formulas as an
    independent implementation: it takes already-masked, already-clipped 1-D arrays."""
    thresh = np.maximum(gt / pred, pred / gt)
    d1 = (thresh < 1.25).mean()
    d2 = (thresh < 1.25**2).mean()
    d3 = (thresh < 1.25**3).mean()
    rmse = np.sqrt(((gt - pred) ** 2).mean())
    rmse_log = np.sqrt(((np.log(gt) - np.log(pred)) ** 2).mean())
    abs_rel = np.mean(np.abs(gt - pred) / gt)
    sq_rel = np.mean(((gt - pred) ** 2) / gt)
    log10 = np.mean(np.abs(np.log10(gt) - np.log10(pred)))
    return dict(rmse=rmse, rel=abs_rel, sq_rel=sq_rel, log10=log10, rmse_log=rmse_log, delta1=d1, delta2=d2, delta3=d3)


def test_hand_computed_values():
    """gt [[1, 2], [4, 8]], pred [[1, 1], [5, 8]], worked by hand:
    errors 0, -1, 1, 0 -> RMSE sqrt(0.5); Rel (0 + 1/2 + 1/4 + 0) / 4 = 0.1875, SqRel the same;
    log10 (log10 2 + log10 1.25) / 4; rmse_log sqrt((ln^2 2 + ln^2 1.25) / 4);
    ratios 1, 2, 1.25, 1: 1.25 is *not* < 1.25 (Eq. 9 is strict), so delta1 = 2/4, delta2 = 3/4,
    and 2 > 1.25^3 = 1.953125, so delta3 = 3/4."""
    gt = np.array([[1.0, 2.0], [4.0, 8.0]])
    pred = np.array([[1.0, 1.0], [5.0, 8.0]])
    m = depth_metrics(pred, gt)
    assert m.rmse == pytest.approx(math.sqrt(0.5), abs=1e-15)
    assert m.rel == pytest.approx(0.1875, abs=1e-15)
    assert m.sq_rel == pytest.approx(0.1875, abs=1e-15)
    assert m.log10 == pytest.approx((math.log10(2) + math.log10(1.25)) / 4, abs=1e-15)
    assert m.rmse_log == pytest.approx(math.sqrt((math.log(2) ** 2 + math.log(1.25) ** 2) / 4), abs=1e-15)
    assert (m.delta1, m.delta2, m.delta3) == (0.5, 0.75, 0.75)
    assert m.n_valid == 4


def test_matches_reference_implementation_on_real_frame():
    """A perturbed real NYU depth map, scored by us and by the reference formulas."""
    require_shared()
    _, gt = load_nyu_frame(1)
    rng = np.random.default_rng(0)
    pred = gt * rng.lognormal(0.0, 0.3, gt.shape) + rng.normal(0, 0.1, gt.shape)
    ours = depth_metrics(pred, gt, min_depth=1e-3, max_depth=10.0)
    g = gt.astype(np.float64).ravel()
    p = np.clip(pred.ravel(), 1e-3, 10.0)
    ref = reference_compute_errors(g, p)
    for name, value in ref.items():
        assert getattr(ours, name) == pytest.approx(value, rel=1e-12), name
    assert ours.n_valid == gt.size


def test_perfect_prediction():
    require_shared()
    _, gt = load_nyu_frame(4)
    m = depth_metrics(gt, gt)
    assert m.rmse == 0 and m.rel == 0 and m.log10 == 0 and m.delta1 == 1 and m.delta3 == 1


def test_valid_mask_excludes_missing_nan_and_out_of_range_gt():
    gt = np.array([[0.0, np.nan, 12.0, 2.0]])
    pred = np.array([[5.0, 5.0, 5.0, 3.0]])
    m = depth_metrics(pred, gt, min_depth=1e-3, max_depth=10.0)
    assert m.n_valid == 1
    assert m.rmse == pytest.approx(1.0)


def test_valid_range_is_inclusive():
    gt = np.array([[0.5, 10.0]])
    assert depth_metrics(gt, gt, min_depth=0.5, max_depth=10.0).n_valid == 2


def test_predictions_are_clipped_to_the_range():
    """A zero or negative prediction would make the log metrics infinite; it is clipped to
    min_depth, and one beyond max_depth to max_depth."""
    gt = np.array([[1.0, 5.0]])
    pred = np.array([[-3.0, 50.0]])
    m = depth_metrics(pred, gt, min_depth=0.1, max_depth=10.0)
    assert m.rmse == pytest.approx(math.sqrt(((0.1 - 1.0) ** 2 + (10.0 - 5.0) ** 2) / 2))
    assert math.isfinite(m.log10) and math.isfinite(m.rmse_log)


def test_as_dict_has_every_field():
    m = depth_metrics(np.ones((2, 2)), np.ones((2, 2)))
    assert set(m.as_dict()) == {"rmse", "rel", "sq_rel", "log10", "rmse_log", "delta1", "delta2", "delta3", "n_valid"}


# -- aggregation -----------------------------------------------------------------------------


def _two_images():
    rng = np.random.default_rng(3)
    gt_a = rng.uniform(0.5, 9.0, (20, 30))
    gt_b = rng.uniform(0.5, 9.0, (20, 30))
    gt_b[:, :20] = 0  # image b has far fewer valid pixels, so the two averages differ
    pred_a = gt_a * rng.lognormal(0, 0.1, gt_a.shape)
    pred_b = gt_b * rng.lognormal(0, 0.5, gt_b.shape) + 0.5
    return (pred_a, gt_a), (pred_b, gt_b)


def test_image_mean_is_the_mean_of_per_image_values():
    (pa, ga), (pb, gb) = _two_images()
    ma, mb = depth_metrics(pa, ga), depth_metrics(pb, gb)
    agg = aggregate_depth_metrics([ma, mb])
    assert agg.rmse == pytest.approx((ma.rmse + mb.rmse) / 2, abs=1e-15)
    assert agg.delta1 == pytest.approx((ma.delta1 + mb.delta1) / 2, abs=1e-15)
    assert agg.n_valid == ma.n_valid + mb.n_valid


def test_pixel_pooled_equals_scoring_all_pixels_as_one_image():
    (pa, ga), (pb, gb) = _two_images()
    pooled = aggregate_depth_metrics([depth_metrics(pa, ga), depth_metrics(pb, gb)], how="pixel-pooled")
    as_one = depth_metrics(np.hstack([pa, pb]), np.hstack([ga, gb]))
    for name, value in as_one.as_dict().items():
        assert getattr(pooled, name) == pytest.approx(value, rel=1e-12), name
    mean = aggregate_depth_metrics([depth_metrics(pa, ga), depth_metrics(pb, gb)], how="image-mean")
    assert abs(mean.rmse - pooled.rmse) > 0.01, "the example must tell the two averages apart"


def test_error_aggregation():
    with pytest.raises(ValueError, match=r"unknown aggregation 'mean'.*'image-mean', 'pixel-pooled'"):
        aggregate_depth_metrics([depth_metrics(np.ones((2, 2)), np.ones((2, 2)))], how="mean")
    with pytest.raises(ValueError, match=r"no per-image depth metrics"):
        aggregate_depth_metrics([])


# -- median scaling --------------------------------------------------------------------------


def test_median_scale_recovers_a_scaled_prediction():
    require_shared()
    _, gt = load_nyu_frame(70)
    pred = gt * 0.37
    assert median_scale_factor(pred, gt) == pytest.approx(1 / 0.37, rel=1e-6)
    m = depth_metrics(median_scale(pred, gt), gt)
    assert m.rmse == pytest.approx(0.0, abs=1e-6) and m.delta1 == 1.0


def test_median_scale_hand_value():
    """median(gt) = 3 over valid pixels (the 0 is missing), median(pred) = 2: factor 1.5."""
    gt = np.array([[0.0, 2.0, 3.0, 4.0]])
    pred = np.array([[9.0, 1.0, 2.0, 3.0]])
    assert median_scale_factor(pred, gt) == 1.5


def test_error_median_scale_no_positive_prediction():
    with pytest.raises(ValueError, match=r"positive prediction"):
        median_scale_factor(np.zeros((2, 2)), np.ones((2, 2)))


# -- errors ----------------------------------------------------------------------------------


def test_error_shapes_differ():
    with pytest.raises(ValueError, match=r"pred \(2, 3\) and gt \(3, 2\)"):
        depth_metrics(np.ones((2, 3)), np.ones((3, 2)))


def test_error_not_a_map():
    with pytest.raises(ValueError, match=r"H x W, got shape \(2, 2, 1\)"):
        depth_metrics(np.ones((2, 2, 1)), np.ones((2, 2, 1)))


def test_error_nan_prediction():
    pred = np.ones((2, 2))
    pred[0, 1] = np.nan
    with pytest.raises(ValueError, match=r"pred has 1 non-finite value"):
        depth_metrics(pred, np.ones((2, 2)))


def test_error_empty_valid_mask():
    with pytest.raises(ValueError, match=r"no valid ground-truth pixel: none of the 4 .*\[0.001, 10\] m"):
        depth_metrics(np.ones((2, 2)), np.zeros((2, 2)))


def test_error_integer_depth_is_not_taken_as_metres():
    with pytest.raises(
        ValueError, match=r"gt must be a floating-point depth map in metres, got dtype uint16.*millimetres"
    ):
        depth_metrics(np.ones((2, 2)), np.full((2, 2), 1500, np.uint16))


def test_error_median_scale_shares_the_input_checks():
    with pytest.raises(ValueError, match=r"same shape"):
        median_scale_factor(np.ones((2, 3)), np.ones((3, 2)))
    with pytest.raises(ValueError, match=r"pred has 1 non-finite value"):
        median_scale_factor(np.array([[np.nan, 1.0]]), np.ones((1, 2)))
    with pytest.raises(ValueError, match=r"0 < min_depth < max_depth"):
        median_scale(np.ones((2, 2)), np.ones((2, 2)), min_depth=0.0)


def test_error_bad_range():
    with pytest.raises(ValueError, match=r"0 < min_depth < max_depth"):
        depth_metrics(np.ones((2, 2)), np.ones((2, 2)), min_depth=5.0, max_depth=1.0)


def test_depth_metrics_is_frozen():
    m = depth_metrics(np.ones((2, 2)), np.ones((2, 2)))
    assert isinstance(m, DepthMetrics)
    with pytest.raises(AttributeError):
        m.rmse = 1.0  # type: ignore[misc]


def test_chunked_sums_match_the_reference_with_holes_across_chunks():
    """The sums run 16,384 pixels at a time: holes (NaN, 0, out of range) scattered over a
    full-size map, and a last partial chunk, change nothing against the whole-array formulas."""
    rng = np.random.default_rng(7)
    gt = rng.uniform(0.2, 12.0, (480, 640)).astype(np.float32)
    gt[rng.random(gt.shape) < 0.05] = np.nan
    gt[rng.random(gt.shape) < 0.05] = 0.0
    pred = (gt * rng.lognormal(0.0, 0.2, gt.shape)).astype(np.float32)
    pred = np.nan_to_num(pred, nan=3.0)
    ours = depth_metrics(pred, gt, min_depth=0.5, max_depth=10.0)
    g = gt.astype(np.float64)
    valid = np.isfinite(g) & (g >= 0.5) & (g <= 10.0)
    ref = reference_compute_errors(g[valid], np.clip(pred[valid].astype(np.float64), 0.5, 10.0))
    for name, value in ref.items():
        assert getattr(ours, name) == pytest.approx(value, rel=1e-12), name
    assert ours.n_valid == int(valid.sum())


@pytest.mark.parametrize("bounds", [(0.1, 0.7), (1e-3, 10.0), (0.3, 1 / 3)])
def test_valid_range_is_exact_for_float32_ground_truth(bounds):
    """Bounds that float32 cannot hold exactly are compared as in float64: the float32
    value just inside a bound is in, the one just outside is out."""
    lo, hi = bounds
    inside = [np.nextafter(np.float32(lo), np.float32(1)) if float(np.float32(lo)) < lo else np.float32(lo),
              np.nextafter(np.float32(hi), np.float32(0)) if float(np.float32(hi)) > hi else np.float32(hi)]
    outside = [np.nextafter(inside[0], np.float32(0)), np.nextafter(inside[1], np.float32(20))]
    gt = np.array([inside + outside], np.float32)
    m = depth_metrics(np.full_like(gt, 0.5), gt, min_depth=lo, max_depth=hi)
    assert m.n_valid == 2


@pytest.mark.parametrize("bounds", [(0.1, 0.7), (1e-3, 10.0), (0.3, 1 / 3)])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_all_valid_agrees_with_the_mask(bounds, dtype):
    """all_valid (two reductions) says what valid_depth(...).all() says of a map with pixels:
    each bound's value just inside and just outside in the map's dtype, NaN, infinities; an
    empty map has no valid pixel."""
    from hazebench.metrics.depth import all_valid, valid_depth

    lo, hi = bounds
    t = np.dtype(dtype).type
    inside = [np.nextafter(t(lo), t(1)) if float(t(lo)) < lo else t(lo),
              np.nextafter(t(hi), t(0)) if float(t(hi)) > hi else t(hi)]
    outside = [np.nextafter(inside[0], t(0)), np.nextafter(inside[1], t(20))]
    middle = t((lo + hi) / 2)
    cases = [[inside[0], middle, inside[1]], *([middle, v] for v in outside),
             [middle, t(np.nan)], [middle, t(np.inf)], [t(-np.inf), middle], []]
    for values in cases:
        g = np.array(values, dtype).reshape(1, -1)
        assert all_valid(g, lo, hi) == (g.size > 0 and bool(valid_depth(g, lo, hi).all())), values


@pytest.mark.parametrize("n", [1, 2, 7, 10, 100001])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_median_scale_uses_numpys_median(n, dtype):
    """median_scale_factor selects in the input's dtype; the value equals numpy's median of
    the float64 values, odd and even counts alike."""
    from hazebench.metrics.depth import _median

    a = np.random.default_rng(n).lognormal(0.0, 1.0, n).astype(dtype)
    assert _median(a) == float(np.median(a.astype(np.float64)))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_radix_selection_is_numpys_partition(dtype):
    """The median's selection (a histogram of each value's top 16 bits, then the one bin)
    gives np.partition's values at every rank asked: spread values, many ties, a bin that
    holds nearly every value, tiny and huge magnitudes, odd and even counts."""
    from hazebench.metrics.depth import _median, _select

    rng = np.random.default_rng(11)
    cases = [rng.uniform(1e-3, 10, 300_001), np.round(rng.uniform(0.5, 5, 200_000), 3),
             np.full(70_000, 2.5) + (rng.random(70_000) < 0.3) * rng.random(70_000),
             rng.lognormal(0, 4, 50_000), np.concatenate([np.full(9_000, 1e-30), np.full(9_001, 3e30)]),
             3.0 + rng.random(200_000) * 1e-3]  # one crowded bin: more values than it sorts, selected in
    for a in (c.astype(dtype) for c in cases):
        if not np.all(np.isfinite(a) & (a > 0)):
            continue  # float32 cannot hold 3e30 * 1: only positive finite values are selected
        n = a.size
        ranks = sorted({0, 1, n // 2 - 1, n // 2, n - 2, n - 1, int(rng.integers(0, n))})
        assert [*_select(a, ranks)] == [np.partition(a, r)[r] for r in ranks]
        assert _median(a) == float(np.median(a.astype(np.float64)))
    colour = rng.uniform(0.5, 9, (240, 320, 3)).astype(dtype)
    strided = colour[..., 0].reshape(-1)  # a view with a stride: selected by np.partition, the same values
    assert _median(strided) == float(np.median(strided.astype(np.float64)))
    assert median_scale_factor(colour[..., 0], colour[..., 1]) == (
        float(np.median(colour[..., 1].astype(np.float64))) / float(np.median(colour[..., 0].astype(np.float64))))


def test_dense_maps_take_whole_blocks_and_give_the_chunk_by_chunk_sums():
    """A dense map is summed in blocks of whole chunks; the sums are those of the chunk-by-chunk
    path to the bit (480 x 640 and a size with a partial last chunk and block)."""
    from hazebench.metrics.depth import _accumulate, _sums

    rng = np.random.default_rng(5)
    for shape in ((480, 640), (333, 517)):
        gt = rng.uniform(0.3, 9.0, shape).astype(np.float32).reshape(-1)
        pred = (gt * rng.lognormal(0, 0.3, gt.shape)).astype(np.float32)
        dense = _sums(pred, gt, 1e-3, 10.0)
        chunked = _accumulate(pred, gt, np.ones(gt.size, bool), 1e-3, 10.0)  # chunk by chunk, gathered
        assert dense == chunked


@pytest.mark.parametrize("how", ["image-mean", "pixel-pooled"])
def test_aggregation_is_the_harness_rule_for_a_split(how):
    """aggregate_depth_metrics and the harness's split value (results.aggregate over a
    tuples table) are one rule: the same numbers for both protocol settings."""
    import pandas as pd

    from hazebench.metrics.records import METRIC_RECORDS
    from hazebench.results import aggregate

    (pa, ga), (pb, gb) = _two_images()
    per = [depth_metrics(pa, ga), depth_metrics(pb, gb), depth_metrics(pb[::2], gb[::2])]
    table = pd.DataFrame({m.name: np.nan for m in METRIC_RECORDS}, index=range(len(per)))
    for i, m in enumerate(per):
        for name, value in m.as_dict().items():
            table.loc[i, "depth_n_valid" if name == "n_valid" else f"depth_{name}"] = value
    table["frame"] = [0, 1, 2]
    split = aggregate(table, depth_aggregation=how)
    combined = aggregate_depth_metrics(per, how=how)
    for name, value in combined.as_dict().items():
        if name != "n_valid":
            assert split[f"depth_{name}"]["mean"] == pytest.approx(value, rel=1e-12), name


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_selection_is_exact_when_the_sample_misleads(dtype, monkeypatch):
    """The median's bracket comes from every _SAMPLE_STEP-th value; where those are unrepresentative the
    bracket misses, and the radix selection gives the exact values all the same."""
    from hazebench.metrics import depth

    misses = []
    bracketed = depth._bracketed

    def recording(a, ranks):
        found = bracketed(a, ranks)
        misses.append(found is None)
        return found

    monkeypatch.setattr(depth, "_bracketed", recording)
    rng = np.random.default_rng(7)
    n = 64 * 3001
    for kind in ("sampled-high", "uniform", "ties", "sorted"):
        a = rng.uniform(1.0, 2.0, n)
        if kind == "sampled-high":
            a[:: depth._SAMPLE_STEP] = 50.0  # the sample sees only these
        elif kind == "ties":
            a = np.round(a, 1)
        elif kind == "sorted":
            a.sort()
        a = a.astype(dtype)
        k = n // 2
        assert depth._select(a, (k - 1, k)) == [np.partition(a, k - 1)[k - 1], np.partition(a, k)[k]], kind
    assert misses == [True, False, False, False]
