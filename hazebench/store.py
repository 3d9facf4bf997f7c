"""The on-disk format of a generated dataset, in one place: what ``hazebench generate``
writes and what :mod:`hazebench.dataset` reads.

A dataset folder holds ``dataset.json`` (written last: its presence means complete), a
``manifest.parquet`` with one row per hazy tuple, and the data files of one of two formats:

- ``hdf5``: one file per shard of frames, ``SPLIT/shard-NNNN.h5``, with the datasets
  ``clear`` (N, H, W, 3) uint8, ``depth`` (N, H, W) float32 metres and ``hazy`` (M, H, W, 3)
  uint8, one image per gzip chunk, each under the filter its ``filter`` attribute names
  (images ``"green-gradient"``, depth ``"gradient-bits"``, then byte-shuffled; plain h5py
  returns the residuals, :func:`read_chunk` the pixels and metres), plus the per-row index
  arrays; the transmission is not stored but recomputed from depth and beta exactly as made.
- ``png``: ``SPLIT/clear/FRAME.png`` (8-bit colour), ``SPLIT/depth/FRAME.png`` (16-bit,
  millimetres: depth x 1000, so at most 65.535 m), ``SPLIT/hazy/FRAME_DRAW.png`` and
  ``SPLIT/transmission/FRAME_DRAW.png`` (16-bit, t x 65535).

Every manifest row names the files its arrays are in (``file`` for the hazy image, then
``clear_file``, ``depth_file``, ``transmission_file``; the reader reads where they say) and
the SHA-256 of every stored array as decoded (``hazy_sha256``, ``clear_sha256``;
``depth_sha256`` of the float32 depth the source gave; ``stored_depth_sha256`` and
``transmission_sha256`` of the arrays as stored, which for HDF5 are the float32 depth and
none). Format version 1 (hazebench 0.x before this module) had neither the file columns for
PNG's other images nor the stored checksums; it is refused with a message to regenerate.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hazebench import _io, manifest

if TYPE_CHECKING:
    import h5py

# OpenCV, h5py and libdeflate are imported where they are used: the CLI imports this module for
# FORMATS, and `hazebench --help` should not pay for them.

__all__ = ["DATASET_FORMAT_VERSION", "FORMATS", "PLAN_FILE", "JOBS_FILE", "GZIP_LEVEL", "DEPTH_PNG_SCALE",
           "TRANSMISSION_PNG_SCALE", "FINGERPRINT_COLUMNS", "dataset_fingerprint", "StoreError", "DatasetRecord",
           "RecordError", "INFO_FILE", "ShardWriter", "shard_writer", "gradient_filter",
           "gradient_unfilter", "gradient_bits_filter", "gradient_bits_unfilter"]

# 3: the protocol's own text in dataset.json; 4: 8-bit images stored as row differences
# (PNG's Up filter) and depth as differences of its float32 bits along the rows, before
# deflate: smaller, and quicker to compress; 5: images as green differences under the gradient
# predictor, depth bits under the gradient predictor, zigzagged: smaller again, quicker to read
DATASET_FORMAT_VERSION = 5
FORMATS = ("hdf5", "png")
PLAN_FILE = ".hazebench-generate.json"  # an unfinished generation's plan, next to its shards
JOBS_FILE = ".hazebench-jobs.json"  # a generation by jobs K of N (generate --shard): N and the protocol
GZIP_LEVEL = 1  # libdeflate's fastest level; 8-bit hazy images shrink to a half to three quarters
DEPTH_PNG_SCALE = 1000  # 16-bit PNG depth is in millimetres
PNG_DEPTH_LIMIT = 65535 / DEPTH_PNG_SCALE  # metres: the deepest a 16-bit millimetre PNG holds
TRANSMISSION_PNG_SCALE = 65535  # 16-bit PNG transmission: t x 65535, rounded
# the columns that say what a dataset holds, whatever it is stored in (dataset_fingerprint)
FINGERPRINT_COLUMNS = manifest.fingerprint_columns()  # hazebench.manifest declares which


# frames per shard file and unit of work unless told otherwise (part of a dataset's identity)
DEFAULT_FRAMES_PER_SHARD = 32


INFO_FILE = "dataset.json"  # a complete dataset's record, written last: its presence means complete


class RecordError(ValueError):
    """A ``dataset.json`` that is not a record of this format: damaged, edited, or of another
    format version (the message says which, and what to do)."""


def unreadable_there(folder, exc: RecordError) -> str:
    """What a command that would write into ``folder`` says of the dataset record there that
    it cannot read: regenerating into the same folder would meet it again."""
    return (f"{folder} holds a dataset this hazebench cannot read ({exc}): choose another folder, or delete that "
            "one first")


# dataset.json's keys (beside its format version) and the JSON kind of each; a record is written
# with its keys in this order
_RECORD_KINDS = {"format": str, "fingerprint": str, "protocol": dict, "source": dict, "splits": dict,
                 "skipped": list, "hazebench_version": str, "created": str, "plan": dict, "manifest": dict,
                 "files": dict}
# the keys every reader needs (a record without the others still opens: they are what it says
# of how it was made)
_RECORD_NEEDS = ("format", "fingerprint", "protocol", "splits", "manifest", "files")


@dataclasses.dataclass(frozen=True)
class DatasetRecord:
    """``dataset.json``, a complete dataset's record, in one place: written last by
    :func:`hazebench.generate.finish_dataset` (one-machine runs and ``merge`` alike), read by
    :class:`hazebench.dataset.HazyDataset`, ``merge``, the demo and ``generate --resume``.

    Attributes
    ----------
    format : "hdf5" or "png"
    fingerprint : str
        :func:`dataset_fingerprint` of the manifest.
    protocol : dict
        The protocol as made (``Protocol.as_dict()``, with its own text).
    source : dict
        What the frames came from, with the fingerprint of the source's frames.
    splits : dict
        Split name -> ``{"frames", "tuples", "skipped"}`` counts.
    skipped : list
        The bad frames left out, each with why and its split.
    hazebench_version, created : str
        Who made it, and when (UTC, ISO 8601).
    plan : dict
        The generation's plan (its identity: what ``--resume`` and ``merge`` compare).
    manifest : dict
        ``{"path", "sha256", "bytes"}`` of ``manifest.parquet``.
    files : dict
        Data file (relative path) -> ``{"sha256", "bytes"}``.
    """

    format: str
    fingerprint: str
    protocol: dict[str, Any]
    source: dict[str, Any]
    splits: dict[str, dict[str, int]]
    skipped: list[dict[str, Any]]
    hazebench_version: str
    created: str
    plan: dict[str, Any]
    manifest: dict[str, Any]
    files: dict[str, dict[str, Any]]

    def as_json(self) -> dict[str, Any]:
        """The record as ``dataset.json`` holds it: the format version first."""
        return {"hazebench_dataset": DATASET_FORMAT_VERSION, **{k: getattr(self, k) for k in _RECORD_KINDS}}

    def write(self, folder) -> Path:
        """Write ``folder/dataset.json`` atomically (last of a dataset: it makes it complete)."""
        path = Path(folder) / INFO_FILE
        _io.atomic_write_json(path, self.as_json())
        return path

    @classmethod
    def read(cls, folder) -> DatasetRecord:
        """The record of the dataset in ``folder``.

        Raises
        ------
        FileNotFoundError
            No ``dataset.json``: not a complete dataset.
        RecordError
            Not JSON, another format version (with the message to regenerate), or a key missing
            or of the wrong kind.
        """
        path = Path(folder) / INFO_FILE
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise
        except (OSError, ValueError) as exc:
            raise RecordError(f"{path} is not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise RecordError(f"{path} does not hold a JSON object")
        version = data.get("hazebench_dataset")
        if version != DATASET_FORMAT_VERSION:
            raise RecordError(
                f"{Path(folder)}: dataset format version {version!r}; this hazebench reads version "
                f"{DATASET_FORMAT_VERSION} only: regenerate the dataset with `hazebench generate` (the same protocol "
                "and source give the same tuples and the same fingerprint)")
        for key in _RECORD_NEEDS:
            kind = _RECORD_KINDS[key]
            if not isinstance(data.get(key), kind):
                what = "has no" if key not in data else f"has a {type(data[key]).__name__} for"
                raise RecordError(f"{path} {what} {key!r} (a {kind.__name__} is needed): the file is damaged or was "
                                  "edited; regenerate the dataset")
        m = data["manifest"]
        if not (isinstance(m.get("path"), str) and isinstance(m.get("sha256"), str)):
            raise RecordError(f"{path}: 'manifest' needs a path and a sha256: the file is damaged or was edited")
        bad = [rel for rel, e in data["files"].items() if not (isinstance(e, dict) and isinstance(e.get("bytes"), int))]
        if bad:
            raise RecordError(f"{path}: the entry of data file {bad[0]} has no size: the file is damaged or was "
                              "edited")
        empty = {dict: {}, list: [], str: ""}
        return cls(**{k: data.get(k, empty[kind]) if isinstance(data.get(k), kind) else empty[kind]
                      for k, kind in _RECORD_KINDS.items()})

    @property
    def tuples(self) -> int:
        """Tuples over every split."""
        return sum(s["tuples"] for s in self.splits.values())

    @property
    def frames(self) -> int:
        """Frames over every split."""
        return sum(s["frames"] for s in self.splits.values())

    @property
    def data_bytes(self) -> int:
        """Bytes of the data files and the manifest."""
        return sum(f["bytes"] for f in self.files.values()) + int(self.manifest.get("bytes", 0))


def recorded_plan(folder) -> tuple[DatasetRecord | None, dict | None]:
    """What a dataset folder says it was made with: ``(its DatasetRecord, None)`` for a
    complete dataset, ``(None, plan)`` for an interrupted generation, ``(None, None)`` for
    neither. The plan of a complete one is its record's ``plan``.

    Raises
    ------
    ValueError
        A record or plan that cannot be read (the folder is damaged; :class:`RecordError` for
        a record of another format version).
    """
    folder = Path(folder)
    if (folder / INFO_FILE).exists():
        return DatasetRecord.read(folder), None
    path = folder / PLAN_FILE
    if path.exists():
        try:
            plan = json.loads(path.read_text())
        except ValueError as exc:
            raise ValueError(f"{path} cannot be read ({exc}): the folder is damaged") from None
        return None, plan
    return None, None


class StoreError(ValueError):
    """A stored file that cannot be read back: damaged, or not what its name says."""


# -- names ----------------------------------------------------------------------------------


def shard_stem(split: str, shard: int) -> str:
    """``SPLIT/shard-NNNN``: the shard's HDF5 file and its record, less the suffix."""
    return f"{split}/shard-{shard:04d}"


