"""Pipelines: ``DEHAZER+DEPTH`` as one model, a dehazer and then a depth model on its output.

The registry (:func:`hazebench.models.load_model`) sends a spec with a ``+`` here and hands
over its own way of building one stage, so this module knows the model contract
(:mod:`hazebench.contract`) and nothing of the registry.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from hazebench.contract import OUTPUTS, Model, ModelError, Prediction, check_prediction, model_outputs

__all__ = ["PipelineModel", "is_pipeline", "stages", "stage_parameters", "build_pipeline"]


def is_pipeline(spec: str) -> bool:
    return "+" in spec


def stages(spec: str) -> list[str]:
    """The two stages' specs of ``DEHAZER+DEPTH``."""
    parts = [s.strip() for s in spec.split("+")]
    if len(parts) != 2 or not all(parts):
        raise ModelError(f"a pipeline is DEHAZER+DEPTH (two registered models joined by '+'), got {spec!r}")
    return parts


def stage_parameters(spec: str, parameters_of: Callable[[str], dict[str, Any]]) -> dict[str, Any]:
    """A pipeline's parameters: each stage's (``parameters_of(stage)``), named ``STAGE.NAME``
    (``dcp.omega``)."""
    return {f"{stage}.{k}": v for stage in stages(spec) for k, v in parameters_of(stage).items()}


class PipelineModel(Model):
    """``DEHAZER+DEPTH`` (``dcp+rgbdepth``): the first model dehazes the hazy image, the second
    estimates depth from that dehazed image, as one model, so that "dehaze first, then estimate
    depth" is one leaderboard row beside the depth model on the raw hazy input. The prediction
    holds the dehazer's dehazed image, transmission and airlight and the depth model's depth
    (scale-free where that model's is). The dehazed image is clipped to [0, 1] before it is
    passed on, as a saved image would be."""

    def __init__(self, dehazer, depth, spec: str):
        self.dehazer, self.depth = dehazer, depth
        self.name = f"{dehazer.name}+{depth.name}"
        self.outputs = tuple(o for o in OUTPUTS if o != "depth" and o in (model_outputs(dehazer) or OUTPUTS)) + (
            "depth",)
        self.depth_scale_free = bool(getattr(depth, "depth_scale_free", False))
        self.weights_path = getattr(depth, "weights_path", None)
        self.spec = spec

    def _dehazed(self, hazy: np.ndarray, raw) -> tuple[Prediction, np.ndarray]:
        first = check_prediction(self.dehazer.name, "(pipeline stage 1)", raw, hazy.shape[:2])
        if first.dehazed is None:
            raise ModelError(f"pipeline {self.spec!r}: {self.dehazer.name!r} predicts no dehazed image to pass on")
        return first, np.clip(first.dehazed, 0.0, 1.0).astype(np.float32)

    def _joined(self, first: Prediction, raw_depth, shape) -> Prediction:
        second = check_prediction(self.depth.name, "(pipeline stage 2)", raw_depth, shape,
                                  scale_free=self.depth_scale_free)
        if second.depth is None and second.disparity is None:
            raise ModelError(f"pipeline {self.spec!r}: {self.depth.name!r} predicts no depth")
        return Prediction(dehazed=first.dehazed, transmission=first.transmission, airlight=first.airlight,
                          depth=second.depth, depth_scale_free=second.depth_scale_free, disparity=second.disparity)

    def predict(self, hazy: np.ndarray) -> Prediction:
        first, clear = self._dehazed(hazy, self.dehazer.predict(hazy))
        return self._joined(first, self.depth.predict(clear), hazy.shape[:2])

    def predict_batch(self, hazy: Sequence[np.ndarray]) -> list[Prediction]:
        def batch(model, images):
            fn = getattr(model, "predict_batch", None)
            return list(fn(images)) if callable(fn) else [model.predict(h) for h in images]

        firsts = [self._dehazed(h, raw) for h, raw in zip(hazy, batch(self.dehazer, list(hazy)))]
        depths = batch(self.depth, [c for _, c in firsts])
        return [self._joined(f, d, h.shape[:2]) for (f, _), d, h in zip(firsts, depths, hazy)]


def build_pipeline(spec: str, weights: str | None, params: dict[str, Any],
                   build: Callable[[str, str | None, dict[str, Any]], Any]) -> PipelineModel:
    """The pipeline ``spec``, each stage made by ``build(stage, weights, params)``, with
    ``params`` split by stage (``dcp.omega`` to dcp's ``omega``); ``weights`` go to the depth
    model (a dehazer uses its own defaults, or shipped weights)."""
    a, b = stages(spec)
    per: dict[str, dict[str, Any]] = {a: {}, b: {}}
    for key, value in params.items():
        stage, _, name = key.partition(".")
        if stage not in per or not name:
            raise ModelError(f"pipeline {spec!r}: parameter {key!r} must be STAGE.NAME with STAGE {a!r} or {b!r}")
        per[stage][name] = value
    dehazer = build(a, None, per[a])
    depth = build(b, weights, per[b])
    if "dehazed" not in (model_outputs(dehazer) or ("dehazed",)):
        raise ModelError(f"pipeline {spec!r}: {a!r} does not predict a dehazed image (its outputs: "
                         f"{', '.join(model_outputs(dehazer))}); the first stage must dehaze")
    if "depth" not in (model_outputs(depth) or ("depth",)):
        raise ModelError(f"pipeline {spec!r}: {b!r} does not predict depth (its outputs: "
                         f"{', '.join(model_outputs(depth))}); the second stage must estimate depth")
    return PipelineModel(dehazer, depth, spec)
