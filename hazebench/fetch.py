"""Downloading the NYU-Depth V2 labeled set, resumably, and telling what arrived.

``download`` writes to ``NAME.part`` and renames it to ``NAME`` only once it is complete and
valid: its size (announced by the server, or known), its checksum where one is known, its
signature (the labeled ``.mat`` is HDF5 behind MATLAB's 512-byte header, so byte 512 starts
``\\x89HDF\\r\\n\\x1a\\n``) and a validator (opening it as the NYU layout). A partial file is
continued with an HTTP Range request. A partial file that cannot be the start of the right
file (an HTML page, a wrong signature, more bytes than the file has, or one that is still not
valid once complete) is removed, with a one-line notice naming it, and the download starts
again from byte 0, once; a server that ignores Range sends the whole file, which is written
from byte 0, never appended.

``fetch_nyu`` downloads ``splits.mat`` and ``nyu_depth_v2_labeled.mat`` into a folder and
counts the labeled file's frames; ``nyu_summary`` says whether it is the official set (1449
frames) or what a smaller file is good for.
"""

from __future__ import annotations

import dataclasses
import http.client
import os
import urllib.error
import urllib.request
from collections.abc import Callable
from pathlib import Path

from hazebench import _io
from hazebench.sources.nyu import NYUSource, read_nyu_splits

__all__ = [
    "download", "fetch_nyu", "nyu_summary", "labeled_frames", "DownloadError", "NYUFiles",
    "NYU_LABELED_URL", "NYU_SPLITS_URL", "KNOWN_FILES", "SIGNATURES", "HDF5_SIGNATURE", "NYU_LABELED_FRAMES",
]

NYU_LABELED_URL = "http://horatio.cs.nyu.edu/mit/silberman/nyu_depth_v2/nyu_depth_v2_labeled.mat"
NYU_SPLITS_URL = "http://horatio.cs.nyu.edu/mit/silberman/indoor_seg_sup/splits.mat"
NYU_LABELED_NAME = "nyu_depth_v2_labeled.mat"
NYU_LABELED_FRAMES = 1449  # the official labeled set (docs/references.md, section 1)

# Sizes and checksums known from copies verified elsewhere (splits.mat: the identical blob in
# the BTS, ESANet and VainF repositories, see ../shared/data/SOURCES.md). None: not known;
# the size announced by the server is checked instead. The labeled file's exact size is not
# recorded anywhere we trust ("about 2.8 GB"), so it is not guessed.
KNOWN_FILES: dict[str, dict[str, int | str | None]] = {
    "splits.mat": {"bytes": 2626, "sha256": "6e081404491a8bfba2f066beaa9713ef6046f9007aa5f799f2a350506a580cee"},
    NYU_LABELED_NAME: {"bytes": None, "sha256": None},
}

# MATLAB v7.3 files are HDF5 with a 512-byte user block (MATLAB's text header): the HDF5
# signature sits at byte 512.
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
SIGNATURES: dict[str, tuple[int, bytes]] = {NYU_LABELED_NAME: (512, HDF5_SIGNATURE)}

_HTML_TYPES = ("text/html", "application/xhtml+xml")
_HTML_STARTS = (b"<!doctype html", b"<html", b"<head", b"<body")


class DownloadError(OSError):
    """A download that did not complete or does not match what was expected."""


class _Restart(Exception):
    """The partial file cannot become the right file: remove it and start from byte 0."""


def _looks_like_html(head: bytes) -> bool:
    return head.removeprefix(b"\xef\xbb\xbf").lstrip()[:16].lower().startswith(_HTML_STARTS)


def _head_problem(head: bytes, signature: tuple[int, bytes] | None, *, final: bool) -> str | None:
    """Why a file starting with ``head`` is not the file, or None. ``final``: ``head`` is all
    of the file, so a head too short for the signature is a problem, not just early."""
    if _looks_like_html(head):
        return f"is an HTML page, not the file (it starts {head[:24]!r})"
    if signature is not None:
        at, magic = signature
        got = head[at:at + len(magic)]
        if len(got) == len(magic) and got != magic:
            return f"has {got!r} at byte {at}, not the signature {magic!r} (it starts {head[:24]!r})"
        if len(got) < len(magic) and final:
            return f"has only {len(head)} bytes, too few for the signature {magic!r} at byte {at}"
    return None