def png_path(split: str, kind: str, frame: int, draw: int | None = None) -> str:
    """Where a PNG dataset keeps an image, relative to the dataset folder: ``kind`` is
    ``clear`` or ``depth`` (per frame) or ``hazy`` or ``transmission`` (per tuple)."""
    per_tuple = kind in ("hazy", "transmission")
    if per_tuple != (draw is not None) or kind not in ("clear", "depth", "hazy", "transmission"):
        raise ValueError(f"no PNG path for kind {kind!r} with draw {draw!r}")
    return f"{split}/{kind}/{frame}_{draw}.png" if per_tuple else f"{split}/{kind}/{frame}.png"


def file_entry(path: Path) -> dict[str, Any]:
    """A data file's entry in ``dataset.json``: its SHA-256 and size."""
    return {"sha256": _io.sha256_file(path), "bytes": path.stat().st_size}


def compression_id() -> str:
    """The HDF5 chunks' compressor and its version, recorded in the plan."""
    from importlib.metadata import version

    return f"deflate level {GZIP_LEVEL} by libdeflate (python package deflate {version('deflate')})"


# -- arrays as stored ------------------------------------------------------------------------


def depth_to_png(depth: np.ndarray) -> np.ndarray:
    """Metres -> 16-bit millimetres, rounded (the caller has refused depth beyond 65.535 m)."""
    return np.rint(depth.astype(np.float64) * DEPTH_PNG_SCALE).astype(np.uint16)


