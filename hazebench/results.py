"""A run's results: the run record, its aggregates, and reading and comparing results folders.

A results folder holds ``tuples.parquet`` (one row per tuple, every metric) and ``run.json``,
the run record: what made the numbers (model and weights, protocol, dataset fingerprint,
package version, git commit, date, machine) and the aggregates over the split. Jobs K of N
(``evaluate --shard K/N``) each leave a part, ``part-K-of-N.json``, which is no result (no
``run.json``, so nothing reads it as one, and no leaderboard takes it) until
:func:`merge_results` joins the parts into the folder one run would have written. Aggregates are
means over tuples, or for depth under a protocol with ``depth_aggregation = "pixel-pooled"``
pooled over valid pixels, each with a 95 % bootstrap interval that resamples frames
(:mod:`hazebench.bootstrap`). How each metric is capped and pooled is its record's
(:mod:`hazebench.metrics.records`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import hashlib
import json
import math
import os
import platform
import re
import subprocess
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hazebench import __version__, _io, run_record
from hazebench.bootstrap import BOOTSTRAP_RESAMPLES, bootstrap_ci, paired_bootstrap_ci
from hazebench.jobs import Job
from hazebench.metrics.records import FLAVOURED, METRIC_RECORDS, OUTPUTS, Metric, headline
from hazebench.models import ModelError
from hazebench.protocol import Protocol, ProtocolError, recorded_protocol
from hazebench.run_record import RunRecord
from hazebench.store import INFO_FILE

__all__ = ["aggregate", "compare", "load_results", "write_results", "check_out_folder", "git_commit",
           "machine_description", "weights_entry", "weights_sha256", "scored_fingerprint", "write_part",
           "merge_results", "MergedResults", "part_name", "holds_parts"]

RESULT_FILES = ("tuples.parquet", "run.json")
_PART = re.compile(r"part-(\d+)-of-(\d+)\.json")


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
    # torch's version from its metadata, not from whether something imported it: the record of a
    # run must not depend on what else ran in the process (a merge of jobs, a test suite)
    from importlib.metadata import PackageNotFoundError, version

    try:
        info["torch"] = version("torch")
    except PackageNotFoundError:
        info["torch"] = None
    torch = sys.modules.get("torch")
    info["cuda"] = torch.cuda.get_device_name(0) if torch is not None and torch.cuda.is_available() else None
    return info


def weights_entry(weights: str | None) -> dict[str, Any]:
    """The weights of a run: ``path`` (to load them again), ``sha256``, and ``name``, what the
    leaderboard shows: the path, or for weights shipped with hazebench their place in the
    package (the same on every machine). For a folder of weights (a saved ``transformers``
    model, ``hf-depth``), ``sha256`` is :func:`weights_sha256`'s over its files."""
    if weights is None:
        return {"path": None, "sha256": None, "name": None}
    p = Path(weights)
    if not p.exists():
        raise ModelError(f"weights file not found: {p}")
    path = p.resolve()
    from hazebench import baselines

    shipped = Path(baselines.__file__).resolve().parent
    name = f"hazebench.baselines/{path.relative_to(shipped).as_posix()}" if path.is_relative_to(shipped) else str(path)
    return {"path": str(path), "sha256": weights_sha256(p), "name": name}


def weights_sha256(path: str | os.PathLike) -> str | None:
    """sha256 of a weights file; of a folder, sha256 over the sorted lines ``<relative path>
    <sha256 of the file>`` of every file in it (in sub-folders too), leaving out names that
    start with "." (caches and lock files that change between runs); None for anything else."""
    p = Path(path)
    if p.is_file():
        return _io.sha256_file(p)
    if not p.is_dir():
        return None
    files = sorted(f for f in p.rglob("*")
                   if f.is_file() and not any(part.startswith(".") for part in f.relative_to(p).parts))
    lines = "".join(f"{f.relative_to(p).as_posix()} {_io.sha256_file(f)}\n" for f in files)
    return hashlib.sha256(lines.encode("utf-8")).hexdigest()


# -- aggregates ----------------------------------------------------------------------------------


