"""The joint dehazing and depth network of Lee, Lee, Oh and Kweon (ICRA 2020), Sec. III.

One DenseNet encoder (Table I) and four decoders sharing its output: the directly regressed
clear image J_direct, the airlight, the transmission and the depth. The dehazed image J_pred is
reconstructed from the input, the predicted transmission and airlight (Eq. 2); J_direct only
helps training.

Choices the paper leaves open, made here and why:

- **Encoder**: torchvision's DenseNet201 layout (stem, dense blocks of 6 / 12 / 48 layers with
  growth 32 and bottleneck width 4 x growth, transitions halving the channels) through
  transition 3, so torchvision's ImageNet weights load into it unchanged. Table I's "dense block
  4" (896 -> 1344 channels) is one bottleneck layer with growth 448; "transition 4" is
  BN-ReLU-1x1 conv to 256 channels and 2x upsampling (as DCPDN's decoder, the paper's [1]).
- **Decoders** follow DCPDN's: four stages, each a bottleneck layer (BN-ReLU-1x1-BN-ReLU-3x3,
  concatenated), a transition with 2x upsampling, and two residual blocks ("two consecutive
  blocks with two 3 x 3 convolutions"), from 1/16 of the input back to full size; then the
  input image is concatenated, and Table II's refinement pyramid: average pools of 32, 16, 8
  and 4 pixels, 1 x 1 convolutions to one channel each, upsampling back, concatenation with the
  features, then [3 x 3 conv, 7 x 7 conv] x 2 and a 3 x 3 output convolution. No skip
  connections from the encoder: the paper describes none.
- **Heads**: J_direct = sigmoid (3 channels in (0, 1)); transmission = sigmoid (in (0, 1));
  depth = softplus + 1e-3 (positive metres); airlight: the airlight decoder's map, averaged
  over the image, then sigmoid: **one grey value** by default, as the paper's alpha is one
  value (Eq. 1: "the global atmospheric light alpha"; its training haze has alpha in [0.5, 1]
  for all channels), repeated for the three channels; ``airlight_channels = 3`` gives one value
  per channel instead, for tinted airlight as in real photographs (e.g. Berman et al.'s
  per-channel estimates). Checkpoints written before this option existed have 3 channels and
  load as such.
- **Reconstruction**: J_recon = (I - A) / max(t, t_min) + A with t_min = 0.1 (He et al.'s bound,
  as hazebench's physics), unclipped in the losses and clipped to [0, 1] as the prediction.

Inputs are N x 3 x H x W in [0, 1] with H and W multiples of 32 (the registered model pads
other sizes); the encoder normalises them with ImageNet's mean and std, as torchvision's weights
expect. Torch is imported only in this package.
"""

from __future__ import annotations

import dataclasses
import re
from collections import OrderedDict

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["JointConfig", "JointNet", "JointOutput", "load_densenet_weights", "PAPER", "SMALL"]


@dataclasses.dataclass(frozen=True)
class JointConfig:
    """Sizes of the network. ``PAPER`` is the paper's; ``SMALL`` trains on 2 CPU cores in minutes."""

    name: str
    growth: int = 32
    blocks: tuple[int, int, int] = (6, 12, 48)
    stem: int = 64
    bn_size: int = 4
    block4_growth: int = 448
    bottleneck_channels: int = 256  # transition 4's output
    # decoder stages: (bottleneck growth, transition output channels), 1/16 -> 1/1
    decoder: tuple[tuple[int, int], ...] = ((256, 128), (128, 64), (64, 32), (32, 16))
    refine: int = 20
    t_min: float = 0.1
    depth_decoder: bool = True  # False: Table III's ablation without decoder D
    airlight_channels: int = 1  # 1: one grey alpha, as the paper; 3: one per channel

    def __post_init__(self) -> None:
        if self.airlight_channels not in (1, 3):
            raise ValueError(f"airlight_channels must be 1 (grey, the paper's) or 3, got {self.airlight_channels!r}")

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


PAPER = JointConfig(name="paper")
SMALL = JointConfig(name="small", growth=12, blocks=(2, 2, 2), stem=16, bn_size=2, block4_growth=24,
                    bottleneck_channels=32, decoder=((16, 16), (16, 16), (8, 8), (8, 8)), refine=8)