def depth_from_png(mm: np.ndarray) -> np.ndarray:
    return mm.astype(np.float32) / np.float32(DEPTH_PNG_SCALE)


def transmission_to_png(t: np.ndarray) -> np.ndarray:
    return np.rint(t * TRANSMISSION_PNG_SCALE).astype(np.uint16)


def transmission_from_png(code: np.ndarray) -> np.ndarray:
    return code.astype(np.float32) / np.float32(TRANSMISSION_PNG_SCALE)


# uint8 -> float32 in [0, 1]: the 256 values of ``v.astype(float32) / float32(255)``, applied
# in one pass (the same bits, about 3x faster than converting and dividing)
_UNIT_LUT = np.arange(256, dtype=np.float32) / np.float32(255.0)


def unit_from_uint8(img: np.ndarray) -> np.ndarray:
    """An 8-bit image as float32 in [0, 1]."""
    import cv2

    return cv2.LUT(img, _UNIT_LUT)


def png_bytes(img: np.ndarray) -> bytes:
    """PNG file bytes of an 8-bit RGB image (H, W, 3; stored as BGR, as PNG readers expect of
    OpenCV) or a 16-bit map (H, W)."""
    import cv2

    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:  # pragma: no cover - OpenCV failure
        raise StoreError("PNG encoding failed")
    return buf.tobytes()


