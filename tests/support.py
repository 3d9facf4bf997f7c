"""Test support: tolerances, the real NYU frames in ../shared/data (read in place, never copied),
and small generated rooms datasets."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("HAZEBENCH_SHARED_DATA", REPO.parent / "shared" / "data"))
NYU_DENSE = SHARED_DATA / "nyu" / "labeled_dense"

# Tolerances, in one place.
# float64 SSIM against skimage's float64 SSIM: the same sums in another order.
TOL_SSIM_F64 = 1e-6  # the bar; we reach ~1e-15 and check that too
TOL_SSIM_F64_TIGHT = 1e-12
# float32 SSIM (OpenCV filters in float32) against skimage in float64: rounding of ~1e-7
# per value averages out in the mean; the map itself carries ~1e-5 of float32 noise.
TOL_SSIM_F32_MEAN = 2e-6
TOL_SSIM_F32_MAP = 2e-4
# float32 haze and depth against float64 formulas: a few ulps of values <= 1 (haze) or
# relative for depth.
TOL_F32 = 2e-6


def _require_dirs(paths, what: str) -> None:
    """Skip, saying why, where a folder of ``../shared/data`` is missing; fail instead where
    HAZEBENCH_REQUIRE_DATA is set (CI sets it: a missing folder is a failure there)."""
    missing = [str(p) for p in paths if not p.is_dir()]
    if not missing:
        return
    if os.environ.get("HAZEBENCH_REQUIRE_DATA"):
        pytest.fail(f"HAZEBENCH_REQUIRE_DATA is set but {', '.join(missing)} does not exist")
    pytest.skip(f"{what} not found at {', '.join(missing)} (the ../shared/data folder beside the "
                "repository; set HAZEBENCH_SHARED_DATA to point elsewhere)")


def require_shared() -> Path:
    _require_dirs([NYU_DENSE], "real NYU frames")
    return NYU_DENSE


def require_shared_root() -> Path:
    """The whole ``../shared/data`` folder (every real frame under ``nyu/`` and the SOTS ground
    truth, as :func:`hazebench.realism.reference_frames` reads them); skips or fails as
    :func:`require_shared` does."""
    _require_dirs([SHARED_DATA / "nyu", SHARED_DATA / "synthetic_pairs" / "sots_indoor" / "gt"], "real frames")
    return SHARED_DATA


def load_nyu_frame(index: int) -> tuple[np.ndarray, np.ndarray]:
    """Labeled frame ``index`` (1-based, as in SOURCES.md): RGB uint8 H x W x 3, depth float32 metres."""
    folder = require_shared()
    stem = f"nyu_{index:04d}"
    npy_rgb = folder / f"{stem}_rgb_hwc_u8.npy"
    if npy_rgb.exists():
        rgb = np.load(npy_rgb)
        depth = np.load(folder / f"{stem}_depth_filled_f32_m.npy")
    else:
        bgr = cv2.imread(str(folder / f"{stem}_rgb.png"), cv2.IMREAD_COLOR)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        raw = cv2.imread(str(folder / f"{stem}_depth_filled_u16_0.1mm.png"), cv2.IMREAD_UNCHANGED)
        depth = raw.astype(np.float32) / 10000.0  # SOURCES.md: _0.1mm = metres * 10000
    return rgb, depth.astype(np.float32)


# Frames with both RGB and in-painted depth (SOURCES.md "Caveats").
NYU_FRAMES = [1, 4, 70, 73]


MATLAB73_HEADER = (
    b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Thu Jan  1 00:00:00 2026 HDF5 schema 1.00 .")


def write_nyu_mat(path: Path, frames: list[tuple[np.ndarray, np.ndarray]], *, n_frames: int | None = None) -> Path:
    """A small ``nyu_depth_v2_labeled.mat`` in the real layout (docs/references.md, section 1): HDF5 with
    MATLAB's 512-byte user block and header text, ``images`` (N, 3, 640, 480) uint8 and ``depths``
    (N, 640, 480) float32, i.e. MATLAB's column-major arrays as h5py sees them.

    With ``n_frames`` larger than ``len(frames)`` the file claims that many frames through HDF5
    virtual datasets that cycle over the given ones (frame i is frames[i % len(frames)]), so
    protocols indexing all 1449 labeled frames can run on a file of a few MB."""
    import h5py

    images = np.stack([rgb.transpose(2, 1, 0) for rgb, _ in frames])  # (k, 3, 640, 480)
    depths = np.stack([d.T for _, d in frames]).astype(np.float32)  # (k, 640, 480)
    n = n_frames or len(frames)
    with h5py.File(path, "w", userblock_size=512) as f:
        if n == len(frames):
            f.create_dataset("images", data=images)
            f.create_dataset("depths", data=depths)
        else:
            f.create_dataset("_frames_images", data=images)
            f.create_dataset("_frames_depths", data=depths)
            for name, src in (("images", images), ("depths", depths)):
                layout = h5py.VirtualLayout(shape=(n,) + src.shape[1:], dtype=src.dtype)
                vsource = h5py.VirtualSource(".", f"_frames_{name}", shape=src.shape)
                for i in range(n):
                    layout[i] = vsource[i % len(frames)]
                f.create_virtual_dataset(name, layout)
    with open(path, "r+b") as fh:  # MATLAB writes its text header into the user block
        fh.write(MATLAB73_HEADER.ljust(116, b" "))
    return path


def nyu_real_frames() -> list[tuple[np.ndarray, np.ndarray]]:
    return [load_nyu_frame(i) for i in NYU_FRAMES]


# -- small generated datasets (rooms: no real data needed) ------------------------------------------


def small_rooms_protocol(tmp_path: Path, *, train=6, test=4, draws=2, size=(96, 128), name="small",
                         scoring: tuple[int, int] | None = None) -> Path:
    """The built-in rooms protocol, shrunk so that tests run in a second; ``scoring`` (H, W)
    also shrinks the models' input and the scoring sizes (the protocol's are 512 x 512 and
    480 x 640, where a network's inference on the CPU dominates a test)."""
    from hazebench.protocol import builtin_protocols

    text = builtin_protocols()["rooms"].read_text()
    text = (
        text.replace('name = "rooms"', f'name = "{name}"')
        .replace("[rooms]\nseed = 1\nsize = [480, 640]", f"[rooms]\nseed = 1\nsize = [{size[0]}, {size[1]}]")
        .replace("draws_per_frame = 2", f"draws_per_frame = {draws}")
        .replace("count = 160\nframes = { start = 0, stop = 160 }",
                 f"count = {train}\nframes = {{ start = 0, stop = {train} }}")
        .replace("count = 40\nframes = { start = 160, stop = 200 }",
                 f"count = {test}\nframes = {{ start = {train}, stop = {train + test} }}")
    )
    if scoring is not None:
        size_text = f"[{scoring[0]}, {scoring[1]}]"
        for key, was in (("input_size", "[512, 512]"), ("image_score_size", "[512, 512]"),
                         ("depth_score_size", "[480, 640]")):
            assert f"{key} = {was}" in text, key
            text = text.replace(f"{key} = {was}", f"{key} = {size_text}")
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def generate_rooms(proto, out: Path, **kw):
    """Generate a rooms protocol's dataset into ``out`` with the protocol's own rooms source."""
    from hazebench.generate import generate
    from hazebench.sources import RoomsSource

    return generate(proto, RoomsSource(seed=proto.rooms.seed, size=proto.rooms.size), out, **kw)


