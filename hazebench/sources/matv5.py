"""Numeric arrays from a MATLAB 5 ``.mat`` file (the format of NYU's ``splits.mat``).

MATLAB's "MAT-File Format" (MathWorks, version 5 and later, before 7.3's HDF5): a 128-byte
header (text, a subsystem offset, the version 0x0100 and an endianness mark, ``IM`` when the
file is little-endian), then data elements. Each element is a tag, its data type and byte
count as two uint32 (or, in the "small data element" form, both as uint16 in one uint32 with
up to 4 bytes of data after it), then the data, padded to 8 bytes inside a matrix. A top-level
element is a matrix (``miMATRIX``) or a zlib stream of one (``miCOMPRESSED``, what MATLAB 7
writes by default). A matrix holds its array flags (class in the low byte), its dimensions,
its name and, for a numeric class, its real part, stored in whatever integer or float type
holds the values (a double array of small integers is stored as uint8 or uint16), column-major.

Only what the NYU files need is read: real, full, numeric matrices, returned in the class's
own dtype. Variables of other kinds (text, cells, structures, sparse or complex arrays) are
passed over, so a file that has them still gives its numeric ones. This replaces
``scipy.io.loadmat`` for those files, so that the default install does not need scipy; the
tests compare the two on the real ``splits.mat`` and on files scipy writes.
"""

from __future__ import annotations

import math
import os
import struct
import zlib
from pathlib import Path

import numpy as np

__all__ = ["MatV5Error", "read_numeric"]

_HEADER = 128
_MI_MATRIX, _MI_COMPRESSED = 14, 15
# element data types (miINT8 ... miUINT64) as numpy's, by MATLAB's code
_MI_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 9: "f8", 12: "i8", 13: "u8"}
# numeric array classes (mxDOUBLE_CLASS ... mxUINT64_CLASS) as numpy's
_MX_CLASSES = {6: "f8", 7: "f4", 8: "i1", 9: "u1", 10: "i2", 11: "u2", 12: "i4", 13: "u4", 14: "i8", 15: "u8"}
_COMPLEX, _LOGICAL = 0x0800, 0x0200


class MatV5Error(ValueError):
    """A file that is not a MATLAB 5 ``.mat`` file, or one damaged or cut short."""


