"""One training loop for hazebench's networks (torch is imported only when it runs).

A *task* says how to build a model, compute its loss on a batch, and describe itself; the
loop does the rest the same way for every network: the task's schedule, by default the paper's
(Adam, lr 1e-4, weight decay 1e-8, lr x 0.7 every 25 epochs, batch 4, 100 epochs), its augmentations
(scale in [1, 1.5] with depth divided by the scale, rotation in [-5, 5] degrees, horizontal
flip; one random transform per tuple applied to every map), atomic checkpoints every epoch
with optimiser and scheduler state, exact resume, the best model on a validation split, a
CSV log of every loss term, progress, DistributedDataParallel under ``torchrun`` and mixed
precision on CUDA.

Shuffling and augmentation draw from a generator seeded with (seed, epoch), so a resumed run
repeats exactly what an uninterrupted one would have done.
"""

from __future__ import annotations

import atexit
import csv
import dataclasses
import io
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import torch
import torch.nn.functional as F

from hazebench import _io
from hazebench._torch_data import batch as batch_of
from hazebench.contract import TaskOption
from hazebench.dataset import open_dataset
from hazebench.inference import CHECKPOINT_FORMAT, load_checkpoint, resolve_device

__all__ = ["TrainConfig", "Task", "TaskOption", "task_from_options", "train", "load_checkpoint", "augment_batch",
           "CHECKPOINT_FORMAT"]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """How :func:`train` trains a task: its schedule (optimiser, learning rate and its decay,
    batch, epochs), the data it sees and where it runs.

    The defaults are Lee et al.'s schedule. A task whose paper trains otherwise declares
    ``schedule``, the fields whose values differ (``RGBDepthTask.schedule``: Ma and Karaman's);
    :meth:`for_task` applies it, and ``hazebench train`` shows it as its defaults.
    """

    epochs: int = 100
    batch_size: int = 4
    lr: float = 1e-4
    weight_decay: float = 1e-8
    lr_step: int = 25
    lr_gamma: float = 0.7
    size: tuple[int, int] = (512, 512)
    augment: bool = True
    seed: int = 0
    device: str = "auto"
    val_fraction: float = 0.1  # the last frames of the train split, held out for best.pt (0: none)
    optimizer: str = "adam"  # or "sgd" (with momentum), e.g. Ma and Karaman's schedule
    momentum: float = 0.9
    limit: int | None = None  # at most this many training tuples (demos, tests)
    # fresh haze every epoch, made on the fly on the device from the split's stored frames
    # (hazebench.online, keyed by seed and epoch); validation keeps the stored tuples
    online: bool = False
    # which epoch best.pt keeps: "val_total" (the lowest validation loss: Lee et al.'s total,
    # which the depth term dominates), "last", or "val_METRIC" for a metric the validation
    # scores as the harness does (VAL_METRICS: the best value in its own direction)
    select: str = "val_total"
    # the stopping rule: end before ``epochs`` once this many epochs in a row have not bettered
    # the validation value that ``select`` keeps (None: train every epoch)
    patience: int | None = None

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["size"] = list(self.size)
        return d

    @classmethod
    def for_task(cls, task, **overrides) -> TrainConfig:
        """These defaults, then the task's declared ``schedule`` (a task, or its class, without
        one keeps them), then ``overrides``.

        Raises
        ------
        ValueError
            A schedule naming a field TrainConfig does not have.
        """
        schedule = dict(getattr(task, "schedule", None) or {})
        fields = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(schedule) - set(fields))
        if unknown:
            raise ValueError(f"task {getattr(task, 'name', task)!r} declares a schedule with unknown fields "
                             f"{', '.join(unknown)}; TrainConfig has {', '.join(fields)}")
        return cls(**{**schedule, **overrides})


# what the validation scores each epoch, as the harness does (tasks with ``predictions``)
VAL_METRICS = ("ssim_dehazed", "psnr_dehazed", "ssim_transmission", "airlight_abs_error", "depth_rmse")


def _check_select(select: str) -> None:
    if select not in ("val_total", "last", *(f"val_{m}" for m in VAL_METRICS)):
        raise ValueError(f"select must be val_total, last or one of {', '.join(f'val_{m}' for m in VAL_METRICS)}, "
                         f"got {select!r}")