def _pooling(metric: Metric, depth_aggregation: str, table, keep: np.ndarray, **n_valid: str) -> dict[str, Any]:
    """The bootstrap's pooling arguments for ``metric``: where it pools over pixels, the
    valid-pixel counts of ``table``'s rows ``keep`` (``n_valid``: keyword name -> column) as
    weights, and ``root`` for a root metric; nothing for a mean over tuples."""
    if not metric.pools_pixels(depth_aggregation):
        return {}
    weights = {k: table[column].to_numpy(dtype=np.float64)[keep] for k, column in n_valid.items()}
    return {**weights, "root": metric.pools_squares}


def aggregate(tuples, *, depth_aggregation: str = "image-mean") -> dict[str, dict[str, float]]:
    """Mean and 95 % bootstrap interval (frames resampled) of every metric over the tuples
    that have it, values above a metric's cap counted at the cap. Depth metrics follow the
    protocol's ``depth_aggregation``: the mean of per-tuple values (``image-mean``) or pooled
    over all valid pixels (``pixel-pooled``)."""
    out = {}
    all_frames = tuples["frame"].to_numpy()
    for m in METRIC_RECORDS:
        values = tuples[m.name].to_numpy(dtype=np.float64)
        keep = ~np.isnan(values)
        values = m.capped(values[keep])
        frames = all_frames[keep]
        kw = _pooling(m, depth_aggregation, tuples, keep, weights="depth_n_valid")
        mean, lo, hi = bootstrap_ci(values, groups=frames, **kw)
        out[m.name] = {"mean": mean, "ci_low": lo, "ci_high": hi, "n": int(values.size)}
    return out


# -- the results folder --------------------------------------------------------------------------


def write_results(out: Path, tuples, *, model: dict[str, Any], protocol: Protocol, dataset: dict[str, Any],
                  model_seconds: float, total_seconds: float, flavour: str | None = None,
                  provenance: dict[str, Any] | None = None,
                  depth_scoring: dict[str, Any] | None = None, timing: str | None = None) -> dict[str, Any]:
    """Write ``tuples.parquet`` and the run record ``run.json`` into ``out``; returns the record.

    ``model``: name, spec and weights (:func:`weights_entry`); ``dataset``: what
    :func:`evaluate` knows of the data (path, fingerprint, format, split, tuple counts and
    ``scored_fingerprint``, :func:`scored_fingerprint` of the scored manifest rows).
    ``provenance``: for a run made by jobs (:func:`merge_results`), its ``git_commit``,
    ``date`` and ``machine`` in place of this process's, and each job's own (``jobs``).
    ``flavour``: the image-metric flavour it was scored in (``evaluate --flavour``), recorded as
    ``flavour`` [default: the protocol's ``ssim_flavour``].
    ``depth_scoring``: the depth alignment, crop and cap
    (:meth:`hazebench.scoring.DepthOptions.as_dict`) [default: the defaults]. ``timing``: how
    the seconds were measured, recorded as ``timing`` (:data:`hazebench.harness.TIMING`).
    """
    out.mkdir(parents=True, exist_ok=True)
    (out / "run.json").unlink(missing_ok=True)  # an earlier run's record never stands beside new tuples
    with _writing(out / "tuples.parquet"), _io.atomic_path(out / "tuples.parquet") as tmp:
        tuples.to_parquet(tmp, index=False)
    scaling = sorted({s for s in tuples["depth_scaling"].dropna()})
    n = len(tuples)
    record = RunRecord.new(
        model=model, outputs=[f for f in OUTPUTS if tuples[headline(f).name].notna().any()],
        depth_scaling=scaling[0] if len(scaling) == 1 else (scaling or None),
        depth_scoring=_depth_scoring(depth_scoring), protocol=protocol.as_dict(),
        flavour=flavour or protocol.scoring.ssim_flavour, dataset=dataset,
        aggregates=aggregate(tuples, depth_aggregation=protocol.scoring.depth_aggregation),
        seconds_per_image=model_seconds / n, harness_seconds_per_image=(total_seconds - model_seconds) / n,
        version=__version__, git_commit=git_commit(),
        date=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"), machine=machine_description(),
        tuples_sha256=_io.sha256_file(out / "tuples.parquet"), timing=timing,
    ).json
    record.update(provenance or {})
    try:
        with _writing(out / "run.json"):
            _io.atomic_write_json(out / "run.json", record)
    except OSError:
        (out / "tuples.parquet").unlink(missing_ok=True)  # no run.json: the tuples alone look like a result
        raise
    return record