def small_rooms_dataset(tmp_path: Path, *, frames_per_shard: int = 4, **protocol_kw) -> Path:
    """A small rooms dataset at ``tmp_path / "data"`` (see small_rooms_protocol)."""
    from hazebench.protocol import load_protocol

    generate_rooms(load_protocol(small_rooms_protocol(tmp_path, **protocol_kw)), tmp_path / "data",
                   frames_per_shard=frames_per_shard)
    return tmp_path / "data"


def tensor_batch(data: Path, n: int = 2, size=(32, 32)) -> dict:
    """The first ``n`` train tuples of the dataset at ``data`` as the N x C x H x W float tensors a
    task's loss takes (hazy, clear, transmission, depth, airlight), built here from the reader's
    arrays, not with the training loop's own batcher."""
    import torch

    from hazebench.dataset import open_dataset

    view = open_dataset(data).split("train", size=tuple(size))
    samples = [view[i] for i in range(n)]

    def stack(name):
        return torch.from_numpy(np.stack([getattr(s, name) for s in samples]))

    return {"hazy": stack("hazy").permute(0, 3, 1, 2).contiguous(),
            "clear": stack("clear").permute(0, 3, 1, 2).contiguous(),
            # one plane, or one per channel (per-channel beta)
            "transmission": (stack("transmission")[:, None] if samples[0].transmission.ndim == 2
                             else stack("transmission").permute(0, 3, 1, 2).contiguous()),
            "depth": stack("depth")[:, None],
            "airlight": stack("airlight")}


