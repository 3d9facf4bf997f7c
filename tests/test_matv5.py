"""The MATLAB 5 ``.mat`` reader (hazebench.sources.matv5), which reads NYU's ``splits.mat``
without scipy: against ``scipy.io.loadmat`` (with ``mat_dtype=True``, the arrays in their
MATLAB class) on the real file and on files scipy writes, against a file built byte by byte
from MathWorks' "MAT-File Format" document in both byte orders, and on damaged files."""

from __future__ import annotations

import struct
import subprocess
import sys
import warnings
import zlib

import numpy as np
import pytest
import scipy.io

from hazebench.sources import SourceError, read_nyu_splits
from hazebench.sources.matv5 import MatV5Error, read_numeric
from tests.support import SHARED_DATA, require_shared


def _same_as_scipy(path) -> dict:
    with warnings.catch_warnings():  # mat_dtype casts a complex array to real, with a warning: not compared
        warnings.simplefilter("ignore", np.exceptions.ComplexWarning)
        theirs = scipy.io.loadmat(path, mat_dtype=True)
    ours = read_numeric(path)
    for name, value in ours.items():  # ours in native byte order, scipy's in the file's
        assert value.dtype == theirs[name].dtype.newbyteorder("=") and value.shape == theirs[name].shape, name
        np.testing.assert_array_equal(value, theirs[name])
    return ours


def test_real_splits_mat_matches_scipy():
    """NYU's splits.mat (SOURCES.md: MATLAB 5, compressed, the indices stored as uint16 in
    double arrays): 795 x 1 and 654 x 1 float64, as scipy reads them."""
    require_shared()
    got = _same_as_scipy(SHARED_DATA / "nyu_meta" / "splits.mat")
    assert sorted(got) == ["testNdxs", "trainNdxs"]
    assert got["trainNdxs"].shape == (795, 1) and got["testNdxs"].shape == (654, 1)
    assert got["trainNdxs"].dtype == np.float64


@pytest.mark.parametrize("compressed", [False, True])
def test_files_scipy_writes(tmp_path, compressed):
    """Every numeric class, logical, scalar, empty and 3-D arrays as scipy reads them; text, a
    cell, a structure and a complex array are passed over, not read and not an error."""
    rng = np.random.default_rng(0)
    numeric = {"d": rng.random((3, 5)), "ints_as_double": np.arange(1, 300.0).reshape(-1, 1),
               "u16": np.arange(12, dtype=np.uint16).reshape(3, 4), "i8": np.array([[-3, 4]], np.int8),
               "f4": rng.random((2, 2, 3)).astype(np.float32), "flags": np.array([[True, False]]),
               "scalar": 7.0, "empty": np.zeros((0, 3)), "i64": np.array([2**40], np.int64)}
    others = {"text": "hello", "cell": np.array([[1, "a"]], dtype=object), "s": {"x": 1.0}, "z": np.array([1 + 2j])}
    path = tmp_path / "t.mat"
    scipy.io.savemat(path, {**numeric, **others}, do_compression=compressed)
    got = _same_as_scipy(path)
    assert sorted(got) == sorted(numeric)
    assert got["flags"].dtype == bool and got["f4"].shape == (2, 2, 3)


def _element(kind: int, payload: bytes, order: str) -> bytes:
    """A data element as the format document gives it: the small form for up to 4 bytes."""
    if len(payload) <= 4:  # one uint32: the byte count in its upper 16 bits, the type in the lower
        return struct.pack(order + "I", len(payload) << 16 | kind) + payload.ljust(4, b"\0")
    return struct.pack(order + "II", kind, len(payload)) + payload + b"\0" * (-len(payload) % 8)


def _header(order: str) -> bytes:
    """Header text, subsystem offset, version 0x0100 and the endian mark."""
    mark = b"IM" if order == "<" else b"MI"
    return b"MATLAB 5.0 MAT-file, hand-built".ljust(116) + b"\0" * 8 + struct.pack(order + "H", 0x0100) + mark


def _matrix(order: str, name: bytes, dims, real: bytes, *, real_type: int = 4, cls: int = 6,
            flags_type: int = 6) -> bytes:
    """An miMATRIX element (14): array flags (miUINT32, class ``cls``, by default mxDOUBLE_CLASS),
    dimensions (miINT32), name (miINT8) and the real part, stored as ``real_type`` (miUINT16)."""
    flags = _element(flags_type, struct.pack(order + "II", cls, 0) if flags_type == 6 else struct.pack(order + "d", 6),
                     order)
    body = flags + _element(5, struct.pack(order + f"{len(dims)}i", *dims), order) + _element(1, name, order)
    body += _element(real_type, real, order)
    return struct.pack(order + "II", 14, len(body)) + body