def read_png(path: Path, colour: bool) -> np.ndarray:
    """A PNG written by :func:`png_bytes`: RGB uint8 (``colour``) or the 16-bit map. A damaged
    file is one :class:`StoreError` naming it, with no libpng lines on stderr (:func:`_io.read_image`)."""
    import cv2

    try:
        img = _io.read_image(path, formats=("PNG",))
    except _io.ImageError as exc:
        raise StoreError(f"{path} cannot be read: {str(exc).removeprefix(f'{path}: ')}") from None
    if colour != (img.ndim == 3):
        raise StoreError(f"{path} holds a {'colour' if img.ndim == 3 else 'one-channel'} image where a "
                         f"{'colour' if colour else 'one-channel'} one belongs")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if colour else img


def deflate(data) -> bytearray:
    """``data`` as a zlib stream (what HDF5's gzip filter reads), made by libdeflate.

    libdeflate's output depends only on the input, the level and its own version (no state
    carried between calls, no timing or memory-address effects; its author: "no version of
    libdeflate has ever been non-deterministic", ebiggers/libdeflate#400), so the same data
    give the same bytes in every run, process and machine. ISA-L, used before, was about 1.5x
    faster per image but wrote one chunk a byte longer in about 1 generate run in 16
    (intel/isa-l#140: it does not promise deterministic output); see issue 13's note and
    ``benchmarks/generate.py`` for the cost."""
    import deflate as libdeflate

    return libdeflate.zlib_compress(data, GZIP_LEVEL)  # h5py's write_direct_chunk takes it as it is


IMAGE_FILTER = "green-gradient"  # the HDF5 image datasets' ``filter`` attribute: how their chunks hold the pixels


def gradient_filter(img: np.ndarray) -> np.ndarray:
    """An H x W x 3 uint8 image as small numbers that deflate packs tight, losslessly:

    1. red and blue minus green (modulo 256): the channels of a photograph rise and fall together;
    2. each value minus its left and upper neighbours' sum less the upper-left one's (the
       gradient predictor a + b - c of LOCO-I and PNG's Paeth, here without Paeth's choice, so
       that its inverse is one 2-D running sum), modulo 256; outside the image counts as 0.

    On the real NYU frames in ``../shared/data`` it stores a clear image in 17 % fewer bytes than
    PNG's Up filter alone (format 4) and than OpenCV's PNG, a hazy one in 9 % and 12 % fewer
    (``benchmarks/filters.py``)."""
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"the image filter takes H x W x 3 colour images, not shape {img.shape}")
    out = np.empty(img.shape, np.uint8)  # C order whatever the input's: deflate takes its buffer
    out[...] = img
    out[..., 0] -= img[..., 1]  # uint8 arithmetic wraps modulo 256
    out[..., 2] -= img[..., 1]
    out[1:] -= out[:-1].copy()  # rows minus the row above ...
    out[:, 1:] -= out[:, :-1].copy()  # ... then minus the left column's: x - a - b + c
    return out


# below this many pixels the 2-D running sums of 8-bit residuals fit OpenCV's int32 integral image
_INTEGRAL_PIXELS = (2**31 - 1) // 255