def _read_head(path: Path, n: int) -> bytes:
    with open(path, "rb") as fh:
        return fh.read(n)


def _content_range_total(value: str | None) -> int | None:
    """N from ``bytes a-b/N`` or ``bytes */N``; None when absent or ``*``."""
    total = (value or "").rpartition("/")[2].strip()
    return int(total) if total.isdigit() else None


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
    signature: tuple[int, bytes] | None = None,
    on_progress: Callable[[int, int], None] | None = None,
    on_notice: Callable[[str], None] | None = None,
    timeout: float = 60.0,
    chunk_size: int = 1 << 20,
    validate: Callable[[Path], object] | None = None,
) -> Path:
    """Download ``url`` to ``dest``, continuing a partial ``dest.part`` if it can be continued.

    Parameters
    ----------
    url : str
        Where the file is.
    dest : path-like
        Its final name; the partial file is ``dest.part`` beside it.
    expected_bytes, expected_sha256 : int or str, optional
        The file's size and checksum, where known.
    signature : (int, bytes), optional
        Bytes the file must hold at an offset (``(512, HDF5_SIGNATURE)`` for a MATLAB v7.3
        file), checked as soon as that many bytes are there.
    on_progress : callable(done_bytes, total_bytes), optional
    on_notice : callable(str), optional
        Receives one line whenever a partial file is removed or the server ignores Range.
    validate : callable(path), optional
        Must raise ``ValueError`` or ``OSError`` for a file that is not complete and right
        (e.g. opening an HDF5 file, which knows its own length); runs before the partial file
        takes the final name, and on a ``dest`` that already exists.

    Returns
    -------
    Path
        ``dest``, complete and valid.

    Raises
    ------
    DownloadError
        One line naming the URL or the file: the transfer broke off (the partial file is kept:
        call again to resume); the server sent an HTML page, a file with the wrong size,
        signature or checksum, or one ``validate`` refuses (nothing of it is kept); an HTTP
        error; ``dest`` exists but is not valid (delete it).

    Notes
    -----
    A partial file that cannot become the right file is removed and the download restarts
    from byte 0, at most once per call: an HTML page, a wrong signature, more bytes than the
    file has (a 416 answer or ``expected_bytes`` says so), or a file that, continued to its
    full length, is still refused. A 416 answer for a partial file that holds the whole file
    finishes it (after the checks) without downloading again. A transfer whose length the
    server did not announce, with no size, checksum or validator to judge it, cannot be told
    from one cut short and never takes the final name.
    """
    dest = Path(dest)
    if dest.exists():
        _check_complete(dest, expected_bytes, expected_sha256)
        if signature is not None and (why := _head_problem(_read_head(dest, 4096), signature, final=True)):
            raise DownloadError(f"{dest} {why}: delete it and run again")
        if validate is not None:
            try:
                validate(dest)
            except (ValueError, OSError) as exc:
                raise DownloadError(f"{dest} is not a complete file ({exc}): delete it and run again") from None
        return dest
    dest.parent.mkdir(parents=True, exist_ok=True)
    part = dest.with_name(dest.name + ".part")
    job = _Download(url, dest, part, expected_bytes, expected_sha256, signature, validate,
                    on_progress, on_notice or (lambda line: None), timeout, chunk_size)
    try:
        job.attempt()
    except _Restart as why:
        part.unlink(missing_ok=True)
        job.notice(f"{part} {why}: removed it; downloading {url} again from byte 0")
        try:
            job.attempt()  # from byte 0: nothing of an earlier run is left to blame
        except _Restart as again:  # not reached: only a continued partial file restarts
            raise DownloadError(f"{part} {again}") from None
    return dest


