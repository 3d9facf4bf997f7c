"""The harness: any model, scored on a generated dataset with the exact metrics.

For each tuple of a split: the hazy image at the protocol's input size goes to the model;
its prediction is checked (shape, dtype, range, finite values); outputs are brought to the
protocol's scoring sizes with its resize methods and scored:

- ``ssim_dehazed``, ``psnr_dehazed``: the dehazed image against the clear one, both at
  ``image_score_size``, RGB, data range 1, SSIM flavour of the protocol;
- ``ssim_transmission``: predicted against true transmission at ``image_score_size``;
- ``airlight_abs_error``: mean over channels of ``|A_pred - A_true|``;
- depth (``depth_rmse``, ``depth_rel``, ... ``depth_delta3``): at ``depth_score_size`` against
  the stored ground truth, with the protocol's valid range; a scale-free prediction is first
  median-scaled (``depth_scaling = "median"``).

Metrics a model does not predict are NaN (empty), never zero. Aggregates are means over
tuples with 95 % percentile-bootstrap confidence intervals (1000 resamples, fixed seed).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import platform
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hazebench import __version__, _io
from hazebench.dataset import INTERPOLATION, HazyDataset, open_dataset, resize_depth, resize_unit
from hazebench.metrics import depth_metrics, median_scale_factor, psnr, ssim
from hazebench.metrics.depth import valid_depth
from hazebench.models import ModelError, Prediction, canonical_spec, load_model

__all__ = [
    "evaluate",
    "EvaluationResult",
    "METRICS",
    "bootstrap_ci",
    "PredictionError",
]

DEPTH_METRICS = ("rmse", "rel", "sq_rel", "log10", "rmse_log", "delta1", "delta2", "delta3")
METRICS = (
    "ssim_dehazed",
    "psnr_dehazed",
    "ssim_transmission",
    "airlight_abs_error",
    *(f"depth_{m}" for m in DEPTH_METRICS),
)
# lower is better for these; higher for the rest
LOWER_IS_BETTER = {"airlight_abs_error", "depth_rmse", "depth_rel", "depth_sq_rel", "depth_log10", "depth_rmse_log"}
BOOTSTRAP_RESAMPLES = 1000
BOOTSTRAP_SEED = 0


class PredictionError(ModelError):
    """A prediction the harness cannot score; the message names the model, tuple and problem."""


@dataclasses.dataclass(frozen=True)
class EvaluationResult:
    out: Path
    tuples: Any  # pandas.DataFrame, one row per tuple
    record: dict[str, Any]


def _cluster_sums(values, groups, weights, root):
    """Per-cluster sums of ``w v`` (``w v^2`` with ``root``) and ``w``, and the cluster count."""
    values = np.asarray(values, dtype=np.float64)
    w = np.ones_like(values) if weights is None else np.asarray(weights, dtype=np.float64)
    v = values * values if root else values
    labels = np.arange(values.size) if groups is None else np.unique(np.asarray(groups), return_inverse=True)[1]
    n_groups = int(labels.max()) + 1
    return (np.bincount(labels, weights=w * v, minlength=n_groups),
            np.bincount(labels, weights=w, minlength=n_groups), n_groups)


def _bootstrap(sides, n_groups: int, root: bool, resamples: int, seed: int, level: float):
    """The statistic ``sum_s sign_s stat(side s)`` and its percentile interval, clusters resampled
    (the same resample for every side: a paired difference). ``sides``: (sum_wv, sum_w, sign)."""

    def stat(num, den):
        out = num / den
        return np.sqrt(out) if root else out

    value = float(sum(sign * stat(wv.sum(), w.sum()) for wv, w, sign in sides))
    if n_groups < 2:  # one frame: no spread to resample, and no interval to claim
        return value, math.nan, math.nan
    rng = np.random.Generator(np.random.PCG64(seed))
    idx = rng.integers(0, n_groups, (resamples, n_groups))
    stats = sum(sign * stat(wv[idx].sum(axis=1), w[idx].sum(axis=1)) for wv, w, sign in sides)
    alpha = (1 - level) / 2
    return value, float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha))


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


# -- checking a prediction -----------------------------------------------------------------------


def _check_array(model_name, tuple_id, field, arr, shape) -> np.ndarray:
    where = f"model {model_name!r}, tuple {tuple_id}: {field}"
    if not isinstance(arr, np.ndarray):
        raise PredictionError(f"{where} must be a numpy array, got {type(arr).__name__}")
    if arr.dtype.kind != "f":
        raise PredictionError(f"{where} must be floating point, got dtype {arr.dtype}")
    if arr.shape != shape:
        raise PredictionError(f"{where} must have shape {shape}, got {arr.shape}")
    lo, hi = float(arr.min()), float(arr.max())
    if not (math.isfinite(lo) and math.isfinite(hi)):
        bad = int(arr.size - np.count_nonzero(np.isfinite(arr)))
        raise PredictionError(f"{where} has {bad} non-finite value(s) (NaN or inf)")
    if field in ("dehazed", "transmission") and (lo < 0 or hi > 1):
        raise PredictionError(f"{where} must lie in [0, 1], got values in [{lo:.6g}, {hi:.6g}]")
    if field == "depth" and lo < 0:
        raise PredictionError(f"{where} must be >= 0, got a minimum of {lo:.6g}")
    return arr.astype(np.float32, copy=False)


def check_prediction(model_name: str, tuple_id: str, pred, size: tuple[int, int]) -> Prediction:
    """Validate a model's output for one tuple; returns it with float32 arrays."""
    if not isinstance(pred, Prediction):
        raise PredictionError(
            f"model {model_name!r}, tuple {tuple_id}: predict() must return a hazebench.models.Prediction, "
            f"got {type(pred).__name__}"
        )
    h, w = size
    out = dataclasses.replace(pred)
    if pred.dehazed is not None:
        out.dehazed = _check_array(model_name, tuple_id, "dehazed", pred.dehazed, (h, w, 3))
    if pred.transmission is not None:
        out.transmission = _check_array(model_name, tuple_id, "transmission", pred.transmission, (h, w))
    if pred.depth is not None:
        out.depth = _check_array(model_name, tuple_id, "depth", pred.depth, (h, w))
    if pred.airlight is not None:
        a = np.asarray(pred.airlight, dtype=np.float64)
        if a.shape not in ((), (3,)) or not np.all(np.isfinite(a)) or a.min() < 0 or a.max() > 1:
            raise PredictionError(
                f"model {model_name!r}, tuple {tuple_id}: airlight must be a scalar or RGB triple in [0, 1], "
                f"got {pred.airlight!r}"
            )
        out.airlight = np.broadcast_to(a, (3,)).astype(np.float64)
    if not (pred.dehazed is not None or pred.transmission is not None or pred.depth is not None
            or pred.airlight is not None):
        raise PredictionError(f"model {model_name!r}, tuple {tuple_id}: the prediction is empty")
    return out