def _better(select: str, new: float, old: float) -> bool:
    """Whether validation value ``new`` beats ``old`` under the selection rule ``select``."""
    if math.isnan(new):
        return False
    if math.isnan(old) or math.isinf(old):
        return True
    if select == "val_total":
        return new < old
    from hazebench.metrics.records import metric_record

    return new < old if metric_record(select[4:]).lower_is_better else new > old


def selection_rule(cfg: TrainConfig) -> str:
    """Which epoch ``best.pt`` holds under ``cfg``, in words."""
    if cfg.val_fraction <= 0:
        return "the last epoch: no validation split"
    return {"val_total": "lowest validation loss", "last": "the last epoch"}.get(
        cfg.select, f"best validation {cfg.select[4:]}")


def best_epoch(log, select: str) -> int:
    """The epoch (1-based) that ``select`` keeps among a training log's rows (``log.csv`` as a
    DataFrame), as :func:`train` chose it: the last for ``"last"``, else the first epoch with the
    best value in the metric's direction."""
    _check_select(select)
    if select == "last":
        return int(log["epoch"].iloc[-1])
    best, chosen = math.inf, int(log["epoch"].iloc[-1])
    for epoch, value in zip(log["epoch"], log[select]):
        if _better(select, float(value), best):
            best, chosen = float(value), int(epoch)
    return chosen


class Task(Protocol):
    """What :func:`train` needs to know about a network. A task may also declare, as class
    attributes, the facts ``hazebench train NAME`` reads (the CLI knows no network by name):

    - ``schedule``: :class:`TrainConfig` fields and the values its paper trains with
      (:meth:`TrainConfig.for_task`);
    - ``options``: its own options (:class:`TaskOption`), and ``from_options(**values)``, a
      classmethod that builds the task from them (without it, the class is called with them);
    - ``size_multiple``: training sizes must be multiples of it (an encoder's stride);
    - ``term_labels``: short labels of its loss terms, for the progress line;
    - ``paper_preset(given, data)``: a classmethod for ``--paper``, that refuses (ValueError)
      what would make the run other than the paper's (``given``: the options set on the command
      line, by name) and returns the training-loop options it fixes.
    """

    name: str

    def build(self) -> torch.nn.Module: ...

    def loss(self, model: torch.nn.Module, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]: ...

    def describe(self) -> dict[str, Any]: ...


# -- data ------------------------------------------------------------------------------------------


def augment_batch(batch: dict[str, torch.Tensor], gen: torch.Generator) -> dict[str, torch.Tensor]:
    """The paper's augmentations, one random draw per tuple, the same warp for every map.

    Zooming in by ``s`` makes the scene look ``s`` times closer, so depth is divided by ``s``;
    the transmission is unchanged (depth is normalised per scene). Borders left by the rotation
    are filled by reflection.
    """
    n, _, h, w = batch["hazy"].shape
    dev = batch["hazy"].device  # drawn on the CPU (the generator's), applied where the batch is
    s = 1.0 + 0.5 * torch.rand(n, generator=gen)
    angle = (torch.rand(n, generator=gen) * 10.0 - 5.0) * math.pi / 180.0
    flip = torch.where(torch.rand(n, generator=gen) < 0.5, -1.0, 1.0)
    cos, sin = torch.cos(angle) / s, torch.sin(angle) / s
    # a rotation in pixels, written in affine_grid's coordinates (-1..1 across each side), so
    # that a non-square image is rotated, not sheared; the zoom is centred
    theta = torch.stack([torch.stack([cos * flip, -sin * (h / w), torch.zeros(n)], 1),
                         torch.stack([sin * flip * (w / h), cos, torch.zeros(n)], 1)], 1)
    out = dict(batch)
    valid = (batch["depth"] > 0).to(batch["depth"].dtype)
    for key, x in (("hazy", batch["hazy"]), ("clear", batch["clear"]), ("transmission", batch["transmission"]),
                   ("depth", batch["depth"]), ("valid", valid)):
        grid = F.affine_grid(theta.to(dev, x.dtype), list(x.shape), align_corners=False)
        out[key] = F.grid_sample(x, grid, mode="bilinear", padding_mode="reflection", align_corners=False)
    # missing depth (0) stays missing: only pixels whose warp drew on measured depth alone keep it
    keep = out.pop("valid") > 0.999
    out["depth"] = torch.where(keep, out["depth"] / s[:, None, None, None].to(dev, out["depth"].dtype),
                               torch.zeros_like(out["depth"]))
    return out


