"""``dcpdn``: Zhang and Patel's Densely Connected Pyramid Dehazing Network (CVPR 2018).

Three parts, trained together with a joint discriminator:

- **Transmission**: a densely connected encoder-decoder. The encoder is DenseNet-121's stem and
  first three dense blocks with their transitions (1/32 of the input, 512 channels; torchvision's
  layer names, so its ImageNet weights load unchanged). The decoder has five stages, each a
  bottleneck layer (BN-ReLU-1x1-BN-ReLU-3x3, concatenated) and a transition (BN-ReLU-1x1 and 2x
  nearest upsampling): 512 + 256 -> 128, joined with the encoder's 1/16 features; 384 + 256 ->
  128, joined with its 1/8 features; 256 + 128 -> 64; 64 + 64 -> 32; 32 + 32 -> 16. The input
  image is concatenated (19 channels), a 3 x 3 convolution makes 20 maps, and the **multi-level
  pyramid pooling** follows: average pools of 32, 16, 8 and 4 pixels, a 1 x 1 convolution to one
  map each, upsampling back, concatenation with the 20 maps and a 3 x 3 output convolution.
- **Airlight**: a U-Net of eight stride-2 4 x 4 convolutions (8, 16, 32, 64, 64, 64, 64, 64
  maps, LeakyReLU 0.2 and BatchNorm) and eight transposed ones with skip connections (dropout in
  the innermost three), whose 3-channel output is averaged over the image: one airlight colour.
- **Physics-embedded reconstruction**: J = (I - A) / max(t, 0.1) + A, then the refinement of the
  authors' code: [J, I] -> 3 x 3 convolutions to 20 and 20 maps, the same pyramid pooling, a
  3 x 3 convolution to 3 channels, here a correction added to J (see below): the dehazed image.
- **Losses** (as the authors' ``train.py`` weighs them): L1 of the dehazed image; the
  edge-preserving loss on t: L1 + 2 L1 of its horizontal and of its vertical differences, plus
  0.8 L1 of VGG-16 relu1_2 and of relu2_2 features where VGG weights are given; L1 of the
  airlight; and 0.35 x the adversarial loss of a **joint discriminator** that sees [t, J] (true:
  the ground truth pair). The discriminator is the authors' PatchGAN (4 x 4 convolutions of 64,
  128, 256, 512 maps and one output map, LeakyReLU 0.2, BatchNorm).

Choices and deviations, each deliberate (the paper and the released code, hezhangsprinter/DCPDN,
were read; nothing was copied):

- **L1, not L2.** The paper writes its losses as L2; the authors' training code uses L1 for every
  term and the weights above. The code's choice is followed.
- **One-channel t, [0, 1] images, sigmoid outputs.** The released code normalises images to
  [-1, 1], predicts a 3-channel t with tanh and takes ``|t| + 1e-10``; hazebench's data are in
  [0, 1] with one transmission map, so t ends in a sigmoid (for [0, 1] data the affine image
  of tanh) and the dehazed image is clipped to [0, 1]; t is bounded below by 0.1 (He et al.'s bound, as the joint
  network's) instead of 1e-10. The discriminator sees 4 channels ([t, J]) instead of 6.
- **A residual refinement.** The released code's refinement outputs the dehazed image itself
  (tanh); the paper trains the transmission and airlight nets first and only then the whole,
  so the refinement starts from a good J. Trained in one stage from random weights on a CPU,
  that refinement learned the image far slower than t and A (on one batch, 60 Adam steps at
  1e-3: L1 0.226 -> 0.124 while t's fell to 0.015, and with the adversarial term it diverged).
  Here the refinement's output convolution starts near zero (weights of sd 0.001, no bias),
  and its output is added to J clipped to [0, 1], the sum clipped again: training starts from
  the physics image and learns a correction (the same 60 steps, adversarial term included: L1 down to 0.044).
- **No image pool.** The released ``train.py`` shows the discriminator fakes drawn from a pool
  of 50 earlier predictions; here it sees the current batch's.
- **Airlight colour**: the released code pools the U-Net's map with a kernel of the image's
  height (one value only for square inputs); here it is the mean over the whole image, the same
  for squares. The airlight scored is that colour clipped to [0, 1].
- **The innermost U-Net layer has no BatchNorm** (a 1 x 1 map at 256 x 256 would make BatchNorm
  fail on a batch of one); the released code has one there.
- **ImageNet normalisation** of the encoder's input (torchvision's weights expect it); the
  released code feeds [-1, 1] images to the pretrained blocks.
- **One update for both players**: each step adds the discriminator's loss (on detached
  predictions) to the generator's, whose adversarial term sees the discriminator through
  detached parameters; so one optimiser step updates each player by its own loss only, with the
  discriminator of the step's start (the released code updates the discriminator first). Both
  use the training loop's optimiser and schedule (the released code: Adam 2e-4, betas 0.5,
  0.999), as every CNN of Lee et al.'s comparison was retrained on the same data.
- **No pretrained weights here**: ImageNet DenseNet-121 and VGG-16 weights cannot be downloaded
  in this project's CI, so the encoder starts at random unless ``encoder_weights`` is given, and
  the VGG feature term is left out unless ``vgg_weights`` (torchvision's ``vgg16`` file) is.
- **``small`` variant** for CPUs: growth 12, dense blocks of 2 layers, a 16-channel stem,
  decoder stages of 16/16, 16/16, 8/8, 8/8, 8/8 and 8 refinement maps, a five-level U-Net and a
  discriminator of width 8.

The package ships the small variant's weights trained on the built-in ``rooms`` protocol
(``weights/dcpdn-small-rooms.pt``, see ``weights/README.md``); ``hazebench train dcpdn
--variant small --data DIR --out RUN`` trains your own.

Input sizes must be multiples of 32 (the encoder) and of 2^levels of the U-Net (256 for the
paper's); the registered model pads other sizes by reflection and crops the outputs back.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hazebench.baselines.joint.network import DenseBlock, DenseLayer, Transition, load_densenet_weights
from hazebench.contract import TaskOption
from hazebench.inference import (
    NetworkModel,
    config_from_record,
    evaluated,
    images_to_batch,
    init_encoder,
    read_state_dict,
)
from hazebench.models import ModelError, Prediction

__all__ = ["DCPDNConfig", "DCPDN", "DCPDNNet", "DCPDNTask", "DCPDNModel", "PAPER", "SMALL", "VARIANTS"]


@dataclasses.dataclass(frozen=True)
class DCPDNConfig:
    """Sizes of the network; ``PAPER`` is the published one, ``SMALL`` trains on a CPU."""

    name: str
    growth: int = 32
    blocks: tuple[int, int, int] = (6, 12, 24)  # DenseNet-121's first three dense blocks
    stem: int = 64
    bn_size: int = 4
    # decoder stages, 1/32 -> 1/1: (bottleneck growth, transition output); the first two are
    # joined with the encoder's 1/16 and 1/8 features
    decoder: tuple[tuple[int, int], ...] = ((256, 128), (256, 128), (128, 64), (64, 32), (32, 16))
    refine: int = 20
    unet_levels: int = 8
    unet_width: int = 8
    disc_width: int = 64
    t_min: float = 0.1

    @property
    def size_multiple(self) -> int:
        return max(32, 2 ** self.unet_levels)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


PAPER = DCPDNConfig(name="paper")
SMALL = DCPDNConfig(name="small", growth=12, blocks=(2, 2, 2), stem=16, bn_size=4,
                    decoder=((16, 16), (16, 16), (8, 8), (8, 8), (8, 8)), refine=8, unet_levels=5, unet_width=8,
                    disc_width=8)
VARIANTS = {"paper": PAPER, "small": SMALL}


class _Up(nn.Sequential):
    """The decoder's transition: BN-ReLU-1x1 convolution, then 2x nearest upsampling."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__(nn.BatchNorm2d(c_in), nn.ReLU(inplace=True), nn.Conv2d(c_in, c_out, 1, bias=False),
                         nn.Upsample(scale_factor=2, mode="nearest"))


