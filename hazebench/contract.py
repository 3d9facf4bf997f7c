"""The model contract: what a model is, what it returns, and the check every prediction
passes before anything scores it or passes it on.

A model is any object with a ``name`` and a ``predict(hazy) -> Prediction`` method (subclass
:class:`Model` for the defaults, or don't): it receives an H x W x 3 float32 RGB image in
[0, 1] and returns a :class:`Prediction` whose fields are all optional.
:func:`check_prediction` is the one reading of that contract, used by the harness, the
training loop's validation, pipelines, pictures and ``hazebench dehaze`` alike. A trainable
model's task declares its own options as :class:`TaskOption` records. This module
sits below the registry (:mod:`hazebench.models`) and the scorer (:mod:`hazebench.scoring`)
and imports neither.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["OUTPUTS", "ModelError", "Prediction", "Model", "model_outputs", "PredictionError", "check_prediction",
           "TaskOption"]

OUTPUTS = ("dehazed", "transmission", "airlight", "depth")


class ModelError(ValueError):
    """A model that cannot be found, built, or whose prediction is unusable."""


@dataclasses.dataclass
class Prediction:
    """What a model predicts for one hazy image; every field is optional.

    Attributes
    ----------
    dehazed : (H, W, 3) float array in [0, 1], optional
    transmission : (H, W) float array in [0, 1], optional
    airlight : float or (3,) float array in [0, 1], optional
    depth : (H, W) float array, optional
        Metres, or known only up to scale when ``depth_scale_free`` is true (the harness then
        median-scales it to the ground truth before scoring, and says so).
    depth_scale_free : bool
    disparity : (H, W) float array, optional
        In place of ``depth``: a relative disparity (inverse depth) known only up to scale and
        shift, as MiDaS, DPT and Depth Anything's relative models predict; any sign. Scored as
        depth after a least-squares scale and shift in disparity (``depth_scaling =
        "scale-shift"``, :func:`hazebench.metrics.depth.scale_shift_align`).
    """

    dehazed: np.ndarray | None = None
    transmission: np.ndarray | None = None
    airlight: float | np.ndarray | None = None
    depth: np.ndarray | None = None
    depth_scale_free: bool = False
    disparity: np.ndarray | None = None


class Model:
    """Convenience base class. Subclasses set ``name`` and ``outputs`` and define ``predict``.

    ``outputs`` lists what the model predicts (a subset of dehazed, transmission, airlight,
    depth) for ``hazebench models list``; ``depth_scale_free`` says its depth is up to scale.
    ``needs_weights`` says it cannot be built without ``weights`` (a network with none
    shipped), so the demo leaves it out. A model that loads default weights of its own when
    given none sets ``weights_path`` to that file, so results record (and leaderboards key
    on) the weights actually used. A trainable model names its training task as ``task``
    (see :class:`hazebench.train.Task`; ``hazebench train NAME`` builds it).

    A model declares its own facts, which the core only reads: ``shipped_weights``, the file
    name, in the baselines' ``weights/`` folder, of the weights it loads when given none
    (:func:`hazebench.inference.load_for_inference`); ``demo_tuples``, at most this many test
    tuples for ``hazebench demo`` to score (a slow network; None: all).
    """

    name: str = ""
    outputs: tuple[str, ...] = ()
    depth_scale_free: bool = False
    needs_weights: bool = False
    shipped_weights: str | None = None
    demo_tuples: int | None = None

    def predict(self, hazy: np.ndarray) -> Prediction:  # pragma: no cover - abstract
        raise NotImplementedError

    def predict_batch(self, hazy: Sequence[np.ndarray]) -> list[Prediction]:
        return [self.predict(h) for h in hazy]


def model_outputs(model) -> tuple[str, ...] | None:
    """What a model says it predicts, or None if it does not say."""
    outputs = getattr(model, "outputs", None)
    return tuple(outputs) if outputs else None


class PredictionError(ModelError):
    """A prediction the harness cannot score; the message names the model, tuple and problem."""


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


def check_prediction(model_name: str, tuple_id: str, pred, size: tuple[int, int], *,
                     scale_free: bool = False) -> Prediction:
    """Validate a model's output for one tuple; returns it with float32 arrays. ``scale_free``:
    the model declares (its ``depth_scale_free``) that all its depth is up to scale, so the
    prediction's depth is marked so whatever the prediction itself says."""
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
        out.depth_scale_free = bool(pred.depth_scale_free or scale_free)
    if pred.disparity is not None:
        if pred.depth is not None:
            raise PredictionError(f"model {model_name!r}, tuple {tuple_id}: a prediction holds depth or a relative "
                                  "disparity, not both")
        out.disparity = _check_array(model_name, tuple_id, "disparity", pred.disparity, (h, w))
    if pred.airlight is not None:
        a = np.asarray(pred.airlight, dtype=np.float64)
        if a.shape not in ((), (3,)) or not np.all(np.isfinite(a)) or a.min() < 0 or a.max() > 1:
            raise PredictionError(
                f"model {model_name!r}, tuple {tuple_id}: airlight must be a scalar or RGB triple in [0, 1], "
                f"got {pred.airlight!r}"
            )
        out.airlight = np.broadcast_to(a, (3,)).astype(np.float64)
    if not (pred.dehazed is not None or pred.transmission is not None or pred.depth is not None
            or pred.airlight is not None or pred.disparity is not None):
        raise PredictionError(f"model {model_name!r}, tuple {tuple_id}: the prediction is empty")
    return out


@dataclasses.dataclass(frozen=True)
class TaskOption:
    """One of a training task's own options, as ``hazebench train NAME`` shows it
    (``--name-with-dashes``): ``choices``, a fixed list of texts; ``flag``, an on/off switch;
    ``path``, a file that must exist; otherwise text (``metavar`` shown for it)."""

    name: str
    default: Any = None
    help: str = ""
    choices: tuple[str, ...] | None = None
    flag: bool = False
    path: bool = False
    metavar: str | None = None
