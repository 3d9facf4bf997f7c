"""Forward and training-step time of the joint network, both variants, and peak memory.

    python benchmarks/joint.py [--size 512] [--repeat 3] [--device cpu|cuda]

Each measurement runs in a fresh process so its peak resident memory (CPU) or peak allocated
CUDA memory is its own. Training steps use the paper's optimiser (Adam, lr 1e-4) and loss on
random tensors of the given size; the paper's batch of 4 for the small variant, and for the
paper-sized one on CPU a batch of 1 (a batch of 4 at 512 x 512 takes tens of seconds per step
on 2 cores).

Notes (figures measured when this was written, 2 CPU cores, torch 2.13.0 CPU build):

    variant  what           batch      params   s/step  s/image  peak MB
    small    forward            1     229,538    0.588    0.588      438
    small    training step      4     229,538   11.801    2.950     3965
    paper    forward            1  37,940,536    3.098    3.098      983
    paper    training step      1  37,940,536   10.497   10.497     4419

The small variant is meant to train at small sizes (128 x 128: about 16x less work per step).
No GPU was lent to that session, so there are no GPU figures yet: run with --device cuda on a
GPU machine and record them here.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def measure(variant: str, mode: str, size: int, batch: int, repeat: int, device: str) -> dict:
    import torch

    from hazebench.baselines.joint.losses import joint_loss
    from hazebench.baselines.joint.network import PAPER, SMALL, JointNet

    torch.manual_seed(0)
    net = JointNet(PAPER if variant == "paper" else SMALL).to(device)
    x = torch.rand(batch, 3, size, size, device=device)
    b = {"hazy": x, "clear": torch.rand_like(x), "transmission": torch.rand(batch, 1, size, size, device=device),
         "depth": 1 + 4 * torch.rand(batch, 1, size, size, device=device),
         "airlight": torch.rand(batch, 3, device=device)}
    opt = torch.optim.Adam(net.parameters(), lr=1e-4, weight_decay=1e-8)

    def step():
        if mode == "forward":
            net.eval()
            with torch.no_grad():
                net(x)
        else:
            net.train()
            opt.zero_grad()
            joint_loss(net(x), b)["total"].backward()
            opt.step()
        if device == "cuda":
            torch.cuda.synchronize()

    step()  # warm-up
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        step()
        times.append(time.perf_counter() - t0)
    peak = (torch.cuda.max_memory_allocated() / 2**20 if device == "cuda"
            else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return {"variant": variant, "mode": mode, "batch": batch, "seconds": sorted(times)[len(times) // 2],
            "peak_mb": peak, "params": sum(p.numel() for p in net.parameters())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        variant, mode, batch = args.one.split(",")
        print(json.dumps(measure(variant, mode, args.size, int(batch), args.repeat, args.device)))
        return
    cases = [("small", "forward", 1), ("small", "train", 4), ("paper", "forward", 1),
             ("paper", "train", 4 if args.device == "cuda" else 1)]
    print(f"joint network at {args.size} x {args.size} on {args.device}")
    print(f"{'variant':<8} {'what':<14} {'batch':>5} {'params':>11} {'s/step':>8} {'s/image':>8} {'peak MB':>8}")
    for variant, mode, batch in cases:
        out = subprocess.run([sys.executable, __file__, "--one", f"{variant},{mode},{batch}", "--size", str(args.size),
                              "--repeat", str(args.repeat), "--device", args.device],
                             capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        what = "forward" if mode == "forward" else "training step"
        print(f"{variant:<8} {what:<14} {batch:5d} {r['params']:11,d} {r['seconds']:8.3f} {r['seconds'] / batch:8.3f} "
              f"{r['peak_mb']:8.0f}")


if __name__ == "__main__":
    main()
