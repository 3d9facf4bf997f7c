"""Files in and out: crash-safe writing (nothing half-written ever carries its final name),
checksums, and image files read deliberately (one error naming the file, never a decoder's
stray lines on stderr; alpha, 16-bit and grey images handled as documented in :func:`read_rgb`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

TMP_MARK = ".tmp-"


def temp_path_for(path: Path) -> Path:
    """A temporary name beside ``path`` (same folder, so the final rename is atomic)."""
    return path.with_name(f".{path.name}{TMP_MARK}{os.getpid()}")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, durable: bool = True) -> Iterator[Path]:
    """Yield a temporary path to write; on success it is renamed to ``path``, on error removed.

    ``durable``: the data reach the disk before the rename, so that after a power cut the
    final name holds the whole file, not an empty one (a rename can reach the disk before
    the data it names). Files whose checksums are recorded elsewhere and checked on resume
    and on reading (the PNG tuples of a dataset) may skip it.
    """
    path = Path(path)
    tmp = temp_path_for(path)
    try:
        yield tmp
        if durable:
            _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes, *, durable: bool = True) -> None:
    with atomic_path(path, durable=durable) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)


def atomic_write_json(path: str | os.PathLike, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=1, sort_keys=False) + "\n").encode("utf-8"))


def remove_stale_temporaries(root: Path) -> int:
    """Delete temporary files left by an interrupted run; returns how many."""
    n = 0
    for p in root.rglob(f".*{TMP_MARK}*"):
        if p.is_file():
            p.unlink()
            n += 1
    return n


def sha256_file(path: str | os.PathLike, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def sha256_array(arr) -> str:
    """Checksum of an array's pixel bytes (C order), independent of how it is stored on disk."""
    import numpy as np

    return hashlib.sha256(np.ascontiguousarray(arr).data).hexdigest()


# -- reading images ------------------------------------------------------------------------

class ImageError(ValueError):
    """An image file that cannot be read as the pixels it should hold; the message names it."""


IMAGE_FORMATS = ("PNG", "JPEG", "BMP")
_SIGNATURES = ((b"\x89PNG\r\n\x1a\n", "PNG"), (b"\xff\xd8\xff", "JPEG"), (b"BM", "BMP"))
# libjpeg decodes damaged data and says so only as a warning on stderr (OpenCV returns the
# picture, grey where the data ran out): these warnings make the file unreadable for us.
_JPEG_DAMAGE = re.compile(r"^(Corrupt JPEG data|Premature end of JPEG file).*$", re.M)
# what libpng, libjpeg and OpenCV's log write while decoding; anything else caught on fd 2
# during a decode came from another thread and is written back
_DECODER_LINE = re.compile(r"^(libpng (error|warning)|\[ ?(WARN|ERROR|INFO|DEBUG):|Corrupt JPEG data|"
                           r"Premature end of JPEG file|Invalid SOS parameters|Unsupported marker|"
                           r"Warning: unknown JFIF|Inconsistent progression|Not a JPEG file)")
_OPENCV_LOG_PREFIX = re.compile(r"^\[ ?\w+:[^\]]*\] global \S+ \S+ ")
# fd 2 belongs to the whole process: one decode at a time borrows it (threads that read images
# take turns; a decode is milliseconds, the redirection microseconds)
_DECODE_LOCK = threading.Lock()


def _decode_quietly(data: bytes, flags: int):
    """``cv2.imdecode(data, flags)`` and what the decoders wrote on fd 2 meanwhile.

    libpng, libjpeg and OpenCV's log write from C straight to file descriptor 2, past
    ``sys.stderr``, so their lines are caught by pointing fd 2 at a temporary file for the call.
    """
    import tempfile  # here, not at the top: the CLI imports this module and starts light

    import cv2
    import numpy as np

    buf = np.frombuffer(data, np.uint8)
    with _DECODE_LOCK:
        try:
            saved = os.dup(2)
        except OSError:  # no stderr at all: nothing to keep quiet
            return cv2.imdecode(buf, flags), ""
        try:
            with tempfile.TemporaryFile() as sink:
                with contextlib.suppress(Exception):
                    sys.stderr.flush()  # Python's pending output belongs before the redirection
                os.dup2(sink.fileno(), 2)
                try:
                    img = cv2.imdecode(buf, flags)
                except cv2.error as exc:  # OpenCV raises for some inputs instead of returning None
                    img, raised = None, str(exc).strip().splitlines()[-1]
                else:
                    raised = ""
                finally:
                    os.dup2(saved, 2)
                sink.seek(0)
                caught = sink.read().decode("utf-8", "replace")
        finally:
            os.close(saved)
    ours = [line for line in caught.splitlines() if _DECODER_LINE.match(line)]
    others = [line for line in caught.splitlines() if line.strip() and not _DECODER_LINE.match(line)]
    if others:
        os.write(2, ("\n".join(others) + "\n").encode())
    return img, "\n".join(ours + ([raised] if raised else []))