# -- checkpoints -----------------------------------------------------------------------------------


def _save(path: Path, state: dict) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    _io.atomic_write_bytes(path, buf.getvalue())


# -- the loop --------------------------------------------------------------------------------------


def _online_batches(ds, split: str, view, cfg: TrainConfig, device) -> Callable[[list[int], int], dict]:
    """``batch(indices, epoch)``: fresh haze of the split's tuples ``indices`` for ``epoch``
    (:class:`hazebench.online.OnlineHaze` with ``fresh_seed = cfg.seed``), made by
    :func:`hazebench.online.haze_batch` on ``device`` from the dataset's stored frames, then
    brought to ``cfg.size`` there (bilinear; missing depth kept missing)."""
    from torch.utils.data import default_collate

    from hazebench._torch_data import TENSOR_KEYS
    from hazebench.online import OnlineHaze, dataset_frames, haze_batch

    haze = OnlineHaze(dataset_frames(ds, split), ds.protocol, fresh_seed=cfg.seed, split=split)
    # the manifest lists every draw of a frame together, frame by frame: tuple i of the split is
    # tuple i of the online haze (the same frame and draw, another draw of its haze)
    positions = [haze.position(i) for i in range(len(haze))]
    if [(haze.frames.indices[k], d) for k, d in positions] != list(zip(view.rows.frame, view.rows.draw)):
        raise ValueError(f"split {split!r} of {ds.path} does not list each frame's draws together, or lacks some: "
                         "it cannot be trained --online")
    items = haze.torch()

    def batch(indices: list[int], epoch: int) -> dict:
        haze.set_epoch(epoch)
        made = haze_batch(default_collate([items[i] for i in indices]), ds.protocol, device)
        return {k: _resize_map(made[k], cfg.size, depth=k == "depth") if made[k].ndim == 4 else made[k]
                for k in TENSOR_KEYS}

    return batch


def _resize_map(x: torch.Tensor, size: tuple[int, int], *, depth: bool = False) -> torch.Tensor:
    """N x C x H x W maps to ``size`` (bilinear, pixel centres as OpenCV's INTER_LINEAR); depth
    with its validity, so a pixel that draws on a missing (0) one becomes missing."""
    size = tuple(size)
    if tuple(x.shape[-2:]) == size:
        return x
    if not depth:
        return F.interpolate(x, size=size, mode="bilinear", align_corners=False).clamp_(0, 1)
    valid = (x > 0).to(x.dtype)
    weight = F.interpolate(valid, size=size, mode="bilinear", align_corners=False)
    total = F.interpolate(x * valid, size=size, mode="bilinear", align_corners=False)
    return torch.where(weight > 0.999, total / weight.clamp_min(1e-12), torch.zeros_like(total))


def _split_train_val(view, fraction: float) -> tuple[list[int], list[int]]:
    frames = list(dict.fromkeys(view.rows.frame.tolist()))
    n_val = max(1, int(math.ceil(fraction * len(frames)))) if fraction > 0 and len(frames) > 1 else 0
    val_frames = set(frames[len(frames) - n_val:])
    is_val = view.rows.frame.isin(val_frames).to_numpy()
    return [i for i in range(len(view)) if not is_val[i]], [i for i in range(len(view)) if is_val[i]]