class DenseLayer(nn.Module):
    """torchvision's DenseNet layer: BN-ReLU-1x1 conv (bn_size x growth), BN-ReLU-3x3 conv (growth)."""

    def __init__(self, c_in: int, growth: int, bn_size: int):
        super().__init__()
        self.norm1 = nn.BatchNorm2d(c_in)
        self.relu1 = nn.ReLU(inplace=True)
        self.conv1 = nn.Conv2d(c_in, bn_size * growth, 1, bias=False)
        self.norm2 = nn.BatchNorm2d(bn_size * growth)
        self.relu2 = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(bn_size * growth, growth, 3, padding=1, bias=False)

    def forward(self, x):
        y = self.conv1(self.relu1(self.norm1(x)))
        y = self.conv2(self.relu2(self.norm2(y)))
        return torch.cat([x, y], 1)


class DenseBlock(nn.Sequential):
    def __init__(self, n: int, c_in: int, growth: int, bn_size: int):
        super().__init__(OrderedDict(
            (f"denselayer{i + 1}", DenseLayer(c_in + i * growth, growth, bn_size)) for i in range(n)
        ))


class Transition(nn.Sequential):
    """BN-ReLU-1x1 conv, then 2x2 average pooling (down) or 2x upsampling (up)."""

    def __init__(self, c_in: int, c_out: int, *, up: bool):
        layers = [("norm", nn.BatchNorm2d(c_in)), ("relu", nn.ReLU(inplace=True)),
                  ("conv", nn.Conv2d(c_in, c_out, 1, bias=False))]
        layers.append(("up", nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)) if up
                      else ("pool", nn.AvgPool2d(2, 2)))
        super().__init__(OrderedDict(layers))


class _Residual(nn.Module):
    def __init__(self, c: int):
        super().__init__()
        self.body = nn.Sequential(nn.BatchNorm2d(c), nn.ReLU(inplace=True), nn.Conv2d(c, c, 3, padding=1, bias=False),
                                  nn.BatchNorm2d(c), nn.ReLU(inplace=True), nn.Conv2d(c, c, 3, padding=1, bias=False))

    def forward(self, x):
        return x + self.body(x)