@dataclasses.dataclass
class _Download:
    url: str
    dest: Path
    part: Path
    expected_bytes: int | None
    expected_sha256: str | None
    signature: tuple[int, bytes] | None
    validate: Callable[[Path], object] | None
    on_progress: Callable[[int, int], None] | None
    notice: Callable[[str], None]
    timeout: float
    chunk_size: int

    @property
    def head_bytes(self) -> int:
        """How many leading bytes the head checks need."""
        return max(64, self.signature[0] + len(self.signature[1])) if self.signature else 64

    def attempt(self) -> None:
        """One request; raises :class:`_Restart` only when it continued a partial file."""
        part, url = self.part, self.url
        offset = part.stat().st_size if part.exists() else 0
        if offset:
            self._check_part(offset)
        if offset and offset == self.expected_bytes:  # all there: no need to ask the server
            self._finish(resumed=True, total=offset)
            return
        request = urllib.request.Request(url, headers={"User-Agent": "hazebench"})
        if offset:
            request.add_header("Range", f"bytes={offset}-")
        try:
            response = urllib.request.urlopen(request, timeout=self.timeout)
        except urllib.error.HTTPError as exc:
            if exc.code == 416 and offset:
                self._range_not_satisfiable(offset, _content_range_total(exc.headers.get("Content-Range")))
                return
            raise DownloadError(f"{url}: HTTP {exc.code} {exc.reason}") from None
        except (urllib.error.URLError, OSError) as exc:
            raise DownloadError(f"{url}: cannot connect: {getattr(exc, 'reason', exc)}") from None
        with response:
            total = self._receive(response, offset)
        self._finish(resumed=bool(offset) and response.status == 206, total=total, more_may_come=total is None)

    def _check_part(self, offset: int) -> None:
        """Refuse, before asking for the rest, a partial file that cannot be the file's start."""
        if self.expected_bytes is not None and offset > self.expected_bytes:
            raise _Restart(f"has {offset} bytes, more than the {self.expected_bytes} the file has")
        head = _read_head(self.part, self.head_bytes)
        if why := _head_problem(head, self.signature, final=False):
            raise _Restart(why)
        if len(head) < self.head_bytes:
            # too short to show its signature or its first tag; re-fetching it costs nothing
            raise _Restart(f"has only {offset} bytes, too few to check")

    def _range_not_satisfiable(self, offset: int, total: int | None) -> None:
        """HTTP 416: the partial file is the whole file (finish it) or is not a prefix of it."""
        if total is not None and total != offset:
            raise _Restart(f"has {offset} bytes, but {self.url} has {total} (HTTP 416)")
        if total is None and self.expected_bytes is None and self.expected_sha256 is None and self.validate is None:
            raise _Restart(f"cannot be continued: {self.url} refused the range without saying its size (HTTP 416)")
        self._finish(resumed=True, total=total)

    def _receive(self, response, offset: int) -> int | None:
        """Write the body to the partial file; returns the file's announced total size."""
        part, url = self.part, self.url
        ctype = (response.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if ctype in _HTML_TYPES:
            raise DownloadError(f"{url} answered with an HTML page (Content-Type {ctype}), not the file: "
                                "is the URL right?")
        length = response.headers.get("Content-Length")
        length = int(length) if length is not None and length.strip().isdigit() else None
        if response.status == 206:
            content_range = response.headers.get("Content-Range", "")
            try:
                start = int(content_range.split()[1].split("-")[0])
            except (IndexError, ValueError):
                raise DownloadError(f"{url}: a 206 answer with a malformed Content-Range {content_range!r}") from None
            if start != offset:
                raise DownloadError(f"{url}: asked to resume at byte {offset}, the server sent from {start}")
            total = _content_range_total(content_range)
            if total is None and length is not None:
                total = offset + length
            mode = "ab"
        else:  # 200: the whole file (nothing to resume, or the server ignored Range)
            total, mode = length, "wb"
        if total is not None and self.expected_bytes is not None and total != self.expected_bytes:
            raise DownloadError(f"{url} has {total} bytes, expected {self.expected_bytes}; nothing was written")
        if mode == "wb" and offset:
            self.notice(f"{url} ignored the request to resume at byte {offset} and sent the whole file: "
                        f"writing {part} again from byte 0")
            offset = 0
        done, head = offset, b""
        need_head = offset == 0
        try:
            with open(part, mode) as fh:
                while block := response.read(self.chunk_size):
                    if need_head:
                        head += block[:self.head_bytes - len(head)]
                        if len(head) >= self.head_bytes:
                            need_head = False
                            self._refuse_head(head, final=False)
                    fh.write(block)
                    done += len(block)
                    if self.on_progress:
                        self.on_progress(done, total or done)
                    if total is not None and done > total:
                        break
        except (http.client.IncompleteRead, ConnectionError, TimeoutError) as exc:
            if need_head and head:
                self._refuse_head(head, final=False)
            raise DownloadError(
                f"{url}: the transfer broke off at {done} of {total or '?'} bytes ({type(exc).__name__}); "
                "run again to resume"
            ) from None
        if need_head:
            self._refuse_head(head, final=total is None or done >= total)
        if total is not None and done > total:
            part.unlink()
            raise DownloadError(f"{url}: the server sent more than the {total} bytes it announced; "
                                f"{part} was removed")
        if total is not None and done < total:
            raise DownloadError(f"{url}: the transfer broke off at {done} of {total} bytes; run again to resume")
        if total is None and self.expected_bytes is None and self.expected_sha256 is None and self.validate is None:
            raise DownloadError(
                f"{url}: the server did not announce the file's length, so {done} bytes may be all of it or "
                f"a transfer cut short; nothing else can tell (pass expected_bytes): {part} is kept"
            )
        return total

    def _refuse_head(self, head: bytes, *, final: bool) -> None:
        """What arrives from byte 0 is not the file: remove it and say so."""
        if why := _head_problem(head, self.signature, final=final):
            self.part.unlink(missing_ok=True)
            raise DownloadError(f"{self.url} {why}; {self.part} was removed")

    def _finish(self, *, resumed: bool, total: int | None, more_may_come: bool = False) -> None:
        """Check the complete partial file and give it the final name, or refuse it.

        ``resumed``: it was continued from an earlier run, so a failure may be that run's
        bytes (restart); otherwise it is what the URL serves (remove it and fail).
        ``more_may_come``: the server did not say where the file ends, so a file that
        ``validate`` refuses may be cut short and is kept to resume."""
        part, url = self.part, self.url

        def refuse(why: str):
            if resumed:
                return _Restart(why)
            part.unlink(missing_ok=True)
            return DownloadError(f"{url}: the downloaded file {why}; the partial file was removed ({part}), "
                                 "run again to download afresh")

        size = part.stat().st_size
        for want, what in ((self.expected_bytes, "expected"), (total, "announced by the server")):
            if want is not None and size != want:
                raise refuse(f"has {size} bytes, {want} {what}")
        if why := _head_problem(_read_head(part, self.head_bytes), self.signature, final=True):
            raise refuse(why)
        if self.expected_sha256 is not None:
            digest = _io.sha256_file(part)
            if digest != self.expected_sha256:
                raise refuse(f"has sha256 {digest}, expected {self.expected_sha256}")
        if self.validate is not None:
            try:
                self.validate(part)
            except (ValueError, OSError) as exc:
                if more_may_come and self.expected_bytes is None and self.expected_sha256 is None:
                    # no size to say it is all there: it may be cut short, so keep it to resume
                    raise DownloadError(f"{url}: the downloaded file is not complete ({exc}); {part} is kept, "
                                        "run again to resume") from None
                raise refuse(f"is complete but not valid ({exc})") from None
        _io._fsync(part)  # the data reach the disk before the name says the file is whole
        os.replace(part, self.dest)


# -- the NYU files ---------------------------------------------------------------------------------


def labeled_frames(path: str | os.PathLike) -> int:
    """The number of frames of a labeled ``.mat`` in the official layout.

    Raises
    ------
    SourceError
        (a ``ValueError``) the file is not HDF5, is truncated, or has another layout; see
        :class:`hazebench.sources.NYUSource`.
    """
    source = NYUSource(path)
    try:
        return len(source)
    finally:
        source.close()


@dataclasses.dataclass(frozen=True)
class NYUFiles:
    """What ``fetch_nyu`` put in place: both paths and the labeled file's frame count."""

    labeled: Path
    splits: Path
    frames: int

    @property
    def official(self) -> bool:
        """The labeled file has the official set's 1449 frames (its layout is checked on open)."""
        return self.frames == NYU_LABELED_FRAMES


def fetch_nyu(
    out: str | os.PathLike,
    *,
    labeled_url: str | None = None,
    splits_url: str | None = None,
    on_progress: Callable[[str, int, int], None] | None = None,
    on_notice: Callable[[str], None] | None = None,
    timeout: float = 60.0,
) -> NYUFiles:
    """Download ``splits.mat`` and ``nyu_depth_v2_labeled.mat`` into ``out``, resumably.

    ``on_progress(name, done_bytes, total_bytes)``; ``on_notice(line)`` as for :func:`download`.
    The labeled file has no published checksum: its HDF5 signature at byte 512, the size the
    server announces and opening it in the official layout (HDF5 knows its own length) tell
    a complete file from a cut or a wrong one. Raises :class:`DownloadError` or
    :class:`~hazebench.sources.SourceError`, one line each.
    """
    out = Path(out)
    checks: dict[str, Callable[[Path], object]] = {"splits.mat": read_nyu_splits, NYU_LABELED_NAME: labeled_frames}
    paths = {}
    for name, url in (("splits.mat", splits_url or NYU_SPLITS_URL), (NYU_LABELED_NAME, labeled_url or NYU_LABELED_URL)):
        known = KNOWN_FILES[name]
        progress = None if on_progress is None else (lambda done, total, name=name: on_progress(name, done, total))
        paths[name] = download(url, out / name, expected_bytes=known["bytes"], expected_sha256=known["sha256"],
                               signature=SIGNATURES.get(name), validate=checks[name], on_progress=progress,
                               on_notice=on_notice, timeout=timeout)
    return NYUFiles(labeled=paths[NYU_LABELED_NAME], splits=paths["splits.mat"],
                    frames=labeled_frames(paths[NYU_LABELED_NAME]))


def nyu_summary(files: NYUFiles) -> list[str]:
    """Lines for the user: ready (the official 1449 frames), or what a smaller file is good for."""
    if files.official:
        return [f"{files.labeled} ({files.frames} frames, the official labeled set) and {files.splits} are ready:",
                f"  hazebench generate --protocol {NYUSource.default_protocol} --nyu {files.labeled} --out nyu-haze"]
    from hazebench.protocol import builtin_protocols, load_protocol

    needs = {}  # built-in NYU protocol -> frames it needs (its highest index + 1)
    for name in builtin_protocols():
        p = load_protocol(name)
        if p.source == "nyu":
            needs[p.name] = max((max(f) + 1 for f in p.splits.values() if f), default=0)
    n = files.frames
    if n > NYU_LABELED_FRAMES:
        return [f"{files.labeled} has {n} frames, more than the official {NYU_LABELED_FRAMES}: it is not the "
                "official labeled set, so protocols' frame indices would pick other frames than the paper's"]
    fits = sorted(name for name, k in needs.items() if k <= n)
    short = sorted((name, k) for name, k in needs.items() if k > n)
    line = f"{files.labeled}: {n} frames, not the official {NYU_LABELED_FRAMES}: " \
           f"enough for protocols whose splits use frames < {n}"
    if fits:
        line += f" (of the built-in ones: {', '.join(fits)})"
    if short:
        line += "; " + ", ".join(f"{name} needs {'all ' if k == NYU_LABELED_FRAMES else ''}{k}" for name, k in short)
    return [line]
