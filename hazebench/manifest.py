"""The manifest's columns (``manifest.parquet``, one row per tuple), declared once.

Each column says what it holds, how a generated tuple's row gets its value (from the tuple's
record in its shard, its frame's record and the split), whether the dataset's fingerprint
covers it, whether it names one of the dataset's files, and whether a folder of published
pairs fills it. The generator writes rows with :func:`tuple_row`, the published-pairs reader
with :func:`pairs_row`; the fingerprint (:func:`hazebench.store.dataset_fingerprint`) and the
reader's file checks take their lists from here. Adding a column is one entry of
:data:`COLUMNS`. The haze options' own draws (``hazebench.haze.EXTRA_COLUMNS``) follow these
columns, only where the protocol uses them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

__all__ = ["Column", "COLUMNS", "tuple_row", "pairs_row", "fingerprint_columns", "file_columns"]


def _airlight(split, t, fi):
    """The grey airlight, or the channels' mean for a coloured one."""
    air = t["airlight"]
    return air[0] if air[0] == air[1] == air[2] else math.fsum(air) / 3


@dataclasses.dataclass(frozen=True)
class Column:
    """One manifest column: ``value(split, tuple_record, frame_record)`` makes it for a
    generated tuple; ``fingerprint``: covered by the dataset's fingerprint; ``names_file``: a
    path of one of the dataset's own files (checked as such when read); ``pairs``: filled for
    published pairs too (the rest are absent there)."""

    name: str
    value: Callable[[str, dict[str, Any], dict[str, Any]], Any]
    doc: str
    fingerprint: bool = False
    names_file: bool = False
    pairs: bool = False


def _t(key):
    return lambda split, t, fi: t[key]


def _f(key):
    return lambda split, t, fi: fi[key]


COLUMNS: tuple[Column, ...] = (
    Column("tuple_id", _t("tuple_id"), "FRAME_DRAW, unique", fingerprint=True, pairs=True),
    Column("split", lambda split, t, fi: split, "the protocol's split", fingerprint=True, pairs=True),
    Column("frame", _t("frame"), "the source's frame index", fingerprint=True, pairs=True),
    Column("frame_name", _f("name"), "the source's name for the frame", pairs=True),
    Column("draw", _t("draw"), "the haze draw of the frame, 0-based", fingerprint=True, pairs=True),
    Column("airlight", _airlight, "the airlight (the channels' mean where they differ)"),
    Column("airlight_r", lambda split, t, fi: t["airlight"][0], "airlight, red", fingerprint=True, pairs=True),
    Column("airlight_g", lambda split, t, fi: t["airlight"][1], "airlight, green", fingerprint=True, pairs=True),
    Column("airlight_b", lambda split, t, fi: t["airlight"][2], "airlight, blue", fingerprint=True, pairs=True),
    Column("beta", _t("beta"), "the scattering coefficient drawn", fingerprint=True, pairs=True),
    Column("depth_max", _f("depth_max"), "the frame's deepest measured pixel, metres"),
    Column("height", _f("height"), "stored height, pixels", pairs=True),
    Column("width", _f("width"), "stored width, pixels", pairs=True),
    Column("file", _t("file"), "the file holding the hazy image", names_file=True, pairs=True),
    Column("clear_file", _f("clear_file"), "the file holding the clear image", names_file=True, pairs=True),
    Column("depth_file", _f("depth_file"), "the file holding the depth", names_file=True),
    Column("transmission_file", _t("transmission_file"), "the transmission's file (PNG datasets; HDF5: none)",
           names_file=True),
    Column("row", _t("row"), "the tuple's row in its HDF5 file"),
    Column("frame_row", _t("frame_row"), "the frame's row in its HDF5 files"),
    Column("hazy_sha256", _t("hazy_sha256"), "SHA-256 of the hazy image's pixels", fingerprint=True, pairs=True),
    Column("clear_sha256", _f("clear_sha256"), "SHA-256 of the clear image's pixels", fingerprint=True, pairs=True),
    Column("depth_sha256", _f("depth_sha256"), "SHA-256 of the source's depth", fingerprint=True, pairs=True),
    Column("stored_depth_sha256", _f("stored_depth_sha256"), "SHA-256 of the depth as stored"),
    Column("transmission_sha256", _t("transmission_sha256"), "SHA-256 of the stored transmission"),
)


def fingerprint_columns() -> tuple[str, ...]:
    """The columns the dataset's fingerprint covers, in order."""
    return tuple(c.name for c in COLUMNS if c.fingerprint)


def file_columns() -> tuple[str, ...]:
    """The columns that name files of the dataset."""
    return tuple(c.name for c in COLUMNS if c.names_file)


def tuple_row(split: str, t: dict[str, Any], fi: dict[str, Any]) -> dict[str, Any]:
    """A generated tuple's row, every column in order, from its record ``t`` and its frame's
    record ``fi`` in a shard."""
    return {c.name: c.value(split, t, fi) for c in COLUMNS}


def pairs_row(values: dict[str, Any]) -> dict[str, Any]:
    """A published pair's row: the columns pairs fill, in order, from ``values`` (by name).

    Raises
    ------
    KeyError
        A column pairs fill that ``values`` lacks.
    """
    missing = [c.name for c in COLUMNS if c.pairs and c.name not in values]
    if missing:
        raise KeyError(f"a pair's manifest row lacks {', '.join(missing)}")
    return {c.name: values[c.name] for c in COLUMNS if c.pairs}
