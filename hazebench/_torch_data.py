"""The torch adapter of a dataset split (imported only when torch is wanted)."""

from __future__ import annotations

import torch
from torch.utils.data import Dataset


class TorchSplit(Dataset):
    """Items are dicts: ``hazy``, ``clear`` (3 x H x W), ``depth``, ``transmission`` (1 x H x W),
    ``airlight`` (3,), ``beta`` (scalar) as float32 tensors, ``tuple_id`` (str), ``frame`` and
    ``draw`` (int)."""

    def __init__(self, view):
        self.view = view

    def __len__(self) -> int:
        return len(self.view)

    def __getitem__(self, i: int) -> dict:
        s = self.view[i]
        return {
            "tuple_id": s.tuple_id,
            "frame": s.frame,
            "draw": s.draw,
            "hazy": torch.from_numpy(s.hazy).permute(2, 0, 1).contiguous(),
            "clear": torch.from_numpy(s.clear).permute(2, 0, 1).contiguous(),
            "depth": torch.from_numpy(s.depth)[None],
            "transmission": torch.from_numpy(s.transmission)[None],
            "airlight": torch.from_numpy(s.airlight),
            "beta": torch.tensor(s.beta, dtype=torch.float32),
        }
