"""``aodnet``: Li, Peng, Wang, Xu and Feng's AOD-Net (ICCV 2017), a five-convolution dehazer.

The network estimates one map K(x) and outputs ``J = ReLU(K I - K + 1)`` (the atmospheric
model with t and A folded into K, and the bias b = 1 of the paper). Five 3-channel
convolutions of 1, 3, 5, 7 and 3 pixels, each followed by ReLU, with the paper's
concatenations (conv1 + conv2 into conv3, conv2 + conv3 into conv4, all four into conv5):
1,761 parameters. Trained with the MSE between J and the clear image.

The package ships weights trained on the built-in ``rooms`` protocol (``weights/aodnet-rooms.pt``,
see its ``provenance``), so ``hazebench evaluate --model aodnet`` works out of the box; train
your own with ``hazebench train aodnet --data DIR --out RUN`` and pass ``--weights``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from hazebench.inference import NetworkModel, evaluated, images_to_batch
from hazebench.models import Prediction

__all__ = ["AODNet", "AODNetTask", "AODNetModel"]


class AODNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 3, 1)
        self.conv2 = nn.Conv2d(3, 3, 3, padding=1)
        self.conv3 = nn.Conv2d(6, 3, 5, padding=2)
        self.conv4 = nn.Conv2d(6, 3, 7, padding=3)
        self.conv5 = nn.Conv2d(12, 3, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        relu = torch.relu
        x1 = relu(self.conv1(x))
        x2 = relu(self.conv2(x1))
        x3 = relu(self.conv3(torch.cat([x1, x2], 1)))
        x4 = relu(self.conv4(torch.cat([x2, x3], 1)))
        k = relu(self.conv5(torch.cat([x1, x2, x3, x4], 1)))
        return relu(k * x - k + 1)


class AODNetTask:
    """AOD-Net (Li et al. 2017): MSE between its output and the clear image.

    It trains on the training loop's default schedule (Lee et al.'s, as in their comparison)."""

    name = "aodnet"
    schedule: dict[str, Any] = {}
    term_labels = {"dehaze": "J"}

    def build(self) -> AODNet:
        return AODNet()

    def loss(self, model, batch) -> dict[str, torch.Tensor]:
        mse = nn.functional.mse_loss(model(batch["hazy"]), batch["clear"])
        return {"dehaze": mse, "total": mse}

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "parameters": 1761}

    def predictions(self, net, hazy: list[np.ndarray], device) -> list[Prediction]:
        return predictions(net, hazy, device)


@torch.no_grad()
def predictions(net, hazy: list[np.ndarray], device) -> list[Prediction]:
    """The dehazed images, clipped to [0, 1]: :class:`AODNetModel`'s and the training loop's
    validation's (:meth:`AODNetTask.predictions`)."""
    x, _, _ = images_to_batch(hazy, device)
    j = evaluated(net, x).clamp(0, 1).permute(0, 2, 3, 1).cpu().numpy()
    return [Prediction(dehazed=j[i]) for i in range(len(hazy))]


class AODNetModel(NetworkModel):
    """AOD-Net inference; without ``weights`` it uses the shipped rooms-trained ones."""

    name = "aodnet"
    outputs = ("dehazed",)
    task = AODNetTask
    shipped_weights = "aodnet-rooms.pt"

    predictions = staticmethod(predictions)

    def build_net(self, state) -> AODNet:
        return AODNet()