# -- scoring one tuple ---------------------------------------------------------------------------


def _resize(arr: np.ndarray, size: tuple[int, int], method: str) -> np.ndarray:
    if arr.shape[:2] == tuple(size):
        return arr
    return cv2.resize(arr, (size[1], size[0]), interpolation=INTERPOLATION[method])


def _unit_at(arr: np.ndarray, size: tuple[int, int], method: str) -> np.ndarray:
    """:func:`hazebench.dataset.resize_unit` with a protocol's resize method by name."""
    return resize_unit(arr, size, INTERPOLATION[method])


def score_tuple(sample, pred: Prediction, scoring: dict[str, Any]) -> dict[str, float]:
    """Every metric for one tuple (NaN for outputs not predicted)."""
    row = {m: math.nan for m in METRICS}
    row["depth_scaling"] = None
    row["depth_scale_factor"] = math.nan
    row["depth_n_valid"] = 0
    img_size = tuple(scoring["image_score_size"])
    flavour = scoring["ssim_flavour"]
    # samples and checked predictions hold images and transmissions in [0, 1] already
    if pred.dehazed is not None:
        clear = _unit_at(sample.clear, img_size, scoring["image_resize"])
        dehazed = _unit_at(pred.dehazed, img_size, scoring["image_resize"])
        row["ssim_dehazed"] = ssim(dehazed, clear, data_range=1.0, flavour=flavour)
        row["psnr_dehazed"] = psnr(dehazed, clear, data_range=1.0)
    if pred.transmission is not None:
        t_true = _unit_at(sample.transmission, img_size, scoring["map_resize"])
        t_pred = _unit_at(pred.transmission, img_size, scoring["map_resize"])
        row["ssim_transmission"] = ssim(t_pred, t_true, data_range=1.0, flavour=flavour)
    if pred.airlight is not None:
        row["airlight_abs_error"] = float(np.mean(np.abs(pred.airlight - sample.airlight.astype(np.float64))))
    if pred.depth is not None:
        gt = sample.depth
        dsize = gt.shape if scoring["depth_score_size"] is None else tuple(scoring["depth_score_size"])
        if gt.shape != dsize:  # missing ground truth (0) must stay missing, not blend in
            gt = resize_depth(gt, dsize, INTERPOLATION[scoring["map_resize"]])
        depth = np.maximum(_resize(pred.depth, dsize, scoring["map_resize"]), 0)
        lo, hi = scoring["depth_range"]
        row["depth_scaling"] = "median" if pred.depth_scale_free else "none"
        if not valid_depth(gt, lo, hi).any():
            # the data's fault, not the model's (e.g. a scene beyond the protocol's depth range):
            # nothing to score, the metrics stay empty and depth_n_valid says why
            return row
        if pred.depth_scale_free:
            factor = median_scale_factor(depth, gt, min_depth=lo, max_depth=hi)
            depth = depth * np.float32(factor)
            row["depth_scale_factor"] = factor
        m = depth_metrics(depth, gt, min_depth=lo, max_depth=hi)
        for k in DEPTH_METRICS:
            row[f"depth_{k}"] = getattr(m, k)
        row["depth_n_valid"] = m.n_valid
    return row


