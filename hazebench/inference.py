"""Running a model outside the training loop: its checkpoint, its input batch, and photographs
of any size.

The networks in ``baselines/`` import this module, not :mod:`hazebench.train`, so a model
depends on how its weights are stored and fed, never on how they were trained. torch is
imported inside the functions that need it: :func:`dehaze_photo` and :func:`depth_colour`
serve the classical baselines too, without torch.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from hazebench.models import ModelError, Prediction

if TYPE_CHECKING:  # pragma: no cover
    import torch

__all__ = [
    "CHECKPOINT_FORMAT",
    "resolve_device",
    "load_checkpoint",
    "load_for_inference",
    "images_to_batch",
    "dehaze_photo",
    "dehaze_photos",
    "depth_colour",
]

CHECKPOINT_FORMAT = "hazebench-checkpoint-1"


# -- networks (torch) ------------------------------------------------------------------------------


def resolve_device(name: str) -> torch.device:
    """``auto`` (CUDA where torch sees it, else CPU), ``cpu`` or ``cuda`` as a torch device.

    Raises
    ------
    ValueError
        Another name, or ``cuda`` where torch sees no CUDA device.
    """
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda was asked for, but torch sees no CUDA device")
    if name not in ("cpu", "cuda"):
        raise ValueError(f"device must be auto, cpu or cuda, got {name!r}")
    return torch.device(name)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """A checkpoint written by :func:`hazebench.train.train`, loaded with ``weights_only=True``.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    ValueError
        A file torch cannot read, or one that is not a hazebench checkpoint.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise ValueError(f"{path} is not a readable checkpoint: {exc}") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a hazebench checkpoint (format {CHECKPOINT_FORMAT})")
    return state


def load_for_inference(weights: str | os.PathLike | None, task_name: str,
                       device: str = "auto") -> tuple[torch.device, dict[str, Any]]:
    """(device, checkpoint state) for a registered network's inference.

    Raises
    ------
    ModelError
        No ``weights``, or a checkpoint of another task than ``task_name``.
    """
    if weights is None:
        raise ModelError(f"model {task_name!r} needs --weights (a checkpoint from `hazebench train {task_name}`)")
    dev = resolve_device(device)
    state = load_checkpoint(weights, map_location=dev)
    if state["task"].get("name") != task_name:
        raise ModelError(f"{weights} holds a {state['task'].get('name')!r} checkpoint, not {task_name!r}")
    return dev, state


def images_to_batch(images, device: torch.device, multiple: int = 1) -> tuple[torch.Tensor, int, int]:
    """H x W x 3 float arrays -> an N x 3 x H' x W' float32 tensor on ``device``, padded at the
    bottom and right (reflection, or replication for tiny images) so that H' and W' are
    multiples of ``multiple``; returns it with the original H and W, for cropping the outputs
    back."""
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).to(device, torch.float32)
    h, w = x.shape[-2:]
    ph, pw = -h % multiple, -w % multiple
    if ph or pw:
        x = F.pad(x, (0, pw, 0, ph), mode="reflect" if ph < h and pw < w else "replicate")
    return x, h, w


# -- photographs (any model, no torch) -------------------------------------------------------------


