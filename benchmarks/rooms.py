"""Time the built-in rooms renderer (v2), and show how its frames compare with real ones.

    python benchmarks/rooms.py [--frames 40] [--repeat 5] [--size 480x640] [--reference DIR] [--draws 8]

Timing: the renderer shades in cache-sized bands of rows; the obvious way to write it works
on whole-frame arrays (one 640 x 480 float32 map is 1.2 MB, so each of the ~50 shading passes
streams through memory). Both give identical pixels, checked before timing. OpenCV runs on
one thread, as in `hazebench generate`'s workers. Prints milliseconds per frame for each (the
median over repeats of the mean over frames; the variants are interleaved so a noisy machine
slows both alike) and the ratio. The target is under 50 ms per 640 x 480 frame on one core.

Realism: then prints `hazebench realism`'s table for the rooms protocol's first test frames
against the real indoor frames of ../shared/data (skipped, saying so, where that is absent),
under lee2020's haze.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
from _timing import median_ms

from hazebench import realism
from hazebench.metrics.image import ssim
from hazebench.protocol import load_protocol
from hazebench.sources import open_source
from hazebench.sources.rooms import RENDERER_VERSION, shading


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--size", default="480x640", help="HEIGHTxWIDTH")
    ap.add_argument("--reference", default=str(realism.default_reference_root()),
                    help="the shared/data folder of real frames")
    ap.add_argument("--draws", type=int, default=8, help="haze draws per frame for the hazy-input SSIM")
    args = ap.parse_args()
    h, w = (int(x) for x in args.size.split("x"))
    cv2.setNumThreads(1)

    for i in range(3):
        banded, whole = shading._render(1, i, (h, w), shading._BAND), shading._render(1, i, (h, w), h)
        assert all(np.array_equal(a, b) for a, b in zip(banded, whole)), "band size changed the pixels"

    def run(band_rows):
        return lambda: [shading._render(1, i, (h, w), band_rows) for i in range(args.frames)]

    times = {"bands": [], "whole": []}
    for _ in range(args.repeat):  # interleaved
        times["bands"].append(median_ms(run(shading._BAND), 1) / args.frames)
        times["whole"].append(median_ms(run(h), 1) / args.frames)
    bands, whole = float(np.median(times["bands"])), float(np.median(times["whole"]))
    # how fast this machine is right now: shared machines drift by 2x and more
    x = np.random.default_rng(0).random((512, 512, 3), dtype=np.float32)
    y = np.random.default_rng(1).random((512, 512, 3), dtype=np.float32)
    ssim_ms = median_ms(lambda: ssim(x, y, data_range=1.0), 20)
    print(f"rooms renderer v{RENDERER_VERSION}, {w} x {h}, "
          f"{args.frames} frames x {args.repeat} repeats, one thread")
    print(f"  hazebench ({shading._BAND}-row bands)  {bands:6.1f} ms/frame   (target: under 50)")
    print(f"  whole-frame arrays        {whole:6.1f} ms/frame")
    print(f"  ratio                     {whole / bands:6.2f}x")
    print(f"  (machine check, same run: one 512 x 512 x 3 SSIM on one thread takes {ssim_ms:.1f} ms; "
          f"one frame costs {bands / ssim_ms:.2f} of those)")

    ref = Path(args.reference)
    if not (ref / "nyu").is_dir():
        print(f"\nrealism: skipped, no real frames at {ref} (pass --reference DIR)")
        return
    protocol = load_protocol("rooms")
    src = open_source(protocol)
    frames = realism.SourceFrames(src, protocol.frames("test")[: args.frames])
    report = realism.realism_report(frames, realism.reference_frames(ref), load_protocol("lee2020"), draws=args.draws)
    print(f"\nrealism: {len(frames)} rooms test frames against the real frames of {ref}, lee2020 haze")
    print(realism.format_table(report))


if __name__ == "__main__":
    main()
