"""The harness: any model, scored on a generated dataset with the exact metrics.

For each tuple of a split, the hazy image at the protocol's input size goes to the model; its
prediction is checked and scored (:mod:`hazebench.scoring`) with every metric of
:mod:`hazebench.metrics.records` whose output it predicts:

- ``ssim_dehazed``, ``psnr_dehazed``: the dehazed image against the clear one, both at
  ``image_score_size``, RGB, data range 1, SSIM flavour of the protocol;
- ``ssim_transmission``: predicted against true transmission at ``image_score_size``;
- ``airlight_abs_error``: mean over channels of ``|A_pred - A_true|``;
- depth (``depth_rmse``, ``depth_rel``, ... ``depth_delta3``): at ``depth_score_size`` against
  the stored ground truth, with the protocol's valid range; a scale-free prediction is first
  median-scaled (``depth_scaling = "median"``), a relative disparity aligned by least-squares
  scale and shift in disparity (``"scale-shift"``); ``depth`` (:class:`DepthOptions`) names
  another alignment, an evaluation crop and a depth cap.

Metrics a model does not predict are NaN (empty), never zero. The per-tuple scores and the
run record go to a results folder (:mod:`hazebench.results`); aggregates are means over
tuples with 95 % percentile-bootstrap confidence intervals that resample frames
(:mod:`hazebench.bootstrap`: 1000 resamples, fixed seed). Job K of N (``shard="K/N"``,
:mod:`hazebench.jobs`) scores the K-th of N contiguous blocks of the tuples and leaves a part
of the results, which :func:`hazebench.results.merge_results` joins.

This module is the run loop; it also offers the names its callers (the README, the docs, the
CLI) import from it, which live in the modules above.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import dataclasses
import os
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hazebench.bootstrap import bootstrap_ci
from hazebench.contract import PredictionError, check_prediction
from hazebench.dataset import HazyDataset, open_dataset
from hazebench.jobs import Job, parse_job
from hazebench.metrics.records import FLAVOURED, METRICS, PSNR_CAP_DB
from hazebench.models import ModelError, canonical_spec, load_model
from hazebench.names import MAX_NAME, check_name, inside
from hazebench.results import (
    aggregate,
    check_out_folder,
    compare,
    git_commit,
    load_results,
    scored_fingerprint,
    weights_entry,
    write_part,
    write_results,
)
from hazebench.scoring import DepthOptions, score_tuple, unit_at

__all__ = [
    "evaluate",
    "EvaluationResult",
    "METRICS",
    "bootstrap_ci",
    "PredictionError",
    # for callers of hazebench.harness; they live in scoring, results and metrics.records
    "PSNR_CAP_DB", "aggregate", "check_prediction", "compare", "git_commit", "load_results", "score_tuple",
]


@dataclasses.dataclass(frozen=True)
class EvaluationResult:
    out: Path
    tuples: Any  # pandas.DataFrame, one row per tuple (a job's: its tuples only)
    record: dict[str, Any]  # run.json (a job's: its part's record)
    # evaluate(flavours=...): one row per tuple and flavour (tuple_id, frame, flavour, the flavoured metrics)
    flavours: Any = None

    def job_summary(self, job) -> str:
        """What job ``job`` (a :class:`hazebench.jobs.Job`) scored, in one line; an empty share
        (more jobs than tuples) is said as such, not reported as work done."""
        part, total = self.record["job"], self.record["dataset"]["tuples_scored"]
        if part["first"] == part["stop"]:
            return (f"job {job}: nothing to score ({job.n} jobs share {total} tuples and this one's share is empty); "
                    f"its empty part is in {self.out}, so that merge sees every job")
        return (f"job {job}: scored tuples {part['first']} to {part['stop'] - 1} of {total} into {self.out}; when "
                f"every job is done: hazebench merge {self.out}")


# how a run's seconds were measured, by whether scoring overlapped the model (run.json "timing")
TIMING = {True: "model beside one scorer thread, OpenCV on one thread", False: "model and scoring in turn"}


def overlapped() -> bool:
    """Whether evaluate scores in a thread beside the model: with two or more cores this
    process may use, unless ``HAZEBENCH_SEQUENTIAL`` is set to anything but "" or "0"."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cores >= 2 and os.environ.get("HAZEBENCH_SEQUENTIAL", "") in ("", "0")


