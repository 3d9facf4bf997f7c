"""``mscnn``: Ren, Liu, Zhang, Pan, Cao and Yang's multi-scale CNN dehazer (ECCV 2016).

Two small networks estimate the transmission, then the image is recovered from the
atmospheric scattering model:

- **Coarse-scale net**: three convolutions of 5, 5 and 10 maps with 11 x 11, 9 x 9 and
  7 x 7 kernels, each followed by ReLU, 2 x 2 max pooling and 2 x upsampling (so every map
  keeps the input's size), then a *linear combination* of the 10 maps (a 1 x 1 convolution)
  through a sigmoid: the coarse transmission t_c.
- **Fine-scale net**: a 7 x 7 convolution of 4 maps (ReLU, pooling, upsampling), concatenated
  with t_c (5 maps), then 5 x 5 (5 maps) and 3 x 3 (10 maps) convolutions, each with ReLU,
  pooling and upsampling, and a linear combination through a sigmoid: t_f, the estimate.
- **Airlight**: among the 0.1 % pixels of lowest t_f, the hazy pixel of highest intensity
  (the mean of its three channels) is the airlight A, one colour.
- **Recovery**: J = (I - A) / max(t_f, 0.1) + A, clipped to [0, 1].

8,014 parameters (coarse 6,321, fine 1,693). Choices made here where the paper leaves room, and
deviations from it:

- The activation after each convolution is ReLU and the upsampling is nearest-neighbour; the
  paper names the operations (convolution, max pooling, upsampling, linear combination with a
  sigmoid) without more detail on these.
- The paper trains the coarse net first and then the fine net on its output; here both train
  together, the loss being the MSE of t_c plus the MSE of t_f against the true transmission
  (the coarse net receives gradient from both terms). Its schedule is the training loop's
  default (Lee et al.'s, whose comparison retrained every CNN on the same data), not the
  paper's SGD.
- The lower bound 0.1 on t in the recovery is He et al.'s, as hazebench's DCP uses; no guided
  filter is applied (the fine-scale net is the paper's refinement of t_c).
- Inputs of odd height or width are padded by reflection to even sizes and the outputs
  cropped back (pooling then upsampling needs even sizes).

The package ships weights trained on the built-in ``rooms`` protocol (``weights/mscnn-rooms.pt``,
see ``weights/README.md``), so ``hazebench evaluate --model mscnn`` works out of the box;
``hazebench train mscnn --data DIR --out RUN`` trains your own (pass ``--weights``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hazebench.inference import NetworkModel, evaluated, images_to_batch
from hazebench.models import Prediction

__all__ = ["MSCNN", "MSCNNTask", "MSCNNModel", "airlight_from_transmission", "recover"]

T_MIN = 0.1  # He et al.'s lower bound on t in the recovery
DARKEST = 0.001  # the share of lowest-transmission pixels the airlight is chosen among


class _Scale(nn.Sequential):
    """Convolution, ReLU, 2 x 2 max pooling and 2 x nearest upsampling: the map keeps its size."""

    def __init__(self, c_in: int, c_out: int, k: int):
        super().__init__(nn.Conv2d(c_in, c_out, k, padding=k // 2), nn.ReLU(inplace=True), nn.MaxPool2d(2),
                         nn.Upsample(scale_factor=2, mode="nearest"))


class MSCNN(nn.Module):
    """``forward(hazy) -> (t_coarse, t_fine)``, each N x 1 x H x W in (0, 1); H, W even."""

    def __init__(self):
        super().__init__()
        self.coarse = nn.Sequential(_Scale(3, 5, 11), _Scale(5, 5, 9), _Scale(5, 10, 7))
        self.coarse_out = nn.Conv2d(10, 1, 1)
        self.fine_in = _Scale(3, 4, 7)
        self.fine = nn.Sequential(_Scale(5, 5, 5), _Scale(5, 10, 3))
        self.fine_out = nn.Conv2d(10, 1, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if x.shape[1] != 3 or x.shape[-2] % 2 or x.shape[-1] % 2:
            raise ValueError(f"input must be N x 3 x H x W with even H and W, got {tuple(x.shape)}")
        t_c = torch.sigmoid(self.coarse_out(self.coarse(x)))
        t_f = torch.sigmoid(self.fine_out(self.fine(torch.cat([self.fine_in(x), t_c], 1))))
        return t_c, t_f


def airlight_from_transmission(hazy: np.ndarray, t: np.ndarray, share: float = DARKEST) -> np.ndarray:
    """The paper's airlight: among the ``share`` of pixels with the lowest ``t`` (at least
    one), the colour of the hazy pixel of highest intensity (mean over channels); ties go to
    the first in row-major order. ``hazy``: H x W x 3, ``t``: H x W."""
    flat_t = np.asarray(t, np.float64).ravel()
    pixels = np.asarray(hazy, np.float64).reshape(-1, 3)
    n = max(1, int(flat_t.size * share))
    darkest = np.sort(np.argpartition(flat_t, n - 1)[:n])
    return pixels[darkest[np.argmax(pixels[darkest].mean(axis=1))]]


def recover(hazy: np.ndarray, t: np.ndarray, airlight: np.ndarray, t_min: float = T_MIN) -> np.ndarray:
    """J = (I - A) / max(t, t_min) + A, clipped to [0, 1] (float32)."""
    a = np.asarray(airlight, np.float32)
    j = (hazy.astype(np.float32) - a) / np.maximum(t, np.float32(t_min))[..., None] + a
    return np.clip(j, 0, 1).astype(np.float32)


class MSCNNTask:
    """MSCNN (Ren et al. 2016): MSE of the coarse and the fine transmission against the true one.

    It trains on the training loop's default schedule (Lee et al.'s, as in their comparison)."""

    name = "mscnn"
    schedule: dict[str, Any] = {}
    size_multiple = 2
    term_labels = {"coarse": "tc", "fine": "tf"}

    def build(self) -> MSCNN:
        return MSCNN()

    def loss(self, model, batch) -> dict[str, torch.Tensor]:
        t_c, t_f = model(batch["hazy"])
        t = batch["transmission"].mean(dim=1, keepdim=True)  # one map, also where the data stores three
        coarse, fine = F.mse_loss(t_c, t), F.mse_loss(t_f, t)
        return {"coarse": coarse, "fine": fine, "total": coarse + fine}

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "parameters": 8014}

    def predictions(self, net, hazy: list[np.ndarray], device) -> list[Prediction]:
        return predictions(net, hazy, device)


@torch.no_grad()
def predictions(net, hazy: list[np.ndarray], device) -> list[Prediction]:
    """Transmission t_f, the airlight chosen from it and the recovered image, for H x W x 3
    float images in [0, 1]: :class:`MSCNNModel`'s and the training loop's validation's."""
    x, h, w = images_to_batch(hazy, device, multiple=2)
    t = evaluated(net, x)[1][:, 0, :h, :w].cpu().numpy()
    out = []
    for image, ti in zip(hazy, t):
        a = airlight_from_transmission(image, ti)
        out.append(Prediction(dehazed=recover(image, ti, a), transmission=ti, airlight=a))
    return out


class MSCNNModel(NetworkModel):
    """MSCNN inference; without ``weights`` it uses the shipped rooms-trained ones."""

    name = "mscnn"
    outputs = ("dehazed", "transmission", "airlight")
    task = MSCNNTask
    shipped_weights = "mscnn-rooms.pt"
    demo_tuples = 16  # about 0.4 s a tuple at 512 x 512 on one core (11 x 11 convolutions at full size)

    predictions = staticmethod(predictions)

    def build_net(self, state) -> MSCNN:
        return MSCNN()