@contextlib.contextmanager
def _writing(path: Path):
    """Name the file in a write's OSError (a full disk says only "[Errno 28] No space left on
    device"); nothing half-written is left (atomic_path)."""
    try:
        yield
    except OSError as exc:
        why = os.strerror(exc.errno) if exc.errno else str(exc)
        error = OSError(f"cannot write {path}: {why}; nothing of this run was kept")
        error.errno = exc.errno
        raise error from None


def check_out_folder(out: Path, dataset: Path, *, model: dict[str, Any], protocol: Protocol, fingerprint: str,
                     flavour: str | None = None,
                     split: str, tuples: int, jobs: int | None = None,
                     depth_scoring: dict[str, Any] | None = None) -> None:
    """Refuse a results folder that would overwrite something else: the dataset (or a folder
    inside it, or another dataset), a folder of other files, or the results of another
    configuration (model, weights, protocol, data, split, tuple count or depth scoring,
    ``depth_scoring`` as :func:`write_results`). The same configuration's folder is a rerun and
    is replaced.

    ``jobs``: N for a job of N (``evaluate --shard K/N``) or their merge, which share the
    folder with the other jobs' parts of the same configuration; a folder holding parts is
    refused to anything else (a one-machine run: merge them or pass another folder).

    ``flavour``: the image-metric flavour [default: the protocol's]; results in another are
    another run's.

    Raises
    ------
    ModelError
        Naming the folder and what it holds.
    """
    out, dataset = Path(out).resolve(), Path(dataset).resolve()
    if out == dataset or dataset in out.parents:
        raise ModelError(f"--out {out} is {'the' if out == dataset else 'inside the'} dataset {dataset}: results go "
                         "in a folder of their own")
    if not out.exists():
        return
    if not out.is_dir():
        raise ModelError(f"--out {out} is a file, not a folder")
    from hazebench.store import PLAN_FILE

    if (out / INFO_FILE).exists() or (out / PLAN_FILE).exists():
        raise ModelError(f"--out {out} holds a dataset: results go in a folder of their own")
    parts = sorted(p for p in out.iterdir() if _PART.fullmatch(p.name))
    others = sorted(p.name for p in out.iterdir()
                    if p.name not in RESULT_FILES and ".tmp-" not in p.name and not _PART.fullmatch(p.name))
    if others:
        raise ModelError(f"--out {out} is not a results folder (it holds {', '.join(others[:3])}"
                         f"{' ...' if len(others) > 3 else ''}): pass another --out")
    if parts and jobs is None:
        raise ModelError(f"--out {out} holds the parts of jobs (evaluate --shard K/N): join them with `hazebench "
                         f"merge {out}`, or pass another --out")
    # this run's key, as _run_key reads it from a record
    ours = _run_key({"model": model, "protocol": {"name": protocol.name, "version": protocol.version,
                                                  "scoring": {"ssim_flavour": protocol.scoring.ssim_flavour}},
                     "dataset": {"fingerprint": fingerprint, "split": split, "tuples_scored": tuples},
                     "depth_scoring": depth_scoring, "flavour": flavour})
    for part in parts:
        n = int(_PART.fullmatch(part.name).group(2))
        if n != jobs:
            raise ModelError(f"--out {out} holds {part.name}, a part of {n} jobs, not {jobs}: give every job the same "
                             "N, or pass another --out")
        _check_same_run(out, part, ours)
    if (out / "run.json").exists():  # else the tuples of a run that did not finish: replaced
        _check_same_run(out, out / "run.json", ours)


def _run_key(rec: dict[str, Any]) -> tuple:
    """What a run record (or a job's part) says was scored how: model, parameters, weights,
    protocol and its version, dataset, split, tuple count, depth scoring, image-metric flavour."""
    return (rec["model"]["spec"], rec["model"].get("params", {}), rec["model"]["weights"]["sha256"],
            rec["protocol"]["name"], rec["protocol"]["version"], rec["dataset"]["fingerprint"],
            rec["dataset"]["split"], rec["dataset"]["tuples_scored"], _depth_scoring(rec.get("depth_scoring")),
            run_record.flavour(rec))