def task_loss_on_a_real_batch(task, data: Path, size=(32, 32)):
    """Build ``task``'s network (seed 0), take its loss on two train tuples of ``data``, check
    that the total is finite and positive, and that its gradient reaches every parameter;
    returns (net, batch, terms) for the task's own checks."""
    import torch

    torch.manual_seed(0)
    net = task.build().train()
    batch = tensor_batch(data, 2, size)
    terms = task.loss(net, batch)
    assert all(torch.isfinite(v.detach()) for v in terms.values()) and float(terms["total"].detach()) > 0, terms
    terms["total"].backward()
    no_grad = [n for n, p in net.named_parameters() if p.grad is None or not bool(p.grad.abs().sum() > 0)]
    assert not no_grad, f"no gradient reaches {no_grad}"
    return net, batch, terms


def other_machine_env(base: dict | None = None, profile: str = "no-simd") -> dict[str, str]:
    """The environment of a process that plays another machine.

    ``profile="no-simd"``: none of this one's SIMD paths. OpenCV's dispatched code off
    (``OPENCV_CPU_DISABLE``; the caller also passes ``cv2.setUseOptimized(False)`` where it
    can), NumPy down to its baseline (``NPY_DISABLE_CPU_FEATURES``: every target it dispatches
    to), glibc's libm and string functions without AVX, AVX2, FMA or AVX-512
    (``GLIBC_TUNABLES``), libjpeg-turbo's SIMD off (``JSIMD_FORCENONE``) and OpenBLAS on its
    SSE3 kernels (``OPENBLAS_CORETYPE``). ``profile="x86-64-v3"``: a machine with AVX2 and
    FMA but no AVX-512 (the kind on which rooms v2 rendered other colours): the same knobs,
    turning off only AVX-512 (OpenBLAS on its Haswell kernels)."""
    from numpy._core import _multiarray_umath as mu

    if profile not in ("no-simd", "x86-64-v3"):
        raise ValueError(f"unknown profile {profile!r}")
    env = dict(os.environ if base is None else base)
    if profile == "no-simd":
        env["OPENCV_CPU_DISABLE"] = "SSE4.1,SSE4.2,POPCNT,AVX,FP16,AVX2,FMA3,AVX512F,AVX512-SKX,AVX512-CLX"
        dispatch = [f for f in mu.__cpu_dispatch__ if f not in mu.__cpu_baseline__]
        env["GLIBC_TUNABLES"] = ("glibc.cpu.hwcaps=-AVX,-AVX2,-FMA,-FMA4,-AVX512F,-AVX512CD,-AVX512BW,-AVX512DQ,"
                                 "-AVX512VL")
        env["JSIMD_FORCENONE"] = "1"
        env["OPENBLAS_CORETYPE"] = "Prescott"
    else:
        env["OPENCV_CPU_DISABLE"] = "AVX512F,AVX512-SKX,AVX512-CLX"
        dispatch = [f for f in mu.__cpu_dispatch__ if f.startswith(("AVX512", "X86_V4"))]
        env["GLIBC_TUNABLES"] = "glibc.cpu.hwcaps=-AVX512F,-AVX512CD,-AVX512BW,-AVX512DQ,-AVX512VL"
        env["OPENBLAS_CORETYPE"] = "Haswell"
    if dispatch:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(dispatch)
    return env


