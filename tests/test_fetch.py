"""Resumable downloads, against a small HTTP server on 127.0.0.1."""

from __future__ import annotations

import hashlib
import http.server
import threading

import numpy as np
import pytest
from click.testing import CliRunner

from hazebench.cli import main
from hazebench.fetch import DownloadError, download
from tests.support import SHARED_DATA, nyu_real_frames, require_shared, write_nyu_mat


class _Server:
    """Serves ``files`` (name -> bytes) with Range support. ``cut_after[name] = n`` makes the
    next response for ``name`` announce the full length but close after ``n`` body bytes;
    ``ignore_range`` answers every request with the whole file (200); ``no_length`` sends no
    Content-Length (the body ends when the connection closes, so a cut looks like the end)."""

    def __init__(self, files):
        self.files, self.cut_after, self.ignore_range, self.requests = dict(files), {}, False, []
        self.no_length = False
        outer = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def log_message(self, *args):  # keep test output clean
                pass

            def do_GET(self):
                name = self.path.lstrip("/")
                outer.requests.append((name, self.headers.get("Range")))
                if name not in outer.files:
                    self.send_error(404)
                    return
                data = outer.files[name]
                start = 0
                rng = self.headers.get("Range")
                if rng and not outer.ignore_range:
                    start = int(rng.split("=")[1].split("-")[0])
                    if start >= len(data):
                        self.send_response(416)
                        self.send_header("Content-Range", f"bytes */{len(data)}")
                        self.send_header("Content-Length", "0")
                        self.end_headers()
                        return
                    self.send_response(206)
                    self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
                else:
                    self.send_response(200)
                body = data[start:]
                if not outer.no_length:
                    self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                cut = outer.cut_after.pop(name, None)
                self.wfile.write(body if cut is None else body[:cut])
                if cut is not None:
                    self.wfile.flush()
                    self.close_connection = True

        self.httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, args=(0.01,), daemon=True)  # quick to shut down

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()


PAYLOAD = np.random.default_rng(0).integers(0, 256, 3_000_000, dtype=np.uint8).tobytes()
SHA = hashlib.sha256(PAYLOAD).hexdigest()


def test_download_whole_file(tmp_path):
    with _Server({"f.bin": PAYLOAD}) as srv:
        seen = []
        path = download(f"{srv.url}/f.bin", tmp_path / "f.bin", expected_sha256=SHA,
                        on_progress=lambda d, t: seen.append((d, t)), chunk_size=1 << 18)
    assert path.read_bytes() == PAYLOAD
    assert seen[-1] == (len(PAYLOAD), len(PAYLOAD)) and len(seen) > 3
    assert not (tmp_path / "f.bin.part").exists()


def test_interrupted_transfer_resumes_with_range(tmp_path):
    with _Server({"f.bin": PAYLOAD}) as srv:
        srv.cut_after["f.bin"] = 1_234_567
        with pytest.raises(DownloadError, match=r"broke off at 1234567 of 3000000 bytes.*run again to resume"):
            download(f"{srv.url}/f.bin", tmp_path / "f.bin", expected_sha256=SHA)
        assert (tmp_path / "f.bin.part").stat().st_size == 1_234_567
        assert not (tmp_path / "f.bin").exists(), "a partial download never carries the final name"
        download(f"{srv.url}/f.bin", tmp_path / "f.bin", expected_sha256=SHA)
        assert srv.requests == [("f.bin", None), ("f.bin", "bytes=1234567-")]
    assert (tmp_path / "f.bin").read_bytes() == PAYLOAD


def test_server_ignoring_range_restarts_cleanly(tmp_path):
    with _Server({"f.bin": PAYLOAD}) as srv:
        srv.cut_after["f.bin"] = 100_000
        with pytest.raises(DownloadError):
            download(f"{srv.url}/f.bin", tmp_path / "f.bin")
        srv.ignore_range = True
        download(f"{srv.url}/f.bin", tmp_path / "f.bin", expected_bytes=len(PAYLOAD))
    assert (tmp_path / "f.bin").read_bytes() == PAYLOAD


def test_a_partial_file_longer_than_the_server_file_is_restarted(tmp_path):
    """A 416 whose Content-Range says the file is shorter than what we hold: the partial file is
    not a prefix of this file, so it is thrown away, never renamed to the final name."""
    (tmp_path / "f.bin.part").write_bytes(b"garbage" * 500_000)
    with _Server({"f.bin": PAYLOAD}) as srv:
        download(f"{srv.url}/f.bin", tmp_path / "f.bin")
    assert (tmp_path / "f.bin").read_bytes() == PAYLOAD