def gradient_unfilter(residual: np.ndarray) -> np.ndarray:
    """The inverse of :func:`gradient_filter`: the residuals' 2-D running sums (OpenCV's integral
    image, modulo 256), then green added back to red and blue."""
    import cv2

    h, w = residual.shape[:2]
    if h * w < _INTEGRAL_PIXELS:
        img = cv2.integral(np.ascontiguousarray(residual), sdepth=cv2.CV_32S)[1:, 1:].astype(np.uint8)
    else:  # a sum could pass 2^31: numpy's running sums wrap modulo 256 as they go
        img = np.cumsum(np.cumsum(residual, axis=0, dtype=np.uint8), axis=1, dtype=np.uint8)
    # green back into red and blue on whole planes (uint8 wraps; OpenCV's add would saturate):
    # half the time of the strided channel sums
    red, green, blue = cv2.split(img)
    np.add(red, green, out=red)
    np.add(blue, green, out=blue)
    return cv2.merge((red, green, blue))


DEPTH_FILTER = "gradient-bits"  # the depth dataset's ``filter``: float32 bit patterns, predicted and zigzagged


def gradient_bits_filter(depth: np.ndarray) -> np.ndarray:
    """An H x W float32 map's bit patterns, read as uint32, minus the gradient predictor a + b - c
    of their left, upper and upper-left neighbours (modulo 2^32; outside the map counts as 0),
    each signed residual r then zigzagged to ``(r << 1) ^ (r >> 31)`` so that small negative
    residuals have zero high bytes too; returned as float32 bits. Lossless. On a smooth depth
    map the residuals are a few units in the last place, so shuffle + deflate store the
    rendered rooms' depth in 55 % of the bytes of format 4's left differences, the real NYU
    frames' in 87 % (a 16-bit millimetre PNG, lossy, is smaller still: benchmarks/filters.py)."""
    bits = np.ascontiguousarray(depth, dtype=np.float32).view(np.uint32)
    r = bits.copy()
    r[1:] -= bits[:-1]  # uint32 arithmetic wraps modulo 2^32
    r[:, 1:] -= r[:, :-1].copy()
    signed = r.view(np.int32)
    return ((signed << 1) ^ (signed >> 31)).view(np.float32)  # >> of int32 is arithmetic: 0 or -1


def gradient_bits_unfilter(residual: np.ndarray, *, in_place: bool = False) -> np.ndarray:
    """The inverse of :func:`gradient_bits_filter`: un-zigzag, then the running sums of the bits
    along the rows and down the columns, modulo 2^32. ``in_place``: undone in ``residual``'s
    own memory where it is writable (else in a copy), with one temporary where the expression
    took three fresh 1.2 MB arrays for a 640 x 480 map: the whole unfilter 0.6-0.7 ms against
    2.3-2.7, timed on a rooms depth chunk as the reader inflates it, 2026-12-21."""
    r = residual.view(np.uint32)
    if not (in_place and r.flags.writeable):
        r = r.copy()
    sign = np.bitwise_and(r, np.uint32(1))
    np.negative(sign, out=sign)  # 0 - 1 wraps to all ones: the sign bit spread
    np.right_shift(r, np.uint32(1), out=r)
    np.bitwise_xor(r, sign, out=r)
    np.cumsum(r, axis=1, dtype=np.uint32, out=r)
    np.cumsum(r, axis=0, dtype=np.uint32, out=r)
    return r.view(np.float32)


def _by_opencv(n_bytes: int, itemsize: int) -> bool:
    # OpenCV's split and merge: 2- to 8-byte elements of a non-empty array (its channel limit
    # is far above; numpy handles the rest)
    return n_bytes > 0 and 2 <= itemsize <= 8


def byte_shuffle(arr: np.ndarray) -> bytes:
    """HDF5's shuffle filter: byte k of every element together, for k = 0 .. itemsize - 1
    (OpenCV's split of the elements' bytes as channels: 1.7x numpy's transposed copy)."""
    import cv2

    size = arr.dtype.itemsize
    flat = np.ascontiguousarray(arr).view(np.uint8).reshape(-1, size)
    if not _by_opencv(flat.size, size):
        return np.ascontiguousarray(flat.T).tobytes()
    return b"".join(p.tobytes() for p in cv2.split(flat.reshape(-1, 1, size)))


def byte_unshuffle(data: bytes, itemsize: int) -> np.ndarray:
    """The inverse of :func:`byte_shuffle`, as a flat uint8 array (OpenCV's merge of the byte
    planes as channels: 0.08 ms for a 480 x 640 float32 map, where numpy's transposed copy took
    1.2-2.5 ms, most of undoing the depth's filters)."""
    import cv2

    planes = np.frombuffer(data, np.uint8).reshape(itemsize, -1)
    if not _by_opencv(planes.size, itemsize):
        return np.ascontiguousarray(planes.T).reshape(-1)
    return cv2.merge(list(planes)).reshape(-1)