_AHEAD = 4  # predictions waiting to be scored at most (each holds a few full-size images)
_SCORERS = 1  # one scorer thread: a second (three threads on two cores) slowed the model more than it scored


def _now(fn, *args) -> concurrent.futures.Future:
    """``fn(*args)`` run here and now, its result or error wrapped in a finished Future (a
    Ctrl-C or exit is not an error of the tuple's: it goes on up at once)."""
    done: concurrent.futures.Future = concurrent.futures.Future()
    try:
        done.set_result(fn(*args))
    except Exception as exc:  # noqa: BLE001 - handed to the caller by result(), in tuple order
        done.set_exception(exc)
    return done


class _Pending:
    """The tuples handed to the scorer, oldest first, each ``[future, args]`` (``args``, the
    sample and its prediction, let go once the tuple is scored). Where the main thread would
    wait for the scorer it scores one itself instead (:meth:`drain`): the newest the scorer
    has not started, whose prediction is still warm in this core's cache. With the scorer the
    busier stage (it was, by 1.6-4 ms a tuple on 2026-12-21), the two stages then share the
    scoring as their loads allow; every tuple is still scored by the same function, so the rows
    are those of a sequential run, and they come out in tuple order."""

    def __init__(self, submit, fn):
        self.submit, self.fn = submit, fn
        self.items: collections.deque = collections.deque()

    def add(self, *args) -> None:
        item = [self.submit(self.fn, *args), args]
        # scored (not cancelled): its arrays can go, though its row waits for the older ones
        item[0].add_done_callback(lambda f, item=item: None if f.cancelled() else item.__setitem__(1, None))
        self.items.append(item)

    def drain(self, ahead: int):
        """The scored tuples' results (or errors, raised) in tuple order, until at most
        ``ahead`` tuples are unscored and at most ``2 * ahead`` held: scoring one the scorer has
        not started, else waiting for it."""
        while True:
            while self.items and self.items[0][0].done():
                yield self.items.popleft()[0].result()
            waiting = [item for item in self.items if not item[0].done()]
            if len(waiting) > ahead:
                self._score_or_wait(waiting[::-1])  # the newest first
            elif len(self.items) > 2 * ahead:  # the oldest, unscored, holds scored ones behind it
                self._score_or_wait(waiting[:1])
            else:
                return

    def _score_or_wait(self, candidates: list) -> None:
        for item in candidates:
            args = item[1]
            if args is not None and item[0].cancel():  # not started: this thread's now
                item[0], item[1] = _now(self.fn, *args), None
                return
        concurrent.futures.wait([item[0] for item in candidates], return_when=concurrent.futures.FIRST_COMPLETED)


@contextlib.contextmanager
def _scorer(overlap: bool):
    """``submit(fn, *args) -> Future``: with ``overlap`` (:func:`overlapped`), scorer threads
    beside this one, with OpenCV on one thread of its own meanwhile; else ``fn`` runs at once
    here (its result or error wrapped in a finished Future)."""
    if not overlap:
        yield _now
        return
    import cv2

    with _OPENCV_LOCK:  # evaluations side by side (the demo's): the first saves, the last restores
        if _OPENCV_USERS[0] == 0:
            _OPENCV_USERS[1] = cv2.getNumThreads()
            cv2.setNumThreads(1)
        _OPENCV_USERS[0] += 1
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=_SCORERS, thread_name_prefix="hazebench-scorer")
    try:
        yield pool.submit
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        with _OPENCV_LOCK:
            _OPENCV_USERS[0] -= 1
            if _OPENCV_USERS[0] == 0:
                cv2.setNumThreads(_OPENCV_USERS[1])


