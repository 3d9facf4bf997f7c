"""The joint network as a training task and as a registered model (``joint``).

``hazebench train joint --data DIR --out RUN`` trains it with hazebench's one training loop;
``hazebench evaluate --model joint --weights RUN/best.pt --data DIR`` scores it. A checkpoint
records the network configuration, so the weights file is all evaluation needs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hazebench.baselines.joint.losses import DEPTH_TERMS, REHAZE_FROM, LossWeights, joint_loss
from hazebench.baselines.joint.network import PAPER, SMALL, JointConfig, JointNet, load_densenet_weights
from hazebench.contract import TaskOption
from hazebench.inference import (
    NetworkModel,
    config_from_record,
    evaluated,
    images_to_batch,
    init_encoder,
    read_state_dict,
)
from hazebench.models import Prediction

__all__ = ["JointTask", "JointModel", "VARIANTS", "DENSENET201_FILE"]

VARIANTS = {"paper": PAPER, "small": SMALL}
DENSENET201_FILE = "densenet201-c1103571.pth"  # torchvision's ImageNet DenseNet-201 weights

# what --paper fixes in the training loop (Sec. IV-A; its other defaults are the paper's schedule)
_PAPER_LOOP = {"val_fraction": 0.0, "epochs": 100, "limit": None, "no_augment": False, "online": False}

# LossWeights is a frozen dataclass, so one shared default instance is safe
_DEFAULT_LOSS_WEIGHTS = LossWeights()


class JointTask:
    """The joint dehazing + depth network of Lee et al. 2020 (paper defaults).

    What the training loop needs to know about the joint network; it trains on the loop's
    default schedule, which is this paper's (:class:`hazebench.train.TrainConfig`)."""

    name = "joint"
    schedule: dict[str, Any] = {}
    options = (
        TaskOption("variant", "paper", "paper: the published sizes; small: trains on 2 CPU cores in minutes.",
                   choices=tuple(VARIANTS)),
        TaskOption("loss_weights", None, "e.g. consistency=0 (Table III's ablation).", metavar="TERM=W,..."),
        TaskOption("no_depth_decoder", False, "Table III's ablation without decoder D.", flag=True),
        TaskOption("encoder_weights", None, f"torchvision densenet201 weights ({DENSENET201_FILE}) for ImageNet "
                   "initialisation.", path=True),
        TaskOption("airlight_channels", "1", "1: one grey airlight, as the paper's alpha; 3: one per channel "
                   "(tinted haze).", choices=("1", "3")),
        TaskOption("rehaze_from", "clear", "The J of the rehazing loss: the ground truth (the paper: 'the original "
                   "image') or J_direct.", choices=REHAZE_FROM),
        TaskOption("depth_term", "metres", "The depth loss: metres^2 (the paper's) or each image's depth over its "
                   "deepest pixel (commensurate with the image terms).", choices=DEPTH_TERMS),
    )
    size_multiple = 32  # the DenseNet encoder's stride
    term_labels = {"dehaze_recon": "Jr", "dehaze_direct": "Jd", "rehaze": "I", "airlight": "A", "transmission": "t",
                   "depth": "D", "consistency": "C"}
    paper_help = ("Exactly Sec. IV-A: the paper's network from ImageNet weights (--encoder-weights required), all "
                  "1000 lee2020 training frames (no validation hold-out), 100 epochs, the paper's schedule, size and "
                  "augmentation.")

    @classmethod
    def from_options(cls, *, variant, loss_weights, no_depth_decoder, encoder_weights, airlight_channels,
                     rehaze_from, depth_term) -> JointTask:
        return cls(variant, loss_weights_from(loss_weights), encoder_weights, depth_decoder=not no_depth_decoder,
                   airlight_channels=int(airlight_channels), rehaze_from=rehaze_from, depth_term=depth_term)

    @classmethod
    def paper_preset(cls, given: dict[str, Any], data) -> dict[str, Any]:
        """``--paper``: Sec. IV-A exactly. Refuses options set to other values than the paper's
        (``given``, by option name), a start without ImageNet weights and data of another
        protocol than lee2020; returns the loop options it fixes."""
        from hazebench.dataset import open_dataset
        from hazebench.train import TrainConfig

        fixed = {**{o.name: o.default for o in cls.options if o.name != "encoder_weights"}, **_PAPER_LOOP,
                 "patience": None,
                 **{k: v for k, v in TrainConfig().as_dict().items()
                    if k in ("batch_size", "lr", "weight_decay", "lr_step", "lr_gamma", "optimizer", "seed")},
                 "size": tuple(TrainConfig().size)}
        changed = [k for k in fixed if k in given
                   and (tuple(given[k]) if isinstance(given[k], list | tuple) else given[k]) != fixed[k]]
        if changed:
            raise ValueError(f"--paper fixes {', '.join('--' + c.replace('_', '-') for c in changed)} to the paper's "
                             "values: leave them out, or drop --paper")
        if given.get("encoder_weights") is None:
            raise ValueError(f"--paper starts from ImageNet weights: pass --encoder-weights {DENSENET201_FILE} "
                             f"(torchvision's DenseNet-201, https://download.pytorch.org/models/{DENSENET201_FILE})")
        protocol = open_dataset(data).protocol
        if protocol.name != "lee2020":
            raise ValueError(f"--paper trains on the lee2020 protocol's 1000 training frames; {data} was made with "
                             f"{protocol.name!r} (hazebench generate --protocol lee2020 --nyu FILE)")
        return dict(_PAPER_LOOP)

    def __init__(self, variant: str = "paper", weights: LossWeights = _DEFAULT_LOSS_WEIGHTS,
                 encoder_weights: str | None = None, depth_decoder: bool = True, *, airlight_channels: int = 1,
                 rehaze_from: str = "clear", depth_term: str = "metres"):
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; valid: {', '.join(VARIANTS)}")
        if rehaze_from not in REHAZE_FROM:
            raise ValueError(f"rehaze_from must be one of {', '.join(REHAZE_FROM)}, got {rehaze_from!r}")
        if depth_term not in DEPTH_TERMS:
            raise ValueError(f"depth_term must be one of {', '.join(DEPTH_TERMS)}, got {depth_term!r}")
        self.variant, self.weights, self.rehaze_from, self.depth_term = variant, weights, rehaze_from, depth_term
        self.cfg = dataclasses.replace(VARIANTS[variant], depth_decoder=depth_decoder,
                                       airlight_channels=airlight_channels)
        self.encoder_weights = encoder_weights
        if encoder_weights is not None:
            # refused now, before the training loop opens a dataset; read again in build() so
            # the task holds no tensors
            read_state_dict(encoder_weights)

    def build(self) -> JointNet:
        """The network, its encoder initialised from ``encoder_weights`` where given.

        Raises
        ------
        FileNotFoundError, ModelError
            An ``encoder_weights`` file that is missing, unreadable
            (:func:`hazebench.inference.read_state_dict`), or lacks tensors the encoder needs or
            holds them in other shapes (naming the file and the network).
        """
        net = JointNet(self.cfg)
        if self.encoder_weights is not None:
            init_encoder(net.encoder, self.encoder_weights, load_densenet_weights,
                         f"the {self.variant} joint network's DenseNet encoder")
        return net

    def predictions(self, net, hazy: list[np.ndarray], device) -> list[Prediction]:
        """What the model scores as (the training loop's validation scores it so)."""
        return predictions(net, hazy, device)

    def loss(self, model, batch):
        return joint_loss(model(batch["hazy"]), batch, self.weights, rehaze_from=self.rehaze_from,
                          depth_term=self.depth_term)

    def same_task(self, recorded: dict[str, Any]) -> bool:
        """Whether a checkpoint's task record is this task's: records made before the depth term
        was left out without decoder D (where there is none) still say which it would have been."""
        if isinstance(recorded, dict) and not recorded.get("config", {}).get("depth_decoder", True):
            recorded = {k: v for k, v in recorded.items() if k != "depth_term"}
        return recorded == self.describe()

    def describe(self) -> dict[str, Any]:
        d = {"name": self.name, "variant": self.variant, "config": self.cfg.as_dict(),
             "loss_weights": self.weights.as_dict(), "rehaze_from": self.rehaze_from,
             "encoder_weights": None if self.encoder_weights is None else Path(self.encoder_weights).name}
        # recorded only when not the paper's (older runs resume as they were), and only with decoder D:
        # without it there is no depth term, so the training is the same whatever it would have been
        if self.depth_term != "metres" and self.cfg.depth_decoder:
            d["depth_term"] = self.depth_term
        return d