def dehaze_photo(model, photo: np.ndarray, *, max_side: int = 1024, name: str = "photo") -> Prediction:
    """``model``'s prediction for one photograph of any size, at the photograph's size.

    Parameters
    ----------
    model
        Anything with ``name`` and ``predict(hazy) -> Prediction``.
    photo : (H, W, 3) uint8 array
        RGB.
    max_side : int
        A photograph whose longer side is larger is scaled down (area interpolation) for the
        model; the maps it predicts are scaled back up (bilinear).
    name : str
        Names the photograph in error messages.

    Returns
    -------
    Prediction
        ``dehazed`` and ``transmission`` clipped to [0, 1], ``depth`` float32, each H x W
        where predicted; ``airlight`` as the model gave it.

    Raises
    ------
    ValueError
        A photograph that is not H x W x 3 uint8, a ``max_side`` below 1, or a prediction the
        harness would refuse (:func:`hazebench.scoring.check_prediction`).
    """
    from hazebench.scoring import check_prediction

    if photo.ndim != 3 or photo.shape[2] != 3 or photo.dtype != np.uint8:
        raise ValueError(f"photo must be H x W x 3 uint8 RGB, got shape {photo.shape} of {photo.dtype}")
    if max_side < 1:
        raise ValueError(f"max_side must be at least 1, got {max_side}")
    h, w = photo.shape[:2]
    scale = min(1.0, max_side / max(h, w))
    work = cv2.resize(photo, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA) if scale < 1 else photo
    hazy = work.astype(np.float32) / 255
    pred = check_prediction(model.name, name, model.predict(hazy), hazy.shape[:2],
                            scale_free=bool(getattr(model, "depth_scale_free", False)))

    def back(a: np.ndarray) -> np.ndarray:
        return cv2.resize(a, (w, h), interpolation=cv2.INTER_LINEAR) if a.shape[:2] != (h, w) else a

    return Prediction(
        dehazed=None if pred.dehazed is None else np.clip(back(pred.dehazed), 0, 1),
        transmission=None if pred.transmission is None else np.clip(back(pred.transmission), 0, 1),
        airlight=pred.airlight,
        depth=None if pred.depth is None else back(pred.depth).astype(np.float32),
        depth_scale_free=pred.depth_scale_free,
    )


def dehaze_photos(model, photos, out_dir: str | os.PathLike, *, max_side: int = 1024,
                  on_progress=None) -> list[Path]:
    """Run ``model`` on photograph files and write what it predicts into ``out_dir``.

    For each photograph NAME.EXT: NAME_dehazed.png, and where the model predicts them
    NAME_transmission.png (grey), NAME_depth.png (:func:`depth_colour`) and NAME_depth.npy
    (float32 values), all at the photograph's size (see :func:`dehaze_photo` for ``max_side``).
    ``on_progress(done, total)`` is called after each photograph. Returns the files written.

    Raises
    ------
    ValueError
        Two photographs of one stem (their outputs would overwrite each other; checked before
        anything is written) or a file OpenCV cannot read as an image.
    """
    from hazebench._io import atomic_path, atomic_write_bytes

    photos = [Path(p) for p in photos]
    stems: dict[str, Path] = {}
    for photo in photos:
        other = stems.setdefault(photo.stem, photo)
        if other != photo:
            raise ValueError(f"{other} and {photo} would write the same outputs ({photo.stem}_*.png): "
                             "dehaze them into different --out folders")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def write_png(path: Path, img: np.ndarray) -> None:
        ok, buf = cv2.imencode(".png", img)
        if not ok:  # pragma: no cover
            raise OSError(f"cannot encode {path}")
        atomic_write_bytes(path, buf.tobytes())
        written.append(path)

    for i, photo in enumerate(photos):
        raw = cv2.imread(str(photo), cv2.IMREAD_COLOR)
        if raw is None:
            raise ValueError(f"{photo} is not a readable image")
        pred = dehaze_photo(model, cv2.cvtColor(raw, cv2.COLOR_BGR2RGB), max_side=max_side, name=photo.name)
        stem = str(out_dir / photo.stem)
        if pred.dehazed is not None:
            write_png(Path(f"{stem}_dehazed.png"),
                      cv2.cvtColor(np.rint(pred.dehazed * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))
        if pred.transmission is not None:
            write_png(Path(f"{stem}_transmission.png"), np.rint(pred.transmission * 255).astype(np.uint8))
        if pred.depth is not None:
            with atomic_path(Path(f"{stem}_depth.npy")) as tmp:
                with open(tmp, "wb") as f:
                    np.save(f, pred.depth)
            written.append(Path(f"{stem}_depth.npy"))
            write_png(Path(f"{stem}_depth.png"), depth_colour(pred.depth))
        if on_progress is not None:
            on_progress(i + 1, len(photos))
    return written


def depth_colour(depth: np.ndarray) -> np.ndarray:
    """A depth map as an H x W x 3 uint8 BGR picture (OpenCV's order, ready for ``imwrite``):
    the turbo colour map from its 1st to its 99th percentile, near blue and far red."""
    lo, hi = float(np.percentile(depth, 1)), float(np.percentile(depth, 99))
    norm = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    return cv2.applyColorMap(np.rint(norm * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