class Encoder(nn.Module):
    """Table I. ``features`` holds torchvision's densenet201 module names (conv0 ... transition3)."""

    def __init__(self, cfg: JointConfig):
        super().__init__()
        c = cfg.stem
        layers = [("conv0", nn.Conv2d(3, c, 7, stride=2, padding=3, bias=False)), ("norm0", nn.BatchNorm2d(c)),
                  ("relu0", nn.ReLU(inplace=True)), ("pool0", nn.MaxPool2d(3, stride=2, padding=1))]
        for i, n in enumerate(cfg.blocks):
            layers.append((f"denseblock{i + 1}", DenseBlock(n, c, cfg.growth, cfg.bn_size)))
            c += n * cfg.growth
            layers.append((f"transition{i + 1}", Transition(c, c // 2, up=False)))
            c //= 2
        self.features = nn.Sequential(OrderedDict(layers))
        self.block4 = DenseLayer(c, cfg.block4_growth, cfg.bn_size)
        c += cfg.block4_growth
        self.transition4 = Transition(c, cfg.bottleneck_channels, up=True)
        self.out_channels = cfg.bottleneck_channels
        # torchvision's ImageNet weights expect mean/std-normalised RGB; the encoder always
        # normalises so that the same network works with and without them
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def forward(self, x):
        return self.transition4(self.block4(self.features((x - self.mean) / self.std)))


class Decoder(nn.Module):
    """DCPDN-style decoder with Table II's refinement pyramid; ``out`` output channels."""

    def __init__(self, cfg: JointConfig, c_in: int, out: int):
        super().__init__()
        stages = []
        c = c_in
        for growth, c_out in cfg.decoder:
            stages.append(nn.Sequential(DenseLayer(c, growth, cfg.bn_size), Transition(c + growth, c_out, up=True),
                                        _Residual(c_out), _Residual(c_out)))
            c = c_out
        self.stages = nn.Sequential(*stages)
        r = cfg.refine
        self.fuse = nn.Conv2d(c + 3, r, 3, padding=1)
        self.pyramid = nn.ModuleList(nn.Conv2d(r, 1, 1) for _ in range(4))
        self.refine = nn.Sequential(
            nn.Conv2d(r + 4, r, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(r, r, 7, padding=3), nn.ReLU(inplace=True),
            nn.Conv2d(r, r, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(r, r, 7, padding=3), nn.ReLU(inplace=True),
        )
        self.head = nn.Conv2d(r, out, 3, padding=1)

    def forward(self, z, image):
        x = self.stages(z)
        x = F.relu(self.fuse(torch.cat([x, image], 1)))
        size = x.shape[-2:]
        pooled = [F.interpolate(conv(F.avg_pool2d(x, k)), size=size, mode="nearest")
                  for conv, k in zip(self.pyramid, (32, 16, 8, 4))]
        return self.head(self.refine(torch.cat([x, *pooled], 1)))


@dataclasses.dataclass
class JointOutput:
    """All outputs, N x C x H x W (airlight N x 3, three equal values for a grey head)."""

    j_direct: torch.Tensor
    airlight: torch.Tensor
    transmission: torch.Tensor
    depth: torch.Tensor | None  # None without decoder D
    j_recon: torch.Tensor  # unclipped Eq. 2 reconstruction; the prediction is its clip to [0, 1]


class JointNet(nn.Module):
    """The whole network: ``forward(hazy) -> JointOutput``."""

    def __init__(self, cfg: JointConfig = PAPER):
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        c = self.encoder.out_channels
        self.decoder_j = Decoder(cfg, c, 3)
        self.decoder_a = Decoder(cfg, c, cfg.airlight_channels)
        self.decoder_t = Decoder(cfg, c, 1)
        self.decoder_d = Decoder(cfg, c, 1) if cfg.depth_decoder else None

    def forward(self, hazy: torch.Tensor) -> JointOutput:
        n, ch, h, w = hazy.shape
        if ch != 3 or h % 32 or w % 32:
            raise ValueError(f"input must be N x 3 x H x W with H and W multiples of 32, got {tuple(hazy.shape)}")
        z = self.encoder(hazy)
        j_direct = torch.sigmoid(self.decoder_j(z, hazy))
        airlight = torch.sigmoid(self.decoder_a(z, hazy).mean(dim=(2, 3))).expand(n, 3)  # grey: repeated
        t = torch.sigmoid(self.decoder_t(z, hazy))
        depth = F.softplus(self.decoder_d(z, hazy)) + 1e-3 if self.decoder_d is not None else None
        a = airlight[:, :, None, None]
        j_recon = (hazy - a) / t.clamp(min=self.cfg.t_min) + a
        return JointOutput(j_direct, airlight, t, depth, j_recon)


_OLD_KEY = re.compile(
    r"^(.*denselayer\d+\.(?:norm|relu|conv))\.((?:[12])\.(?:weight|bias|running_mean|running_var|num_batches_tracked))$"
)


def load_densenet_weights(encoder: Encoder, state_dict: dict) -> list[str]:
    """Load torchvision ``densenet201`` weights into the encoder (conv0 .. transition3).

    Handles the old key names of ``densenet201-c1103571.pth`` (``norm.1`` -> ``norm1``, as
    torchvision does when loading) and the ``features.`` prefix; the classifier and the final
    ``norm5`` are ignored. Returns the keys that were loaded. Raises ``ValueError`` when a
    tensor the encoder needs is missing or has another shape.
    """
    fixed = {}
    for key, value in state_dict.items():
        m = _OLD_KEY.match(key)
        if m:
            key = m.group(1) + m.group(2)
        if key.startswith("features."):
            key = key[len("features."):]
        fixed[key] = value
    return load_matching(encoder.features, fixed, "DenseNet")


def load_matching(module: nn.Module, state_dict: dict, what: str) -> list[str]:
    """Load every tensor ``module`` has from ``state_dict`` (extra keys ignored), refusing
    missing or differently shaped ones by name; returns the keys loaded."""
    own = module.state_dict()
    # files saved before torch 0.4 have no BatchNorm step counters; the module keeps its own
    missing = [k for k in own if k not in state_dict and not k.endswith("num_batches_tracked")]
    if missing:
        raise ValueError(f"the {what} weights lack {len(missing)} encoder tensors, e.g. {missing[:3]}")
    for k, v in own.items():
        if k in state_dict and state_dict[k].shape != v.shape:
            raise ValueError(f"{what} weight {k} has shape {tuple(state_dict[k].shape)}, "
                             f"the encoder needs {tuple(v.shape)}")
    module.load_state_dict({k: state_dict.get(k, v) for k, v in own.items()})
    return [k for k in own if k in state_dict]