_OPENCV_LOCK = threading.Lock()
_OPENCV_USERS = [0, 0]  # evaluations running, OpenCV's thread count before the first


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
    params: dict[str, Any] | None = None,
    shard: str | Job | None = None,
    layout: str | None = None,
    set_name: str | None = None,
    flavour: str | None = None,
    flavours: Sequence[str] | None = None,
    depth: DepthOptions | None = None,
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
    params : dict, optional
        The model's own keyword arguments (``--set``), recorded with the results; a run with
        other parameters gets a results folder and a leaderboard row of its own.
    shard : "K/N" or Job, optional
        Score only job K of N's share (1-based): the K-th of N contiguous blocks of the
        tuples (of the first ``limit``), written as ``part-K-of-N.json`` into ``out``, the
        same folder as the whole run's, which every job may share; no ``run.json``, so no
        leaderboard row. :func:`hazebench.results.merge_results` joins the N parts into the
        results one run makes (``tuples.parquet`` byte for byte; ``run.json`` but for dates
        and timings), for models whose prediction of an image does not depend on the other
        images of its batch (with ``batch_size = 1`` always).

    layout, set_name : str, optional
        ``data`` is a folder of published hazy / clear pairs laid out as ``layout``
        (:mod:`hazebench.pairs`: ``sots``, ``hsts``, ``ntire``, ``same-name``), scored under the
        ``pairs`` protocol (each image at its own size, dehazing metrics only); ``set_name``
        names the set in the record (default: the folder's name). Unmatched images are listed
        in the record's ``dataset.unmatched``.
    flavour : str, optional
        The image-metric flavour (:data:`hazebench.metrics.FLAVOURS`) to score in, in place of
        the protocol's ``ssim_flavour`` (``evaluate --flavour``): every other choice of the
        protocol stays. Recorded as the record's ``flavour``; another flavour than the
        protocol's gets a results folder (``_flavour-NAME``) and a leaderboard row of its own.
    flavours : sequence of str, optional
        Also score the flavoured metrics (``Metric.flavoured``) of every tuple in each of these
        flavours, the images resized once (:func:`hazebench.scoring.score_flavours`); they come
        back as the result's ``flavours`` table and are not written (``hazebench
        compare-flavours``).
    depth : DepthOptions, optional
        How depth is aligned, cropped and capped (:class:`hazebench.scoring.DepthOptions`,
        ``--depth-align``, ``--depth-crop``, ``--depth-cap``) [default: ``DepthOptions()``:
        metric depth as it is, scale-free depth median-scaled, relative disparity by scale and
        shift; no crop, no cap]. Recorded as the record's ``depth_scoring``; other options get a
        results folder (``_align-...``, ``_crop-...``, ``_cap...``) and a leaderboard row of
        their own.

    Raises
    ------
    PredictionError
        A prediction of the wrong shape, dtype or range, or with non-finite values, naming the
        model and the tuple.
    """
    import pandas as pd

    from hazebench.metrics import FLAVOURS
    from hazebench.pairs import PairSet, open_pairs
    from hazebench.scoring import image_pairs, score_flavours

    job = parse_job(shard)
    for f in ([] if flavour is None else [flavour]) + list(flavours or []):  # before the model is loaded
        if f not in FLAVOURS:
            raise ModelError(f"unknown image-metric flavour {f!r}; valid: {', '.join(map(repr, FLAVOURS))}")
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise ModelError(f"limit must be an integer >= 1, got {limit!r}")
    if layout is not None:
        ds = data if isinstance(data, PairSet) else open_pairs(data, layout, name=set_name)
    else:
        ds = data if isinstance(data, (HazyDataset, PairSet)) else open_dataset(data)
    weights_info = weights_entry(weights)
    if model is None:
        model = load_model(model_spec, weights=weights, params=params)
    if weights is None and getattr(model, "weights_path", None):  # weights the model chose itself
        weights_info = weights_entry(str(model.weights_path))
    model_spec = canonical_spec(model_spec)
    name = str(model.name)
    scoring = ds.protocol.scoring
    native = ds.split(split, shared_frames=True)  # read-only frame arrays, made once for a frame's draws
    n = len(native) if limit is None else min(limit, len(native))
    if n == 0:
        raise ModelError(f"split {split!r} of {ds.path} has no tuples")
    protocol = ds.protocol
    flavour = scoring.ssim_flavour if flavour is None else flavour
    if flavour != scoring.ssim_flavour:  # the protocol's sizes and methods, another tool's metric convention
        scoring = dataclasses.replace(scoring, ssim_flavour=flavour)
    depth = DepthOptions() if depth is None else depth
    if depth.cap is not None and depth.cap <= scoring.depth_range[0]:
        raise ModelError(f"the depth cap ({depth.cap:g} m) must lie above the protocol's smallest valid depth "
                         f"({scoring.depth_range[0]:g} m)")
    if out is None:  # one folder per distinct run: other weights or a --limit must not overwrite it
        tag = (f"_w{weights_info['sha256'][:8]}" if weights is not None and weights_info["sha256"] else "") + (
            f"_limit{n}" if n < len(native) else "") + "".join(f"_{k}{v}" for k, v in sorted((params or {}).items()))
        tag += f"_flavour-{flavour}" if flavour != protocol.scoring.ssim_flavour else ""
        tag += depth.tag()
        what = f"{protocol.name}-{ds.name}" if isinstance(ds, PairSet) else protocol.name
        folder = check_name(f"{name}_{what}_{split}{tag}", "the default results folder", max_len=2 * MAX_NAME,
                            hint=" under results/ (from the model's name, the protocol, the split and --set "
                                 "values); pass --out")
        out = inside("results", folder)
    model_entry = {"name": name, "spec": model_spec, "weights": weights_info, "params": dict(params or {})}
    check_out_folder(Path(out), ds.path, model=model_entry, protocol=protocol, fingerprint=ds.fingerprint,
                     flavour=flavour,
                     split=split, tuples=n, jobs=None if job is None else job.n, depth_scoring=depth.as_dict())
    todo = range(n) if job is None else job.block(n)
    in_size = scoring.input_size
    # a model may declare once that its depth is up to scale instead of flagging every prediction
    model_scale_free = bool(getattr(model, "depth_scale_free", False))
    def load(i):
        sample = native[i]
        # in_size None (published pairs): the image as it is
        hazy_in = sample.hazy if in_size is None else unit_at(sample.hazy, in_size, scoring.image_resize)
        return sample, hazy_in

    flavour_rows: list[dict[str, Any]] = []  # flavours: per tuple and flavour
    hazy_sha256 = native.rows.hazy_sha256.tolist()  # once: a pandas lookup per tuple cost 0.3 ms

    # a frame's clear image at the scoring size, made once for the frame's draws (which follow
    # one another), one per scoring thread: the scorer and the main thread score side by side,
    # each its own frames (_Pending). Published pairs: none kept.
    frame_clear = threading.local()
    keep_clear = isinstance(ds, HazyDataset)

    def clear_at(sample):
        if not keep_clear:
            return None
        key = (sample.frame, sample.clear.shape)
        kept = getattr(frame_clear, "kept", None)
        if kept is None or kept[0] != key:
            kept = frame_clear.kept = (key, unit_at(sample.clear, scoring.image_score_size or sample.clear.shape[:2],
                                                    scoring.image_resize))
        return kept[1]

    def score(i, sample, pred):
        row = {"tuple_id": sample.tuple_id, "split": split, "frame": sample.frame, "draw": sample.draw,
               # published pairs have neither (NaN)
               "airlight": float(np.mean(sample.airlight.astype(np.float64))) if sample.airlight is not None
               else float("nan"), "beta": sample.beta if sample.beta is not None else float("nan"),
               "hazy_sha256": hazy_sha256[i]}
        extra: list[dict[str, Any]] = []
        try:
            # the prediction was checked (check_prediction) and the sample is the dataset's: its
            # pairs are not validated again; resized once for score_tuple and the flavours
            pairs = image_pairs(sample, pred, scoring, checked=True,
                                clear=clear_at(sample) if pred.dehazed is not None else None)
            row.update(score_tuple(sample, pred, scoring, depth, pairs=pairs))
            if flavours:  # the run's own flavour is score_tuple's: not scored again
                others = score_flavours(sample, pred, scoring, [f for f in flavours if f != scoring.ssim_flavour],
                                        pairs=pairs)
                own = {m.name: row[m.name] for m in FLAVOURED}
                extra = [{"tuple_id": sample.tuple_id, "frame": sample.frame, "flavour": f,
                          **(own if f == scoring.ssim_flavour else others[f])} for f in flavours]
        except ValueError as exc:
            raise PredictionError(f"model {name!r}, tuple {sample.tuple_id}: cannot be scored: {exc}") from exc
        # plain Python numbers: a job's part keeps them as JSON, and its merge must build the very
        # table this run builds from them
        return {k: v.item() if isinstance(v, np.generic) else v for k, v in row.items()}, extra

    # Scoring overlaps the model: scorer threads take each prediction while the main
    # thread reads and predicts the next tuples (NumPy and OpenCV release the GIL), and the
    # main thread scores a waiting tuple itself where it would wait for them (_Pending.drain).
    # OpenCV's own thread pool is cut to one thread meanwhile, so that the two stages do not
    # fight over the cores; rows come back in tuple order, so the results are those of a
    # sequential run.
    rows: list[dict[str, Any]] = []
    model_seconds = 0.0
    t_start = time.perf_counter()
    batched = batch_size > 1 and callable(getattr(model, "predict_batch", None))
    step = batch_size if batched else 1
    if on_progress:
        on_progress(0, len(todo))
    overlap = overlapped()  # read once: the run and its record say the same
    with _scorer(overlap) as submit:
        pending = _Pending(submit, score)

        def collect(ahead: int) -> None:
            for row, extra in pending.drain(ahead):
                rows.append(row)
                flavour_rows.extend(extra)
                if on_progress:
                    on_progress(len(rows), len(todo))

        for start in range(todo.start, todo.stop, step):
            loaded = [load(i) for i in range(start, min(start + step, todo.stop))]
            t0 = time.perf_counter()
            try:
                raws = list(model.predict_batch([h for _, h in loaded])) if batched else [model.predict(loaded[0][1])]
            except KeyboardInterrupt:  # the user's Ctrl-C, not the model's failure
                raise
            except BaseException as exc:  # the model's own failure, SystemExit included: which model, which tuple(s)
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
            for i, (sample, _), raw in zip(range(start, todo.stop), loaded, raws):
                pred = check_prediction(name, sample.tuple_id, raw, in_size or sample.hazy.shape[:2],
                                        scale_free=model_scale_free)
                pending.add(i, sample, pred)
            collect(_AHEAD)
        collect(0)
    total_seconds = time.perf_counter() - t_start
    dataset = {"path": str(ds.path.resolve()), "fingerprint": ds.fingerprint, "format": ds.format, "split": split,
               "tuples_in_split": len(native), "tuples_scored": n,
               "scored_fingerprint": scored_fingerprint(native.rows.iloc[:n]),
               **(ds.describe() if isinstance(ds, PairSet) else {})}
    tuples = pd.DataFrame(rows)
    if job is not None:
        record = write_part(Path(out), rows, job=job, first=todo.start, model=model_entry, protocol=protocol,
                            flavour=flavour,
                            dataset=dataset, limit=limit, model_seconds=model_seconds, total_seconds=total_seconds,
                            depth_scoring=depth.as_dict())
        return EvaluationResult(Path(out), tuples, record, pd.DataFrame(flavour_rows) if flavours else None)
    tuples.insert(0, "model", name)
    record = write_results(Path(out), tuples, model=model_entry, protocol=protocol, dataset=dataset, flavour=flavour,
                           model_seconds=model_seconds, total_seconds=total_seconds, depth_scoring=depth.as_dict(),
                           timing=TIMING[overlap])
    return EvaluationResult(Path(out), tuples, record, pd.DataFrame(flavour_rows) if flavours else None)