def train(
    task: Task,
    data: str | os.PathLike,
    out: str | os.PathLike,
    cfg: TrainConfig | None = None,
    *,
    split: str = "train",
    resume: bool = False,
    on_step: Callable[[int, int, int, dict[str, float]], None] | None = None,
    on_epoch: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Train ``task``'s model on ``split`` of the dataset at ``data``; checkpoints go to ``out``.

    Writes ``out/last.pt`` (every epoch), ``out/best.pt`` (the epoch ``cfg.select`` keeps: by
    default the lowest validation loss) and ``out/log.csv``, with the validation scores of
    tasks that predict (``val_ssim_dehazed`` ...: :func:`_validation_scores`). Returns the
    final checkpoint state. Under ``torchrun`` (``WORLD_SIZE`` > 1) each process trains on its
    share of every batch with DistributedDataParallel (gloo on CPU, nccl on CUDA) and only rank
    0 writes. Without ``cfg``: ``TrainConfig.for_task(task)``.
    """
    cfg = TrainConfig.for_task(task) if cfg is None else cfg
    _check_select(cfg.select)
    if cfg.patience is not None:
        if isinstance(cfg.patience, bool) or not isinstance(cfg.patience, int) or cfg.patience < 1:
            raise ValueError(f"patience must be a whole number of epochs from 1, got {cfg.patience!r}")
        if cfg.val_fraction == 0 or cfg.select == "last":
            raise ValueError("patience stops on the validation value that select keeps: it needs a validation split "
                             "(val_fraction > 0) and a select other than last")
    multiple = getattr(task, "size_multiple", 1)
    if any(int(v) % multiple for v in cfg.size):
        raise ValueError(f"task {task.name!r} trains at sizes that are multiples of {multiple}, got "
                         f"{' x '.join(map(str, cfg.size))}")
    if cfg.select.startswith("val_") and cfg.select != "val_total" and not hasattr(task, "predictions"):
        raise ValueError(f"task {task.name!r} cannot be scored during training: select val_total or last")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    device = resolve_device(cfg.device)
    if world > 1:
        import torch.distributed as dist

        if not dist.is_initialized():
            dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
            # a group left alive at exit can abort the process as its threads are torn down
            # ("terminate called without an active exception"): the one made here is ended first
            atexit.register(_end_group)
        if device.type == "cuda":
            device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
            torch.cuda.set_device(device)
    out = Path(out)
    last, best_path, log_path = out / "last.pt", out / "best.pt", out / "log.csv"
    if not resume and rank == 0 and last.exists():
        raise ValueError(f"{out} already holds a training run (last.pt): pass --resume to continue it")

    ds = open_dataset(data)  # a bad dataset is refused before anything is made
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    view = ds.split(split, size=tuple(cfg.size))
    train_idx, val_idx = _split_train_val(view, cfg.val_fraction)
    if cfg.limit is not None:
        train_idx = train_idx[: cfg.limit]
    if not train_idx:
        raise ValueError(f"split {split!r} of {ds.path} leaves no training tuples")

    online = _online_batches(ds, split, view, cfg, device) if cfg.online else None

    torch.manual_seed(cfg.seed)
    model = task.build().to(device)
    if cfg.optimizer == "adam":
        optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    elif cfg.optimizer == "sgd":
        optimizer = torch.optim.SGD(model.parameters(), lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)
    else:
        raise ValueError(f"optimizer must be adam or sgd, got {cfg.optimizer!r}")
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_step, gamma=cfg.lr_gamma)
    start_epoch, best, history = 0, math.inf, []
    resumed_state: dict[str, Any] = {}
    if resume and last.exists():
        state = load_checkpoint(last, map_location=device)
        differ = other_configuration(state, task, cfg)
        if differ:
            raise ValueError(f"{last} was made with another configuration ({', '.join(differ)} differ); resume with "
                             "the same arguments (only --epochs, --patience and --device may change)")
        if state["dataset_fingerprint"] != ds.fingerprint:
            raise ValueError(f"{last} was trained on another dataset (fingerprints differ)")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start_epoch, best, history = state["epoch"] + 1, state["best"], list(state["history"])
        resumed_state = state
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None)
    amp = device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=amp)
    if resume and last.exists() and resumed_state.get("scaler"):
        scaler.load_state_dict(resumed_state["scaler"])

    state: dict[str, Any] = resumed_state if resume and last.exists() else {}
    for epoch in range(start_epoch, cfg.epochs):
        if _stop_now(history, cfg, world, device):  # also where a resumed run had already stopped
            break
        t0 = time.perf_counter()
        gen = torch.Generator().manual_seed(cfg.seed * 1_000_003 + epoch)
        order = [train_idx[i] for i in torch.randperm(len(train_idx), generator=gen).tolist()]
        net.train()
        sums: dict[str, float] = {}
        steps = 0
        n_steps = math.ceil(len(order) / cfg.batch_size)
        for step in range(n_steps):
            chunk = order[step * cfg.batch_size:(step + 1) * cfg.batch_size]
            if len(chunk) < world:  # every rank must take part in every gradient all-reduce
                continue
            batch = online(chunk, epoch) if online else batch_of(view, chunk)
            if cfg.augment:
                batch = augment_batch(batch, gen)  # drawn for the whole batch on every rank alike
            if world > 1:
                batch = {k: v[rank::world] for k, v in batch.items()}
            batch = {k: v.to(device) for k, v in batch.items()}
            with torch.autocast(device_type=device.type, dtype=torch.float16, enabled=amp):
                terms = task.loss(net, batch)
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(terms["total"]).backward()
            scaler.step(optimizer)
            scaler.update()
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach())
            steps += 1
            if on_step and rank == 0:
                on_step(epoch + 1, step + 1, n_steps, {k: v / steps for k, v in sums.items()})
        lr = optimizer.param_groups[0]["lr"]  # the rate this epoch used
        scheduler.step()
        means = {k: v / max(steps, 1) for k, v in sums.items()}
        if world > 1:  # the log shows the mean over all ranks' shards
            import torch.distributed as dist

            keys = sorted(means)
            vec = torch.tensor([means[k] for k in keys], dtype=torch.float64, device=device)
            dist.all_reduce(vec)
            means = dict(zip(keys, (vec / world).tolist()))
        val = _validate(task, model, view, val_idx, cfg, device) if val_idx and rank == 0 else math.nan
        scores = _validation_scores(task, model, ds, split, val_idx, device) if val_idx and rank == 0 else {}
        row = {"epoch": epoch + 1, **means, "val_total": val, **scores, "lr": lr,
               "seconds": time.perf_counter() - t0}
        history.append(row)
        if cfg.select == "last":
            improved = True
            best = val
        else:
            chosen = row.get(cfg.select, math.nan)
            improved = _better(cfg.select, chosen, best)
            best = chosen if improved else best
        state = {
            "format": CHECKPOINT_FORMAT, "task": task.describe(), "train_config": cfg.as_dict(), "epoch": epoch,
            "model": model.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
            "scaler": scaler.state_dict() if amp else {},
            "best": best, "history": history, "dataset_fingerprint": ds.fingerprint,
            "protocol": {"name": ds.protocol.name, "version": ds.protocol.version},
        }
        if rank == 0:
            if improved or not val_idx:  # best first: an interruption between the two leaves them consistent
                _save(best_path, state)
            _save(last, state)
            _write_log(log_path, history)
            if on_epoch:
                on_epoch(row)
    return state


# what a resumed run may change: how long it goes on and where it runs
_MAY_CHANGE = ("epochs", "patience", "device")


def other_configuration(state: dict[str, Any], task, cfg: TrainConfig) -> list[str]:
    """What a checkpoint's training (``state``, as :func:`train` writes it) did otherwise than
    ``task`` under ``cfg`` would: ``"task"`` and the names of the TrainConfig fields that
    differ, besides those a resumed run may change (epochs, patience, device). Empty: the same
    training."""
    # fields added since default to what runs made before them did
    old = {**TrainConfig().as_dict(), **state.get("train_config", {})}
    new = cfg.as_dict()
    recorded = state.get("task")
    same = getattr(task, "same_task", None)  # a task's own reading of records of older versions of itself
    differ = [] if (same(recorded) if same is not None else recorded == task.describe()) else ["task"]
    return differ + [k for k in new if k not in _MAY_CHANGE and old.get(k) != new[k]]


def _end_group() -> None:
    """End the process group :func:`train` made, if it is still there (at interpreter exit)."""
    import torch.distributed as dist

    if dist.is_initialized():
        dist.destroy_process_group()


def stopped_early(history: list[dict[str, Any]], cfg: TrainConfig) -> bool:
    """Whether a run with ``history`` (its epochs' log rows) has met ``cfg``'s stopping rule:
    ``cfg.patience`` epochs in a row without a better validation value of ``cfg.select`` (the
    rule is off without patience, without a validation split and under ``select="last"``)."""
    if cfg.patience is None or cfg.select == "last" or not history:
        return False
    values = [float(row.get(cfg.select, math.nan)) for row in history]
    if all(math.isnan(v) for v in values):
        return False
    best, best_at = math.inf, -1
    for i, value in enumerate(values):
        if _better(cfg.select, value, best):
            best, best_at = value, i
    return len(values) - 1 - best_at >= cfg.patience


def task_from_options(task_cls, values: dict[str, Any]):
    """Task class ``task_cls`` built from the values of its declared ``options``."""
    make = getattr(task_cls, "from_options", None)
    return make(**values) if make is not None else task_cls(**values)


def _stop_now(history: list[dict[str, Any]], cfg: TrainConfig, world: int, device) -> bool:
    """:func:`stopped_early`, decided by rank 0 (the only one that validates) for every process
    under torchrun: ranks that stopped apart would wait on each other's all-reduce for ever."""
    stop = stopped_early(history, cfg)
    if world > 1 and cfg.patience is not None:
        import torch.distributed as dist

        flag = torch.tensor([int(stop)], device=device)
        dist.broadcast(flag, 0)
        stop = bool(flag.item())
    return stop


def export_weights(src: str | os.PathLike, dest: str | os.PathLike, *, note: str = "") -> dict[str, Any]:
    """Write ``src``'s model weights without optimiser, scheduler or scaler state, with a
    ``provenance`` record (protocol, dataset fingerprint, epochs, validation loss, note)."""
    import datetime

    from hazebench import __version__

    state = load_checkpoint(src)
    keys = ("format", "task", "train_config", "epoch", "model", "best", "dataset_fingerprint", "protocol")
    missing = [k for k in keys if k not in state]
    if missing:
        raise ValueError(f"{src} is not a training checkpoint of `hazebench train` (no {', '.join(missing)}): only "
                         "last.pt or best.pt of a training run can be exported")
    provenance = {
        "protocol": f"{state['protocol']['name']} v{state['protocol']['version']}",
        "dataset_fingerprint": state["dataset_fingerprint"],
        "epochs": state["epoch"] + 1,
        "val_total": state["best"],
        "train_config": state["train_config"],
        "hazebench_version": __version__,
        "exported": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "note": note,
    }
    slim = {k: state[k] for k in keys}
    slim.update(optimizer={}, scheduler={}, scaler={}, history=[], provenance=provenance)
    _save(Path(dest), slim)
    return provenance


@torch.no_grad()
def _validate(task, model, view, idx, cfg, device) -> float:
    model.eval()
    total, n = 0.0, 0
    for start in range(0, len(idx), cfg.batch_size):
        chunk = idx[start:start + cfg.batch_size]
        batch = {k: v.to(device) for k, v in batch_of(view, chunk).items()}
        total += float(task.loss(model, batch)["total"]) * len(chunk)
        n += len(chunk)
    return total / n


@torch.no_grad()
def _validation_scores(task, model, ds, split: str, idx: list[int], device) -> dict[str, float]:
    """The validation tuples scored as ``hazebench evaluate`` scores a split: the stored tuple,
    the hazy image resized to the protocol's input size, the task's predictions
    (``task.predictions``), :func:`hazebench.scoring.score_tuple`; the mean of each of
    :data:`VAL_METRICS` the task predicts, as ``val_METRIC``. Empty for a task without
    ``predictions``."""
    predict = getattr(task, "predictions", None)
    if predict is None or not idx:
        return {}
    from hazebench.contract import check_prediction
    from hazebench.scoring import score_tuple, unit_at

    native = ds.split(split, shared_frames=True)  # read-only frame arrays, made once for its draws
    scoring = ds.protocol.scoring
    sums: dict[str, list[float]] = {m: [] for m in VAL_METRICS}
    for i in idx:
        sample = native[i]
        hazy = sample.hazy if scoring.input_size is None else unit_at(sample.hazy, scoring.input_size,
                                                                       scoring.image_resize)
        pred = check_prediction(task.name, sample.tuple_id, predict(model, [hazy], device)[0], hazy.shape[:2])
        row = score_tuple(sample, pred, scoring)
        for m in VAL_METRICS:
            if not math.isnan(row[m]):
                sums[m].append(float(row[m]))
    native.close()
    return {f"val_{m}": math.fsum(v) / len(v) for m, v in sums.items() if v}


def _write_log(path: Path, history: list[dict]) -> None:
    keys = list(dict.fromkeys(k for row in history for k in row))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys)
    writer.writeheader()
    writer.writerows(history)
    _io.atomic_write_bytes(path, buf.getvalue().encode())