def read_image(path: str | os.PathLike, *, formats: tuple[str, ...] = IMAGE_FORMATS):
    """The pixels of a PNG, JPEG or BMP file as stored, or one :class:`ImageError` naming it.

    Parameters
    ----------
    path : path-like
        The file. Its format is told by its first bytes, not its name.
    formats : tuple of str
        The formats accepted, from ``IMAGE_FORMATS`` (``("PNG",)`` where only PNGs belong).

    Returns
    -------
    numpy.ndarray
        OpenCV's ``IMREAD_UNCHANGED`` array: H x W (grey) or H x W x 3 / 4 in OpenCV's BGR / BGRA
        order, uint8 or uint16 as stored. EXIF orientation is not applied (depth maps align with
        the pixels as stored).

    Raises
    ------
    ImageError
        A file that cannot be opened, is not one of ``formats``, or is damaged: truncated, a
        failed checksum, or JPEG data that libjpeg reports as corrupt (it would decode those,
        grey or garbled where the data are bad). The decoders' own lines on stderr are not
        printed; their gist is in the message.
    """
    unknown = [f for f in formats if f not in IMAGE_FORMATS]
    if unknown or not formats:
        raise ValueError(f"formats must be some of {IMAGE_FORMATS}, got {formats!r}")
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImageError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    fmt = next((name for sig, name in _SIGNATURES if data.startswith(sig)), None)
    if fmt not in formats:
        what = " or ".join(formats) if len(formats) < 3 else f"{', '.join(formats[:-1])} or {formats[-1]}"
        found = "an empty file" if not data else f"a {fmt} file" if fmt else f"starts with {data[:8]!r}"
        raise ImageError(f"{path}: not a {what} image ({found})")
    import cv2

    img, said = _decode_quietly(data, cv2.IMREAD_UNCHANGED)
    damage = _JPEG_DAMAGE.search(said) if fmt == "JPEG" else None
    if img is None or damage:
        reason = damage.group(0) if damage else (said.splitlines() or [""])[-1]
        reason = _OPENCV_LOG_PREFIX.sub("", reason).removeprefix("libpng error: ")
        raise ImageError(f"{path}: a damaged or truncated {fmt} file{f': {reason}' if reason else ''}")
    return img


def read_rgb(path: str | os.PathLike):
    """A colour photograph as H x W x 3 uint8 RGB, the pipeline's images, read deliberately.

    What is not plain 8-bit RGB is handled so, never silently:

    - **alpha**: dropped where every pixel is fully opaque; any pixel that is not (a soft
      edge, a cut-out) is refused. Composited over white or black, those pixels would get a
      colour the camera never saw, and a dehazing model would be scored on it.
    - **16 bits per channel**: read at full precision and scaled to 8 bits by
      ``round(v * 255 / 65535)``, that is ``v / 257`` to the nearest integer (never a tie:
      65535 -> 255, 257 k -> k), not truncated to the high byte as OpenCV's colour mode
      does. The transfer curve is taken to be the 8-bit files' one: values are scaled, not
      linearised. (The pipeline's images are 8-bit; finer steps than 1/255 do not survive.)
    - **grey** (one channel, 8 or 16 bits): read as R = G = B, the exact colour form of a grey
      picture; nothing is guessed.

    Parameters
    ----------
    path : path-like
        A PNG, JPEG or BMP file (:func:`read_image`).

    Returns
    -------
    numpy.ndarray
        H x W x 3 uint8, RGB order.

    Raises
    ------
    ImageError
        What :func:`read_image` raises, and an image with transparency.
    """
    import cv2
    import numpy as np

    img = read_image(path)
    if img.dtype not in (np.uint8, np.uint16):
        raise ImageError(f"{path}: a colour photo must have 8 or 16 bits per channel, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 4:
        alpha = img[..., 3]
        opaque = np.iinfo(img.dtype).max
        see_through = int(np.count_nonzero(alpha != opaque))
        if see_through:
            raise ImageError(f"{path}: has transparency ({see_through} of {alpha.size} pixels not fully opaque); "
                             "flatten it onto the background you mean first")
        img = img[..., :3]
    if img.dtype == np.uint16:  # round(v / 257) in integers, exact for every v
        img = ((img.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ImageError(f"{path}: a colour photo must have 1, 3 or 4 channels, got shape {img.shape}")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