class HDF5Writer:
    """One shard file: frames' clear and depth once, every tuple's hazy image.

    Images are chunked one per chunk with HDF5's gzip filter (and shuffle for depth), so
    plain h5py reads them; the chunks are compressed here, in the worker, and written with
    ``write_direct_chunk``. Arrays are resizable so that skipped bad frames leave no rows.
    ``attrs`` (protocol, split, shard) go on the file beside the format version.
    """

    def __init__(self, path: Path, n_frames: int, n_tuples: int, shape: tuple[int, int], attrs: dict[str, Any]):
        import h5py

        h, w = shape
        self.f = h5py.File(path, "w", libver="earliest", track_order=False)
        self.f.attrs["hazebench_format"] = DATASET_FORMAT_VERSION
        for k, v in attrs.items():
            self.f.attrs[k] = v
        gz = dict(compression="gzip", compression_opts=GZIP_LEVEL, track_times=False)
        self.clear = self.f.create_dataset("clear", (n_frames, h, w, 3), np.uint8, chunks=(1, h, w, 3),
                                           maxshape=(None, h, w, 3), **gz)
        self.depth = self.f.create_dataset("depth", (n_frames, h, w), np.float32, chunks=(1, h, w),
                                           maxshape=(None, h, w), shuffle=True, **gz)
        self.hazy = self.f.create_dataset("hazy", (n_tuples, h, w, 3), np.uint8, chunks=(1, h, w, 3),
                                          maxshape=(None, h, w, 3), **gz)
        for images in (self.clear, self.hazy):  # readers undo them: read_chunk
            images.attrs["filter"] = IMAGE_FILTER
        self.depth.attrs["filter"] = DEPTH_FILTER
        self.frame = np.zeros(n_frames, np.int64)
        self.t_frame = np.zeros(n_tuples, np.int64)
        self.t_row = np.zeros(n_tuples, np.int64)
        self.t_draw = np.zeros(n_tuples, np.int64)
        self.t_air = np.zeros((n_tuples, 3), np.float64)
        self.t_beta = np.zeros(n_tuples, np.float64)

    def add_frame(self, row: int, index: int, rgb: np.ndarray, depth: np.ndarray) -> None:
        self.clear.id.write_direct_chunk((row, 0, 0, 0), deflate(gradient_filter(rgb)))
        self.depth.id.write_direct_chunk((row, 0, 0), deflate(byte_shuffle(gradient_bits_filter(depth))))
        self.frame[row] = index

    def add_tuple(self, i: int, row: int, index: int, draw: int, air, beta, hazy8) -> None:
        self.hazy.id.write_direct_chunk((i, 0, 0, 0), deflate(gradient_filter(hazy8)))
        self.t_frame[i], self.t_row[i], self.t_draw[i] = index, row, draw
        self.t_air[i], self.t_beta[i] = air, beta

    def close(self, n_frames: int, n_tuples: int) -> None:
        if n_frames < self.clear.shape[0]:  # bad frames were skipped
            self.clear.resize(n_frames, axis=0)
            self.depth.resize(n_frames, axis=0)
            self.hazy.resize(n_tuples, axis=0)
        kw = dict(track_times=False)
        self.f.create_dataset("frame", data=self.frame[:n_frames], **kw)
        self.f.create_dataset("tuple_frame", data=self.t_frame[:n_tuples], **kw)
        self.f.create_dataset("tuple_row", data=self.t_row[:n_tuples], **kw)
        self.f.create_dataset("draw", data=self.t_draw[:n_tuples], **kw)
        self.f.create_dataset("airlight", data=self.t_air[:n_tuples], **kw)
        self.f.create_dataset("beta", data=self.t_beta[:n_tuples], **kw)
        self.f.close()