class _Pyramid(nn.Module):
    """Multi-level pyramid pooling: average pools of 32, 16, 8 and 4 pixels, a 1 x 1 convolution
    to one map each (LeakyReLU), upsampled back and concatenated, then a 3 x 3 output convolution."""

    def __init__(self, c: int, out: int):
        super().__init__()
        self.levels = nn.ModuleList(nn.Conv2d(c, 1, 1) for _ in range(4))
        self.out = nn.Conv2d(c + 4, out, 3, padding=1)

    def forward(self, x):
        size = x.shape[-2:]
        pooled = [F.interpolate(F.leaky_relu(conv(F.avg_pool2d(x, k)), 0.2), size=size, mode="nearest")
                  for conv, k in zip(self.levels, (32, 16, 8, 4))]
        return self.out(torch.cat([*pooled, x], 1))


class _TransmissionNet(nn.Module):
    """The densely connected encoder-decoder with pyramid pooling; ``features`` holds
    torchvision's densenet121 module names (conv0 ... transition3)."""

    def __init__(self, cfg: DCPDNConfig):
        super().__init__()
        c = cfg.stem
        layers = [("conv0", nn.Conv2d(3, c, 7, stride=2, padding=3, bias=False)), ("norm0", nn.BatchNorm2d(c)),
                  ("relu0", nn.ReLU(inplace=True)), ("pool0", nn.MaxPool2d(3, stride=2, padding=1))]
        skips = []
        for i, n in enumerate(cfg.blocks):
            layers.append((f"denseblock{i + 1}", DenseBlock(n, c, cfg.growth, cfg.bn_size)))
            c += n * cfg.growth
            layers.append((f"transition{i + 1}", Transition(c, c // 2, up=False)))
            c //= 2
            skips.append(c)
        self.features = nn.Sequential(OrderedDict(layers))
        self.skip_channels = skips[:2]  # 1/8 and 1/16
        stages = []
        for k, (growth, c_out) in enumerate(cfg.decoder):
            stages.append(nn.Sequential(DenseLayer(c, growth, cfg.bn_size), _Up(c + growth, c_out)))
            c = c_out + (skips[1 - k] if k < 2 else 0)
        self.stages = nn.ModuleList(stages)
        self.fuse = nn.Conv2d(c + 3, cfg.refine, 3, padding=1)
        self.pyramid = _Pyramid(cfg.refine, 1)
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def forward(self, x):
        h = (x - self.mean) / self.std
        found = {}
        for name, layer in self.features.named_children():
            h = layer(h)
            if name in ("transition1", "transition2"):
                found[name] = h
        for k, stage in enumerate(self.stages):
            h = stage(h)
            if k < 2:
                h = torch.cat([h, found["transition2" if k == 0 else "transition1"]], 1)
        h = F.leaky_relu(self.fuse(torch.cat([h, x], 1)), 0.2)
        return torch.sigmoid(self.pyramid(h))


class _AirlightUNet(nn.Module):
    """The airlight U-Net (see the module docstring); ``forward`` gives N x 3, one colour each."""

    def __init__(self, levels: int, width: int):
        super().__init__()
        if levels < 2:
            raise ValueError(f"the airlight U-Net needs at least 2 levels, got {levels}")
        ch = [width * min(2 ** i, 8) for i in range(levels)]
        down = [nn.Conv2d(3, ch[0], 4, 2, 1, bias=False)]
        for i in range(1, levels):
            inner = i == levels - 1
            down.append(nn.Sequential(nn.LeakyReLU(0.2), nn.Conv2d(ch[i - 1], ch[i], 4, 2, 1, bias=False),
                                      nn.Identity() if inner else nn.BatchNorm2d(ch[i])))
        self.down = nn.ModuleList(down)
        up = []
        for i in range(levels - 1, 0, -1):  # decoder level i makes ch[i - 1] maps at level i - 1's size
            c_in = ch[i] if i == levels - 1 else 2 * ch[i]
            up.append(nn.Sequential(nn.ReLU(), nn.ConvTranspose2d(c_in, ch[i - 1], 4, 2, 1, bias=False),
                                    nn.Identity() if i == levels - 1 else nn.BatchNorm2d(ch[i - 1]),
                                    nn.Dropout2d(0.5) if i >= levels - 3 else nn.Identity()))
        self.up = nn.ModuleList(up)
        self.out = nn.Sequential(nn.ReLU(), nn.ConvTranspose2d(2 * ch[0], 3, 4, 2, 1, bias=False), nn.LeakyReLU(0.2))

    def forward(self, x):
        outs = []
        for layer in self.down:
            x = layer(x)
            outs.append(x)
        h = outs[-1]
        for k, layer in enumerate(self.up):
            h = torch.cat([layer(h), outs[-2 - k]], 1)
        return F.leaky_relu(self.out(h).mean(dim=(2, 3)), 0.2)


@dataclasses.dataclass
class DCPDNOutput:
    """N x 3 x H x W dehazed (refined), N x 1 x H x W transmission, N x 3 airlight and the
    physics-embedded reconstruction before refinement."""

    dehazed: torch.Tensor
    transmission: torch.Tensor
    airlight: torch.Tensor
    j_physics: torch.Tensor
    judged: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None  # with the truth: DCPDN.forward


class DCPDNNet(nn.Module):
    """The generator: ``forward(hazy) -> DCPDNOutput``."""

    def __init__(self, cfg: DCPDNConfig = PAPER):
        super().__init__()
        self.cfg = cfg
        self.transmission = _TransmissionNet(cfg)
        self.airlight = _AirlightUNet(cfg.unet_levels, cfg.unet_width)
        r = cfg.refine
        self.refine = nn.Sequential(nn.Conv2d(6, r, 3, padding=1), nn.LeakyReLU(0.2),
                                    nn.Conv2d(r, r, 3, padding=1), nn.LeakyReLU(0.2))
        self.pyramid = _Pyramid(r, 3)
        nn.init.normal_(self.pyramid.out.weight, std=1e-3)  # the refinement starts near no correction: J
        nn.init.zeros_(self.pyramid.out.bias)

    def forward(self, hazy: torch.Tensor) -> DCPDNOutput:
        m = self.cfg.size_multiple
        if hazy.shape[1] != 3 or hazy.shape[-2] % m or hazy.shape[-1] % m:
            raise ValueError(f"input must be N x 3 x H x W with H and W multiples of {m}, got {tuple(hazy.shape)}")
        t = self.transmission(hazy)
        a = self.airlight(hazy)
        j = (hazy - a[:, :, None, None]) / t.clamp(min=self.cfg.t_min) + a[:, :, None, None]
        correction = self.pyramid(self.refine(torch.cat([j, hazy], 1)))
        dehazed = (j.clamp(0, 1) + correction).clamp(0, 1)
        return DCPDNOutput(dehazed, t, a, j)


class _Discriminator(nn.Sequential):
    """The joint PatchGAN discriminator of [t, J] (logits; see the module docstring)."""

    def __init__(self, c_in: int, nf: int):
        lrelu = nn.LeakyReLU(0.2)
        super().__init__(
            nn.Conv2d(c_in, nf, 4, 2, 1, bias=False),
            lrelu, nn.Conv2d(nf, nf * 2, 4, 2, 1, bias=False), nn.BatchNorm2d(nf * 2),
            lrelu, nn.Conv2d(nf * 2, nf * 4, 4, 2, 1, bias=False), nn.BatchNorm2d(nf * 4),
            lrelu, nn.Conv2d(nf * 4, nf * 8, 4, 1, 1, bias=False), nn.BatchNorm2d(nf * 8),
            lrelu, nn.Conv2d(nf * 8, 1, 4, 1, 1, bias=False),
        )


class DCPDN(nn.Module):
    """What trains: the generator and the joint discriminator.

    ``forward(hazy)`` is the generator's; ``forward(hazy, t_true, clear)`` also has the
    discriminator judge the prediction (through detached parameters: :meth:`judge`), the true
    pair and the detached prediction, as ``DCPDNOutput.judged`` (fooled, real, fake logits), so
    that every parameter is used inside ``forward`` (as DistributedDataParallel needs)."""

    def __init__(self, cfg: DCPDNConfig = PAPER):
        super().__init__()
        self.generator = DCPDNNet(cfg)
        self.discriminator = _Discriminator(4, cfg.disc_width)

    def forward(self, hazy: torch.Tensor, t_true: torch.Tensor | None = None,
                clear: torch.Tensor | None = None) -> DCPDNOutput:
        out = self.generator(hazy)
        if t_true is not None:
            out.judged = (self.judge(out.transmission, out.dehazed, frozen=True),
                          self.judge(t_true, clear, frozen=False),
                          self.judge(out.transmission.detach(), out.dehazed.detach(), frozen=False))
        return out

    def judge(self, t: torch.Tensor, j: torch.Tensor, *, frozen: bool) -> torch.Tensor:
        """The discriminator's logits for the pair [t, J]; ``frozen``: through detached
        parameters, so that only what produced t and J gets the gradient."""
        x = torch.cat([t, j], 1)
        if not frozen:
            return self.discriminator(x)
        params = {k: v.detach() for k, v in self.discriminator.named_parameters()}
        return torch.func.functional_call(self.discriminator, {**params, **dict(self.discriminator.named_buffers())},
                                          (x,))


class _VGGEdges(nn.Module):
    """VGG-16's relu1_2 and relu2_2 features (torchvision's ``features.0/2/5/7``), frozen."""

    def __init__(self, state_dict: dict):
        super().__init__()
        self.c11, self.c12 = nn.Conv2d(3, 64, 3, padding=1), nn.Conv2d(64, 64, 3, padding=1)
        self.c21, self.c22 = nn.Conv2d(64, 128, 3, padding=1), nn.Conv2d(128, 128, 3, padding=1)
        names = {"c11": "features.0", "c12": "features.2", "c21": "features.5", "c22": "features.7"}
        own = {}
        for mine, theirs in names.items():
            for p in ("weight", "bias"):
                key = f"{theirs}.{p}"
                if key not in state_dict:
                    raise ValueError(f"the VGG-16 weights lack {key} (torchvision's vgg16 layout)")
                own[f"{mine}.{p}"] = state_dict[key]
        self.load_state_dict(own)
        self.requires_grad_(False)
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def forward(self, t):
        x = (t.expand(-1, 3, -1, -1) - self.mean) / self.std
        f1 = F.relu(self.c12(F.relu(self.c11(x))))
        f2 = F.relu(self.c22(F.relu(self.c21(F.max_pool2d(f1, 2)))))
        return f1, f2


def differences(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """|x[..., :, 1:] - x[..., :, :-1]| and |x[..., 1:, :] - x[..., :-1, :]|: the horizontal and
    vertical differences of the edge-preserving loss."""
    return (x[..., :, 1:] - x[..., :, :-1]).abs(), (x[..., 1:, :] - x[..., :-1, :]).abs()


# the authors' weights of each term (train.py: lambdaIMG = 1, lambdaGAN = 0.35)
GRADIENT_WEIGHT, FEATURE_WEIGHT, ADVERSARIAL_WEIGHT = 2.0, 0.8, 0.35


class DCPDNTask:
    """DCPDN (Zhang and Patel 2018): L1 dehazing, edge-preserving transmission and airlight
    losses with a joint discriminator.

    It trains on the training loop's default schedule (Lee et al.'s, as in their comparison)."""

    name = "dcpdn"
    # best.pt by the dehazed image: the validation total holds the discriminator's own loss,
    # which is lowest where the discriminator wins, whatever the dehazing
    schedule: dict[str, Any] = {"select": "val_ssim_dehazed"}
    # the encoder's stride and the small U-Net's; an instance has its variant's (the paper's
    # U-Net needs 256), which the training loop checks before it starts
    size_multiple = 32
    options = (
        TaskOption("variant", "paper", "paper: the published sizes; small: trains on 2 CPU cores.",
                   choices=tuple(VARIANTS)),
        TaskOption("encoder_weights", None, "torchvision densenet121 weights for ImageNet initialisation of the "
                   "transmission encoder.", path=True),
        TaskOption("vgg_weights", None, "torchvision vgg16 weights: adds the edge-preserving loss's VGG feature "
                   "term (left out without them).", path=True),
    )
    term_labels = {"dehaze": "J", "transmission": "t", "gradient": "dt", "feature": "vgg", "airlight": "A",
                   "adversarial": "G", "discriminator": "D"}

    @classmethod
    def from_options(cls, *, variant, encoder_weights, vgg_weights) -> DCPDNTask:
        return cls(variant, encoder_weights, vgg_weights)

    def __init__(self, variant: str = "paper", encoder_weights: str | None = None, vgg_weights: str | None = None):
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; valid: {', '.join(VARIANTS)}")
        self.variant, self.cfg = variant, VARIANTS[variant]
        self.size_multiple = self.cfg.size_multiple
        self.encoder_weights, self.vgg_weights = encoder_weights, vgg_weights
        for path in (encoder_weights, vgg_weights):
            if path is not None:
                read_state_dict(path)  # refused now, before the training loop opens a dataset
        self._vgg = None

    def build(self) -> DCPDN:
        net = DCPDN(self.cfg)
        if self.encoder_weights is not None:
            init_encoder(net.generator.transmission, self.encoder_weights, load_densenet_weights,
                         f"the {self.variant} DCPDN's DenseNet-121 encoder")
        return net

    def _vgg_on(self, device) -> _VGGEdges | None:
        if self.vgg_weights is None:
            return None
        if self._vgg is None:
            try:
                self._vgg = _VGGEdges(read_state_dict(self.vgg_weights))
            except ValueError as exc:
                raise ModelError(f"{self.vgg_weights}: {exc}") from None
        return self._vgg.to(device)

    def loss(self, model, batch) -> dict[str, torch.Tensor]:
        t_true = batch["transmission"].mean(dim=1, keepdim=True)
        clear = batch["clear"]
        out = model(batch["hazy"], t_true, clear)
        terms = {"dehaze": F.l1_loss(out.dehazed, clear), "transmission": F.l1_loss(out.transmission, t_true)}
        (ph, pv), (th, tv) = differences(out.transmission), differences(t_true)
        terms["gradient"] = GRADIENT_WEIGHT * (F.l1_loss(ph, th) + F.l1_loss(pv, tv))
        vgg = self._vgg_on(t_true.device)
        if vgg is not None:
            mine, true = vgg(out.transmission), vgg(t_true)
            terms["feature"] = FEATURE_WEIGHT * sum(F.l1_loss(a, b) for a, b in zip(mine, true))
        terms["airlight"] = F.l1_loss(out.airlight, batch["airlight"].expand_as(out.airlight))
        fooled, real, fake = out.judged
        terms["adversarial"] = ADVERSARIAL_WEIGHT * F.binary_cross_entropy_with_logits(fooled, torch.ones_like(fooled))
        terms["discriminator"] = (F.binary_cross_entropy_with_logits(real, torch.ones_like(real))
                                  + F.binary_cross_entropy_with_logits(fake, torch.zeros_like(fake)))
        terms["total"] = sum(terms.values())
        return terms

    def describe(self) -> dict[str, Any]:
        def file(p):
            return None if p is None else Path(p).name

        return {"name": self.name, "variant": self.variant, "config": self.cfg.as_dict(),
                "encoder_weights": file(self.encoder_weights), "vgg_weights": file(self.vgg_weights)}

    def predictions(self, net, hazy: list[np.ndarray], device) -> list[Prediction]:
        return predictions(net, hazy, device)


@torch.no_grad()
def predictions(net: DCPDN, hazy: list[np.ndarray], device) -> list[Prediction]:
    """The refined dehazed image, transmission and airlight (clipped to [0, 1]) for H x W x 3
    float images in [0, 1], padded to the network's multiple and cropped back:
    :class:`DCPDNModel`'s and the training loop's validation's."""
    x, h, w = images_to_batch(hazy, device, multiple=net.generator.cfg.size_multiple)
    out = evaluated(net, x)
    j = out.dehazed[..., :h, :w].permute(0, 2, 3, 1).cpu().numpy()
    t = out.transmission[:, 0, :h, :w].cpu().numpy()
    a = out.airlight.clamp(0, 1).cpu().numpy().astype(np.float64)
    return [Prediction(dehazed=j[i], transmission=t[i], airlight=a[i]) for i in range(len(hazy))]


class DCPDNModel(NetworkModel):
    """DCPDN inference; without ``weights``, the shipped ones (the small variant trained on rooms)."""

    name = "dcpdn"
    outputs = ("dehazed", "transmission", "airlight")
    task = DCPDNTask
    shipped_weights = "dcpdn-small-rooms.pt"
    demo_tuples = 16  # about 0.35 s a tuple at 512 x 512 on one core

    predictions = staticmethod(predictions)

    def build_net(self, state) -> DCPDN:
        return DCPDN(config_from_record(DCPDNConfig, state["task"]["config"]))
