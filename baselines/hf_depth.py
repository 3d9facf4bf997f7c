"""``hf-depth``: an off-the-shelf Hugging Face ``transformers`` depth model, loaded from a folder.

Any model that ``transformers.AutoModelForDepthEstimation`` builds (Depth Anything V1 and V2,
relative and metric; DPT, the MiDaS v3 models; ZoeDepth; GLPN; ...), saved with
``save_pretrained`` into a folder together with its image processor: ``config.json``, the
weights (``model.safetensors`` or ``pytorch_model.bin``, or their shards and index) and
``preprocessor_config.json``. ``--weights DIR`` names the folder; nothing is downloaded (the
folder must exist, and loading passes ``local_files_only=True``, with ``HF_HUB_OFFLINE=1``
unless set otherwise), no code from the folder runs (``trust_remote_code=False``), and a folder
that is not such a save is refused in one line that says what it lacks. Runs on the CPU, or on
CUDA where torch sees it (``--set device=cpu|cuda|auto``). Needs the ``hf`` extra
(``pip install 'hazebench[hf]'``); neither torch nor transformers is imported before the model
is built.

What the output means (``--set output=auto|relative|metric``; ``auto`` decides from the
folder's ``config.json``):

- ``relative``: a disparity (inverse depth) known only up to scale and shift. Predicted as
  :attr:`hazebench.models.Prediction.disparity`, which ``evaluate`` scores as Ranftl et al.
  and the Depth Anything papers compare relative models: least-squares scale and shift in
  disparity against the ground truth's, then depth (:func:`hazebench.metrics.depth.scale_shift_align`).
- ``metric``: metres, predicted as :attr:`~hazebench.models.Prediction.depth` and scored as it is.
- ``auto``: ``depth_anything``: its ``depth_estimation_type`` ("relative": the ReLU head's
  affine-invariant disparity; "metric": sigmoid times ``max_depth``, metres, as the
  Depth-Anything-V2-Metric checkpoints); ``dpt`` on a ViT or hybrid backbone: relative (the
  MiDaS v3 models, Ranftl, Bochkovskiy, Koltun, ICCV 2021, trained on disparity); ``zoedepth``
  and ``glpn``: metric (Bhat et al. 2023; Kim et al. 2022). Anything else, a DPT on a DINOv2
  backbone among them (``facebook/dpt-dinov2-*`` are NYU and KITTI heads, which its config does
  not say), is refused under ``auto`` with a message asking for ``output=relative`` or
  ``output=metric``.

The image goes through the folder's own image processor (``AutoImageProcessor``, its
``preprocessor_config.json``: resizing, normalisation, ZoeDepth's reflect padding), as the
8-bit RGB image it is meant for (the harness's float image rounded to 8 bits: at most 0.5/255
from it), in batches (``--batch-size``). ``predicted_depth`` is brought back to the input size
as the processors' ``post_process_depth_estimation`` does: bicubic interpolation,
``align_corners=False``; for ZoeDepth first to the padded size, then its padding of
``int(sqrt(h / 2) * 3)`` rows and ``int(sqrt(w / 2) * 3)`` columns cut off each side. A metric
depth's bicubic undershoot below 0 is clipped to 0. No test-time flip averaging.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from hazebench.models import Model, ModelError, Prediction

__all__ = ["HFDepthModel", "output_kind", "check_saved_model", "OUTPUTS_MEANING"]

OUTPUTS_MEANING = ("auto", "relative", "metric")
_WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin",
                 "pytorch_model.bin.index.json")
_SAVE = "a folder saved with save_pretrained holding config.json, the weights and preprocessor_config.json"
_ASK = "pass --set output=relative (a disparity up to scale and shift) or --set output=metric (metres)"


def check_saved_model(path: str | os.PathLike) -> dict[str, Any]:
    """The ``config.json`` of a folder that looks like a saved ``transformers`` model with its
    image processor, checked without importing transformers.

    Raises
    ------
    ModelError
        One line naming the folder and what it lacks: not a folder, no (or no readable)
        ``config.json``, no weights file, no ``preprocessor_config.json``.
    """
    p = Path(path)
    if not p.exists():
        raise ModelError(f"{p} does not exist: hf-depth loads {_SAVE} (nothing is downloaded)")
    if not p.is_dir():
        raise ModelError(f"{p} is a file, not a folder: hf-depth loads {_SAVE}")
    config = p / "config.json"
    if not config.is_file():
        raise ModelError(f"{p} is not a saved transformers model (it has no config.json): hf-depth loads {_SAVE}")
    try:
        cfg = json.loads(config.read_text())
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:  # (nested too deep: RecursionError)
        raise ModelError(f"{config} cannot be read as JSON ({type(exc).__name__}): not a saved transformers "
                         "model") from None
    if not isinstance(cfg, dict) or not isinstance(cfg.get("model_type"), str):
        raise ModelError(f"{config} names no model_type: not a saved transformers model")
    if not any((p / name).is_file() for name in _WEIGHT_FILES):
        raise ModelError(f"{p} holds no weights ({' or '.join(_WEIGHT_FILES[::2])}): save the model with "
                         "save_pretrained")
    if not (p / "preprocessor_config.json").is_file():
        raise ModelError(f"{p} has no preprocessor_config.json: save the model's image processor beside it "
                         "(processor.save_pretrained(DIR)), so that images are prepared as the model expects")
    return cfg


def output_kind(config: dict[str, Any], output: str = "auto") -> str:
    """``"relative"`` or ``"metric"``: what a model with this ``config.json`` predicts (see the
    module's notes), or ``output`` where it is not ``"auto"``.

    Raises
    ------
    ModelError
        An ``output`` that is not auto, relative or metric, or ``auto`` for a model whose config
        does not say.
    """
    if output not in OUTPUTS_MEANING:
        raise ModelError(f"hf-depth: output must be one of {', '.join(OUTPUTS_MEANING)}, got {output!r}")
    if output != "auto":
        return output
    kind = config.get("model_type")
    if kind == "depth_anything":
        est = config.get("depth_estimation_type", "relative")
        if est in ("relative", "metric"):
            return est
        raise ModelError(f"hf-depth: a Depth Anything config with depth_estimation_type {est!r}: {_ASK}")
    if kind == "dpt":
        backbone = (config.get("backbone_config") or {}).get("model_type")
        if backbone == "dinov2":
            raise ModelError("hf-depth: a DPT head on a DINOv2 backbone may predict metres (the facebook/dpt-dinov2 "
                             f"NYU and KITTI heads) and its config does not say: {_ASK}")
        return "relative"
    if kind in ("zoedepth", "glpn"):
        return "metric"
    raise ModelError(f"hf-depth: cannot tell from its config whether a {kind!r} model predicts relative disparity "
                     f"or metric depth: {_ASK}")


class HFDepthModel(Model):
    """A saved ``transformers`` depth-estimation model (``--weights DIR``); see the module."""

    name = "hf-depth"
    outputs = ("depth",)
    needs_weights = True

    def __init__(self, weights: str | None = None, device: str = "auto", output: str = "auto"):
        if weights is None:
            raise ModelError(f"hf-depth needs --weights DIR: {_SAVE}")
        config = check_saved_model(weights)
        self.output = output_kind(config, output)
        os.environ.setdefault("HF_HUB_OFFLINE", "1")  # before transformers reads it: no network, ever
        try:
            import torch  # noqa: F401
            import transformers
            from transformers.utils import logging as hf_logging
        except ImportError as exc:
            raise ModelError(f"hf-depth needs {exc.name or 'transformers'}: pip install 'hazebench[hf]' (torch "
                             "first, pinned, where a CPU build lies on disk)") from None
        from hazebench.inference import resolve_device

        self.device = resolve_device(device)
        from transformers.models.auto import modeling_auto

        known = getattr(modeling_auto, "MODEL_FOR_DEPTH_ESTIMATION_MAPPING_NAMES", None)
        if known is not None and config["model_type"] not in known:
            raise ModelError(f"{weights} holds a {config['model_type']!r} model, which is not a depth-estimation "
                             f"model (transformers {transformers.__version__} knows {', '.join(sorted(known))})")
        path = str(Path(weights))
        verbosity = hf_logging.get_verbosity()
        hf_logging.set_verbosity_error()  # what goes wrong is said below, in one line
        hf_logging.disable_progress_bar()
        try:
            net, info = transformers.AutoModelForDepthEstimation.from_pretrained(
                path, local_files_only=True, trust_remote_code=False, output_loading_info=True)
            processor = transformers.AutoImageProcessor.from_pretrained(path, local_files_only=True,
                                                                        trust_remote_code=False)
        except Exception as exc:  # a damaged or foreign save: whatever transformers or safetensors raise
            if "weights_only" in str(exc):  # torch refused a pickle: say so, not "set weights_only=False"
                raise ModelError(f"{weights}: its pytorch_model.bin holds pickled Python objects beyond tensors, "
                                 "which hf-depth does not load (unpickling can run any code): save the model again "
                                 "with save_pretrained(DIR, safe_serialization=True), as model.safetensors") from None
            why = " ".join(str(exc).split())[:300]
            raise ModelError(f"{weights}: transformers cannot load it as a depth-estimation model: "
                             f"{type(exc).__name__}{': ' + why if why else ''}") from None
        finally:
            hf_logging.set_verbosity(verbosity)
        for what in ("missing_keys", "mismatched_keys"):
            bad = list(info.get(what) or ())
            if bad:
                names = ", ".join(str(k if isinstance(k, str) else k[0]) for k in bad[:3])
                raise ModelError(f"{weights}: its weights lack or misshape {len(bad)} tensor(s) the model needs "
                                 f"({what}: {names}{' ...' if len(bad) > 3 else ''}): a partial or different save")
        kind = type(processor).__name__
        if kind.startswith("DPTImageProcessor") and getattr(processor, "do_pad", False) and getattr(
                processor, "size_divisor", None):
            raise ModelError(f"{weights}: its image processor pads to a multiple of {processor.size_divisor} "
                             "(do_pad), which hf-depth cannot undo exactly: save it with do_pad=False")
        self._zoe_pad = kind.startswith("ZoeDepthImageProcessor") and bool(getattr(processor, "do_pad", False))
        self.net = net.to(self.device).eval()
        self.processor = processor

    def predict_batch(self, hazy: list[np.ndarray]) -> list[Prediction]:
        out: list[Prediction] = []
        start = 0
        while start < len(hazy):  # runs of one size (the harness's images all have one)
            stop = start + 1
            while stop < len(hazy) and hazy[stop].shape == hazy[start].shape:
                stop += 1
            out += self._predict_same_size(hazy[start:stop])
            start = stop
        return out

    def predict(self, hazy: np.ndarray) -> Prediction:
        return self.predict_batch([hazy])[0]

    def _predict_same_size(self, hazy: list[np.ndarray]) -> list[Prediction]:
        import torch
        import torch.nn.functional as F

        h, w = hazy[0].shape[:2]
        images = [np.clip(np.rint(np.asarray(x, dtype=np.float32) * 255.0), 0, 255).astype(np.uint8) for x in hazy]
        pixels = self.processor(images=images, return_tensors="pt")["pixel_values"].to(self.device)
        with torch.inference_mode():
            d = self.net(pixel_values=pixels).predicted_depth
            d = d.float()[:, None] if d.ndim == 3 else d.float()  # (B, 1, h', w')
            if self._zoe_pad:  # ZoeDepth's post-processing: to the padded size, then cut its padding off
                ph, pw = int(np.sqrt(h / 2) * 3), int(np.sqrt(w / 2) * 3)
                d = F.interpolate(d, size=(h + 2 * ph, w + 2 * pw), mode="bicubic", align_corners=False)
                d = d[:, :, ph:ph + h, pw:pw + w]
            if d.shape[-2:] != (h, w):
                d = F.interpolate(d, size=(h, w), mode="bicubic", align_corners=False)
            maps = d[:, 0].cpu().numpy()
        if self.output == "relative":
            return [Prediction(disparity=m) for m in maps]
        return [Prediction(depth=np.maximum(m, 0)) for m in maps]