class ShardWriter:
    """One shard's arrays written in a dataset format: the generator hands it frames and tuples
    in order and records what it returns (the files and stored checksums each manifest row
    names); :meth:`finish` makes the files final and returns their entries, :meth:`abort`
    leaves nothing behind. :func:`shard_writer` picks the format's writer."""

    def add_frame(self, row: int, index: int, rgb: np.ndarray, depth: np.ndarray, depth_sha256: str) -> dict:
        """Store frame ``index`` (row ``row`` of the shard); its frame-info columns."""
        raise NotImplementedError

    def add_tuple(self, i: int, row: int, index: int, draw: int, air, beta, hazy8: np.ndarray,
                  t: np.ndarray) -> dict:
        """Store tuple ``i`` (draw ``draw`` of the frame in row ``row``); its manifest columns."""
        raise NotImplementedError

    def finish(self, n_frames: int, n_tuples: int) -> dict[str, dict[str, Any]]:
        """The shard's files made final: relative path -> :func:`file_entry`."""
        raise NotImplementedError

    def abort(self) -> None:
        """Leave no partial file (after an error)."""


def shard_writer(fmt: str, out: Path, split: str, shard: int, n_frames: int, draws: int,
                 attrs: dict[str, Any]) -> ShardWriter:
    """The writer of shard ``shard`` of ``split`` in format ``fmt`` into the dataset folder
    ``out``, for at most ``n_frames`` frames of ``draws`` tuples each; ``attrs`` go on an HDF5
    file (protocol, split, shard)."""
    if fmt == "hdf5":
        return _HDF5Shard(out, shard_stem(split, shard), n_frames, draws, attrs)
    if fmt == "png":
        return _PNGShard(out, split)
    raise ValueError(f"unknown dataset format {fmt!r}; valid: {', '.join(FORMATS)}")


class _HDF5Shard(ShardWriter):
    """``SPLIT/shard-NNNN.h5``, written to a temporary name and renamed when finished; the
    file is made at the first frame (its size fixes the arrays')."""

    def __init__(self, out: Path, stem: str, n_frames: int, draws: int, attrs: dict[str, Any]):
        self.out, self.rel = out, f"{stem}.h5"
        self.final = out / self.rel
        self.tmp = _io.temp_path_for(self.final)
        self.n_frames, self.draws, self.attrs = n_frames, draws, attrs
        self.writer: HDF5Writer | None = None

    def add_frame(self, row, index, rgb, depth, depth_sha256):
        if self.writer is None:
            self.writer = HDF5Writer(self.tmp, self.n_frames, self.n_frames * self.draws, depth.shape, self.attrs)
        self.writer.add_frame(row, index, rgb, depth)
        return {"clear_file": self.rel, "depth_file": self.rel, "stored_depth_sha256": depth_sha256}

    def add_tuple(self, i, row, index, draw, air, beta, hazy8, t):
        self.writer.add_tuple(i, row, index, draw, air, beta, hazy8)
        return {"file": self.rel, "transmission_file": None, "transmission_sha256": None}

    def finish(self, n_frames, n_tuples):
        if self.writer is None:  # every frame was bad: no file
            return {}
        self.writer.close(n_frames, n_tuples)
        self.writer = None
        os.replace(self.tmp, self.final)
        return {self.rel: file_entry(self.final)}

    def abort(self):
        if self.writer is not None:
            with contextlib.suppress(Exception):
                self.writer.f.close()
            self.writer = None
        with contextlib.suppress(FileNotFoundError):
            self.tmp.unlink()


class _PNGShard(ShardWriter):
    """One PNG per image (:func:`png_path`), each written atomically (checksummed in the
    shard's record, so not synced one by one)."""

    def __init__(self, out: Path, split: str):
        self.out, self.split = out, split
        self.written: list[str] = []

    def _png(self, rel: str, img: np.ndarray) -> str:
        path = self.out / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        _io.atomic_write_bytes(path, png_bytes(img), durable=False)
        self.written.append(rel)
        return rel

    def add_frame(self, row, index, rgb, depth, depth_sha256):
        depth_mm = depth_to_png(depth)  # depth beyond PNG_DEPTH_LIMIT is refused before
        return {"clear_file": self._png(png_path(self.split, "clear", index), rgb),
                "depth_file": self._png(png_path(self.split, "depth", index), depth_mm),
                "stored_depth_sha256": _io.sha256_array(depth_mm)}

    def add_tuple(self, i, row, index, draw, air, beta, hazy8, t):
        t16 = transmission_to_png(t)
        return {"file": self._png(png_path(self.split, "hazy", index, draw), hazy8),
                "transmission_file": self._png(png_path(self.split, "transmission", index, draw), t16),
                "transmission_sha256": _io.sha256_array(t16)}

    def finish(self, n_frames, n_tuples):
        return {rel: file_entry(self.out / rel) for rel in self.written}