def read_numeric(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every real, full, numeric variable of a MATLAB 5 ``.mat`` file by name.

    Parameters
    ----------
    path : path
        The file.

    Returns
    -------
    dict of str to numpy.ndarray
        Each variable at its MATLAB shape (at least 2-D), C-contiguous, in its class's dtype
        (``double``: float64, ``uint16``: uint16, ...); logical arrays as bool.

    Raises
    ------
    MatV5Error
        Not a MATLAB 5 file (a v7.3 file is HDF5: read it with h5py), or a damaged one: a
        tag that runs past the end, a zlib stream that does not inflate, a matrix whose parts
        do not fit its dimensions.
    """
    data = Path(path).read_bytes()
    if len(data) < _HEADER:
        raise MatV5Error(f"{len(data)} bytes: shorter than a MATLAB 5 header ({_HEADER} bytes)")
    mark = data[126:128]
    if mark not in (b"IM", b"MI"):
        raise MatV5Error(f"no MATLAB 5 header (its first bytes are {data[:24]!r}; a v7.3 .mat is HDF5)")
    order = "<" if mark == b"IM" else ">"
    (version,) = struct.unpack(order + "H", data[124:126])
    if version != 0x0100:
        hint = ": a v7.3 .mat is HDF5, read it with h5py" if version == 0x0200 else ""
        raise MatV5Error(f"MATLAB 5 version {version:#06x}, where 0x0100 was expected{hint}")
    out: dict[str, np.ndarray] = {}
    pos = _HEADER
    while pos < len(data):
        kind, body, pos = _element(data, pos, order, top=True)
        if kind == _MI_COMPRESSED:
            try:
                body = zlib.decompress(body)
            except zlib.error as exc:
                raise MatV5Error(f"a compressed variable does not inflate ({exc})") from None
            kind, body, _ = _element(body, 0, order, top=True)
        if kind != _MI_MATRIX:
            continue  # anything else at the top level (MATLAB writes none) carries no variable
        name, value = _matrix(body, order)
        if value is not None:
            out[name] = value
    return out


def _element(data: bytes, pos: int, order: str, *, top: bool = False) -> tuple[int, bytes, int]:
    """The element at ``pos``: its type, its data and where the next one starts (inside a
    matrix, past the padding to 8 bytes; at the top level, right after the data)."""
    if pos + 8 > len(data):
        raise MatV5Error(f"the file ends inside a tag at byte {pos}: it is cut short")
    first, second = struct.unpack(order + "II", data[pos : pos + 8])
    if first >> 16:  # small data element: type and count in one word, data in the next four bytes
        kind, n = first & 0xFFFF, first >> 16
        if n > 4:
            raise MatV5Error(f"a small element at byte {pos} claims {n} bytes (at most 4)")
        return kind, data[pos + 4 : pos + 4 + n], pos + 8
    kind, n = first, second
    start = pos + 8
    if start + n > len(data):
        raise MatV5Error(f"an element at byte {pos} claims {n} bytes, past the end: the file is cut short")
    end = start + n
    return kind, data[start:end], end if top else end + (-n % 8)


def _typed(kind: int, body: bytes, order: str) -> np.ndarray:
    if kind not in _MI_TYPES:
        raise MatV5Error(f"an array stored as data type {kind}, which is not numeric")
    dtype = np.dtype(order + _MI_TYPES[kind])
    if len(body) % dtype.itemsize:
        raise MatV5Error(f"{len(body)} bytes of {dtype.name} values: not a whole number of them")
    return np.frombuffer(body, dtype)


def _matrix(body: bytes, order: str) -> tuple[str, np.ndarray | None]:
    """A matrix's name and value (None for a kind that is not read)."""
    kind, flags, pos = _element(body, 0, order)
    if kind != 6 or len(flags) != 8:  # miUINT32: the flags word, then nzmax
        raise MatV5Error("a variable without its array flags (two uint32)")
    word = int(np.frombuffer(flags, order + "u4")[0])
    cls = word & 0xFF
    if cls not in _MX_CLASSES or word & _COMPLEX:
        return "", None  # text, cells, structures, objects, sparse or complex arrays: not read
    kind_dims, dims, pos = _element(body, pos, order)
    kind_name, name, pos = _element(body, pos, order)
    if kind_dims != 5 or kind_name not in (1, 2):  # miINT32 dimensions, miINT8 (or miUINT8) name
        raise MatV5Error("a numeric variable without its dimensions and name")
    name = name.decode("ascii", "replace")
    shape = tuple(int(d) for d in _typed(kind_dims, dims, order))
    if len(shape) < 2 or min(shape) < 0:
        raise MatV5Error(f"variable {name!r} has dimensions {shape}: at least two, none negative")
    kind_real, real, _ = _element(body, pos, order)
    values = _typed(kind_real, real, order)
    if values.size != math.prod(shape):
        raise MatV5Error(f"variable {name!r} is {' x '.join(map(str, shape))} but holds {values.size} values")
    dtype = np.dtype(bool) if word & _LOGICAL else np.dtype(_MX_CLASSES[cls])
    if dtype.kind in "biu" and not _fits(values, dtype):
        raise MatV5Error(f"variable {name!r} of class {dtype.name} holds values outside that class")
    # stored in the smallest type that holds the values: cast back to the class (exact), then
    # column-major to row-major
    return name, np.ascontiguousarray(values.astype(dtype).reshape(shape, order="F"))


def _fits(values: np.ndarray, dtype: np.dtype) -> bool:
    """Whether stored values convert to an integer or logical class exactly (a damaged file's
    fraction, NaN or out-of-range value would be cut or wrapped)."""
    if values.size == 0 or np.can_cast(values.dtype, dtype, "safe"):
        return True
    lo, hi = (0, 1) if dtype.kind == "b" else (np.iinfo(dtype).min, np.iinfo(dtype).max)
    if values.dtype.kind == "f":
        return bool(np.isfinite(values).all() and np.array_equal(values, np.trunc(values))
                    and values.min() >= lo and values.max() <= hi)
    return bool(int(values.min()) >= lo and int(values.max()) <= hi)