def _depth_scoring(options: dict[str, Any] | None) -> dict[str, Any]:
    """Depth alignment, crop and cap as a record holds them; the defaults for ``None`` (a record
    made before they were options, or none given)."""
    from hazebench.scoring import DepthOptions

    return DepthOptions.from_dict(options).as_dict()


def _check_same_run(out: Path, path: Path, ours: tuple) -> None:
    try:
        theirs = _run_key(json.loads(path.read_text()))
    except (OSError, ValueError, KeyError, TypeError):
        raise ModelError(f"--out {out}: its {path.name} cannot be read: pass another --out or remove the "
                         "folder") from None
    if theirs != ours:
        names = ("model", "parameters", "weights", "protocol", "protocol version", "dataset", "split", "tuples",
                 "depth scoring", "flavour")
        diff = next(f"{n} {a!r} there, {b!r} now" for n, a, b in zip(names, theirs, ours) if a != b)
        what = "the results" if path.name == "run.json" else f"a part ({path.name})"
        raise ModelError(f"--out {out} holds {what} of another run ({diff}): pass another --out, or remove "
                         "the folder to replace them")


def scored_fingerprint(rows) -> str:
    """sha256 over the scored tuples (id, haze parameters, pixel checksums): equal exactly when
    two runs scored the same tuples of the same data, whatever else their datasets held."""
    from hazebench.store import dataset_fingerprint

    return dataset_fingerprint(rows)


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


def verdict(mean: float, lo: float, hi: float, better: str, names: tuple[str, str]) -> str:
    """What a paired interval of A - B says, for a metric where ``better`` is "higher" or "lower"."""
    if math.isnan(lo):
        return "too few frames to tell"
    if lo > 0 or hi < 0:
        a_better = (mean > 0) == (better == "higher")
        return f"{names[0] if a_better else names[1]} better"
    return "no clear difference"


def compare(results_a, results_b, *, resamples: int = BOOTSTRAP_RESAMPLES) -> list[dict[str, Any]]:
    """Paired comparison of two runs on the same tuples: per metric, the mean of (A - B) over
    the tuples both scored, with a 95 % bootstrap interval (frames resampled). Tuples pair by
    id and must have identical hazy images. Each row's ``verdict`` says what the interval
    shows: which model is better, "no clear difference" (it includes 0), or "too few frames
    to tell" (no interval)."""
    (ta, ra), (tb, rb) = load_results(results_a), load_results(results_b)
    joined = ta.merge(tb, on="tuple_id", suffixes=("_a", "_b"))
    if joined.empty:
        raise ModelError("the two runs share no tuple")
    if (joined["hazy_sha256_a"] != joined["hazy_sha256_b"]).any():
        raise ModelError("the two runs were scored on different data: tuples with the same id have different "
                         "hazy images")
    flavoured = [m.name for m in FLAVOURED]
    if run_record.flavour(ra) != run_record.flavour(rb) and any(
            joined[f"{m}_a"].notna().any() and joined[f"{m}_b"].notna().any() for m in flavoured):
        raise ModelError(f"the two runs were scored in different image-metric flavours ({run_record.flavour(ra)}, "
                         f"{run_record.flavour(rb)}): their SSIM and PSNR are not the same measurement; compare runs "
                         "of one flavour (evaluate --flavour)")
    frames = joined["frame_a"].to_numpy()
    # a run record's protocol, as written (records of older versions may lack newer keys)
    depth_aggregation = ra["protocol"]["scoring"].get("depth_aggregation", "image-mean")
    names = ra["model"]["name"], rb["model"]["name"]
    rows = []
    for m in METRIC_RECORDS:
        a = joined[f"{m.name}_a"].to_numpy(dtype=np.float64)
        b = joined[f"{m.name}_b"].to_numpy(dtype=np.float64)
        keep = ~(np.isnan(a) | np.isnan(b))
        if not keep.any():
            continue
        a, b = m.capped(a[keep]), m.capped(b[keep])  # as aggregate does: PSNR of identical images is 100 dB, not inf
        # pooled over pixels: the difference of the two runs' pooled values
        kw = _pooling(m, depth_aggregation, joined, keep, weights_a="depth_n_valid_a", weights_b="depth_n_valid_b")
        mean, lo, hi = paired_bootstrap_ci(a, b, groups=frames[keep], resamples=resamples, **kw)
        rows.append({"metric": m.name, "mean_a_minus_b": mean, "ci_low": lo, "ci_high": hi, "n": int(keep.sum()),
                     "better": m.better, "model_a": names[0], "model_b": names[1], "paired_tuples": len(joined),
                     "verdict": verdict(mean, lo, hi, m.better, names)})
    if not rows:
        raise ModelError(
            f"the two runs ({ra['model']['name']}, {rb['model']['name']}) have no metric in common to compare"
        )
    return rows


