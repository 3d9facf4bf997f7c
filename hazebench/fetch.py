"""Downloading the NYU-Depth V2 labeled set, resumably.

``download`` writes to ``NAME.part`` and renames it to ``NAME`` only once the size (and the
checksum, where one is known) is right. A partial file is continued with an HTTP Range
request; a server that ignores Range sends the whole file again and the download restarts.
"""

from __future__ import annotations

import http.client
import os
import urllib.error
import urllib.request
from collections.abc import Callable
from pathlib import Path

from hazebench import _io

__all__ = ["download", "DownloadError", "NYU_LABELED_URL", "NYU_SPLITS_URL", "KNOWN_FILES"]

NYU_LABELED_URL = "http://horatio.cs.nyu.edu/mit/silberman/nyu_depth_v2/nyu_depth_v2_labeled.mat"
NYU_SPLITS_URL = "http://horatio.cs.nyu.edu/mit/silberman/indoor_seg_sup/splits.mat"

# Sizes and checksums known from copies verified elsewhere (splits.mat: the identical blob in
# the BTS, ESANet and VainF repositories, see ../shared/data/SOURCES.md). None: not known;
# the size announced by the server is checked instead.
KNOWN_FILES: dict[str, dict[str, int | str | None]] = {
    "splits.mat": {"bytes": 2626, "sha256": "6e081404491a8bfba2f066beaa9713ef6046f9007aa5f799f2a350506a580cee"},
    "nyu_depth_v2_labeled.mat": {"bytes": None, "sha256": None},
}


class DownloadError(OSError):
    """A download that did not complete or does not match what was expected."""


def _check_complete(path: Path, expected_bytes, expected_sha256) -> None:
    size = path.stat().st_size
    if expected_bytes is not None and size != expected_bytes:
        raise DownloadError(f"{path} has {size} bytes, expected {expected_bytes}")
    if expected_sha256 is not None:
        digest = _io.sha256_file(path)
        if digest != expected_sha256:
            raise DownloadError(f"{path} has sha256 {digest}, expected {expected_sha256}")


def download(
    url: str,
    dest: str | os.PathLike,
    *,
    expected_bytes: int | None = None,
    expected_sha256: str | None = None,
    on_progress: Callable[[int, int], None] | None = None,
    timeout: float = 60.0,
    chunk_size: int = 1 << 20,
    validate: Callable[[Path], object] | None = None,
) -> Path:
    """Download ``url`` to ``dest``, continuing a partial ``dest.part`` if there is one.

    Returns ``dest``. Raises :class:`DownloadError` when the transfer breaks off (the partial
    file is kept: call again to resume), or when the result has the wrong size or checksum
    (the partial file is removed: it cannot be resumed into the right file).

    ``validate(path)``, if given, must raise ``ValueError`` or ``OSError`` for a file that is
    not complete (e.g. opening an HDF5 file, which knows its own length); it runs before the
    partial file takes the final name and on a ``dest`` that already exists. Without it, a
    size or a checksum, a transfer whose length the server did not announce cannot be told
    from one cut short, and is not given the final name.
    """
    dest = Path(dest)
    if dest.exists():
        _check_complete(dest, expected_bytes, expected_sha256)
        if validate is not None:
            try:
                validate(dest)
            except (ValueError, OSError) as exc:
                raise DownloadError(f"{dest} is not a complete file ({exc}): delete it and run again") from None
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    part = dest.with_name(dest.name + ".part")
    offset = part.stat().st_size if part.exists() else 0
    request = urllib.request.Request(url, headers={"User-Agent": "hazebench"})
    if offset:
        request.add_header("Range", f"bytes={offset}-")
    try:
        response = urllib.request.urlopen(request, timeout=timeout)
    except urllib.error.HTTPError as exc:
        if exc.code == 416 and offset:
            # Range Not Satisfiable: "Content-Range: bytes */N" says the file has N bytes. Equal
            # to what we hold, the download is complete; otherwise the partial file is not a
            # prefix of this file: start again.
            total = exc.headers.get("Content-Range", "").rpartition("/")[2]
            if total.isdigit() and int(total) == offset:
                response = None
            else:
                part.unlink()
                return download(url, dest, expected_bytes=expected_bytes, expected_sha256=expected_sha256,
                                on_progress=on_progress, timeout=timeout, chunk_size=chunk_size)
        else:
            raise DownloadError(f"{url}: HTTP {exc.code} {exc.reason}") from None
    except (urllib.error.URLError, OSError) as exc:
        raise DownloadError(f"{url}: cannot connect: {getattr(exc, 'reason', exc)}") from None

    if response is not None:
        with response:
            if response.status == 206:
                start = int(response.headers.get("Content-Range", "bytes 0-").split()[1].split("-")[0])
                if start != offset:
                    raise DownloadError(f"{url}: asked to resume at byte {offset}, the server sent from {start}")
                mode = "ab"
            else:  # 200: the whole file (the server ignored Range, or there was nothing to resume)
                offset, mode = 0, "wb"
            length = response.headers.get("Content-Length")
            total = offset + int(length) if length is not None else None
            done = offset
            try:
                with open(part, mode) as fh:
                    while block := response.read(chunk_size):
                        fh.write(block)
                        done += len(block)
                        if on_progress:
                            on_progress(done, total or done)
            except (http.client.IncompleteRead, ConnectionError, TimeoutError) as exc:
                raise DownloadError(
                    f"{url}: the transfer broke off at {done} of {total or '?'} bytes ({type(exc).__name__}); "
                    "run again to resume"
                ) from None
            if total is not None and done < total:
                raise DownloadError(f"{url}: the transfer broke off at {done} of {total} bytes; run again to resume")
            if total is None and expected_bytes is None and expected_sha256 is None and validate is None:
                raise DownloadError(
                    f"{url}: the server did not announce the file's length, so {done} bytes may be all of it or "
                    f"a transfer cut short; nothing else can tell (pass expected_bytes): {part} is kept"
                )
    try:
        _check_complete(part, expected_bytes, expected_sha256)
    except DownloadError as exc:
        part.unlink()
        raise DownloadError(f"{exc}; the partial file was removed, run again to download afresh") from None
    if validate is not None:
        try:
            validate(part)
        except (ValueError, OSError) as exc:
            raise DownloadError(f"{url}: the downloaded file is not complete ({exc}); {part} is kept, "
                                "run again to resume") from None
    os.replace(part, dest)
    return dest