def site_inputs(tmp_path: Path) -> dict[str, Any]:
    """What a site is built from, made for real and small: a rooms dataset (2 test frames x 2
    draws, scored at 64 x 64), four runs evaluated on it into ``results/`` (the hazy input; DCP;
    DCP in DehazeFormer's SSIM flavour; DCP with omega 0.8, its depth capped at 7.25 m, on the
    first 3 tuples) and their board ``board.csv`` (protocol "small")."""
    from hazebench.depth_options import DepthOptions
    from hazebench.harness import evaluate
    from hazebench.leaderboard import leaderboard_row, update_leaderboard

    data = small_rooms_dataset(tmp_path, train=1, test=2, size=(64, 64), scoring=(64, 64))
    board = tmp_path / "board.csv"
    runs = []
    for folder, name, kw in (("hazy", "hazy", {}), ("dcp", "dcp", {}),
                             ("dcp-dehazeformer", "dcp", {"flavour": "dehazeformer"}),
                             ("dcp-omega", "dcp", {"params": {"omega": 0.8}, "depth": DepthOptions(cap=7.25),
                                                   "limit": 3})):
        out = tmp_path / "results" / folder
        res = evaluate(name, data, out=out, **kw)
        update_leaderboard(board, leaderboard_row(res.record))
        runs.append(out)
    return {"data": data, "board": board, "results": runs}


def check_shared_frames(path, size=None) -> None:
    """Every tuple of a view with ``shared_frames`` against the same tuple of a plain view:
    the same arrays to the bit; the frame's clear image and depth one read-only pair for all
    its draws, the draw's own arrays writable and its own; read out of order too."""
    from hazebench import open_dataset

    ds = open_dataset(path)
    own, shared = ds.split("test", size=size), ds.split("test", size=size, shared_frames=True)
    samples = [shared[i] for i in range(len(shared))]
    for i, s in enumerate(samples):
        o = own[i]
        for name in ("hazy", "clear", "depth", "transmission"):
            a, b = getattr(s, name), getattr(o, name)
            assert a.dtype == b.dtype and a.shape == b.shape
            np.testing.assert_array_equal(a, b)
        assert not (s.clear.flags.writeable or s.depth.flags.writeable)
        assert s.hazy.flags.writeable and s.transmission.flags.writeable
        assert o.clear.flags.writeable and o.depth.flags.writeable
    frames = [s.frame for s in samples]
    assert len(set(frames)) < len(frames)  # the test needs frames with several draws
    for a, b in zip(samples, samples[1:]):
        same = a.frame == b.frame
        assert np.shares_memory(a.clear, b.clear) == same and np.shares_memory(a.depth, b.depth) == same
        assert not np.shares_memory(a.hazy, b.hazy) and not np.shares_memory(a.transmission, b.transmission)
    assert not np.shares_memory(own[0].clear, own[1].clear) and not np.shares_memory(own[0].depth, own[1].depth)
    with pytest.raises(ValueError, match="read-only"):
        samples[0].clear[0, 0, 0] = 0.5
    with pytest.raises(ValueError, match="read-only"):
        samples[0].depth[0, 0] = 1.0
    np.testing.assert_array_equal(shared[0].clear, own[0].clear)  # nothing changed, read again
    last = len(shared) - 1  # backwards, with the frame read in between: each its own frame's
    for i in (last, 0, last, 1):
        shared.frame(0)
        s, o = shared[i], own[i]
        np.testing.assert_array_equal(s.clear, o.clear)
        np.testing.assert_array_equal(s.depth, o.depth)
