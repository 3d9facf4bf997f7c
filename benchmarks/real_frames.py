"""Rank the dehazing models on real NYU frames and on the built-in rooms, side by side.

    python benchmarks/real_frames.py [--draws 25] [--rooms 40] [--models hazy,dcp,cap,aodnet]

The real set is every frame of ../shared/data with dense (in-painted) depth: the NYU labeled
frames the tests use (5 frames). Each frame is hazed with lee2020's haze distribution
(`hazebench.realism.haze_draws`: the same `--draws` (airlight, beta) pairs for every frame),
as `generate` makes it (8 bits, at the frame's resolution); each model gets the hazy image at
the protocol's input size and its dehazed output is scored with the protocol's SSIM at
`image_score_size` against the clear frame, as `evaluate` scores it. The rooms column is the
same on the rooms protocol's first `--rooms` test frames. A benchmark whose default world is
realistic ranks the models on it as on the real frames; this prints both, and the ranks.
"""

from __future__ import annotations

import argparse

import numpy as np

from hazebench import physics, realism
from hazebench.dataset import INTERPOLATION, resize_unit
from hazebench.metrics.image import ssim
from hazebench.models import load_model
from hazebench.protocol import load_protocol
from hazebench.sources import open_source


def score(model, frames, protocol, draws) -> float:
    sc = protocol.scoring
    how = INTERPOLATION[sc.image_resize]
    values = []
    for rgb, depth in frames:
        clear = resize_unit(rgb.astype(np.float32) / np.float32(255), sc.image_score_size, how)
        for air, beta in draws:
            hazy8, _ = physics.quantised_haze(rgb, depth, airlight=air, beta=beta)
            x = resize_unit(hazy8.astype(np.float32) / np.float32(255), sc.input_size, how)
            out = resize_unit(model.predict(x).dehazed, sc.image_score_size, how)
            values.append(ssim(out, clear, data_range=1.0, flavour=sc.ssim_flavour))
    return float(np.mean(values))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=25)
    ap.add_argument("--rooms", type=int, default=40)
    ap.add_argument("--models", default="hazy,dcp,cap,aodnet")
    ap.add_argument("--reference", default=str(realism.default_reference_root()))
    args = ap.parse_args()

    lee = load_protocol("lee2020")
    draws = realism.haze_draws(lee, args.draws)
    real = [(f.rgb, f.depth) for f in realism.reference_frames(args.reference) if f.dense]
    rp = load_protocol("rooms")
    src = open_source(rp)
    rooms = [(f.rgb, f.depth) for f in (src.read(i) for i in rp.frames("test")[: args.rooms])]

    names = args.models.split(",")
    rows = []
    for name in names:
        model = load_model(name)
        rows.append((name, score(model, real, lee, draws), score(model, rooms, lee, draws)))
    rank = {col: {n: r + 1 for r, (n, *_) in enumerate(sorted(rows, key=lambda x: -x[col]))} for col in (1, 2)}
    print(f"dehazed SSIM, lee2020 haze, {args.draws} draws per frame: {len(real)} real NYU frames, "
          f"{len(rooms)} rooms v{rp.version} test frames")
    print(f"{'model':8s}  {'real NYU':>9s} rank  {'rooms':>9s} rank")
    for name, r, m in rows:
        print(f"{name:8s}  {r:9.4f} {rank[1][name]:4d}  {m:9.4f} {rank[2][name]:4d}")


if __name__ == "__main__":
    main()
