"""NYU-Depth V2 labeled set: ``nyu_depth_v2_labeled.mat`` (MATLAB v7.3, i.e. HDF5).

The file is read with h5py one frame at a time, never whole (it is 2.8 GB). MATLAB stores
arrays column-major, so h5py sees them with their axes reversed: ``images`` is
``(1449, 3, 640, 480)`` uint8 and ``depths`` ``(1449, 640, 480)`` float32 metres (the
in-painted, dense maps). Frame ``i`` comes out as 480 x 640 x 3 RGB and 480 x 640 depth.

Indices are 0-based in hazebench: frame ``i`` is MATLAB's ``i + 1``. :func:`read_nyu_splits`
converts the official ``splits.mat`` (1-based) once.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import h5py
import numpy as np

from hazebench.sources import matv5
from hazebench.sources.base import Frame, Source, SourceError

__all__ = ["NYUSource", "read_nyu_splits", "NYU_HEIGHT", "NYU_WIDTH"]

NYU_HEIGHT, NYU_WIDTH = 480, 640
_MATLAB5_MAGIC = b"MATLAB 5.0 MAT-file"


def _not_hdf5_message(path: Path) -> str:
    with open(path, "rb") as fh:
        head = fh.read(128)
    if head.startswith(_MATLAB5_MAGIC):
        return (
            f"{path} is a MATLAB v5 .mat file, not MATLAB v7.3 (HDF5): the NYU labeled set is "
            "distributed as v7.3; splits.mat is v5 and is read with read_nyu_splits"
        )
    return f"{path} is not an HDF5 file (MATLAB v7.3 .mat); its first bytes are {head[:24]!r}"


class NYUSource(Source):
    """Frames of ``nyu_depth_v2_labeled.mat``.

    Parameters
    ----------
    path : path-like
        The labeled ``.mat`` file.

    Raises
    ------
    SourceError
        Before anything is read or written: the path does not exist, is not HDF5 (a MATLAB v5
        file is named as such), is truncated, lacks ``images`` or ``depths``, or has shapes or
        dtypes other than the official layout.
    """

    kind = "nyu"
    default_protocol = "lee2020"
    needs = "nyu"

    @classmethod
    def from_protocol(cls, protocol, *, nyu=None, **_) -> NYUSource:
        if nyu is None:
            raise SourceError("the nyu source needs the labeled .mat (--nyu nyu_depth_v2_labeled.mat; see "
                              "`hazebench fetch-nyu`)")
        return cls(nyu)

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._file: h5py.File | None = None
        self._pid: int | None = None
        f = self._open()
        images, depths = f.get("images"), f.get("depths")
        missing = [n for n, d in (("images", images), ("depths", depths)) if not isinstance(d, h5py.Dataset)]
        if missing:
            raise SourceError(
                f"{self.path} has no {' or '.join(map(repr, missing))} dataset; found {sorted(f.keys())}: "
                "is this nyu_depth_v2_labeled.mat?"
            )
        if images.ndim != 4 or images.shape[1:] != (3, NYU_WIDTH, NYU_HEIGHT) or images.dtype != np.uint8:
            raise SourceError(
                f"{self.path}: 'images' must be (N, 3, 640, 480) uint8 as h5py sees MATLAB's layout, "
                f"got {images.shape} {images.dtype}"
            )
        if depths.ndim != 3 or depths.shape[1:] != (NYU_WIDTH, NYU_HEIGHT) or depths.dtype.kind != "f":
            raise SourceError(
                f"{self.path}: 'depths' must be (N, 640, 480) floating point metres, got {depths.shape} {depths.dtype}"
            )
        if images.shape[0] != depths.shape[0]:
            raise SourceError(
                f"{self.path}: 'images' has {images.shape[0]} frames but 'depths' has {depths.shape[0]}"
            )
        self._n = int(images.shape[0])
        self._size = self.path.stat().st_size

    def _open(self) -> h5py.File:
        # h5py handles must not cross a fork: reopen in every process.
        if self._file is not None and self._pid == os.getpid():
            return self._file
        if not self.path.exists():
            raise SourceError(f"NYU file not found: {self.path}")
        if not self.path.is_file():
            raise SourceError(f"NYU path is not a file: {self.path}")
        if not h5py.is_hdf5(self.path):
            raise SourceError(_not_hdf5_message(self.path))
        try:
            self._file = h5py.File(self.path, "r")
        except OSError as exc:
            reason = "is truncated (incomplete download?)" if "truncated" in str(exc) else "cannot be opened"
            raise SourceError(f"{self.path} {reason}: {exc}") from None
        self._pid = os.getpid()
        return self._file

    def __len__(self) -> int:
        return self._n

    def read(self, index: int) -> Frame:
        index = self._check_index(index)
        f = self._open()
        try:
            planes = f["images"][index]  # (3, 640, 480)
            depth_t = f["depths"][index]  # (640, 480)
        except OSError as exc:
            raise SourceError(f"{self.path}: frame {index} cannot be read: {exc}") from None
        # cv2.merge of transposed planes builds a C-contiguous (480, 640, 3) directly; a numpy
        # transpose view would make every later OpenCV call slow.
        rgb = cv2.merge([cv2.transpose(planes[c]) for c in range(3)])
        depth = cv2.transpose(np.ascontiguousarray(depth_t, dtype=np.float32))
        return Frame(index=index, name=f"nyu{index:04d}", rgb=rgb, depth=depth)

    def frame_size(self, index: int) -> tuple[int, int]:
        self._check_index(index)
        return (NYU_HEIGHT, NYU_WIDTH)

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "path": str(self.path.resolve()), "bytes": self._size, "frames": self._n}

    def close(self) -> None:
        if self._file is not None and self._pid == os.getpid():
            self._file.close()
        self._file = None

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_file"] = None
        state["_pid"] = None
        return state


def read_nyu_splits(path: str | os.PathLike) -> dict[str, tuple[int, ...]]:
    """The official train / test split from ``splits.mat``, as sorted 0-based indices.

    ``splits.mat`` (MATLAB v5) holds ``trainNdxs`` (795) and ``testNdxs`` (654), 1-based.

    Raises
    ------
    SourceError
        A missing file, a file without those variables, or indices that are not a disjoint
        cover of 1..N.
    """
    path = Path(path)
    if not path.is_file():
        raise SourceError(f"splits file not found: {path}")
    try:
        m = matv5.read_numeric(path)
    except (matv5.MatV5Error, OSError) as exc:
        raise SourceError(f"{path} is not a readable MATLAB v5 .mat file: {exc}") from None
    out = {}
    for key, split in (("trainNdxs", "train"), ("testNdxs", "test")):
        if key not in m:
            raise SourceError(f"{path} has no numeric variable {key!r}; its numeric variables: {sorted(m) or 'none'}")
        v = np.asarray(m[key], np.float64).ravel()
        if not (v.size and np.isfinite(v).all() and np.array_equal(v, np.trunc(v))):
            raise SourceError(f"{path}: {key} must hold frame numbers (whole, finite, at least one), got {v[:5]}")
        out[split] = tuple(sorted(int(i) - 1 for i in v))
    both = out["train"] + out["test"]
    if min(both) < 0 or len(set(both)) != len(both) or sorted(both) != list(range(len(both))):
        raise SourceError(f"{path}: trainNdxs and testNdxs must be a disjoint cover of 1..N")
    return out
