"""The torch side of :mod:`hazebench.online` (imported only when torch is wanted): a Dataset of
haze ingredients, and the haze of a batch of them on its device.

Every formula is :mod:`hazebench.haze`'s, written in the same order of float64 operations, so
that on the CPU the bytes are NumPy's (torch's and NumPy's float64 ``exp`` and ``log`` agree
there; ``**`` and ``sqrt`` are not used, see :func:`hazebench.haze.camera`):

- ``t_c = exp((d * m) * -(beta_c / s))``, ``s = max d`` or 1 (metric), ``m`` the field;
- ``v = clear * t + (1 - t) * 255 A``, then ``round(v)`` (half to even, as ``np.rint``);
- with a camera: ``x = v / 255``; ``x = exp(log(x) * gamma)``;
  ``x = x + exp(log(x * g + sigma^2) * 0.5) * n``; clip to [0, 1]; ``round(x * 255)``; JPEG.
"""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from hazebench import haze
from hazebench.protocol import Protocol

# the items' arrays, as tensors: images channels first
_IMAGES = ("clear8", "noise")
_MAPS = ("depth", "field")


class TorchOnlineHaze(Dataset):
    """Items are dicts of tensors (and ``tuple_id``): ``clear8`` 3 x H x W uint8, ``depth``
    1 x H x W float32, ``airlight``, ``beta_rgb`` (3,) and ``beta`` float64, and where the
    protocol uses them ``field`` 1 x H x W, ``noise`` 3 x H x W (float64), ``gamma``,
    ``noise_gain``, ``noise_var0`` and ``jpeg_quality``; torch's default collate stacks them."""

    def __init__(self, online):
        self.online = online

    def __len__(self) -> int:
        return len(self.online)

    def set_epoch(self, epoch: int) -> None:
        self.online.set_epoch(epoch)

    def __getitem__(self, i: int) -> dict:
        ing = self.online.ingredients(i)
        out = {}
        for k, v in ing.items():
            if k in _IMAGES:
                out[k] = torch.from_numpy(np.ascontiguousarray(v.transpose(2, 0, 1)))
            elif k in _MAPS:
                out[k] = torch.from_numpy(np.ascontiguousarray(v))[None]
            elif isinstance(v, np.ndarray):
                out[k] = torch.from_numpy(v.astype(np.float64))
            elif isinstance(v, float):
                out[k] = torch.tensor(v, dtype=torch.float64)
            else:
                out[k] = v  # tuple_id, frame, draw, jpeg_quality: collated as lists / int tensors
        return out


def haze_batch(batch: dict, protocol: Protocol, device=None) -> dict:
    """See :func:`hazebench.online.haze_batch`."""
    h = protocol.haze
    dev = torch.device(device) if device is not None else batch["clear8"].device
    clear8 = batch["clear8"].to(dev)
    d = batch["depth"].to(dev, torch.float64)
    n = d.shape[0]
    norm = d.amax(dim=(1, 2, 3), keepdim=True) if h.depth_normalisation == "scene-max" else torch.ones(
        n, 1, 1, 1, dtype=torch.float64, device=dev)
    dd = d * batch["field"].to(dev) if h.heterogeneity is not None else d
    betas = batch["beta_rgb"].to(dev, torch.float64)
    if not haze.per_channel(protocol):
        betas = betas[:, :1]
    scale = betas[:, :, None, None] / norm
    t = torch.exp(dd * -scale)  # N x C x H x W, C = 1 or 3
    a255 = batch["airlight"].to(dev, torch.float64) * 255.0
    # clear * t + (1 - t) * 255 A, in place (the same operations, in the same order)
    value = clear8.to(torch.float64).mul_(t)
    value.add_(torch.sub(1.0, t).expand_as(value).mul(a255[:, :, None, None]))
    if h.camera is None:
        hazy8 = torch.round_(value).to(torch.uint8)
    else:
        x = value.div_(255.0)  # in place from here on: the same operations, less memory traffic
        if "gamma" in batch:
            x.log_().mul_(batch["gamma"].to(dev)[:, None, None, None]).exp_()
        if "noise" in batch:
            gain = batch["noise_gain"].to(dev)[:, None, None, None]
            var0 = batch["noise_var0"].to(dev)[:, None, None, None]
            x.add_((x * gain).add_(var0).log_().mul_(0.5).exp_().mul_(batch["noise"].to(dev)))
        hazy8 = x.clamp_(0.0, 1.0).mul_(255.0).round_().to(torch.uint8)
        if "jpeg_quality" in batch:
            qualities = torch.as_tensor(batch["jpeg_quality"]).tolist()
            cpu = hazy8.permute(0, 2, 3, 1).cpu().numpy()
            hazy8 = torch.stack([torch.from_numpy(haze.jpeg(np.ascontiguousarray(img), q)).permute(2, 0, 1)
                                 for img, q in zip(cpu, qualities)]).to(dev)
    return {
        "hazy8": hazy8,
        # uint8 / 255 in float32, as the dataset's reader converts it (store.unit_from_uint8)
        "hazy": hazy8.to(torch.float32) / torch.tensor(255.0, dtype=torch.float32),
        "clear": clear8.to(torch.float32) / torch.tensor(255.0, dtype=torch.float32),
        "transmission": t.to(torch.float32),
        "depth": batch["depth"].to(dev, torch.float32),
        "airlight": batch["airlight"].to(dev, torch.float32),
        "beta": batch["beta"].to(dev, torch.float32),
    }
