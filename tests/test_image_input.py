"""Images read deliberately (issue 13, finding 6): a damaged PNG or JPEG is one error naming the
file with nothing from libpng / libjpeg on stderr; alpha, 16-bit colour and grey photos are
handled as :func:`hazebench._io.read_rgb` documents; 16-bit millimetre depth PNGs still read.

The decoders write from C to file descriptor 2, so stderr is checked with ``capfd``, not
``capsys``. Every file is made in ``tmp_path`` with ``cv2.imwrite``.
"""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from hazebench import _io, store
from hazebench.cli import main
from hazebench.sources.base import SourceError
from hazebench.sources.folder import FolderSource
from tests.support import SHARED_DATA, _require_dirs

REAL_HAZY = SHARED_DATA / "real_hazy"
DEPTH_MM = np.full((24, 32), 2500, np.uint16)  # 2.5 m in millimetres


def _rgb(shape=(24, 32), seed=0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (*shape, 3), dtype=np.uint8)


def _frame_folder(root, rgb_name: str, rgb_bgr: np.ndarray | None = None):
    """A flat folder with one frame: ``rgb_name`` (written from ``rgb_bgr`` unless it is None,
    for a file the test writes itself) and ``a_depth.png`` at 2.5 m."""
    if rgb_bgr is not None:
        assert cv2.imwrite(str(root / rgb_name), rgb_bgr)
    assert cv2.imwrite(str(root / "a_depth.png"), DEPTH_MM)
    return root / rgb_name


