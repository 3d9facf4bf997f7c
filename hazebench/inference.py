"""Running a model outside the training loop: its checkpoint, its input batch, and photographs
of any size.

The networks in ``baselines/`` import this module, not :mod:`hazebench.train`, so a model
depends on how its weights are stored and fed, never on how they were trained. torch is
imported inside the functions that need it: :func:`dehaze_photo` and :func:`depth_colour`
serve the classical baselines too, without torch.
"""

from __future__ import annotations

import os
import re
import warnings
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from hazebench.models import Model, ModelError, Prediction

if TYPE_CHECKING:  # pragma: no cover
    import torch

__all__ = [
    "CHECKPOINT_FORMAT",
    "resolve_device",
    "read_torch_file",
    "read_state_dict",
    "load_checkpoint",
    "load_for_inference",
    "load_state_into",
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


# Magic numbers of files that are passed as weights by mistake, for saying what a file is.
_MAGIC = {b"\x89HDF\r\n\x1a\n": "an HDF5 file", b"\x93NUMPY": "a NumPy .npy array", b"\x89PNG": "a PNG image",
          b"\xff\xd8\xff": "a JPEG image", b"\x1f\x8b": "a gzip file"}
_SNIFF = 4096  # bytes read to say what a file that torch refused is
_GLOBAL = re.compile(r"GLOBAL ([\w.]+)")


def read_torch_file(path: str | os.PathLike, what: str = "checkpoint",
                    map_location: str | torch.device = "cpu") -> Any:
    """What ``torch.save`` wrote to ``path``, loaded with ``weights_only=True``: tensors, plain
    containers and numbers, never an object whose loading could run code.

    Parameters
    ----------
    path : path-like
    what : str
        What the file should be, for error messages ("checkpoint", "weights file").
    map_location : str or torch.device
        Where tensors are loaded.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    ModelError
        Any file torch cannot read that way, in one line naming the file and saying what it is
        instead: empty, text, a zip archive that is not a torch save, a damaged save, a save that
        holds objects beyond plain tensors (refused, not run), or data of some other kind.
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        with warnings.catch_warnings():
            # torch warns about pickle protocols it may not read, then fails or not; either way
            # the outcome is what this function reports
            warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
            return torch.load(path, map_location=map_location, weights_only=True)
    except OSError:
        raise  # unreadable for the operating system (permissions, I/O): its own message names the file
    except Exception as exc:
        raise ModelError(f"{path} is not a readable {what}: {_why_unreadable(path, exc)}") from None


def _why_unreadable(path: Path, exc: Exception) -> str:
    """What the file at ``path`` is, given that ``torch.load(weights_only=True)`` raised ``exc``.

    torch's own message is never quoted whole: it advises re-running with ``weights_only=False``,
    which would run whatever code a hostile file holds."""
    with open(path, "rb") as f:
        head = f.read(_SNIFF)
    refused = _GLOBAL.search(str(exc))
    if refused:
        return (f"it holds objects that weights_only loading refuses ({refused.group(1)}): hazebench loads only "
                "plain tensors and never runs code from a checkpoint")
    if not head:
        return "it is an empty file"
    if head.startswith(b"PK"):
        if not zipfile.is_zipfile(path):
            return "it is a cut-short or damaged zip archive (a torch save copied or downloaded in part?)"
        with zipfile.ZipFile(path) as z:
            if not any(n.endswith("data.pkl") for n in z.namelist()):
                return "it is a zip archive that is not a torch save (it holds no data.pkl)"
        return f"it is a damaged torch save{_torch_says(exc)}"
    if head.startswith(b"\x80"):  # pickle's PROTO opcode: a legacy torch save, or a pickle of something else
        return f"it is a Python pickle that is not a torch save, or a damaged one{_torch_says(exc)}"
    for magic, kind in _MAGIC.items():
        if head.startswith(magic):
            return f"it is {kind}, not a PyTorch save"
    if len(head) > 8 and head[8:9] == b"{" and int.from_bytes(head[:8], "little") < path.stat().st_size:
        return "it is a safetensors file; hazebench reads PyTorch saves (torch.save, .pt or .pth)"
    if _is_text(head):
        return "it is a text file, not a PyTorch save"
    return "it is not a PyTorch save (binary data of an unknown kind)"


def _is_text(head: bytes) -> bool:
    if b"\x00" in head:
        return False
    try:
        head.decode("utf-8")
    except UnicodeDecodeError as exc:  # a character cut at the end of the sample is still text
        return len(head) == _SNIFF and exc.start >= _SNIFF - 3
    return True


def _torch_says(exc: Exception) -> str:
    """`` (torch: ...)`` with the first sentence of torch's message, unless it is torch's advice
    about ``weights_only``."""
    text = re.sub(r"\[enforce fail at [^\]]*\]\s*", "", str(exc)).strip()
    text = re.split(r"\n|\. ", text, maxsplit=1)[0].strip(" .")
    if not text or "weights_only" in text or "Weights only" in text:
        return ""
    return f" (torch: {text[:200]})"


def _holds(obj: Any) -> str:
    """What a loaded file holds, in a few words."""
    import torch

    if isinstance(obj, Mapping):
        if obj and all(isinstance(v, torch.Tensor) for v in obj.values()):
            return f"a plain state dict of {len(obj)} tensor{'s' if len(obj) != 1 else ''}"
        keys = list(obj)
        return f"a dict with keys {keys[:5]}{' ...' if len(keys) > 5 else ''}" if keys else "an empty dict"
    if isinstance(obj, torch.Tensor):
        return f"a single tensor of shape {tuple(obj.shape)}"
    return f"a {type(obj).__name__}"


def read_state_dict(path: str | os.PathLike, what: str = "weights file") -> dict[str, torch.Tensor]:
    """A state dict (names -> tensors, such as torchvision's ``.pth`` files) read from ``path``
    with :func:`read_torch_file`.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    ModelError
        A file :func:`read_torch_file` refuses, or one that holds anything but names -> tensors.
    """
    import torch

    state = read_torch_file(path, what)
    if not isinstance(state, Mapping) or not state or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state.items()):
        raise ModelError(f"{path} holds {_holds(state)}, not a state dict of tensors (names -> tensors, "
                         "as torch.save(module.state_dict()) writes)")
    return dict(state)


def init_encoder(encoder, path: str | os.PathLike, load, what: str) -> None:
    """Initialise ``encoder`` from the pretrained weights file ``path`` with ``load(encoder,
    state_dict)`` (a network's own name mapping, which raises ``ValueError`` for tensors that
    are missing or of other shapes); ``what`` names the encoder in the error.

    Raises
    ------
    FileNotFoundError, ModelError
        A file :func:`read_state_dict` refuses, or weights that do not fit (naming the file and
        ``what``).
    """
    state = read_state_dict(path)
    try:
        load(encoder, state)
    except ValueError as exc:
        raise ModelError(f"{path} does not fit {what}: {exc}") from None


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """A checkpoint written by :func:`hazebench.train.train`, loaded with ``weights_only=True``
    (:func:`read_torch_file`).

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    ModelError
        A file torch cannot read (saying what it is instead), or one that is not a hazebench
        checkpoint (saying what it holds), or one without its task or its model weights.
    """
    state = read_torch_file(path, "checkpoint", map_location)
    fmt = state.get("format") if isinstance(state, Mapping) else None
    if fmt != CHECKPOINT_FORMAT:
        if isinstance(fmt, str) and fmt.startswith("hazebench-checkpoint-"):
            raise ModelError(f"{path} is a {fmt} checkpoint; this version of hazebench reads {CHECKPOINT_FORMAT}")
        raise ModelError(f"{path} holds {_holds(state)}, not a hazebench checkpoint "
                         f"(format {CHECKPOINT_FORMAT}, as `hazebench train` writes)")
    task, model = state.get("task"), state.get("model")
    if not isinstance(task, Mapping) or not isinstance(task.get("name"), str):
        raise ModelError(f"{path} is a damaged hazebench checkpoint: it does not name its task")
    if not isinstance(model, Mapping):
        raise ModelError(f"{path} is a damaged hazebench checkpoint: it holds no model weights")
    return state


# the weights shipped in the package (hazebench/baselines/weights, README.md there says how each
# was trained), used by a network's model when no --weights is given
def shipped_weights(file_name: str | None) -> Path | None:
    """The shipped weights file ``file_name`` (a model's declared ``shipped_weights``) in the
    baselines' ``weights/`` folder, or None: no name, or no such file."""
    from importlib import resources

    if file_name is None:
        return None
    path = Path(str(resources.files("hazebench.baselines") / "weights" / file_name))
    return path if path.is_file() else None


def load_for_inference(weights: str | os.PathLike | None, task_name: str, device: str = "auto", *,
                       shipped: str | None = None) -> tuple[torch.device, dict[str, Any]]:
    """(device, checkpoint state) for a registered network's inference; without ``weights``
    the shipped ones (``shipped``, the model's declared file name: :func:`shipped_weights`),
    whose path the state records as ``state["path"]``.

    Raises
    ------
    FileNotFoundError
        No file at ``weights``.
    ModelError
        No ``weights`` and none shipped, a file :func:`load_checkpoint` refuses, or a checkpoint
        of another task than ``task_name``.
    """
    if weights is None:
        weights = shipped_weights(shipped)
    if weights is None:
        raise ModelError(f"model {task_name!r} needs --weights (a checkpoint from `hazebench train {task_name}`)")
    dev = resolve_device(device)
    state = load_checkpoint(weights, map_location=dev)
    if state["task"]["name"] != task_name:
        raise ModelError(f"{weights} holds a {state['task']['name']!r} checkpoint, not {task_name!r}")
    state["path"] = str(weights)
    return dev, state


def load_state_into(net: torch.nn.Module, state_dict: Mapping[str, Any], path: str | os.PathLike,
                    model_name: str) -> None:
    """``net.load_state_dict(state_dict)``, strictly, refusing weights that do not fit in one
    line that names the file and the model.

    Raises
    ------
    ModelError
        Tensors the network needs and the file lacks, tensors it does not know, or tensors of
        another shape (a few of each named).
    """
    own = net.state_dict()
    missing = [k for k in own if k not in state_dict]
    unknown = [k for k in state_dict if k not in own]
    wrong = [f"{k} is {tuple(getattr(state_dict[k], 'shape', ()))}, needs {tuple(v.shape)}"
             for k, v in own.items() if k in state_dict and getattr(state_dict[k], "shape", None) != v.shape]
    problems = [f"{len(found)} {kind}, e.g. {', '.join(found[:2])}"
                for found, kind in ((missing, "tensors missing"), (unknown, "unknown tensors"),
                                    (wrong, "tensors of the wrong shape")) if found]
    if problems:
        raise ModelError(f"{path} does not fit model {model_name!r}: {'; '.join(problems)}")
    net.load_state_dict(state_dict)


def config_from_record(cls, record: Mapping[str, Any]):
    """A network's configuration (a dataclass) from the dict a checkpoint recorded of it: the
    lists that saving made of its tuples (nested too) become tuples again."""
    def restored(v):
        return tuple(restored(x) for x in v) if isinstance(v, list | tuple) else v

    return cls(**{k: restored(v) for k, v in record.items()})


class NetworkModel(Model):
    """A registered network's inference, loaded from a checkpoint of its training task.

    Subclasses declare ``name`` (the task's name, which the checkpoint must hold),
    ``shipped_weights`` (loaded when no ``weights`` are given, and then recorded as
    ``weights_path``), ``build_net(state)`` (the untrained network a checkpoint's ``state``
    describes; a KeyError, TypeError or ValueError there means this version cannot build it)
    and ``predictions(net, hazy, device)`` (the batch prediction the training loop's validation
    uses too). The network's weights are loaded onto the device, in eval mode.
    """

    def __init__(self, weights: str | os.PathLike | None = None, device: str = "auto"):
        self.device, state = load_for_inference(weights, self.name, device,
                                                shipped=getattr(self, "shipped_weights", None))
        if weights is None:
            self.weights_path = state["path"]  # recorded with results as if passed with --weights
        path = state["path"]  # the file read: the shipped one, or ``weights``
        self.provenance = state.get("provenance", {})
        try:
            net = self.build_net(state)
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"{path} holds a {self.name!r} checkpoint whose network configuration this version "
                             f"cannot build: {type(exc).__name__}: {exc}") from None
        self.net = net.to(self.device).eval()
        load_state_into(self.net, state["model"], path, self.name)

    def build_net(self, state: dict[str, Any]):
        raise NotImplementedError

    def predict_batch(self, hazy: list[np.ndarray]) -> list[Prediction]:
        return type(self).predictions(self.net, hazy, self.device)

    def predict(self, hazy: np.ndarray) -> Prediction:
        return self.predict_batch([hazy])[0]


def evaluated(net: torch.nn.Module, x: torch.Tensor):
    """``net(x)`` in eval mode, with the network's own mode given back afterwards (also when it
    raises): the registered networks' predictions and the training loop's validation share it."""
    was_training = net.training
    net.eval()
    try:
        return net(x)
    finally:
        net.train(was_training)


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
        harness would refuse (:func:`hazebench.contract.check_prediction`).
    """
    from hazebench.contract import check_prediction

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
        anything is written), or a photograph that is not a readable PNG, JPEG or BMP, or
        has transparency (:func:`hazebench._io.read_rgb`).
    """
    from hazebench._io import ImageError, atomic_path, atomic_write_bytes, read_rgb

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
        try:
            rgb = read_rgb(photo)  # alpha, 16 bits and grey handled as documented there
        except ImageError as exc:
            raise ValueError(str(exc)) from None
        pred = dehaze_photo(model, rgb, max_side=max_side, name=photo.name)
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
