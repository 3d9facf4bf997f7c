"""``rgbdepth``: Ma and Karaman's RGB-only depth regressor ("Sparse-to-Dense", ICRA 2018).

A ResNet encoder (written here in torch with torchvision's module names, so its ImageNet
weights load unchanged; torchvision itself is not available beside the CPU torch build),
a 1 x 1 convolution and batch norm halving the channels (2048 -> 1024 for ResNet-50), four
decoder stages halving them again, a 3 x 3 convolution to one channel and bilinear upsampling
to the input size. Decoder stages are Laina et al.'s up-projection (``upproj``, the paper's
best) or a 3 x 3 transposed convolution (``deconv3``), as in their code. Trained with the L1
error on pixels with a measured depth. Predicts metric depth only.

Training uses hazebench's one loop; ``hazebench train rgbdepth`` defaults to Ma and Karaman's
schedule (their main.py: SGD with momentum 0.9, lr 0.01 divided by 10 every 5 epochs, weight
decay 1e-4, batch 8, 15 epochs).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hazebench.contract import TaskOption
from hazebench.inference import NetworkModel, evaluated, images_to_batch, init_encoder, read_state_dict
from hazebench.models import Prediction

__all__ = ["ResNetEncoder", "RGBDepthNet", "RGBDepthTask", "RGBDepthModel", "load_resnet_weights", "MA_KARAMAN"]

# sparse-to-dense's main.py: SGD, momentum 0.9, lr 0.01 divided by 10 every 5 epochs, weight
# decay 1e-4, batch 8, 15 epochs (hazebench.train.TrainConfig fields)
MA_KARAMAN = {"epochs": 15, "batch_size": 8, "lr": 0.01, "weight_decay": 1e-4, "lr_step": 5, "lr_gamma": 0.1,
              "optimizer": "sgd", "momentum": 0.9}


class _Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, c_in, width, stride=1, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, width, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = nn.Conv2d(width, width * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(width * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.relu(self.bn2(self.conv2(y)))
        return self.relu(self.bn3(self.conv3(y)) + identity)


class _Basic(nn.Module):
    expansion = 1

    def __init__(self, c_in, width, stride=1, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, width, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = nn.Conv2d(width, width, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(y)) + identity)


_LAYOUTS = {"resnet50": (_Bottleneck, (3, 4, 6, 3)), "resnet18": (_Basic, (2, 2, 2, 2))}


class ResNetEncoder(nn.Module):
    """torchvision's ResNet without its classifier (same module names)."""

    def __init__(self, arch: str = "resnet50"):
        super().__init__()
        if arch not in _LAYOUTS:
            raise ValueError(f"unknown encoder {arch!r}; valid: {', '.join(_LAYOUTS)}")
        block, counts = _LAYOUTS[arch]
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        c = 64
        for i, (n, width) in enumerate(zip(counts, (64, 128, 256, 512))):
            layers = []
            for j in range(n):
                stride = 2 if (j == 0 and i > 0) else 1
                down = None
                if j == 0 and (stride != 1 or c != width * block.expansion):
                    down = nn.Sequential(nn.Conv2d(c, width * block.expansion, 1, stride=stride, bias=False),
                                         nn.BatchNorm2d(width * block.expansion))
                layers.append(block(c, width, stride, down))
                c = width * block.expansion
            setattr(self, f"layer{i + 1}", nn.Sequential(*layers))
        self.out_channels = c
        self.register_buffer("mean", torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1), persistent=False)

    def forward(self, x):
        x = self.maxpool(self.relu(self.bn1(self.conv1((x - self.mean) / self.std))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


class _UpProj(nn.Module):
    """Laina et al.'s up-projection: 2x unpooling (zeros between), then 5x5-BN-ReLU-3x3-BN plus
    a 5x5-BN shortcut, summed, ReLU; halves the channels."""

    def __init__(self, c_in):
        super().__init__()
        c = c_in // 2
        self.branch1 = nn.Sequential(nn.Conv2d(c_in, c, 5, padding=2, bias=False), nn.BatchNorm2d(c),
                                     nn.ReLU(inplace=True),
                                     nn.Conv2d(c, c, 3, padding=1, bias=False), nn.BatchNorm2d(c))
        self.branch2 = nn.Sequential(nn.Conv2d(c_in, c, 5, padding=2, bias=False), nn.BatchNorm2d(c))

    def forward(self, x):
        n, ch, h, w = x.shape
        up = x.new_zeros(n, ch, 2 * h, 2 * w)
        up[:, :, ::2, ::2] = x  # unpooling: each value at the top-left of its 2 x 2 cell
        return F.relu(self.branch1(up) + self.branch2(up))


class _Deconv(nn.Sequential):
    def __init__(self, c_in):
        super().__init__(nn.ConvTranspose2d(c_in, c_in // 2, 3, stride=2, padding=1, output_padding=1, bias=False),
                         nn.BatchNorm2d(c_in // 2), nn.ReLU(inplace=True))


class RGBDepthNet(nn.Module):
    def __init__(self, encoder: str = "resnet50", decoder: str = "upproj"):
        super().__init__()
        if decoder not in ("upproj", "deconv3"):
            raise ValueError(f"unknown decoder {decoder!r}; valid: upproj, deconv3")
        self.encoder = ResNetEncoder(encoder)
        c = self.encoder.out_channels // 2
        self.conv2 = nn.Conv2d(self.encoder.out_channels, c, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(c)
        stage = _UpProj if decoder == "upproj" else _Deconv
        self.decoder = nn.Sequential(*(stage(c // 2**i) for i in range(4)))
        self.conv3 = nn.Conv2d(c // 16, 1, 3, padding=1)

    def forward(self, x):
        h, w = x.shape[-2:]
        y = self.bn2(self.conv2(self.encoder(x)))
        y = self.conv3(self.decoder(y))
        return F.interpolate(y, size=(h, w), mode="bilinear", align_corners=True)


def load_resnet_weights(encoder: ResNetEncoder, state_dict: dict) -> list[str]:
    """torchvision ``resnet50`` / ``resnet18`` weights into the encoder (``fc`` ignored)."""
    from hazebench.baselines.joint.network import load_matching

    return load_matching(encoder, state_dict, "ResNet")


class RGBDepthTask:
    """Ma and Karaman's RGB-only depth regressor, on the hazy images (L1 on measured depth).

    Their schedule by default (SGD, lr 0.01 / 10 every 5 epochs, batch 8, 15 epochs)."""

    name = "rgbdepth"
    schedule = MA_KARAMAN
    options = (
        TaskOption("encoder", "resnet50", choices=tuple(_LAYOUTS)),
        TaskOption("decoder", "upproj", choices=("upproj", "deconv3")),
        TaskOption("encoder_weights", None, "torchvision resnet50 / resnet18 weights (.pth) for ImageNet "
                   "initialisation.", path=True),
    )
    term_labels = {"depth_l1": "L1"}

    def __init__(self, encoder: str = "resnet50", decoder: str = "upproj", encoder_weights: str | None = None):
        self.encoder, self.decoder, self.encoder_weights = encoder, decoder, encoder_weights
        RGBDepthNet(encoder, decoder)  # reject bad names now
        if encoder_weights is not None:
            # refused now, before the training loop opens a dataset; read again in build() so
            # the task holds no tensors
            read_state_dict(encoder_weights)

    def build(self) -> RGBDepthNet:
        """The network, its encoder initialised from ``encoder_weights`` where given.

        Raises
        ------
        FileNotFoundError, ModelError
            An ``encoder_weights`` file that is missing, unreadable
            (:func:`hazebench.inference.read_state_dict`), or lacks tensors the encoder needs or
            holds them in other shapes (naming the file and the encoder).
        """
        net = RGBDepthNet(self.encoder, self.decoder)
        if self.encoder_weights is not None:
            init_encoder(net.encoder, self.encoder_weights, load_resnet_weights, f"rgbdepth's {self.encoder} encoder")
        return net

    def loss(self, model, batch) -> dict[str, torch.Tensor]:
        pred = model(batch["hazy"])
        known = batch["depth"] > 0
        l1 = (pred[known] - batch["depth"][known]).abs().mean() if known.any() else pred.sum() * 0
        return {"depth_l1": l1, "total": l1}

    def predictions(self, net, hazy: list[np.ndarray], device) -> list[Prediction]:
        return predictions(net, hazy, device)

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "encoder": self.encoder, "decoder": self.decoder,
                "encoder_weights": (None if self.encoder_weights is None
                                    else str(self.encoder_weights).rsplit("/", 1)[-1])}


@torch.no_grad()
def predictions(net, hazy: list[np.ndarray], device) -> list[Prediction]:
    """Metric depth (at least 1 mm): :class:`RGBDepthModel`'s and the training loop's
    validation's (:meth:`RGBDepthTask.predictions`)."""
    x, h, w = images_to_batch(hazy, device, multiple=32)
    d = evaluated(net, x)[:, 0, :h, :w].clamp(min=1e-3).cpu().numpy()
    return [Prediction(depth=d[i]) for i in range(len(hazy))]


class RGBDepthModel(NetworkModel):
    """Depth from the hazy image alone, in metres; without ``weights``, the shipped ones
    (ResNet-18 with deconvolutions, trained on rooms v2)."""

    name = "rgbdepth"
    outputs = ("depth",)
    task = RGBDepthTask
    shipped_weights = "rgbdepth-resnet18-rooms.pt"
    demo_tuples = 16

    predictions = staticmethod(predictions)

    def build_net(self, state) -> RGBDepthNet:
        return RGBDepthNet(state["task"]["encoder"], state["task"]["decoder"])
