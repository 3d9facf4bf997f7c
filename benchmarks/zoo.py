"""Forward time per 512 x 512 image of AOD-Net and the RGB-only depth regressor.

    python benchmarks/zoo.py [--size 512] [--repeat 5] [--device cpu|cuda]

Figures when written (2 CPU cores, torch 2.13.0 CPU build), median of 3 runs:

    network                          params  ms/image
    aodnet                            1,761      52.1
    rgbdepth resnet50 upproj     63,563,009    1470.2
    rgbdepth resnet18 deconv3    11,700,401     128.2

(run it to refresh them; the joint network is in benchmarks/joint.py)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from _timing import median_ms  # noqa: E402

from hazebench.baselines.aodnet import AODNet  # noqa: E402
from hazebench.baselines.rgbdepth import RGBDepthNet  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    args = parser.parse_args()
    nets = {"aodnet": AODNet(), "rgbdepth resnet50 upproj": RGBDepthNet("resnet50", "upproj"),
            "rgbdepth resnet18 deconv3": RGBDepthNet("resnet18", "deconv3")}
    x = torch.rand(1, 3, args.size, args.size, device=args.device)
    print(f"forward at {args.size} x {args.size} on {args.device}")
    print(f"{'network':<27} {'params':>11} {'ms/image':>9}")
    for name, net in nets.items():
        net = net.to(args.device).eval()

        def run(net=net):
            with torch.no_grad():
                net(x)
            if args.device == "cuda":
                torch.cuda.synchronize()

        ms = median_ms(run, args.repeat)
        print(f"{name:<27} {sum(p.numel() for p in net.parameters()):11,d} {ms:9.1f}")


if __name__ == "__main__":
    main()