def _damage(path, *, truncate: bool = False) -> None:
    data = bytearray(path.read_bytes())
    if truncate:
        data = data[: len(data) // 2]
    else:  # flip bytes in the middle of the compressed data
        mid = len(data) // 2
        data[mid:mid + 8] = bytes(b ^ 0x5A for b in data[mid:mid + 8])
    path.write_bytes(bytes(data))


def _no_decoder_lines(capfd) -> None:
    err = capfd.readouterr().err
    for word in ("libpng", "JPEG", "WARN", "ERROR"):
        assert word not in err, f"stray decoder output on stderr: {err!r}"


# -- damaged files ------------------------------------------------------------------------------

def test_corrupt_png_is_one_error_naming_the_file_and_nothing_from_libpng(tmp_path, capfd):
    path = _frame_folder(tmp_path, "a_rgb.png", _rgb())
    _damage(path)
    src = FolderSource(tmp_path, depth_scale=1000)
    with pytest.raises(SourceError, match=r"a_rgb.png: a damaged or truncated PNG file: IDAT: "):
        src.read(0)
    _no_decoder_lines(capfd)


def test_truncated_png_is_refused(tmp_path, capfd):
    path = _frame_folder(tmp_path, "a_rgb.png", _rgb((64, 64)))
    _damage(path, truncate=True)
    with pytest.raises(SourceError, match=r"a_rgb.png: a damaged or truncated PNG file"):
        FolderSource(tmp_path, depth_scale=1000).read(0)
    _no_decoder_lines(capfd)


def test_truncated_jpeg_is_refused_not_read_grey_where_the_data_ran_out(tmp_path, capfd):
    """OpenCV's imread returns a truncated JPEG's picture, grey below the cut, and libjpeg says
    only "Premature end of JPEG file" on stderr."""
    path = _frame_folder(tmp_path, "a_rgb.jpg", cv2.GaussianBlur(_rgb((96, 128)), (0, 0), 2))
    assert cv2.imwrite(str(tmp_path / "a_depth.png"), np.full((96, 128), 2500, np.uint16))
    _damage(path, truncate=True)
    with pytest.raises(SourceError, match=r"a_rgb.jpg: a damaged or truncated JPEG file"):
        FolderSource(tmp_path, depth_scale=1000).read(0)
    _no_decoder_lines(capfd)


def test_corrupt_jpeg_data_is_refused_with_libjpeg_s_reason(tmp_path, capfd):
    """Flipped bytes in the entropy-coded data decode to a garbled picture; libjpeg warns."""
    path = tmp_path / "p.jpg"
    assert cv2.imwrite(str(path), cv2.GaussianBlur(_rgb((240, 320)), (0, 0), 3))
    data = bytearray(path.read_bytes())
    for k in range(1000, 1010):
        data[k] ^= 0x5A
    path.write_bytes(bytes(data))
    with pytest.raises(_io.ImageError, match=r"p.jpg: a damaged or truncated JPEG file: Corrupt JPEG data"):
        _io.read_rgb(path)
    _no_decoder_lines(capfd)


def test_damaged_depth_png_is_refused_quietly(tmp_path, capfd):
    _frame_folder(tmp_path, "a_rgb.png", _rgb())
    _damage(tmp_path / "a_depth.png")
    with pytest.raises(SourceError, match=r"a_depth.png: a damaged or truncated PNG file"):
        FolderSource(tmp_path, depth_scale=1000).read(0)
    _no_decoder_lines(capfd)


def test_damaged_dataset_png_is_a_store_error_without_libpng(tmp_path, capfd):
    path = tmp_path / "0001.png"
    path.write_bytes(store.png_bytes(_rgb((64, 64))))
    _damage(path)
    with pytest.raises(store.StoreError, match=r"0001.png cannot be read: a damaged or truncated PNG file"):
        store.read_png(path, colour=True)
    _no_decoder_lines(capfd)


def test_generate_stops_on_a_corrupt_frame_with_one_line(tmp_path, capfd):
    folder = tmp_path / "in"
    folder.mkdir()
    for name in ("a", "b"):
        assert cv2.imwrite(str(folder / f"{name}_rgb.png"), _rgb())
        assert cv2.imwrite(str(folder / f"{name}_depth.png"), DEPTH_MM)
    _damage(folder / "b_rgb.png")
    result = CliRunner().invoke(main, ["generate", "--source", "folder", "--folder", str(folder),
                                       "--depth-scale", "1000", "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    errors = [line for line in result.output.splitlines() if "error" in line]
    assert len(errors) == 1 and "b_rgb.png: a damaged or truncated PNG file" in errors[0], result.output
    _no_decoder_lines(capfd)


@pytest.mark.parametrize(("data", "message"), [
    (b"", r"not a PNG, JPEG or BMP image \(an empty file\)"),
    (b"not an image at all", r"not a PNG, JPEG or BMP image \(starts with b'not an i'\)"),
])
def test_not_an_image(tmp_path, data, message):
    path = tmp_path / "x.png"
    path.write_bytes(data)
    with pytest.raises(_io.ImageError, match=rf"x.png: {message}"):
        _io.read_rgb(path)


def test_a_jpeg_where_a_png_belongs_is_named_as_such(tmp_path):
    path = tmp_path / "depth.png"
    assert cv2.imwrite(str(tmp_path / "d.jpg"), _rgb())
    path.write_bytes((tmp_path / "d.jpg").read_bytes())
    with pytest.raises(_io.ImageError, match=r"depth.png: not a PNG image \(a JPEG file\)"):
        _io.read_image(path, formats=("PNG",))


def test_error_unknown_format_name(tmp_path):
    with pytest.raises(ValueError, match=r"formats must be some of \('PNG', 'JPEG', 'BMP'\), got \('TIFF',\)"):
        _io.read_image(tmp_path / "x.tif", formats=("TIFF",))


def test_other_output_on_fd2_during_a_decode_is_written_back(tmp_path, monkeypatch, capfd):
    """fd 2 is borrowed for the decode; what another thread writes meanwhile is not lost."""
    path = tmp_path / "p.png"
    assert cv2.imwrite(str(path), _rgb())
    real = cv2.imdecode

    def noisy(buf, flags):
        os.write(2, b"libpng warning: iCCP: known incorrect sRGB profile\nanother thread's line\n")
        return real(buf, flags)

    monkeypatch.setattr(cv2, "imdecode", noisy)
    _io.read_rgb(path)
    assert capfd.readouterr().err == "another thread's line\n"


# -- alpha ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_opaque_rgba_drops_its_alpha(tmp_path, dtype):
    """Alpha all at the maximum (255, or 65535 at 16 bits) says nothing: it is dropped. (The
    8-bit case is what the folder source did before; at 16 bits it refused the file.)"""
    rgb = _rgb()
    top = np.iinfo(dtype).max
    bgra = np.dstack([cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR).astype(dtype) * (257 if dtype == np.uint16 else 1),
                      np.full(rgb.shape[:2], top, dtype)])
    _frame_folder(tmp_path, "a_rgb.png", bgra)
    np.testing.assert_array_equal(FolderSource(tmp_path, depth_scale=1000).read(0).rgb, rgb)


def test_rgba_with_transparency_is_refused(tmp_path):
    bgra = np.dstack([_rgb(), np.full((24, 32), 255, np.uint8)])
    bgra[0, :5, 3] = 128  # a soft edge of five pixels
    _frame_folder(tmp_path, "a_rgb.png", bgra)
    with pytest.raises(SourceError, match=r"a_rgb.png: has transparency \(5 of 768 pixels not fully opaque\); "
                                          r"flatten it onto the background you mean first"):
        FolderSource(tmp_path, depth_scale=1000).read(0)


def test_real_rgba_photo_with_a_soft_edge_is_refused():
    """anhenghuang_trees.png (see SOURCES.md) is RGBA: opaque inside, alpha 0-136 on its
    outermost rows and columns. Those edge pixels have no defined colour."""
    _require_dirs([REAL_HAZY], "real hazy photos")
    with pytest.raises(_io.ImageError, match=r"anhenghuang_trees.png: has transparency \(3594 of 777948 pixels"):
        _io.read_rgb(REAL_HAZY / "anhenghuang_trees.png")


def test_real_8bit_photos_read_as_before():
    """Plain 8-bit RGB PNG, JPEG and BMP photos: exactly OpenCV's pixels, in RGB order."""
    _require_dirs([REAL_HAZY], "real hazy photos")
    for name in ("berman_train_input.png", "anhenghuang_foggyHouse.jpg", "mayank_test17.bmp"):
        expected = cv2.cvtColor(cv2.imread(str(REAL_HAZY / name), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(_io.read_rgb(REAL_HAZY / name), expected)


# -- 16 bits and grey -------------------------------------------------------------------------

def test_16bit_rgb_png_is_scaled_to_8_bits_by_rounding_not_truncation(tmp_path):
    """round(v / 257): 0 -> 0, 257 k -> k, 65535 -> 255; 383 (1.49) -> 1 and 386 (1.50) -> 2,
    where the high byte would give 1 for both."""
    values = np.array([0, 257, 383, 386, 257 * 128, 257 * 128 + 128, 257 * 128 + 129, 65279, 65535], np.uint16)
    expected = np.array([0, 1, 1, 2, 128, 128, 129, 254, 255], np.uint8)
    rgb16 = np.stack([values, values[::-1], values], axis=-1)[None]  # 1 x 9 x 3, R G B
    _frame_folder(tmp_path, "a_rgb.png", cv2.cvtColor(rgb16, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp_path / "a_depth.png"), np.full((1, 9), 1000, np.uint16))
    frame = FolderSource(tmp_path, depth_scale=1000).read(0)
    assert frame.rgb.dtype == np.uint8
    np.testing.assert_array_equal(frame.rgb[0], np.stack([expected, expected[::-1], expected], axis=-1))
    assert (values >> 8 != expected).any(), "the high byte would have given other values"


def test_16bit_depth_png_still_reads_as_millimetres(tmp_path):
    """The normal case for depth: uint16 millimetres, 0 = no measurement, 65535 = 65.535 m."""
    depth_mm = np.array([[0, 1, 2500, 65535]], np.uint16)
    _frame_folder(tmp_path, "a_rgb.png", cv2.cvtColor(_rgb((1, 4)), cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp_path / "a_depth.png"), depth_mm)
    depth = FolderSource(tmp_path, depth_scale=1000).read(0).depth
    assert depth.dtype == np.float32
    np.testing.assert_allclose(depth, [[0.0, 0.001, 2.5, 65.535]], rtol=1e-7)


@pytest.mark.parametrize(("dtype", "scale"), [(np.uint8, 1), (np.uint16, 257)])
def test_grey_photo_is_read_as_r_equals_g_equals_b(tmp_path, dtype, scale):
    grey = np.random.default_rng(1).integers(0, 256, (24, 32)).astype(dtype) * scale
    _frame_folder(tmp_path, "a_rgb.png", grey)
    rgb = FolderSource(tmp_path, depth_scale=1000).read(0).rgb
    assert rgb.shape == (24, 32, 3) and rgb.dtype == np.uint8
    for c in range(3):
        np.testing.assert_array_equal(rgb[..., c], grey // scale)


def test_grey_jpeg_is_read_as_r_equals_g_equals_b(tmp_path):
    grey = cv2.GaussianBlur(_rgb()[..., 0], (0, 0), 2)
    path = tmp_path / "g.jpg"
    assert cv2.imwrite(str(path), grey)
    rgb = _io.read_rgb(path)
    assert rgb.shape == (24, 32, 3)
    np.testing.assert_array_equal(rgb[..., 0], rgb[..., 1])
    np.testing.assert_array_equal(rgb[..., 0], cv2.imread(str(path), cv2.IMREAD_UNCHANGED))