def _as_stored(arr: np.ndarray) -> np.ndarray:
    return arr.copy()  # a writable array of its own, not a view of the inflated buffer


# how ChunkReader undoes each ``filter``, given a read's own array: the depth's in that array
# (a read-only one, inflated bytes without a shuffle, is copied by the filter)
_UNFILTER = {IMAGE_FILTER: gradient_unfilter,
             DEPTH_FILTER: functools.partial(gradient_bits_unfilter, in_place=True)}


class ChunkReader:
    """Rows of one one-image-per-chunk dataset (:func:`read_chunk`), its layout looked up once:
    h5py's attribute and property lookups cost about 0.2 ms a read, a tenth of inflating an
    image. Keep one per open dataset (``SplitView`` does); it must not outlive the file."""

    def __init__(self, ds: h5py.Dataset):
        import deflate as libdeflate

        self.ds = ds
        self.shape = ds.shape[1:]
        stored = ds.attrs.get("filter")
        if stored is not None and stored not in _UNFILTER:
            raise StoreError(f"{ds.file.filename}: {ds.name.lstrip('/')} is stored with filter {stored!r}, which "
                             f"this hazebench cannot undo (it knows {', '.join(map(repr, _UNFILTER))})")
        self.undo = _as_stored if stored is None else _UNFILTER[stored]  # the stored differences summed back
        self.direct = (ds.chunks == (1, *self.shape) and ds.compression == "gzip" and ds.scaleoffset is None
                       and not ds.fletcher32)
        self.dtype = ds.dtype
        self.shuffle = bool(ds.shuffle)
        self.nbytes = int(np.prod(self.shape)) * self.dtype.itemsize
        self.offset = (0,) * len(self.shape)
        self._inflate, self._error = libdeflate.zlib_decompress, libdeflate.DeflateError

    def read(self, row: int) -> np.ndarray:
        """Row ``row``, inflated and unfiltered: a writable array of its own. A damaged chunk
        raises :class:`StoreError` naming the file, the dataset and the row."""
        try:
            arr = None
            if self.direct:
                mask, raw = self.ds.id.read_direct_chunk((int(row),) + self.offset)
                if mask == 0:
                    data = self._inflate(raw, self.nbytes)
                    flat = (byte_unshuffle(data, self.dtype.itemsize).view(self.dtype) if self.shuffle
                            else np.frombuffer(data, self.dtype))
                    arr = flat.reshape(self.shape)
            if arr is None:
                arr = self.ds[int(row)]
            return self.undo(arr)
        except (self._error, ValueError, OSError) as exc:  # bad stream, checksum or length
            raise StoreError(f"{self.ds.file.filename}: {self.ds.name.lstrip('/')} row {row} cannot be read, the "
                             f"file is damaged ({exc}); regenerate the dataset or restore the file") from None


def read_chunk(ds: h5py.Dataset, row: int) -> np.ndarray:
    """Row ``row`` of a one-image-per-chunk dataset, inflated with libdeflate (several times
    faster than HDF5's zlib; the stream's Adler-32 and length are checked), with the filter
    its ``filter`` attribute names undone (``"green-gradient"``: :func:`gradient_unfilter`;
    ``"gradient-bits"``: :func:`gradient_bits_unfilter`); falls back to h5py for any other layout. A damaged chunk
    raises :class:`StoreError` naming the file, the dataset and the row. Many rows of one
    dataset: :class:`ChunkReader`."""
    return ChunkReader(ds).read(row)


# -- the dataset's identity --------------------------------------------------------------------


def dataset_fingerprint(manifest) -> str:
    """A content checksum of a dataset: every tuple's id, haze parameters and pixel checksums,
    independent of the storage format and of library versions that write the files."""
    ordered = manifest.sort_values("tuple_id")
    rows = zip(*(ordered[c].tolist() for c in FINGERPRINT_COLUMNS))
    payload = json.dumps([[repr(v) if isinstance(v, float) else v for v in r] for r in rows])
    return hashlib.sha256(payload.encode()).hexdigest()
