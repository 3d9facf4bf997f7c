"""The torch adapter of a dataset split (imported only when torch is wanted): one sample as
tensors, and a batch of them, the same maps for :class:`TorchSplit` and the training loop."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch
from torch.utils.data import Dataset

# the maps and values of a sample, in the order a batch lists them
TENSOR_KEYS = ("hazy", "clear", "transmission", "depth", "airlight", "beta")


def _tensor(a) -> torch.Tensor:
    """``torch.from_numpy(a)``, of a copy where ``a`` is read-only (a shared frame's array,
    :meth:`hazebench.dataset.HazyDataset.split`): a tensor must not write into it."""
    return torch.from_numpy(a if a.flags.writeable else a.copy())


def sample_tensors(s) -> dict[str, torch.Tensor]:
    """``hazy``, ``clear`` (3 x H x W), ``transmission`` (1 or 3 x H x W), ``depth`` (1 x H x W), ``airlight``
    (3,) and ``beta`` (scalar) of one dataset sample, as float32 tensors, none sharing memory
    with a read-only array of the sample."""
    return {
        "hazy": _tensor(s.hazy).permute(2, 0, 1).contiguous(),
        "clear": _tensor(s.clear).permute(2, 0, 1).contiguous(),
        # one plane, or one per channel where the protocol's beta is per channel
        "transmission": (_tensor(s.transmission)[None] if s.transmission.ndim == 2
                         else _tensor(s.transmission).permute(2, 0, 1).contiguous()),
        "depth": _tensor(s.depth)[None],
        "airlight": _tensor(s.airlight),
        "beta": torch.tensor(s.beta, dtype=torch.float32),
    }


def batch(view, indices: Iterable[int], keys: Sequence[str] = TENSOR_KEYS) -> dict[str, torch.Tensor]:
    """The samples ``indices`` of ``view`` stacked: each of ``keys`` with a leading N axis."""
    samples = [sample_tensors(view[int(i)]) for i in indices]
    return {k: torch.stack([s[k] for s in samples]) for k in keys}


class TorchSplit(Dataset):
    """Items are dicts: ``tuple_id`` (str), ``frame`` and ``draw`` (int), and the tensors of
    :func:`sample_tensors`."""

    def __init__(self, view):
        self.view = view

    def __len__(self) -> int:
        return len(self.view)

    def __getitem__(self, i: int) -> dict:
        s = self.view[i]
        return {"tuple_id": s.tuple_id, "frame": s.frame, "draw": s.draw, **sample_tensors(s)}