def test_complete_file_is_not_downloaded_again(tmp_path):
    with _Server({"f.bin": PAYLOAD}) as srv:
        download(f"{srv.url}/f.bin", tmp_path / "f.bin")
        download(f"{srv.url}/f.bin", tmp_path / "f.bin", expected_sha256=SHA)
        assert len(srv.requests) == 1


def test_error_checksum_mismatch_removes_the_partial_file(tmp_path):
    with _Server({"f.bin": PAYLOAD}) as srv:
        with pytest.raises(DownloadError, match=r"has sha256 .* expected 0+; the partial file was removed"):
            download(f"{srv.url}/f.bin", tmp_path / "f.bin", expected_sha256="0" * 64)
    assert not (tmp_path / "f.bin").exists() and not (tmp_path / "f.bin.part").exists()


def test_error_size_mismatch(tmp_path):
    with _Server({"f.bin": PAYLOAD}) as srv:
        with pytest.raises(DownloadError, match=r"has 3000000 bytes, expected 3000001"):
            download(f"{srv.url}/f.bin", tmp_path / "f.bin", expected_bytes=3_000_001)


def test_an_unannounced_length_is_never_taken_as_complete(tmp_path):
    """The server sends no Content-Length and drops the connection at 40 %: without a size,
    a checksum or a validator nothing can tell, so the file keeps its .part name."""
    with _Server({"f.bin": PAYLOAD}) as srv:
        srv.no_length = True
        srv.cut_after["f.bin"] = 1_200_000
        with pytest.raises(DownloadError, match=r"did not announce the file's length.*f.bin.part is kept"):
            download(f"{srv.url}/f.bin", tmp_path / "f.bin")
        assert not (tmp_path / "f.bin").exists() and (tmp_path / "f.bin.part").stat().st_size == 1_200_000
        # with the size known, the next call resumes and completes it
        assert download(f"{srv.url}/f.bin", tmp_path / "f.bin", expected_bytes=len(PAYLOAD)).read_bytes() == PAYLOAD


def test_validate_keeps_a_cut_file_from_its_final_name(tmp_path):
    def whole(path):
        if path.stat().st_size != len(PAYLOAD):
            raise ValueError("truncated")

    with _Server({"f.bin": PAYLOAD}) as srv:
        srv.no_length = True
        srv.cut_after["f.bin"] = 1_200_000
        with pytest.raises(DownloadError, match=r"not complete \(truncated\); .*f.bin.part is kept, run again"):
            download(f"{srv.url}/f.bin", tmp_path / "f.bin", validate=whole)
        assert not (tmp_path / "f.bin").exists()
        assert download(f"{srv.url}/f.bin", tmp_path / "f.bin", validate=whole).read_bytes() == PAYLOAD
    (tmp_path / "g.bin").write_bytes(PAYLOAD[:10])  # a cut file already under the final name
    with pytest.raises(DownloadError, match=r"g.bin is not a complete file \(truncated\): delete it"):
        download("http://127.0.0.1:9/unused", tmp_path / "g.bin", validate=whole)


def test_error_not_found(tmp_path):
    with _Server({}) as srv:
        with pytest.raises(DownloadError, match=r"HTTP 404"):
            download(f"{srv.url}/nope", tmp_path / "nope")


def test_cli_fetch_nyu(tmp_path):
    """The whole command against the local server: splits.mat (checked against its known
    checksum) and a small labeled file in the real layout, checked by opening it."""
    require_shared()
    labeled = write_nyu_mat(tmp_path / "src.mat", nyu_real_frames()).read_bytes()
    splits = (SHARED_DATA / "nyu_meta" / "splits.mat").read_bytes()
    with _Server({"labeled.mat": labeled, "splits.mat": splits}) as srv:
        srv.cut_after["labeled.mat"] = 500_000
        args = ["fetch-nyu", "--out", str(tmp_path / "nyu"), "--url", f"{srv.url}/labeled.mat",
                "--splits-url", f"{srv.url}/splits.mat"]
        first = CliRunner().invoke(main, args)
        assert first.exit_code == 2 and "run again to resume" in first.output
        second = CliRunner().invoke(main, args)
    assert second.exit_code == 0, second.output
    assert "(4 frames)" in second.output and "hazebench generate --protocol lee2020 --nyu" in second.output
    assert (tmp_path / "nyu" / "nyu_depth_v2_labeled.mat").read_bytes() == labeled
