"""Time the dark channel prior against the adrishyam package, and the harness around it.

    pip install adrishyam        # the PyPI DCP to compare with (not a hazebench dependency)
    python benchmarks/baselines.py [--repeat 15] [--tuples 80]

1. DCP on 640 x 480 frames (the built-in rooms, hazed): hazebench's ``dark_channel_prior``
   against adrishyam's in-memory functions (dark channel, airlight, transmission, its guided
   filter, recovery) with the same parameters (15 x 15 patch, omega 0.95, top 0.1 %, t0 0.1,
   eps 1e-4, and a 121-pixel guided-filter window: adrishyam's ``radius`` is the window size,
   ours the half-width 60), in the same run; both in float32.
2. ``hazebench evaluate --model dcp`` on a freshly generated ``rooms`` test split: tuples per
   second, the model's own time per image, and what the harness adds on top (reading,
   resizing, checking, scoring) as a percentage of the model's time.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path


from _timing import median_ms

from hazebench import physics
from hazebench.baselines.dcp import dark_channel_prior
from hazebench.generate import generate
from hazebench.harness import evaluate
from hazebench.protocol import load_protocol
from hazebench.sources import RoomsSource
from hazebench.sources.rooms import render_room




def adrishyam_dcp(img):
    from adrishyam import dehaze as a

    dark = a.get_dark_channel(img, 15)
    airlight = a.estimate_atmospheric_light(img, dark, 0.001)
    t = a.estimate_transmission(img, airlight, dark, 0.95)
    t = a.guided_filter_simple(img, t, radius=121, eps=1e-4)  # its "radius" is the window size
    return a.dehaze(img, t, airlight, 0.1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=15)
    parser.add_argument("--tuples", type=int, default=80, help="tuples to evaluate (the rooms test split has 80)")
    args = parser.parse_args()

    rgb, depth = render_room(99, 0)
    hazy, _ = physics.synthesize_haze(rgb / 255.0, depth, airlight=0.85, beta=1.0)
    ours = median_ms(lambda: dark_channel_prior(hazy), args.repeat)
    print(f"{'DCP on one 640 x 480 frame':<40} {'ms':>8}")
    print(f"{'hazebench dark_channel_prior':<40} {ours:8.2f}")
    try:
        theirs = median_ms(lambda: adrishyam_dcp(hazy), args.repeat)
    except ImportError:
        print("adrishyam is not installed (pip install adrishyam): no comparison")
    else:
        print(f"{'adrishyam (in-memory functions)':<40} {theirs:8.2f}")
        print(f"ratio: hazebench {theirs / ours:.1f}x faster")

    work = Path(tempfile.mkdtemp(prefix="hazebench-bench-"))
    try:
        proto = load_protocol("rooms")
        generate(proto, RoomsSource(seed=proto.rooms.seed, size=proto.rooms.size), work / "rooms",
                 splits=["test"], workers=2)
        t0 = time.perf_counter()
        result = evaluate("dcp", work / "rooms", out=work / "results", limit=args.tuples)
        wall = time.perf_counter() - t0
        n = len(result.tuples)
        model_s = result.record["seconds_per_image"]
        harness_s = result.record["harness_seconds_per_image"]
        print()
        print(f"evaluate --model dcp on rooms/test: {n} tuples in {wall:.1f} s = {n / wall:.1f} tuples/s")
        print(f"  model {1e3 * model_s:.1f} ms per image, harness {1e3 * harness_s:.1f} ms per image "
              f"(+{100 * harness_s / model_s:.0f} % on top of the model's time)")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
