"""Where RGB-D frames come from: the NYU ``.mat``, a folder of the user's own, built-in rooms.

Every source gives frame ``i`` (0-based) as a :class:`Frame`: H x W x 3 uint8 RGB and H x W
float32 depth in metres. Sources are cheap to pickle (file handles are opened lazily, per
process), so generator workers each reopen their own.
"""

from __future__ import annotations

from hazebench.sources.base import Frame, Source, SourceError
from hazebench.sources.folder import FolderSource
from hazebench.sources.nyu import NYUSource, read_nyu_splits
from hazebench.sources.rooms import RoomsSource

__all__ = ["Frame", "Source", "SourceError", "FolderSource", "NYUSource", "RoomsSource", "read_nyu_splits", "SOURCES"]

# every kind of source a protocol can name, and its class
SOURCES: dict[str, type[Source]] = {"nyu": NYUSource, "folder": FolderSource, "rooms": RoomsSource}
