"""What one machine makes of hazebench's built-in world, as checksums: run in a subprocess by
``tests/test_same_world.py``, once as this machine is and once playing another one (OpenCV's,
NumPy's, glibc's and libjpeg-turbo's SIMD paths turned off), and the two outputs compared.

    python -m tests.machine_probe OUT.json [--opencv-unoptimised]

It renders rooms frames (and the texture atlas they draw from), generates a small dataset of the
rooms protocol (HDF5) and of rooms-realistic (every haze option, PNG), hazes the real NYU
frames of ../shared/data with lee2020's and lee2020-realistic's draws (when that folder is
there), and runs DCP and CAP on small synthetic hazy images (their airlight exactly, their
dehazed SSIM as a float). Nothing here is pinned: the test compares two runs of it.
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

# frames whose pixels the probe hashes: three full-size rooms and one small, odd-sized one
ROOMS_FRAMES = [(1, 0, (480, 640)), (1, 1, (480, 640)), (2, 7, (480, 640)), (5, 9, (17, 23)), (3, 160, (240, 320))]


def _sha(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _environment() -> dict:
    from numpy._core import _multiarray_umath as mu

    return {"opencv_optimised": cv2.useOptimized(), "opencv_features": cv2.getCPUFeaturesLine(),
            "numpy_features": sorted(k for k, v in mu.__cpu_features__.items() if v)}


def _rooms() -> dict:
    from hazebench.sources.rooms import render_room, textures

    out = {"atlas": _sha(textures.texture_atlas())}
    for seed, index, size in ROOMS_FRAMES:
        rgb, depth = render_room(seed, index, size)
        out[f"{seed}/{index}/{size[0]}x{size[1]}"] = [_sha(rgb), _sha(depth)]
    return out


def _dataset(protocol: str, fmt: str, work: Path) -> dict:
    from hazebench.generate import generate
    from hazebench.protocol import load_protocol
    from hazebench.sources.rooms import RoomsSource

    p = load_protocol(protocol)
    folder = work / protocol
    generate(p, RoomsSource(p.rooms.seed, tuple(p.rooms.size)), folder, splits=["test"], limit=2, fmt=fmt)
    info = json.loads((folder / "dataset.json").read_text())
    return {"fingerprint": info["fingerprint"], "manifest": info["manifest"]["sha256"],
            "files": {k: v["sha256"] for k, v in info["files"].items()}}


def _nyu() -> dict:
    from hazebench import haze
    from hazebench.protocol import load_protocol
    from tests.support import NYU_DENSE, NYU_FRAMES, load_nyu_frame

    if not NYU_DENSE.is_dir():
        return {}
    out = {}
    for name in ("lee2020", "lee2020-realistic"):
        p = load_protocol(name)
        for i in NYU_FRAMES:
            rgb, depth = load_nyu_frame(i)
            d = haze.draw_haze(p, i, 0)
            hazy, t = haze.render(p, d, rgb, depth)
            # the transmission as a PNG dataset stores it (16 bits), and its sum to compare
            # within rounding (libm's and NumPy's exp differ in the last bit between CPUs)
            t16 = np.rint(t * 65535).astype(np.uint16)
            out[f"{name}/{i}"] = {"hazy": _sha(hazy), "t16": _sha(t16), "t_sum": float(t.sum()),
                                  "draws": repr((d.airlight.tolist(), d.beta))}
    return out


def _priors() -> dict:
    from hazebench.baselines.cap import ColourAttenuationPrior
    from hazebench.baselines.dcp import DarkChannelPrior
    from hazebench.metrics.image import ssim
    from tests.test_pairs import _scene

    out = {}
    for model in (DarkChannelPrior(), ColourAttenuationPrior()):
        for k in range(1, 5):
            clear, hazy = _scene(k)
            p = model.predict(hazy.astype(np.float32) / 255)
            score = ssim(np.clip(p.dehazed, 0, 1), clear.astype(np.float32) / 255, data_range=1.0)
            out[f"{model.name}/{k}"] = {"airlight": p.airlight.tolist(), "ssim": float(score)}
    return out


def probe() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        return {"environment": _environment(), "rooms": _rooms(), "rooms_hdf5": _dataset("rooms", "hdf5", work),
                "rooms_realistic_png": _dataset("rooms-realistic", "png", work), "nyu": _nyu(), "priors": _priors()}


if __name__ == "__main__":
    if "--opencv-unoptimised" in sys.argv:
        cv2.setUseOptimized(False)
    Path(sys.argv[1]).write_text(json.dumps(probe(), indent=1, sort_keys=True))