# -- jobs K of N: evaluate --shard and merge ----------------------------------------------------


def part_name(job: Job) -> str:
    """The part file job ``K/N`` of an evaluation leaves in the results folder."""
    return f"part-{job.k}-of-{job.n}.json"


def holds_parts(folder: Path) -> bool:
    """Whether ``folder`` holds parts of an evaluation by jobs (``part-K-of-N.json``)."""
    return folder.is_dir() and any(_PART.fullmatch(p.name) for p in folder.iterdir())


def write_part(out: Path, rows: list[dict[str, Any]], *, job: Job, first: int, model: dict[str, Any],
               protocol: Protocol, dataset: dict[str, Any], limit: int | None, model_seconds: float,
               flavour: str | None = None,
               total_seconds: float, depth_scoring: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write job ``job``'s share of an evaluation, the per-tuple ``rows`` of tuples ``first``
    onwards, into ``out/part-K-of-N.json``, with what :func:`write_results` needs to record the
    run once every part is there (:func:`merge_results`); returns the part's record.

    The rows are kept as JSON, whose numbers read back as the very floats and integers written
    (NaN and infinity included), so that the merged ``tuples.parquet`` is built from the same
    values as a one-machine run's.
    """
    out.mkdir(parents=True, exist_ok=True)
    columns = list(rows[0]) if rows else []
    if any(list(r) != columns for r in rows):  # pragma: no cover - score() builds every row alike
        raise ModelError(f"the rows of job {job} do not all have the same columns")
    record = {
        "hazebench_results_part": 1,
        "job": {"k": job.k, "n": job.n, "first": first, "stop": first + len(rows)},
        "model": model,
        "depth_scoring": _depth_scoring(depth_scoring),
        "protocol": protocol.as_dict(),
        "flavour": flavour or protocol.scoring.ssim_flavour,
        "dataset": dataset,
        "limit": limit,
        "model_seconds": model_seconds,
        "total_seconds": total_seconds,
        "hazebench_version": __version__,
        "git_commit": git_commit(),
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "machine": machine_description(),
        "columns": columns,
        "rows": [[r[c] for c in columns] for r in rows],
    }
    record["rows_sha256"] = _rows_sha256(record)
    path = out / part_name(job)
    with _writing(path):
        _io.atomic_write_bytes(path, (json.dumps(record) + "\n").encode("utf-8"))
    return record


@dataclasses.dataclass(frozen=True)
class MergedResults:
    out: Path
    tuples: Any  # pandas.DataFrame
    record: dict[str, Any]  # run.json
    limit: int | None  # the jobs' --limit


def _rows_sha256(record: dict[str, Any]) -> str:
    """The checksum of a part's job, columns and rows as JSON writes them (NaN included), so that
    scores edited after the job wrote them are found at merge."""
    payload = json.dumps([record["job"], record["columns"], record["rows"]])
    return hashlib.sha256(payload.encode()).hexdigest()


def _read_parts(folder: Path) -> list[tuple[Path, dict[str, Any]]]:
    if not folder.is_dir():
        raise ModelError(f"{folder} is not a folder")
    found = []
    for p in sorted(folder.iterdir()):
        m = _PART.fullmatch(p.name)
        if not m:
            continue
        try:
            rec = json.loads(p.read_text())
            job = (rec["job"]["k"], rec["job"]["n"])
            _run_key(rec)
        except (OSError, ValueError, KeyError, TypeError):
            raise ModelError(f"{p} cannot be read as a part of an evaluation: run its job again") from None
        if job != (int(m.group(1)), int(m.group(2))):
            raise ModelError(f"{p} holds the part of job {job[0]}/{job[1]}, not {m.group(1)}/{m.group(2)} as its "
                             f"name says: name it {part_name(Job(*job))}, or run job {m.group(1)}/{m.group(2)}")
        if rec.get("rows_sha256") != _rows_sha256(rec):
            raise ModelError(f"{p}: its scores do not match the checksum its job wrote (rows_sha256): the part was "
                             "edited or damaged; run its job again")
        found.append((p, rec))
    if not found:
        if (folder / "run.json").exists():
            raise ModelError(f"{folder} is a complete results folder (run.json): there is nothing to merge")
        raise ModelError(f"{folder} holds no parts of an evaluation (`hazebench evaluate --shard K/N` writes "
                         "part-K-of-N.json)")
    return found


def _check_part_scores(tuples, ref: dict[str, Any], parts: dict, n: int) -> None:
    """The merged rows against the data and each other: the tuples scored are the dataset's, in
    its order (where the dataset is there to ask), and a metric is NaN for every tuple (a model
    that does not predict it) or for none: one NaN among numbers is damage, not a score. (A
    depth value is NaN where no ground-truth pixel was valid, ``depth_n_valid`` 0: scoring says
    so itself.)"""
    no_depth = (tuples["depth_n_valid"] == 0).to_numpy() if "depth_n_valid" in tuples else None
    for column in tuples.columns:
        values = tuples[column]
        if values.dtype.kind != "f":
            continue
        nan = np.isnan(values.to_numpy())
        if column.startswith("depth_") and no_depth is not None:
            nan &= ~no_depth
        if nan.any() and not nan.all():
            i = int(np.flatnonzero(nan)[0])
            k = next(k for k in range(1, n + 1) if Job(k, n).block(len(tuples)).start <= i
                     < Job(k, n).block(len(tuples)).stop)
            raise ModelError(f"{parts[k][0]}: {column} of tuple {tuples['tuple_id'].iloc[i]} is NaN among numbers: "
                             "the part is damaged; run its job again")
    data = Path(ref["dataset"].get("path", ""))
    if run_record.scored_pairs(ref) or not (data / INFO_FILE).is_file():
        return  # published pairs, or a dataset not mounted here: the fingerprint still keys the run
    from hazebench.dataset import DatasetError, open_dataset

    try:
        ids = open_dataset(data, check_pixels=False).split(ref["dataset"]["split"]).rows["tuple_id"]
    except DatasetError as exc:
        raise ModelError(f"the parts' dataset cannot be opened: {exc}") from None
    want = ids.iloc[: len(tuples)].tolist()
    if tuples["tuple_id"].tolist() != want:
        raise ModelError(f"the parts score other tuples than the first {len(tuples)} of {data}'s "
                         f"{ref['dataset']['split']} split: run the jobs again")


def merge_results(folders, out: str | os.PathLike | None = None) -> MergedResults:
    """Join the parts that the N jobs of ``evaluate(..., shard="K/N")`` left into one results
    folder: ``tuples.parquet`` byte for byte the one-machine run's, ``run.json`` the same record
    but for what differs between any two runs (``date``, the ``seconds_per_image`` timings) and
    ``jobs``, each job's machine, date and timings. The timings are the jobs' model and harness
    seconds summed over all tuples.

    Parameters
    ----------
    folders : sequence of path
        The results folder every job wrote its part into (it becomes the results folder, its
        parts removed), or several folders holding the parts, with ``out``.
    out : path, optional
        The results folder to write from several folders' parts (theirs are left as they are).

    Raises
    ------
    ModelError
        No parts, parts of other runs or another number of jobs, or parts missing (named, with
        the ``--shard K/N`` that makes each) or not covering what they should.
    """
    import pandas as pd

    folders = [Path(f) for f in folders]
    if not folders:
        raise ModelError("merge needs the jobs' results folder, or their folders and --out")
    if out is None and len(folders) > 1:
        raise ModelError(f"{len(folders)} folders to merge need --out, the results folder to write")
    target = folders[0] if out is None else Path(out)
    parts: dict[int, tuple[Path, dict[str, Any]]] = {}
    for folder in folders:
        for path, rec in _read_parts(folder):
            k = rec["job"]["k"]
            if k in parts and parts[k][1] != rec:
                raise ModelError(f"two different parts of job {k}/{rec['job']['n']}: {parts[k][0]} and {path}")
            parts.setdefault(k, (path, rec))
    first_path, ref = parts[min(parts)]
    n = ref["job"]["n"]
    for path, rec in parts.values():
        if rec["job"]["n"] != n:
            raise ModelError(f"{path} is a part of {rec['job']['n']} jobs, {first_path} of {n}: merge the parts of "
                             "one set of jobs")
        if (_run_key(rec) != _run_key(ref) or rec["limit"] != ref["limit"]
                or {**rec["dataset"], "path": None} != {**ref["dataset"], "path": None}):  # mounted anywhere
            raise ModelError(f"{path} and {first_path} are parts of different runs (model, data, split or tuples)")
        if (rec["hazebench_version"], rec["git_commit"]) != (ref["hazebench_version"], ref["git_commit"]):
            raise ModelError(f"{path} and {first_path} were made by different hazebench versions "
                             f"({rec['hazebench_version']} {rec['git_commit']}, {ref['hazebench_version']} "
                             f"{ref['git_commit']}): run every job with one")
    missing = [k for k in range(1, n + 1) if k not in parts]
    if missing:
        shards = ", ".join(f"--shard {k}/{n}" for k in missing[:8]) + (" ..." if len(missing) > 8 else "")
        raise ModelError(f"{target}: {len(missing)} of {n} parts are missing ({shards}): run those jobs of "
                         "`hazebench evaluate`, then merge again")
    count = ref["dataset"]["tuples_scored"]
    rows: list[dict[str, Any]] = []
    for k in range(1, n + 1):
        path, rec = parts[k]
        block = Job(k, n).block(count)
        if (rec["job"]["first"], rec["job"]["stop"]) != (block.start, block.stop):
            raise ModelError(f"{path} holds tuples {rec['job']['first']} to {rec['job']['stop']}, not job {k}/{n}'s "
                             f"{block.start} to {block.stop}: run that job again")
        if len(rec["rows"]) != len(block):
            raise ModelError(f"{path} holds {len(rec['rows'])} rows for job {k}/{n}'s {len(block)} tuples "
                             f"({block.start} to {block.stop}): run that job again")
        rows += [dict(zip(rec["columns"], values)) for values in rec["rows"]]
    tuples = pd.DataFrame(rows)
    if tuples["tuple_id"].duplicated().any():
        raise ModelError(f"{target}: the parts score a tuple twice: run the jobs again")
    _check_part_scores(tuples, ref, parts, n)
    tuples.insert(0, "model", ref["model"]["name"])
    try:
        protocol = recorded_protocol(ref["protocol"], str(first_path))
    except ProtocolError as exc:
        raise ModelError(str(exc)) from None
    check_out_folder(target, Path(ref["dataset"]["path"]), model=ref["model"], protocol=protocol,
                     flavour=run_record.flavour(ref),
                     fingerprint=ref["dataset"]["fingerprint"], split=ref["dataset"]["split"], tuples=count, jobs=n,
                     depth_scoring=_depth_scoring(ref.get("depth_scoring")))
    jobs = [{"job": f"{k}/{n}", "tuples": len(parts[k][1]["rows"]), "date": parts[k][1]["date"],
             "model_seconds": parts[k][1]["model_seconds"], "total_seconds": parts[k][1]["total_seconds"],
             "machine": parts[k][1]["machine"]} for k in range(1, n + 1)]
    provenance = {"git_commit": ref["git_commit"], "date": max(j["date"] for j in jobs), "machine": ref["machine"],
                  "jobs": jobs}
    record = write_results(target, tuples, model=ref["model"], protocol=protocol, dataset=ref["dataset"],
                           flavour=run_record.flavour(ref),
                           model_seconds=math.fsum(j["model_seconds"] for j in jobs),
                           total_seconds=math.fsum(j["total_seconds"] for j in jobs), provenance=provenance,
                           depth_scoring=_depth_scoring(ref.get("depth_scoring")))
    for path, _ in parts.values():
        if path.parent.resolve() == target.resolve():
            path.unlink()
    return MergedResults(target, tuples, record, ref["limit"])