def _hand_built(order: str, values: list[int], compress: bool, name: bytes = b"idx") -> bytes:
    """A 1 x N double named ``idx``, its values stored as uint16 (data type 4), written from
    the format document."""
    matrix = _matrix(order, name, (1, len(values)), struct.pack(order + f"{len(values)}H", *values))
    if compress:
        packed = zlib.compress(matrix)
        return _header(order) + struct.pack(order + "II", 15, len(packed)) + packed  # miCOMPRESSED
    return _header(order) + matrix


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize("compress", [False, True])
def test_file_built_from_the_format_document(tmp_path, order, compress):
    values = [3, 1, 4, 1, 5, 9, 2, 6, 500]
    path = tmp_path / "hand.mat"
    path.write_bytes(_hand_built(order, values, compress))
    got = read_numeric(path)
    assert list(got) == ["idx"] and got["idx"].dtype == np.float64 and got["idx"].shape == (1, len(values))
    np.testing.assert_array_equal(got["idx"].ravel(), values)
    _same_as_scipy(path)  # scipy reads both byte orders (it writes only the machine's)


def test_errors(tmp_path):
    good = _hand_built("<", [1, 2, 3, 4, 5], compress=False)
    cases = {
        "short.mat": (good[:100], r"shorter than a MATLAB 5 header"),
        "hdf5.mat": (b"\x89HDF\r\n\x1a\n".ljust(200, b"\0"), r"no MATLAB 5 header .* a v7\.3 \.mat is HDF5"),
        "version.mat": (good[:124] + b"\x00\x02" + good[126:], r"version 0x0200, .* a v7\.3 \.mat is HDF5"),
        "flags.mat": (_header("<") + _matrix("<", b"x", (1, 1), b"\1\0", flags_type=9), r"without its array flags"),
        "dims.mat": (_header("<") + _matrix("<", b"x", (0, -1), b""), r"dimensions \(0, -1\): at least two, none neg"),
        "size.mat": (_header("<") + _matrix("<", b"x", (2, 2), b"\1\0" * 3), r"is 2 x 2 but holds 3 values"),
        "class.mat": (_header("<") + _matrix("<", b"x", (1, 2), struct.pack("<2d", 1.5, 2), real_type=9, cls=9),
                      r"class uint8 holds values outside that class"),
        "cut.mat": (good[:-6], r"past the end: the file is cut short"),
        "zlib.mat": (good[:128] + struct.pack("<II", 15, 8) + b"notzlib!", r"does not inflate"),
    }
    for name, (data, message) in cases.items():
        (tmp_path / name).write_bytes(data)
        with pytest.raises(MatV5Error, match=message):
            read_numeric(tmp_path / name)
    (tmp_path / "cut.mat").write_bytes(good[:-6])
    with pytest.raises(SourceError, match=r"cut\.mat is not a readable MATLAB v5 \.mat file: .*cut short"):
        read_nyu_splits(tmp_path / "cut.mat")
    (tmp_path / "other.mat").write_bytes(good)
    with pytest.raises(SourceError, match=r"has no numeric variable 'trainNdxs'; its numeric variables: \['idx'\]"):
        read_nyu_splits(tmp_path / "other.mat")
    for values in ([1.0, np.nan], [1.0, 2.5], []):  # NaN, a fraction, no frame at all
        for key in ("trainNdxs", "testNdxs"):
            split = {"trainNdxs": np.array([[1.0], [2.0]]), "testNdxs": np.array([[3.0]])}
            split[key] = np.array(values, float).reshape(-1, 1)
            scipy.io.savemat(tmp_path / "bad.mat", split)
            with pytest.raises(SourceError, match=rf"{key} must hold frame numbers .*"):
                read_nyu_splits(tmp_path / "bad.mat")


def test_other_kinds_are_passed_over(tmp_path):
    """A variable of a class that is not read (here 17, an opaque object, which has no
    dimensions element) is passed over, and the numeric one after it is read."""
    opaque_body = _element(6, struct.pack("<II", 17, 0), "<") + _element(1, b"obj", "<")
    opaque = struct.pack("<II", 14, len(opaque_body)) + opaque_body
    path = tmp_path / "mixed.mat"
    path.write_bytes(_header("<") + opaque + _matrix("<", b"idx", (1, 2), struct.pack("<2H", 4, 5)))
    got = read_numeric(path)
    assert list(got) == ["idx"] and got["idx"].tolist() == [[4.0, 5.0]]


def test_splits_read_without_scipy():
    """The default install has no scipy: the real splits.mat is read in a process where
    importing scipy fails."""
    require_shared()
    code = ("import sys; sys.modules['scipy'] = None\n"
            "from hazebench.sources import read_nyu_splits\n"
            "s = read_nyu_splits(sys.argv[1])\n"
            "assert len(s['train']) == 795 and len(s['test']) == 654, s\n")
    done = subprocess.run([sys.executable, "-c", code, str(SHARED_DATA / "nyu_meta" / "splits.mat")],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