@torch.no_grad()
def predictions(net, hazy: list[np.ndarray], device) -> list[Prediction]:
    """The network's outputs for H x W x 3 float images in [0, 1], as the harness scores them:
    the Eq. 2 reconstruction clipped to [0, 1], transmission, airlight, depth (padded to the
    network's multiple of 32 and cropped back). :class:`JointModel` and the training loop's
    validation (:meth:`JointTask.predictions`) both predict through here."""
    x, h, w = images_to_batch(hazy, device, multiple=32)
    out = evaluated(net, x)
    j = out.j_recon.clamp(0, 1)[..., :h, :w].permute(0, 2, 3, 1).cpu().numpy()
    t = out.transmission[:, 0, :h, :w].cpu().numpy()
    d = out.depth[:, 0, :h, :w].cpu().numpy() if out.depth is not None else [None] * len(hazy)
    a = out.airlight.cpu().numpy().astype(np.float64)
    return [Prediction(dehazed=j[i], transmission=t[i], airlight=a[i], depth=d[i]) for i in range(len(hazy))]


class JointModel(NetworkModel):
    """Inference: dehazed (Eq. 2 reconstruction), transmission, airlight, metric depth; without
    ``weights``, the shipped ones (the small variant trained on rooms v2, not the paper's)."""

    name = "joint"
    outputs = ("dehazed", "transmission", "airlight", "depth")
    task = JointTask
    shipped_weights = "joint-small-rooms.pt"
    demo_tuples = 8  # about 0.3 s a tuple at 512 x 512 on one core

    predictions = staticmethod(predictions)

    def build_net(self, state) -> JointNet:
        # checkpoints from before the airlight option had 3 channels
        self.cfg = config_from_record(JointConfig, {"airlight_channels": 3, **state["task"]["config"]})
        return JointNet(self.cfg)


def loss_weights_from(text: str | None) -> LossWeights:
    """``"depth=0,consistency=0"`` -> LossWeights with those terms changed."""
    if not text:
        return LossWeights()
    fields = {f.name for f in dataclasses.fields(LossWeights)}
    values = {}
    for part in text.split(","):
        key, _, value = part.partition("=")
        key = key.strip()
        if key not in fields:
            raise ValueError(f"unknown loss term {key!r}; terms: {', '.join(sorted(fields))}")
        try:
            values[key] = float(value)
        except ValueError:
            raise ValueError(f"loss weight {key}={value!r} is not a number") from None
    return LossWeights(**values)