# -- provenance ----------------------------------------------------------------------------------


def git_commit() -> str | None:
    """The commit of hazebench's own checkout (an editable install), or None: a package
    installed into some other repository's folder must not report that repository."""
    here = Path(__file__).resolve().parent
    pyproject = here.parent / "pyproject.toml"
    if not pyproject.exists() or 'name = "hazebench"' not in pyproject.read_text():
        return None
    try:
        out = subprocess.run(["git", "-C", str(here.parent), "rev-parse", "--show-toplevel", "HEAD"],
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    lines = out.stdout.split()
    if out.returncode != 0 or len(lines) != 2 or Path(lines[0]).resolve() != here.parent:
        return None
    dirty = subprocess.run(["git", "-C", str(here.parent), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, timeout=5).stdout.strip()
    return lines[1] + ("-dirty" if dirty else "")


def machine_description() -> dict[str, Any]:
    import sys

    import h5py

    info = {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "opencv": cv2.__version__,
        "h5py": h5py.__version__,
    }
    if "torch" in sys.modules:
        torch = sys.modules["torch"]
        info["torch"] = torch.__version__
        info["cuda"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return info


def _weights_entry(weights: str | None) -> dict[str, Any]:
    """The weights of a run: ``path`` (to load them again), ``sha256``, and ``name``, what the
    leaderboard shows: the path, or for weights shipped with hazebench their place in the
    package (the same on every machine)."""
    if weights is None:
        return {"path": None, "sha256": None, "name": None}
    p = Path(weights)
    if not p.exists():
        raise ModelError(f"weights file not found: {p}")
    path = p.resolve()
    from hazebench import baselines

    shipped = Path(baselines.__file__).resolve().parent
    name = f"hazebench.baselines/{path.relative_to(shipped).as_posix()}" if path.is_relative_to(shipped) else str(path)
    return {"path": str(path), "sha256": _io.sha256_file(p) if p.is_file() else None, "name": name}


# -- the run -------------------------------------------------------------------------------------


PSNR_CAP_DB = 100.0  # identical images have infinite PSNR; means count them as 100 dB


def aggregate(tuples, *, depth_aggregation: str = "image-mean") -> dict[str, dict[str, float]]:
    """Mean and 95 % bootstrap interval (frames resampled) of every metric over the tuples
    that have it. Depth metrics follow the protocol's ``depth_aggregation``: the mean of
    per-tuple values (``image-mean``) or pooled over all valid pixels (``pixel-pooled``)."""
    out = {}
    for m in METRICS:
        values = tuples[m].to_numpy(dtype=np.float64)
        keep = ~np.isnan(values)
        values = values[keep]
        if m == "psnr_dehazed":
            values = np.minimum(values, PSNR_CAP_DB)
        frames = tuples["frame"].to_numpy()[keep]
        kw: dict[str, Any] = {"groups": frames}
        if m.startswith("depth_") and depth_aggregation == "pixel-pooled":
            kw["weights"] = tuples["depth_n_valid"].to_numpy(dtype=np.float64)[keep]
            kw["root"] = m in ("depth_rmse", "depth_rmse_log")
        mean, lo, hi = bootstrap_ci(values, **kw)
        out[m] = {"mean": mean, "ci_low": lo, "ci_high": hi, "n": int(values.size)}
    return out


def evaluate(
    model_spec: str,
    data: str | os.PathLike | HazyDataset,
    *,
    split: str = "test",
    weights: str | None = None,
    limit: int | None = None,
    out: str | os.PathLike | None = None,
    model=None,
    batch_size: int = 1,
    on_progress: Callable[[int, int], None] | None = None,
) -> EvaluationResult:
    """Score a model on a split of a generated dataset; writes ``tuples.parquet`` and ``run.json``.

    Parameters
    ----------
    model_spec : str
        As :func:`hazebench.models.load_model` (ignored for building when ``model`` is given,
        but recorded).
    data : path or HazyDataset
        The dataset folder.
    split, weights, limit
        Which split, the weights file for the model, and at most how many tuples (in
        manifest order).
    out : path, optional
        Results folder [default: ``results/<model>_<protocol>_<split>``, with ``_w<sha256[:8]>``
        for ``weights`` and ``_limit<n>`` for a partial run, so that neither overwrites a full one].
    model : object, optional
        An already built model.
    batch_size : int
        Images per ``predict_batch`` call, for models that define it (default 1: ``predict``).

    Raises
    ------
    PredictionError
        A prediction of the wrong shape, dtype or range, or with non-finite values, naming the
        model and the tuple.
    """
    import pandas as pd

    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise ModelError(f"limit must be an integer >= 1, got {limit!r}")
    ds = data if isinstance(data, HazyDataset) else open_dataset(data)
    weights_info = _weights_entry(weights)
    if model is None:
        model = load_model(model_spec, weights=weights)
    if weights is None and getattr(model, "weights_path", None):  # weights the model chose itself
        weights_info = _weights_entry(str(model.weights_path))
    model_spec = canonical_spec(model_spec)
    name = str(model.name)
    scoring = ds.protocol["scoring"]
    native = ds.split(split)
    n = len(native) if limit is None else min(limit, len(native))
    if n == 0:
        raise ModelError(f"split {split!r} of {ds.path} has no tuples")
    in_size = tuple(scoring["input_size"])
    # a model may declare once that its depth is up to scale instead of flagging every prediction
    model_scale_free = bool(getattr(model, "depth_scale_free", False))
    def load(i):
        sample = native[i]
        hazy_in = _unit_at(sample.hazy, in_size, scoring["image_resize"])
        return sample, hazy_in

    def score(i, sample, pred):
        row = {"tuple_id": sample.tuple_id, "split": split, "frame": sample.frame, "draw": sample.draw,
               "airlight": float(np.mean(sample.airlight.astype(np.float64))), "beta": sample.beta,
               "hazy_sha256": native.rows.hazy_sha256.iat[i]}
        try:
            row.update(score_tuple(sample, pred, scoring))
        except ValueError as exc:
            raise PredictionError(f"model {name!r}, tuple {sample.tuple_id}: cannot be scored: {exc}") from exc
        return row

    # Sequential on purpose: OpenCV already spreads each filter over the cores, and a reader
    # or scorer thread beside the model slowed the model more than it saved (measured on
    # 2 cores), and would make its timing depend on the harness.
    rows: list[dict[str, Any]] = []
    model_seconds = 0.0
    t_start = time.perf_counter()
    batched = batch_size > 1 and callable(getattr(model, "predict_batch", None))
    step = batch_size if batched else 1
    if on_progress:
        on_progress(0, n)
    for start in range(0, n, step):
        loaded = [load(i) for i in range(start, min(start + step, n))]
        t0 = time.perf_counter()
        try:
            raws = list(model.predict_batch([h for _, h in loaded])) if batched else [model.predict(loaded[0][1])]
        except Exception as exc:  # the model's own failure: say which model and which tuple(s)
            ids = ", ".join(s.tuple_id for s, _ in loaded)
            raise PredictionError(
                f"model {name!r}, tuple{'s' if len(loaded) > 1 else ''} {ids}: "
                f"{'predict_batch' if batched else 'predict'} failed: {type(exc).__name__}: {exc}"
            ) from exc
        model_seconds += time.perf_counter() - t0
        if len(raws) != len(loaded):
            raise PredictionError(
                f"model {name!r}: predict_batch returned {len(raws)} predictions for {len(loaded)} images"
            )
        for i, (sample, _), raw in zip(range(start, n), loaded, raws):
            pred = check_prediction(name, sample.tuple_id, raw, in_size)
            if model_scale_free and pred.depth is not None:
                pred.depth_scale_free = True
            rows.append(score(i, sample, pred))
        if on_progress:
            on_progress(len(rows), n)
    total_seconds = time.perf_counter() - t_start
    tuples = pd.DataFrame(rows)
    tuples.insert(0, "model", name)

    protocol = ds.protocol
    if out is None:  # one folder per distinct run: other weights or a --limit must not overwrite it
        tag = (f"_w{weights_info['sha256'][:8]}" if weights is not None and weights_info["sha256"] else "") + (
            f"_limit{n}" if n < len(native) else "")
        out = Path("results") / f"{name}_{protocol['name']}_{split}{tag}"
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with _io.atomic_path(out / "tuples.parquet") as tmp:
        tuples.to_parquet(tmp, index=False)
    scaling = sorted({s for s in tuples["depth_scaling"].dropna()})
    record = {
        "hazebench_results": 1,
        "model": {"name": name, "spec": model_spec, "outputs": [f for f in ("dehazed", "transmission", "airlight", "depth")
                                                                 if tuples[_first_metric(f)].notna().any()],
                  "weights": weights_info, "depth_scaling": scaling[0] if len(scaling) == 1 else (scaling or None)},
        "protocol": protocol,
        "dataset": {"path": str(ds.path.resolve()), "fingerprint": ds.fingerprint, "format": ds.format,
                    "split": split, "tuples_in_split": len(native), "tuples_scored": n,
                    "scored_fingerprint": scored_fingerprint(native.rows.iloc[:n])},
        "aggregates": aggregate(tuples, depth_aggregation=scoring["depth_aggregation"]),
        "seconds_per_image": model_seconds / n,
        "harness_seconds_per_image": (total_seconds - model_seconds) / n,
        "hazebench_version": __version__,
        "git_commit": git_commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_description(),
        "tuples_sha256": _io.sha256_file(out / "tuples.parquet"),
    }
    _io.atomic_write_json(out / "run.json", record)
    return EvaluationResult(out, tuples, record)


def scored_fingerprint(rows) -> str:
    """sha256 over the scored tuples (id, haze parameters, pixel checksums): equal exactly when
    two runs scored the same tuples of the same data, whatever else their datasets held."""
    from hazebench.store import dataset_fingerprint

    return dataset_fingerprint(rows)


def _first_metric(output: str) -> str:
    return {"dehazed": "ssim_dehazed", "transmission": "ssim_transmission", "airlight": "airlight_abs_error",
            "depth": "depth_rmse"}[output]


def load_results(path: str | os.PathLike):
    """(tuples DataFrame, run record) of a results folder written by :func:`evaluate`."""
    import pandas as pd

    path = Path(path)
    run = path / "run.json"
    if not run.exists():
        raise ModelError(f"{path} is not a results folder (no run.json)")
    record = json.loads(run.read_text())
    tuples_path = path / "tuples.parquet"
    if not tuples_path.exists() or _io.sha256_file(tuples_path) != record["tuples_sha256"]:
        raise ModelError(f"{tuples_path} is missing or does not match run.json")
    return pd.read_parquet(tuples_path), record


def compare(results_a, results_b, *, resamples: int = BOOTSTRAP_RESAMPLES) -> list[dict[str, Any]]:
    """Paired comparison of two runs on the same tuples: per metric, the mean of (A - B) over
    the tuples both scored, with a 95 % bootstrap interval (frames resampled). Tuples pair by
    id and must have identical hazy images."""
    (ta, ra), (tb, rb) = load_results(results_a), load_results(results_b)
    joined = ta.merge(tb, on="tuple_id", suffixes=("_a", "_b"))
    if joined.empty:
        raise ModelError("the two runs share no tuple")
    if (joined["hazy_sha256_a"] != joined["hazy_sha256_b"]).any():
        raise ModelError("the two runs were scored on different data: tuples with the same id have different hazy images")
    frames = joined["frame_a"].to_numpy()
    pooled = ra["protocol"]["scoring"].get("depth_aggregation") == "pixel-pooled"
    rows = []
    for m in METRICS:
        a = joined[f"{m}_a"].to_numpy(dtype=np.float64)
        b = joined[f"{m}_b"].to_numpy(dtype=np.float64)
        keep = ~(np.isnan(a) | np.isnan(b))
        if not keep.any():
            continue
        a, b = a[keep], b[keep]
        if m == "psnr_dehazed":  # as aggregate does: identical images count as 100 dB, not inf
            a, b = np.minimum(a, PSNR_CAP_DB), np.minimum(b, PSNR_CAP_DB)
        kw: dict[str, Any] = {"groups": frames[keep], "resamples": resamples}
        if m.startswith("depth_") and pooled:  # the difference of the two runs' pooled values
            kw["weights_a"] = joined["depth_n_valid_a"].to_numpy(dtype=np.float64)[keep]
            kw["weights_b"] = joined["depth_n_valid_b"].to_numpy(dtype=np.float64)[keep]
            kw["root"] = m in ("depth_rmse", "depth_rmse_log")
        mean, lo, hi = paired_bootstrap_ci(a, b, **kw)
        better = "lower" if m in LOWER_IS_BETTER else "higher"
        rows.append({"metric": m, "mean_a_minus_b": mean, "ci_low": lo, "ci_high": hi, "n": int(keep.sum()),
                     "better": better, "model_a": ra["model"]["name"], "model_b": rb["model"]["name"],
                     "paired_tuples": len(joined)})
    if not rows:
        raise ModelError(
            f"the two runs ({ra['model']['name']}, {rb['model']['name']}) have no metric in common to compare"
        )
    return rows
