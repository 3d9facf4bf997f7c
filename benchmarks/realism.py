"""How real the built-in rooms look: the realism report of the rooms protocol's test frames against
the real indoor frames of ../shared/data.

    python benchmarks/realism.py [--frames 40] [--draws 10] [--reference ../shared/data] [--per-frame]

Renders the first ``--frames`` frames of the ``rooms`` protocol's test split (160..199), measures
them and the reference frames alike (hazebench.realism: local contrast, gradients, brightness,
saturation, dark channel, depth layout, and the SSIM of the hazy input under the same
``--draws`` haze draws of the protocol), and prints the side-by-side table that
``hazebench realism`` prints, then the time each part took. The reference is the obvious
alternative here: the table says, row by row, whether the rendered frames fall inside what real
indoor photographs show (docs/realism.md).
"""

from __future__ import annotations

import argparse
import time

from hazebench import realism
from hazebench.protocol import load_protocol
from hazebench.sources import open_source


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--draws", type=int, default=10)
    ap.add_argument("--reference", default=str(realism.default_reference_root()))
    ap.add_argument("--per-frame", action="store_true", help="Also list every frame.")
    args = ap.parse_args()

    protocol = load_protocol("rooms")
    source = open_source(protocol)
    indices = protocol.frames("test")[: args.frames]
    t0 = time.perf_counter()
    reference = list(realism.reference_frames(args.reference))
    t1 = time.perf_counter()
    rendered = [source.read(i) for i in indices]
    t2 = time.perf_counter()
    report = realism.realism_report(rendered, reference, protocol, draws=args.draws)
    t3 = time.perf_counter()
    print(f"rooms protocol v{protocol.version}, test frames {indices[0]}..{indices[-1]} against {args.reference}")
    print(realism.format_table(report))
    if args.per_frame:
        print()
        print(realism.format_frames(report))
    print()
    n = len(reference) + len(rendered)
    print(f"read {len(reference)} reference frames in {t1 - t0:.1f} s; rendered {len(rendered)} rooms in "
          f"{t2 - t1:.1f} s ({1e3 * (t2 - t1) / len(rendered):.0f} ms/frame); measured all {n} in {t3 - t2:.1f} s "
          f"({1e3 * (t3 - t2) / n:.0f} ms/frame, {args.draws} haze draws per dense frame)")

if __name__ == "__main__":
    main()
