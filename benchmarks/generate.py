"""Time `hazebench generate` on a paper-sized run against a straightforward per-frame loop.

    python benchmarks/generate.py [--workdir DIR] [--workers 2] [--baseline-frames 100] [--keep]

1. Writes a `nyu_depth_v2_labeled.mat`-layout file (HDF5 with MATLAB's user block and
   transposed axes, contiguous like the real one) of 1449 synthetic frames (rendered rooms,
   so no download is needed), and reads it once so it sits in the page cache.
2. Runs the whole lee2020 protocol (1100 frames x 4 draws = 4,400 tuples) with hazebench, and
   the first `--baseline-frames` train frames with one worker (the per-core comparison).
3. Runs the obvious alternative on the first `--baseline-frames` frames of the same protocol:
   for each frame read it with h5py, normalise the depth, exponentiate, and write every hazy
   image, the clear image and the depth as PNG files (one process, numpy, cv2.imwrite).

Prints tuples per second, bytes written per tuple, and the ratio. The target is the whole
protocol in under a minute on 2 cores, at least 3x faster than the loop.

4. The compressor: the 1-worker run again with the HDF5 chunks deflated by stdlib zlib (what
   h5py's gzip filter does) and, where the `isal` package is installed, by ISA-L (what
   hazebench used before libdeflate; faster per image but not deterministic), interleaved
   with libdeflate, as tuples per second and the ratio to libdeflate.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import h5py
import numpy as np

from hazebench import store
from hazebench.generate import generate
from hazebench.haze import draw_parameters
from hazebench.protocol import load_protocol
from hazebench.sources import open_source
from hazebench.sources.rooms import render_room

N_FRAMES = 1449
DISTINCT = 64  # rendered rooms, repeated to fill the file


def write_mat(path: Path) -> None:
    frames = [render_room(2024, i) for i in range(DISTINCT)]
    with h5py.File(path, "w", userblock_size=512) as f:
        images = f.create_dataset("images", (N_FRAMES, 3, 640, 480), np.uint8)
        depths = f.create_dataset("depths", (N_FRAMES, 640, 480), np.float32)
        for i in range(N_FRAMES):
            rgb, depth = frames[i % DISTINCT]
            images[i] = rgb.transpose(2, 1, 0)
            depths[i] = depth.T
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, HDF5 schema 1.00 .".ljust(116, b" "))


def warm_page_cache(path: Path) -> None:
    with open(path, "rb") as fh:
        while fh.read(1 << 24):
            pass


def straightforward_loop(mat: Path, protocol, frames: list[int], out: Path) -> tuple[int, int]:
    """What one would write by hand; returns (tuples, bytes written)."""
    out.mkdir(parents=True)
    n = 0
    with h5py.File(mat, "r") as f:
        for i in frames:
            rgb = f["images"][i].transpose(2, 1, 0)
            depth = f["depths"][i].T
            clear = rgb / 255.0
            cv2.imwrite(str(out / f"{i}_clear.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(out / f"{i}_depth.png"), (depth * 1000).astype(np.uint16))
            for draw in range(protocol.haze.draws_per_frame):
                air, beta = draw_parameters(protocol, i, draw)
                t = np.exp(-beta * depth / depth.max())
                hazy = clear * t[..., None] + air * (1 - t[..., None])
                hazy8 = np.round(hazy * 255).astype(np.uint8)
                cv2.imwrite(str(out / f"{i}_{draw}.png"), cv2.cvtColor(hazy8, cv2.COLOR_RGB2BGR))
                n += 1
    return n, sum(p.stat().st_size for p in out.iterdir())


def compare_compressors(protocol, mat: Path, work: Path, frames: int, repeat: int = 2) -> None:
    """1-worker generate (in this process, so the compressor can be swapped) with each deflate."""
    import zlib

    codecs = {"libdeflate (hazebench)": store.deflate, "zlib (h5py's gzip filter)": lambda d: zlib.compress(d, 1)}
    try:
        from isal import isal_zlib

        codecs["ISA-L (not deterministic)"] = lambda d: isal_zlib.compress(d, 1)
    except ImportError:
        print("(ISA-L: `pip install isal` to compare with it too)")
    rates: dict[str, list[float]] = {name: [] for name in codecs}
    ours = store.deflate
    try:
        for _ in range(repeat):
            for name, codec in codecs.items():
                store.deflate = codec
                out = work / "codec-out"
                shutil.rmtree(out, ignore_errors=True)
                run = generate(protocol, open_source(protocol, nyu=mat), out, workers=1, splits=["train"], limit=frames)
                rates[name].append(run.tuples / run.seconds)
    finally:
        store.deflate = ours
    best = {name: max(r) for name, r in rates.items()}
    first = best["libdeflate (hazebench)"]
    print(f"compressor, 1 worker, {frames} frames, best of {repeat} (interleaved):")
    for name, rate in best.items():
        print(f"  {name:<28} {rate:6.1f} tuples/s   {rate / first:5.2f}x libdeflate's")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, help="Where to put the .mat and outputs [default: a temp dir].")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--baseline-frames", type=int, default=100)
    parser.add_argument("--keep", action="store_true", help="Keep the workdir (the .mat is reused next time).")
    args = parser.parse_args()

    work = args.workdir or Path(tempfile.mkdtemp(prefix="hazebench-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    mat = work / "nyu_depth_v2_labeled.mat"
    try:
        if not mat.exists():
            t0 = time.perf_counter()
            write_mat(mat)
            print(f"wrote {mat} ({mat.stat().st_size / 1e9:.2f} GB) in {time.perf_counter() - t0:.1f} s")
        warm_page_cache(mat)
        protocol = load_protocol("lee2020")

        out = work / "hazebench-out"
        shutil.rmtree(out, ignore_errors=True)
        summary = generate(protocol, open_source(protocol, nyu=mat), out, workers=args.workers)
        ours_rate = summary.tuples / summary.seconds

        frames = list(protocol.splits["train"][: args.baseline_frames])
        one_out = work / "hazebench-1-worker"
        shutil.rmtree(one_out, ignore_errors=True)
        one = generate(protocol, open_source(protocol, nyu=mat), one_out, workers=1, splits=["train"],
                       limit=args.baseline_frames)
        one_rate = one.tuples / one.seconds
        base_out = work / "loop-out"
        shutil.rmtree(base_out, ignore_errors=True)
        t0 = time.perf_counter()
        n, base_bytes = straightforward_loop(mat, protocol, frames, base_out)
        base_s = time.perf_counter() - t0
        base_rate = n / base_s

        print(f"{'run':<44} {'tuples':>7} {'seconds':>8} {'tuples/s':>9} {'KB/tuple':>9}")
        print(f"{'hazebench generate lee2020, ' + str(args.workers) + ' workers, hdf5':<44} {summary.tuples:7d} "
              f"{summary.seconds:8.1f} {ours_rate:9.1f} {summary.bytes_written / summary.tuples / 1e3:9.1f}")
        print(f"{'hazebench generate, 1 worker (same frames)':<44} {one.tuples:7d} {one.seconds:8.1f} {one_rate:9.1f} "
              f"{one.bytes_written / one.tuples / 1e3:9.1f}")
        print(f"{'straightforward loop (h5py, numpy, PNG)':<44} {n:7d} {base_s:8.1f} {base_rate:9.1f} "
              f"{base_bytes / n / 1e3:9.1f}")
        print(f"ratio: {ours_rate / base_rate:.1f}x faster with {args.workers} workers, {one_rate / base_rate:.1f}x on "
              f"one core; the whole protocol takes {summary.seconds:.0f} s (the loop would take "
              f"{4400 / base_rate:.0f} s)")
        compare_compressors(protocol, mat, work, args.baseline_frames)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
