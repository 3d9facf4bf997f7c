"""The source interface shared by every kind of RGB-D input."""

from __future__ import annotations

import abc
import dataclasses
from typing import Any

import numpy as np


class SourceError(ValueError):
    """A source that cannot be read as asked, with the file or frame named."""


@dataclasses.dataclass(frozen=True)
class Frame:
    """One RGB-D frame: ``rgb`` H x W x 3 uint8, ``depth`` H x W float32 metres (0 = missing)."""

    index: int
    name: str
    rgb: np.ndarray
    depth: np.ndarray


class Source(abc.ABC):
    """A numbered collection of RGB-D frames.

    A kind of source declares its own facts: ``kind`` (what protocols name it by),
    ``default_protocol`` (the protocol ``generate`` uses for it when none is named) and
    :meth:`from_protocol`, how to open it for a protocol from what the user gave."""

    kind: str = ""
    default_protocol: str = ""
    needs: str | None = None  # the file the user gives for it, by its from_protocol name (None: none)

    @classmethod
    def from_protocol(cls, protocol, **given) -> Source:
        """This source for ``protocol``, from what the user gave (``nyu``: the labeled .mat;
        ``folder``, ``depth_scale``, ``depth_suffix``, ``pattern``: a folder of frames; each
        kind takes what it needs and ignores the rest).

        Raises
        ------
        SourceError
            What this kind needs is not given, or cannot be opened.
        """
        raise NotImplementedError  # pragma: no cover - every kind defines it

    @abc.abstractmethod
    def __len__(self) -> int: ...

    @abc.abstractmethod
    def read(self, index: int) -> Frame:
        """Frame ``index`` (0-based). Raises :class:`SourceError` beyond the source."""

    @abc.abstractmethod
    def describe(self) -> dict[str, Any]:
        """What this source is, JSON-serialisable, for dataset.json."""

    def frame_size(self, index: int) -> tuple[int, int]:
        """(height, width) of frame ``index``; sources override this when they can tell
        without decoding the frame."""
        return tuple(self.read(index).depth.shape)

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release open files (sources reopen them on the next read)."""

    def _check_index(self, index: int) -> int:
        n = len(self)
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise SourceError(f"frame index must be an integer, got {index!r}")
        if not 0 <= index < n:
            raise SourceError(f"frame {index} is beyond the {self.kind} source's {n} frames (0-based 0..{n - 1})")
        return int(index)
