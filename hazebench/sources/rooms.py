"""Built-in procedural rooms with exact metric depth: the default source, no download needed.

Each frame is a furnished room seen from near one of its walls, as NYU-Depth V2's frames are:
bookshelves full of books, cabinets, desks with monitors, tables with chairs and objects,
sofas, beds, plants, bins, rugs, posters and pictures, doors, skirting, windows and lamps that
are the brightest things in view. Every object is an axis-aligned box with a material: one of
a set of colour textures with natural-image statistics (1/f fractal noise, wood grain, planks,
tiles with grout, carpet, woven stripes and checks, book spines, paintings, leaves, drawers),
a tint and a scale. Light comes from a ceiling lamp, with shadows cast by the furniture (shadow
rays to the lamp, traced at a quarter of the resolution and blended up into soft shadows), an
ambient term that darkens the room's corners, vignetting, and a camera response: auto
exposure, display gamma, a black level, sensor noise and a slight optical blur. The camera is
a pinhole with the NYU Kinect's colour intrinsics (fx 518.86, fy 519.47, cx 325.58, cy 253.74
at 640 x 480, scaled for other sizes). Depth is the camera z-distance of the first surface
each pixel's ray meets, as Kinect depth is, so it is exact: the renderer casts rays
(vectorised numpy), it does not rasterise; the blur and noise touch the colours only.

Frame ``i`` is a pure function of ``(seed, i)``. Rendering one 640 x 480 frame on one core
costs 1.25-1.5 times one 512 x 512 colour SSIM: 40-58 ms on our shared 2-core machines,
whose speed drifts with their load (``benchmarks/rooms.py`` prints both). Shading runs in
bands of rows that stay in the cache; whole-frame scratch maps are kept between frames.
:data:`RENDERER_VERSION` changes whenever the pictures would; ``tests/test_sources.py`` pins
pixels of each version. Version 2 replaced version 1 (smooth, bright, untextured rooms under
which doing nothing won the dehazing leaderboard; see ``docs/realism.md``); version 1 is not
kept: its frames live on only in datasets made with the ``rooms`` protocol v1. Version 3 draws
version 2's rooms and renders them to the same bytes on every machine: version 2's frames
depended on the SIMD paths OpenCV and NumPy took on the CPU at hand.

The same bytes everywhere: every step that feeds a pixel is integer arithmetic, IEEE float32
or float64 arithmetic with one rounding per operation in a fixed order (NumPy's elementwise
``+ - * /`` and ``sqrt``, and its pairwise sums, whose order does not depend on the SIMD
path), or a lookup or masked copy (``cv2.LUT``, ``cv2.copyTo``, ``cv2.split`` and ``merge``,
``cv2.multiply`` of an 8-bit texel by a float32, one exact conversion and one rounding). The
camera's angles use a Taylor series of our own, not libm's ``sin`` and ``cos``; the lamp's
light is blended up by our bilinear code, not ``cv2.resize``; the optical blur is an integer
3 x 3 Gaussian, not ``cv2.GaussianBlur``. The texture atlas (FFTs, sines and powers, once per
process) and the sensor noise are computed in float64 and only then rounded to 8 bits or to
float32: a last-bit difference moves a value only if it lies within about 1e-13 of a rounding
boundary (float32: once in 2^29 values). ``tests/test_same_world.py`` renders frames in a
process that plays a machine without AVX, AVX2, FMA and AVX-512 (OpenCV, NumPy, glibc and
libjpeg-turbo alike) and compares every byte.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from typing import Any

import cv2
import numpy as np

from hazebench.sources.base import Frame, Source, SourceError

__all__ = ["RoomsSource", "RoomScene", "Material", "room_scene", "render_room", "camera_intrinsics",
           "RENDERER_VERSION", "NYU_INTRINSICS"]

RENDERER_VERSION = 3
# the version whose random draws (scenes, textures, sensor noise) the renderer makes: version 3
# draws version 2's rooms and renders them with arithmetic that rounds alike on every CPU
_DRAWS_VERSION = 2
NYU_INTRINSICS = (518.86, 519.47, 325.58, 253.74)  # fx, fy, cx, cy at 640 x 480
_TEX_BITS = 8
_TEX = 1 << _TEX_BITS  # texture tile size in texels
_SHADOW_STEP = 4  # shadow rays are traced on every 4th pixel in each direction
_MAX_BOXES = 200  # surface ids are uint8: 6 room planes, the boxes and their front faces


class RoomsSource(Source):
    """An endless, deterministic stream of rendered rooms.

    Parameters
    ----------
    seed : int
        Scene seed; frame ``i`` is rendered from ``(seed, i)``.
    size : (int, int)
        ``(height, width)`` in pixels (NYU-like 480 x 640 by default).
    n_frames : int
        How many frames the source claims to hold (indices beyond raise).
    """

    kind = "rooms"
    default_protocol = "rooms"

    @classmethod
    def from_protocol(cls, protocol, **_) -> RoomsSource:
        """The rooms the protocol's ``[rooms]`` table draws (its seed and size)."""
        if protocol.rooms is None:
            raise SourceError(f"protocol {protocol.name!r} has no [rooms] table to draw rooms from: name a protocol "
                              "of the rooms source (hazebench protocols list)")
        return cls(seed=protocol.rooms.seed, size=protocol.rooms.size)

    def __init__(self, seed: int = 1, size: tuple[int, int] = (480, 640), n_frames: int = 1_000_000):
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise SourceError(f"rooms seed must be an integer >= 0, got {seed!r}")
        h, w = size
        if h < 16 or w < 16:
            raise SourceError(f"rooms size must be at least 16 x 16 pixels, got {size!r}")
        self.seed, self.size, self._n = seed, (int(h), int(w)), int(n_frames)

    def __len__(self) -> int:
        return self._n

    def read(self, index: int) -> Frame:
        index = self._check_index(index)
        rgb, depth = render_room(self.seed, index, self.size)
        return Frame(index=index, name=f"room{index:06d}", rgb=rgb, depth=depth)

    def frame_size(self, index: int) -> tuple[int, int]:
        self._check_index(index)
        return self.size

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "seed": self.seed, "size": list(self.size), "renderer_version": RENDERER_VERSION}


def camera_intrinsics(size: tuple[int, int]) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) in pixels for an image of ``size = (height, width)``: NYU's, scaled."""
    h, w = size
    fx, fy, cx, cy = NYU_INTRINSICS
    return fx * w / 640.0, fy * h / 480.0, cx * w / 640.0, cy * h / 480.0


def _sin_cos(x: float) -> tuple[float, float]:
    """sin and cos of an angle |x| <= 1 radian by their Taylor series in Python floats: exactly
    rounded operations in a fixed order, so the same bits on every machine (libm's sin and cos
    pick FMA or other code paths by CPU)."""
    if not -1.0 <= x <= 1.0:
        raise ValueError(f"camera angles stay within 1 radian, got {x!r}")
    x2 = x * x
    s = c = 0.0
    # nested (Horner) from the 12th term in: x (1 - x^2/(2 3) (1 - x^2/(4 5) (...))), the
    # terms beyond below 1e-30; within 2e-16 of libm's values
    for k in range(12, 0, -1):
        s = x2 / ((2 * k) * (2 * k + 1)) * (1.0 - s)
        c = x2 / ((2 * k - 1) * (2 * k)) * (1.0 - c)
    return x * (1.0 - s), 1.0 - c


def _matmul3(a, b) -> list[list[float]]:
    """3 x 3 product in Python floats, each entry summed left to right (BLAS kernels differ by CPU)."""
    return [[a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)] for i in range(3)]


def _rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """World-from-camera rotation. Camera axes: x right, y down, z forward; world: y up."""
    sy, cy = _sin_cos(yaw)
    sp, cp = _sin_cos(pitch)
    sr, cr = _sin_cos(roll)
    flip = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]  # camera y down -> world y up
    r_roll = [[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]]
    r_pitch = [[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]]
    r_yaw = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]]
    return np.array(_matmul3(_matmul3(_matmul3(r_yaw, r_pitch), flip), r_roll))


# -- textures ----------------------------------------------------------------------------------
# Each is a tileable T x T RGB albedo pattern in [0, 1], indexed [v, u] with v = 0 at the bottom
# (u runs along a wall or a floor's x, v up a wall or along a floor's z), packed as RGBA8 in one
# uint32 per texel so a pixel's texel is one gather.

_TEXTURE_NAMES = ("paint", "planks", "wood", "tiles", "carpet", "stripes", "checks", "books", "art",
                  "photo", "window", "screen", "leaves", "cabinet", "plain", "door")
_T = {name: i for i, name in enumerate(_TEXTURE_NAMES)}
_texture_cache: dict[int, np.ndarray] = {}


def _texture_atlas() -> np.ndarray:
    """The textures, flat uint32 (n * T * T,), built once per process from a fixed seed (frames
    differ by tints, scales, offsets and geometry)."""
    if RENDERER_VERSION not in _texture_cache:
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([_DRAWS_VERSION, 0xC0FFEE])))
        tex = _textures(rng)
        stack = np.stack([tex[n] for n in _TEXTURE_NAMES])  # (n, T, T, 3) float
        rgba = np.zeros(stack.shape[:3] + (4,), np.uint8)
        # float64 to 8 bits: the FFTs, sines and powers of _textures may differ in their last bits
        # from one CPU to another (NumPy's SIMD paths), which moves a texel only if its value
        # lies within about 1e-13 of a rounding boundary (tests/test_same_world.py compares)
        rgba[..., :3] = np.rint(np.clip(stack, 0.0, 1.0) * 255)
        _texture_cache[RENDERER_VERSION] = np.ascontiguousarray(rgba).view(np.uint32).reshape(-1)
    return _texture_cache[RENDERER_VERSION]


def _fractal(rng: np.random.Generator, alpha: float = 1.0, shape=(_TEX, _TEX), fmin: float = 1.0,
             stretch: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """Tileable noise with a 1 / f^alpha amplitude spectrum (natural images: alpha about 1),
    zero mean, unit standard deviation; ``stretch`` elongates it along (v, u)."""
    fv = np.fft.fftfreq(shape[0]) * shape[0] * stretch[0]
    fu = np.fft.fftfreq(shape[1]) * shape[1] * stretch[1]
    r = np.hypot(fv[:, None], fu[None, :])
    amp = np.where(r >= fmin, np.maximum(r, 1e-9) ** -alpha, 0.0)
    spec = np.fft.fft2(rng.standard_normal(shape)) * amp
    out = np.fft.ifft2(spec).real
    return out / out.std()


def _grey(x: np.ndarray) -> np.ndarray:
    return np.repeat(x[..., None], 3, axis=2)


def _framed(img: np.ndarray, border: int, colour, mat: int = 0, mat_colour=(0.8, 0.8, 0.78)) -> np.ndarray:
    out = img.copy()
    if mat:
        out[: border + mat], out[-border - mat:], out[:, : border + mat], out[:, -border - mat:] = (mat_colour,) * 4
    out[:border], out[-border:], out[:, :border], out[:, -border:] = (colour,) * 4
    return out


# colours of book spines, fabrics and objects: many dark, many saturated (linear albedo)
_VIVID = np.array([
    [0.55, 0.05, 0.04], [0.05, 0.12, 0.45], [0.06, 0.30, 0.08], [0.65, 0.45, 0.03], [0.02, 0.02, 0.02],
    [0.70, 0.68, 0.62], [0.30, 0.05, 0.30], [0.60, 0.20, 0.02], [0.03, 0.25, 0.35], [0.25, 0.04, 0.03],
    [0.10, 0.08, 0.06], [0.45, 0.45, 0.45], [0.02, 0.05, 0.15], [0.70, 0.60, 0.35], [0.50, 0.02, 0.15],
])


def _textures(rng: np.random.Generator) -> dict[str, np.ndarray]:
    T = _TEX
    vv, uu = np.mgrid[0:T, 0:T]
    tex = {}
    tex["paint"] = _grey(np.clip(0.85 + 0.035 * _fractal(rng, 1.3) + 0.02 * _fractal(rng, 0.3), 0, 1))

    def grain(contrast, rings):
        warp = _fractal(rng, 1.5, fmin=1)
        fibre = _fractal(rng, 0.8, stretch=(1.0, 0.08))
        g = 0.5 + 0.5 * np.sin(2 * np.pi * (vv / T * rings + 0.6 * warp))
        return 0.78 + contrast * (g ** 3 - 0.3) + 0.06 * fibre

    planks = grain(0.30, 9)
    plank = vv // 32  # 8 planks per tile (12.5 cm at the floor's 256 texels per metre)
    planks = planks * rng.uniform(0.7, 1.15, T // 32)[plank]
    joints = rng.integers(0, T, T // 32)[plank]
    planks[(vv % 32 < 2) | (np.abs(uu - joints) < 2)] = 0.18
    tex["planks"] = _grey(np.clip(planks, 0, 1)) * [1.0, 0.93, 0.85]
    tex["wood"] = _grey(np.clip(grain(0.40, 6), 0, 1)) * [1.0, 0.92, 0.82]

    tile_id = (vv // 64) * 4 + uu // 64
    tiles = rng.uniform(0.8, 1.0, 16)[tile_id] + 0.03 * _fractal(rng, 1.0)
    tiles[(vv % 64 < 3) | (uu % 64 < 3)] = 0.35
    tex["tiles"] = _grey(np.clip(tiles, 0, 1))

    carpet = 0.7 + 0.12 * _fractal(rng, 1.0) + 0.12 * rng.standard_normal((T, T))
    tex["carpet"] = _grey(np.clip(carpet, 0, 1))

    weave = 1.0 + 0.07 * np.where((uu + vv) % 4 < 2, 1, -1) + 0.05 * _fractal(rng, 0.5)
    widths = np.cumsum(rng.integers(6, 28, 40))
    band = np.searchsorted(widths, uu % T) % 4
    tones = np.array([[1.0, 1.0, 1.0], [0.35, 0.35, 0.35], [0.9, 0.6, 0.3], [0.3, 0.5, 0.9]])
    tex["stripes"] = np.clip(tones[band] * 0.8 * weave[..., None], 0, 1)
    check = ((uu // 32 + vv // 32) % 2) * 0.45 + 0.35 + 0.25 * ((uu % 32 < 4) | (vv % 32 < 4))
    tex["checks"] = np.clip(_grey(check * weave) * [1.0, 0.9, 0.85], 0, 1)

    # book spines: one shelf row per tile height, a board at the bottom, dark space above
    books = np.empty((T, T, 3))
    books[:] = 0.015  # the back of the shelf
    board = 18
    books[:board] = 0.45 * np.array([1.0, 0.85, 0.65]) * (1 + 0.08 * _fractal(rng, 1.0)[:board, :, None])
    u = 0
    while u < T:
        bw = int(rng.integers(5, 18))
        if rng.random() < 0.08:  # a gap
            u += bw
            continue
        top = board + int(rng.uniform(0.45, 0.92) * (T - board))
        colour = _VIVID[rng.integers(len(_VIVID))] * rng.uniform(0.6, 1.2)
        shading = 0.85 + 0.3 * np.sin(np.linspace(0.3, 2.8, min(bw, T - u)))
        spine = np.clip(colour[None, None, :] * shading[None, :, None], 0, 1)
        books[board:top, u: u + bw] = spine
        for _ in range(int(rng.integers(0, 3))):  # title labels
            y0 = int(rng.integers(board + 10, max(board + 12, top - 10)))
            books[y0: y0 + int(rng.integers(3, 9)), u + 1: u + bw - 1] = rng.uniform(0.6, 0.9)
        u += bw
    books[board: board + 3] = 0.03  # shadow along the board
    tex["books"] = np.clip(books * (1 + 0.04 * _fractal(rng, 0.5)[..., None]), 0, 1)

    art = np.empty((T, T, 3))
    art[:] = _VIVID[rng.integers(len(_VIVID))] * 0.8 + 0.1
    for _ in range(14):
        cy, cx, ry, rx = rng.uniform(0, T), rng.uniform(0, T), rng.uniform(8, 70), rng.uniform(8, 70)
        mask = ((vv - cy) / ry) ** 2 + ((uu - cx) / rx) ** 2 < 1
        art[mask] = _VIVID[rng.integers(len(_VIVID))]
    art = _blur64(art, 1.5) * (1 + 0.15 * _fractal(rng, 1.0))[..., None]
    tex["art"] = np.clip(_framed(art, 8, (0.03, 0.025, 0.02), 12), 0, 1)

    horizon = T * 0.45 + 18 * _fractal(rng, 1.5, shape=(1, T))[0]
    sky = np.array([0.35, 0.5, 0.8]) * (0.7 + 0.3 * (vv / T))[..., None]
    ground = np.array([0.12, 0.22, 0.06]) * (1 + 0.5 * _fractal(rng, 1.0))[..., None]
    photo = np.where((vv < horizon[None, :])[..., None], ground, sky)
    tex["photo"] = np.clip(_framed(photo, 6, (0.6, 0.6, 0.58)), 0, 1)

    # a window: bright sky over trees and buildings, white frame and glazing bars
    trees = vv < T * 0.35 + 30 * _fractal(rng, 1.8, shape=(1, T))[0][None, :]
    window = np.array([0.85, 0.92, 1.0]) * (0.9 + 0.1 * vv / T)[..., None]
    foliage = np.array([0.12, 0.2, 0.08]) * (1 + 0.6 * _fractal(rng, 1.0))[..., None]
    window = np.where(trees[..., None], foliage, window)
    window[(np.abs(uu - T // 2) < 4) | (np.abs(vv - T // 2) < 4)] = 0.7
    tex["window"] = np.clip(_framed(window, 10, (0.75, 0.75, 0.73)), 0, 1)

    screen = 0.02 + 0.04 * np.clip((uu + vv) / (2 * T) - 0.3, 0, 1) + 0.004 * _fractal(rng, 1.0)
    tex["screen"] = np.clip(_framed(_grey(screen), 8, (0.01, 0.01, 0.01)), 0, 1)

    leaf = _fractal(rng, 1.1)
    veins = _fractal(rng, 0.7)
    leaves = np.where((leaf > -0.2)[..., None], np.array([0.08, 0.3, 0.05]) * (1 + 0.35 * veins)[..., None],
                      np.array([0.005, 0.02, 0.005]))
    tex["leaves"] = np.clip(leaves, 0, 1)

    cabinet = 0.85 + 0.06 * _fractal(rng, 1.0)
    cabinet[(vv % 64 < 3) | (uu % 128 < 3)] = 0.12
    handle = (np.abs(vv % 64 - 40) < 3) & (np.abs(uu % 128 - 64) < 14)
    cabinet[handle] = 0.06
    tex["cabinet"] = _grey(np.clip(cabinet, 0, 1))
    tex["plain"] = _grey(np.clip(0.9 + 0.04 * _fractal(rng, 1.0), 0, 1))

    door = grain(0.3, 4).T * 0.95
    panel = ((np.abs(uu - T / 2) < T * 0.36) & (((vv % (T // 2)) > 20) & ((vv % (T // 2)) < T // 2 - 20)))
    edge = panel & ~((np.abs(uu - T / 2) < T * 0.36 - 4) & (((vv % (T // 2)) > 24) & ((vv % (T // 2)) < T // 2 - 24)))
    door[edge] *= 0.45
    tex["door"] = _grey(np.clip(door, 0, 1)) * [1.0, 0.9, 0.78]
    return tex


def _blur64(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of an (H, W, 3) float64 image, 2 ceil(3 sigma) + 1 taps, mirrored borders
    (OpenCV's reflect-101), the taps added in a fixed order: float64 multiplies and adds, the
    same bits everywhere (OpenCV's float filters take a SIMD path of the CPU's)."""
    r = int(math.ceil(3 * sigma))
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-(x * x) / (2 * sigma * sigma))
    k /= k.sum()
    k = (k + k[::-1]) / 2  # symmetric to the last bit
    for axis in (0, 1):
        n = img.shape[axis]
        idx = np.arange(-r, n + r)
        idx = np.abs(idx)
        idx = np.where(idx > n - 1, 2 * (n - 1) - idx, idx)
        padded = np.take(img, idx, axis=axis)
        out = np.zeros_like(img)
        for j in range(2 * r + 1):
            out += k[j] * np.take(padded, np.arange(j, j + n), axis=axis)
        img = out
    return img


# -- scenes ------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Material:
    """How a surface looks: texture ``texture`` (a name of :data:`_TEXTURE_NAMES`) scaled by
    ``texels_per_metre`` along its two in-plane axes and shifted by ``offset`` texels, times the
    linear RGB albedo ``tint``; ``emission`` > 0 makes it a light source of that radiance
    (windows, lamp shades), lit by nothing."""

    texture: str
    tint: tuple[float, float, float]
    texels_per_metre: tuple[float, float] = (256.0, 256.0)
    offset: tuple[float, float] = (0.0, 0.0)
    emission: float = 0.0


@dataclasses.dataclass(frozen=True)
class RoomScene:
    """One room, in metres: the room is the box [0, room_size] (y up), the camera sits at
    ``camera`` with world-from-camera rotation ``rotation`` (camera x right, y down, z forward),
    ``boxes`` are the objects as (low corner, high corner) pairs. ``materials`` holds the
    looks of the six room planes (x = 0 wall, x = max wall, floor, ceiling, z = 0 wall, z = max
    wall), of each box, then of the boxes' front faces: ``fronts`` holds (box, axis, material
    index) for boxes whose face normal to ``axis`` looks otherwise (a shelf's books, a
    monitor's screen); ``casters`` the indices of the boxes that cast shadows. ``lamp``
    and ``lamp_power`` are the ceiling light, ``ambient`` the indirect light, ``light_colour``
    its tint; ``exposure`` (mean linear radiance after auto exposure), ``black_level`` and
    ``noise`` (standard deviation in display units) describe the camera."""

    room_size: tuple[float, float, float]
    camera: tuple[float, float, float]
    rotation: np.ndarray
    boxes: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...]
    materials: tuple[Material, ...]
    casters: tuple[int, ...]
    fronts: tuple[tuple[int, int, int], ...]
    lamp: tuple[float, float, float]
    lamp_power: float
    ambient: float
    light_colour: tuple[float, float, float]
    exposure: float
    black_level: float
    noise: float
    noise_offset: tuple[int, int]


_WALL_PAINTS = np.array([
    [0.75, 0.74, 0.70], [0.62, 0.55, 0.42], [0.48, 0.48, 0.47], [0.42, 0.52, 0.62], [0.47, 0.57, 0.40],
    [0.72, 0.58, 0.28], [0.70, 0.50, 0.38], [0.16, 0.22, 0.32], [0.42, 0.18, 0.12], [0.80, 0.80, 0.80],
])
_WOODS = np.array([[0.10, 0.05, 0.025], [0.40, 0.24, 0.11], [0.60, 0.46, 0.30], [0.22, 0.11, 0.05]])
# the palettes :meth:`_Builder.colour` draws from, as lists of (r, g, b) lists (what ``tolist`` gives)
_WOOD_RGB, _VIVID_RGB, _PAINT_RGB = _WOODS.tolist(), _VIVID.tolist(), _WALL_PAINTS.tolist()
_POT_RGB = [[0.45, 0.18, 0.08], [0.05, 0.05, 0.05], [0.7, 0.7, 0.68]]
_CHAIR_RGB = np.concatenate([_WOODS, _VIVID[[0, 1, 4, 10]]]).tolist()
_SKIRTING_RGB = [[0.75, 0.75, 0.72], [0.05, 0.04, 0.03], [0.3, 0.2, 0.1]]
_FLOOR_RGB = [[0.5, 0.48, 0.44], [0.3, 0.28, 0.25], [0.15, 0.15, 0.18], [0.45, 0.3, 0.2], [0.2, 0.25, 0.4]]


class _Builder:
    """Collects boxes and materials; ``local`` places a box given in a wall's frame (x along the
    wall, z out of it into the room, y up)."""

    def __init__(self, rng: np.random.Generator, room: list[float]):
        self.rng, self.room = rng, room
        self._room_hi = [r - 1e-3 for r in room]
        self.boxes: list[tuple[list[float], list[float]]] = []
        self.materials: list[Material] = []
        self.casters: list[int] = []
        self.fronts: dict[int, tuple[int, Material]] = {}  # box -> (axis, material of its face on that axis)

    def add(self, lo, hi, material: Material, casts: bool = True, front: tuple[int, Material] | None = None) -> None:
        # lo = max(0.0, min(lo, hi)), hi = min(room - 1e-3, max(new lo, hi)) per axis, written
        # out: the builtins' picks (min(a, b) is b only where b < a, max(a, b) b only where b > a)
        (a0, a1, a2), (b0, b1, b2) = lo, hi
        r0, r1, r2 = self._room_hi
        m0, m1, m2 = (b0 if b0 < a0 else a0), (b1 if b1 < a1 else a1), (b2 if b2 < a2 else a2)
        l0, l1, l2 = (m0 if m0 > 0.0 else 0.0), (m1 if m1 > 0.0 else 0.0), (m2 if m2 > 0.0 else 0.0)
        m0, m1, m2 = (b0 if b0 > l0 else l0), (b1 if b1 > l1 else l1), (b2 if b2 > l2 else l2)
        h0, h1, h2 = (m0 if m0 < r0 else r0), (m1 if m1 < r1 else r1), (m2 if m2 < r2 else r2)
        if h0 - l0 <= 1e-3 or h1 - l1 <= 1e-3 or h2 - l2 <= 1e-3:
            return
        lo, hi = [l0, l1, l2], [h0, h1, h2]
        if casts:
            self.casters.append(len(self.boxes))
        if front is not None:
            self.fronts[len(self.boxes)] = front
        self.boxes.append((lo, hi))
        self.materials.append(material)

    def local(self, wall: str, start: float, lo, hi, material: Material, casts: bool = True,
              front: Material | None = None) -> None:
        """Box ``lo``..``hi`` in wall coordinates, the wall's own x starting at ``start``;
        ``front`` is the look of its face towards the room, if it differs (books, screens)."""
        W, _, D = self.room
        (x0, y0, z0), (x1, y1, z1) = lo, hi
        face = None if front is None else (2 if wall == "far" else 0, front)
        if wall == "far":  # z = D, x along the wall
            self.add([start + x0, y0, D - z1], [start + x1, y1, D - z0], material, casts, face)
        elif wall == "left":  # x = 0, wall x runs along world z
            self.add([z0, y0, start + x0], [z1, y1, start + x1], material, casts, face)
        else:  # right: x = W
            self.add([W - z1, y0, start + x0], [W - z0, y1, start + x1], material, casts, face)

    def colour(self, palette: list[list[float]], jitter: float = 0.15) -> tuple[float, float, float]:
        c0, c1, c2 = palette[self.rng.integers(len(palette))]
        f = self.rng.uniform(1 - jitter, 1 + jitter)
        c0, c1, c2 = c0 * f, c1 * f, c2 * f  # then min(0.95, max(0.005, c)), written out
        c0, c1, c2 = (c0 if c0 > 0.005 else 0.005), (c1 if c1 > 0.005 else 0.005), (c2 if c2 > 0.005 else 0.005)
        return (c0 if c0 < 0.95 else 0.95), (c1 if c1 < 0.95 else 0.95), (c2 if c2 < 0.95 else 0.95)

    def mat(self, texture: str, tint, scale: float = 1.0, **kw) -> Material:
        """A material with a random offset, ``scale`` texture tiles per metre."""
        tpm = (256.0 * scale, 256.0 * scale)
        off = tuple(self.rng.uniform(0, _TEX, 2).tolist())  # drawn even where ``offset`` is given
        if kw:
            tpm = kw.pop("texels_per_metre", tpm)
            off = kw.pop("offset", off)
        t0, t1, t2 = tint
        return Material(texture, (float(t0), float(t1), float(t2)), tpm, off, **kw)

    def decal(self, wall: str, start: float, width: float, y0: float, height: float, texture: str, tint,
              emission: float = 0.0, thickness: float = 0.01) -> None:
        """A flat picture on a wall, its texture fitted to it exactly (posters, windows, doors)."""
        tpm = (_TEX / width, _TEX / height)  # along the wall both ways: start is the world x or z it starts at
        m = Material(texture, tuple(float(v) for v in tint), tpm, (-start * tpm[0], -y0 * tpm[1]), emission)
        self.local(wall, start, [0, y0, 0], [width, y0 + height, thickness], m, casts=False)


_WIDTHS = {"shelf": (0.7, 1.6), "cabinet": (0.6, 1.6), "desk": (1.0, 1.6), "sofa": (1.6, 2.3), "plant": (0.35, 0.6),
           "bin": (0.25, 0.4), "bed": (1.3, 1.8), "gap": (0.3, 1.0), "tv": (1.0, 1.6)}  # metres along the wall


def _furnish_wall(b: _Builder, wall: str, begin: float, end: float, kinds: list[str]) -> float:
    """Line up furniture along one wall between ``begin`` and ``end`` (wall coordinates);
    returns the deepest item's depth, so the middle of the room stays clear of it."""
    rng = b.rng
    x = begin + rng.uniform(0.0, 0.4)
    deepest = 0.0
    while x < end - 0.3:
        kind = kinds[int(rng.integers(len(kinds)))]
        width = rng.uniform(*_WIDTHS[kind])
        if x + width > end:
            width = end - x
            if width < 0.4:
                break
            kind = "cabinet" if kind in ("bed", "sofa", "desk", "tv") else kind
        deepest = max(deepest, _place(b, wall, x, width, kind))
        x += width + rng.uniform(0.02, 0.5)
    return deepest


def _place(b: _Builder, wall: str, x: float, width: float, kind: str) -> float:
    """One piece of furniture of ``kind`` against ``wall`` from ``x``; returns its depth."""
    rng = b.rng
    wood = b.mat("wood", b.colour(_WOOD_RGB, 0.2), rng.uniform(0.8, 1.6))
    if kind == "gap":
        return 0.0
    if kind == "shelf":
        h, d = rng.uniform(0.9, 2.1), rng.uniform(0.28, 0.4)
        row = rng.uniform(0.28, 0.38)
        books = Material("books", (0.9, 0.9, 0.9), (rng.uniform(200, 320), _TEX / row),
                         (float(rng.uniform(0, _TEX)), 0.0))
        b.local(wall, x, [0, 0, 0], [width, h, d], wood, front=books)
        return d
    if kind == "cabinet":
        h, d = rng.uniform(0.5, 1.1), rng.uniform(0.4, 0.6)
        tint = b.colour(_WOOD_RGB, 0.2) if rng.random() < 0.6 else b.colour(_VIVID_RGB, 0.1)
        b.local(wall, x, [0, 0, 0], [width, h, d], b.mat("cabinet", tint, rng.uniform(0.9, 1.3)))
        _clutter(b, wall, x, width, h, d)
        if rng.random() < 0.3:
            _monitor(b, wall, x + width * rng.uniform(0.2, 0.5), h, min(1.0, width * 0.6), 0.05)
        return d
    if kind == "tv":
        h, d = rng.uniform(0.4, 0.6), 0.45
        b.local(wall, x, [0, 0, 0], [width, h, d], b.mat("cabinet", b.colour(_WOOD_RGB, 0.2)))
        _monitor(b, wall, x + 0.1, h, width - 0.2, 0.1)
        return d
    if kind == "desk":
        h, d = rng.uniform(0.72, 0.78), rng.uniform(0.6, 0.8)
        _table(b, wall, x, width, h, d, wood)
        _monitor(b, wall, x + width * rng.uniform(0.2, 0.4), h, rng.uniform(0.45, 0.65), 0.1)
        _chair(b, wall, x + width * 0.5 - 0.23, d + rng.uniform(-0.15, 0.2))
        _clutter(b, wall, x + width * 0.6, width * 0.4, h, d)
        return d + 0.6
    if kind == "sofa":
        d = rng.uniform(0.8, 0.95)
        fabric = b.mat(["stripes", "checks", "carpet"][int(rng.integers(3))], b.colour(_VIVID_RGB, 0.2),
                       rng.uniform(2, 4))
        b.local(wall, x, [0, 0, 0], [width, 0.42, d], fabric)
        b.local(wall, x, [0, 0.42, 0], [width, 0.85, 0.22], fabric)
        for side in (0.0, width - 0.18):
            b.local(wall, x, [side, 0.42, 0.22], [side + 0.18, 0.62, d], fabric)
        cushion = b.mat("stripes", b.colour(_VIVID_RGB, 0.2), rng.uniform(3, 6))
        for _ in range(int(rng.integers(1, 4))):
            c = rng.uniform(0.2, width - 0.6)
            b.local(wall, x, [c, 0.42, 0.22], [c + 0.4, 0.8, 0.36], cushion)
        return d
    if kind == "bed":
        length = rng.uniform(1.9, 2.1)
        b.local(wall, x, [0, 0, 0], [width, 0.35, length], wood)
        duvet = b.mat(["checks", "stripes"][int(rng.integers(2))], b.colour(_VIVID_RGB, 0.2), rng.uniform(1.5, 3))
        b.local(wall, x, [0.02, 0.35, 0.3], [width - 0.02, 0.58, length + 0.03], duvet)
        b.local(wall, x, [0, 0, 0], [width, 1.0, 0.06], wood)  # headboard
        pillow = b.mat("plain", b.colour(_VIVID_RGB, 0.1))
        for p in (0.1, width / 2 + 0.05):
            b.local(wall, x, [p, 0.35, 0.08], [p + width / 2 - 0.15, 0.5, 0.45], pillow)
        return length
    if kind == "plant":
        pot = b.mat("plain", b.colour(_POT_RGB, 0.1))
        s = width
        b.local(wall, x, [0.05, 0, 0.05], [s - 0.05, 0.35, s - 0.05], pot)
        b.local(wall, x, [0, 0.35, 0], [s, 0.35 + rng.uniform(0.4, 1.2), s],
                b.mat("leaves", (1, 1, 1), rng.uniform(1.5, 3)))
        return s
    if kind == "bin":
        b.local(wall, x, [0, 0, 0.05], [width, rng.uniform(0.3, 0.5), 0.05 + width],
                b.mat("plain", b.colour(_VIVID_RGB, 0.1)))
        return width
    raise AssertionError(kind)


def _monitor(b: _Builder, wall: str, x: float, y: float, width: float, z: float) -> None:
    """A black screen standing at height ``y``, ``z`` metres from the wall."""
    rng = b.rng
    black = b.mat("plain", (0.02, 0.02, 0.02))
    b.local(wall, x + width / 2 - 0.05, [0, y, z + 0.02], [0.1, y + 0.12, z + 0.08], black)
    h = width * rng.uniform(0.55, 0.62)
    tpm = (_TEX / width, _TEX / h)
    screen = Material("screen", (1, 1, 1), tpm, (-x * tpm[0], -(y + 0.1) * tpm[1]))
    b.local(wall, x, [0, y + 0.1, z], [width, y + 0.1 + h, z + 0.04], black, front=screen)


def _clutter(b: _Builder, wall: str, x: float, width: float, y: float, depth: float) -> None:
    """Small objects on a surface at height ``y``: book stacks, boxes, bottles, cups."""
    rng = b.rng
    for _ in range(int(rng.integers(1, 6))):
        w, d, h = rng.uniform(0.06, 0.35), rng.uniform(0.06, 0.3), rng.uniform(0.04, 0.35)
        x0, z0 = rng.uniform(0, max(0.01, width - w)), rng.uniform(0.02, max(0.03, depth - d))
        tex = ["plain", "books", "stripes", "plain"][int(rng.integers(4))]
        b.local(wall, x, [x0, y, z0], [x0 + w, y + h, z0 + d], b.mat(tex, b.colour(_VIVID_RGB, 0.2), rng.uniform(1, 4)),
                casts=h > 0.15)


def _table(b: _Builder, wall: str, x: float, width: float, h: float, d: float, top: Material, z: float = 0.0) -> None:
    leg = 0.05
    b.local(wall, x, [0, h - 0.04, z], [width, h, z + d], top)
    for lx in (0.02, width - 0.02 - leg):
        for lz in (z + 0.02, z + d - 0.02 - leg):
            b.local(wall, x, [lx, 0, lz], [lx + leg, h - 0.04, lz + leg], top, casts=False)


def _chair(b: _Builder, wall: str, x: float, z: float, facing_wall: bool = True) -> None:
    rng = b.rng
    m = b.mat(["wood", "plain", "stripes"][int(rng.integers(3))],
              b.colour(_CHAIR_RGB, 0.2), rng.uniform(1.5, 3))
    s, h, leg = 0.46, 0.46, 0.035
    b.local(wall, x, [0, h - 0.05, z], [s, h, z + s], m)
    for lx in (0, s - leg):
        for lz in (z, z + s - leg):
            b.local(wall, x, [lx, 0, lz], [lx + leg, h - 0.05, lz + leg], m, casts=False)
    back_z = z + s - 0.04 if facing_wall else z
    b.local(wall, x, [0, h, back_z], [s, h + rng.uniform(0.35, 0.5), back_z + 0.04], m)


def _streams(seed: int, index: int) -> tuple[np.random.Generator, np.random.Generator]:
    geometry, looks = np.random.SeedSequence([_DRAWS_VERSION, seed, index]).spawn(2)
    return np.random.Generator(np.random.PCG64(geometry)), np.random.Generator(np.random.PCG64(looks))


def room_scene(seed: int, index: int) -> RoomScene:
    """Room ``index`` of scene seed ``seed``: what :func:`render_room` draws.

    The draws' order is part of the pictures: changing it needs a RENDERER_VERSION bump."""
    rng, looks = _streams(seed, index)
    W, H, D = rng.uniform(3.0, 6.0), rng.uniform(2.4, 3.0), rng.uniform(3.2, 7.0)
    room = [W, H, D]
    cam = [rng.uniform(0.3, 0.7) * W, rng.uniform(1.0, 1.6), rng.uniform(0.2, 0.9)]
    # camera y points down, so a positive pitch looks down, as a hand-held Kinect mostly does
    rot = _rotation(rng.uniform(-0.6, 0.6), rng.uniform(0.0, 0.4), rng.uniform(-0.04, 0.04))
    b = _Builder(rng, room)

    kinds = ["shelf", "shelf", "cabinet", "desk", "sofa", "plant", "bin", "bed", "tv", "gap"]
    depth_far = _furnish_wall(b, "far", 0.0, W, kinds)
    side_begin = cam[2] + rng.uniform(0.3, 1.0)
    side_end = D - min(depth_far, 1.0) - 0.05
    depth_left = _furnish_wall(b, "left", side_begin, side_end, kinds) if rng.random() < 0.8 else 0.0
    depth_right = _furnish_wall(b, "right", side_begin, side_end, kinds) if rng.random() < 0.8 else 0.0

    # wall pictures, windows and a door, drawn in front of whatever stands there
    for wall, length in (("far", W), ("left", D), ("right", D)):
        lo_x = 0.0 if wall == "far" else cam[2] + 0.5
        for _ in range(int(rng.integers(0, 4))):
            kind = rng.choice(["art", "photo", "window", "door"], p=[0.45, 0.2, 0.25, 0.1])
            if kind == "window":
                w, h = rng.uniform(0.8, 1.6), rng.uniform(0.9, 1.4)
                y0 = rng.uniform(0.8, max(0.81, H - h - 0.2))
            elif kind == "door":
                w, h, y0 = 0.9, min(2.05, H - 0.1), 0.0
            else:
                w, h = rng.uniform(0.3, 1.2), rng.uniform(0.3, 0.9)
                y0 = rng.uniform(1.0, max(1.01, H - h - 0.2))
            if length - w - lo_x < 0.1:
                continue
            x0 = rng.uniform(lo_x, length - w)
            if kind == "window":
                b.decal(wall, x0, w, y0, h, "window", (1, 1, 1), emission=float(rng.uniform(1.5, 4.0)))
            elif kind == "door":
                b.decal(wall, x0, w, y0, h, "door", b.colour(_WOOD_RGB, 0.2), thickness=0.03)
            else:
                b.decal(wall, x0, w, y0, h, str(kind), (1, 1, 1))
    skirting = b.mat("plain", b.colour(_SKIRTING_RGB, 0.05))
    for x0 in np.arange(0.0, W, 1.0):  # along the far wall, in pieces: a long box's screen rectangle is large
        b.local("far", float(x0), [0, 0, 0], [min(1.0, W - x0), 0.08, 0.015], skirting, casts=False)

    # the middle of the room: a table with chairs, over a rug
    mid_lo, mid_hi = max(depth_left, 0.3), W - max(depth_right, 0.3)
    z_lo, z_hi = cam[2] + 1.0, D - depth_far - 0.3
    if rng.random() < 0.7 and mid_hi - mid_lo > 1.4 and z_hi - z_lo > 1.2:
        tw, td = min(rng.uniform(0.8, 1.8), mid_hi - mid_lo - 0.8), min(rng.uniform(0.6, 1.0), z_hi - z_lo - 0.6)
        tx = rng.uniform(mid_lo + 0.4, max(mid_lo + 0.4, mid_hi - tw - 0.4))
        tz = rng.uniform(z_lo + 0.3, max(z_lo + 0.3, z_hi - td - 0.3))
        th = rng.uniform(0.45, 0.78)
        if rng.random() < 0.5:
            rug = b.mat(["checks", "stripes", "carpet"][int(rng.integers(3))], b.colour(_VIVID_RGB, 0.2),
                        rng.uniform(1, 2.5))
            b.add([tx - 0.5, 0.0, tz - 0.5], [tx + tw + 0.5, 0.01, tz + td + 0.5], rug, casts=False)
        top = b.mat("wood", b.colour(_WOOD_RGB, 0.2), rng.uniform(0.8, 1.5))
        b.add([tx, th - 0.04, tz], [tx + tw, th, tz + td], top)
        for lx in (tx + 0.03, tx + tw - 0.08):
            for lz in (tz + 0.03, tz + td - 0.08):
                b.add([lx, 0, lz], [lx + 0.05, th - 0.04, lz + 0.05], top, casts=False)
        for _ in range(int(rng.integers(1, 6))):
            w, d, h = rng.uniform(0.06, 0.3), rng.uniform(0.06, 0.3), rng.uniform(0.03, 0.3)
            ox, oz = rng.uniform(tx, tx + tw - w), rng.uniform(tz, tz + td - d)
            b.add([ox, th, oz], [ox + w, th + h, oz + d], b.mat("plain", b.colour(_VIVID_RGB, 0.2)), casts=h > 0.15)
        if th > 0.6:
            for cz in (tz - 0.35, tz + td - 0.1):
                if rng.random() < 0.7:
                    _chair_world(b, tx + rng.uniform(0, max(0.01, tw - 0.46)), cz, facing_far=cz < tz)

    # the light: a ceiling lamp with a glowing shade, sometimes a floor lamp too
    lamp = [rng.uniform(0.3, 0.7) * W, H - 0.35, rng.uniform(0.35, 0.75) * D]
    b.add([lamp[0] - 0.2, H - 0.3, lamp[2] - 0.2], [lamp[0] + 0.2, H - 0.1, lamp[2] + 0.2],
          Material("plain", (1.0, 0.95, 0.85), emission=float(rng.uniform(2.0, 5.0))), casts=False)
    if rng.random() < 0.3:
        corner_x = 0.25 if rng.random() < 0.5 else W - 0.25
        fz = D - max(depth_far, 0.3) - 0.3
        b.add([corner_x - 0.02, 0, fz - 0.02], [corner_x + 0.02, 1.45, fz + 0.02], b.mat("plain", (0.03, 0.03, 0.03)),
              False)
        b.add([corner_x - 0.18, 1.45, fz - 0.18], [corner_x + 0.18, 1.75, fz + 0.18],
              Material("plain", (1.0, 0.9, 0.7), emission=float(rng.uniform(1.5, 3.0))), casts=False)

    # keep the camera out of (and not glued to) any box
    c0, c1, c2 = cam
    keep = [k for k, (lo, hi) in enumerate(b.boxes)
            if not (lo[0] - 0.35 < c0 < hi[0] + 0.35 and lo[1] - 0.35 < c1 < hi[1] + 0.35
                    and lo[2] - 0.35 < c2 < hi[2] + 0.35)]
    keep = keep[:_MAX_BOXES]
    boxes = tuple((tuple(b.boxes[k][0]), tuple(b.boxes[k][1])) for k in keep)
    # only boxes of some size cast shadows (small clutter's would be a few pixels at most)
    cast = set()
    for k in b.casters:
        lo, hi = b.boxes[k]
        if (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]) > 0.02:  # math.prod's order
            cast.add(k)
    casters = tuple(i for i, k in enumerate(keep) if k in cast)
    front_of = [(i, b.fronts[k]) for i, k in enumerate(keep) if k in b.fronts]
    fronts = tuple((i, axis, 6 + len(keep) + j) for j, (i, (axis, _)) in enumerate(front_of))

    # room surfaces: walls (an accent wall now and then), floor, ceiling
    paint = b.colour(_PAINT_RGB, 0.1)
    accent = b.colour(_PAINT_RGB, 0.1) if rng.random() < 0.35 else paint
    floor_kind = rng.choice(["planks", "tiles", "carpet"], p=[0.5, 0.25, 0.25])
    floor_tint = b.colour(_WOOD_RGB, 0.2) if floor_kind == "planks" else b.colour(_FLOOR_RGB, 0.15)
    floor_scale = {"planks": 1.0, "tiles": rng.uniform(0.4, 1.0), "carpet": rng.uniform(2.0, 4.0)}[str(floor_kind)]
    ceiling = b.mat("paint", (0.8, 0.8, 0.78), 0.5)
    room_mats = (b.mat("paint", paint, 0.6), b.mat("paint", paint, 0.6),
                 b.mat(str(floor_kind), floor_tint, floor_scale), ceiling, b.mat("paint", paint, 0.6),
                 b.mat("paint", accent, 0.6))
    materials = room_mats + tuple(b.materials[k] for k in keep) + tuple(m for _, (_, m) in front_of)
    if len(materials) > 256:  # surface ids are uint8
        raise SourceError(f"rooms scene (seed {seed}, frame {index}) has {len(materials)} surfaces, more than 256")

    warm = looks.uniform(0.0, 1.0)  # tungsten to daylight
    light_colour = (1.0, 0.93 + 0.05 * warm, 0.78 + 0.2 * warm)
    return RoomScene(
        room_size=(W, H, D), camera=tuple(cam), rotation=rot, boxes=boxes, materials=materials, casters=casters,
        fronts=fronts,
        lamp=tuple(lamp), lamp_power=float(looks.uniform(3.0, 8.0)), ambient=float(looks.uniform(0.08, 0.2)),
        light_colour=tuple(float(c) for c in light_colour), exposure=float(looks.uniform(0.28, 0.48)),
        black_level=float(looks.uniform(0.01, 0.05)), noise=float(looks.uniform(0.004, 0.012)),
        noise_offset=tuple(int(x) for x in looks.integers(0, 32, 2)),
    )


def _chair_world(b: _Builder, x: float, z: float, facing_far: bool) -> None:
    """A chair in the middle of the room (world coordinates), its back away from the table."""
    W, _, D = b.room
    # the far wall's frame has wall z = D - world z: place it there
    wz = D - z - 0.46
    _chair(b, "far", x, wz, facing_wall=facing_far)


# -- rendering ---------------------------------------------------------------------------------


_BAND = 48  # rows shaded at a time: a band's float32 maps (120 kB each) stay in the L2 cache


# corner i of a box takes hi on the axes of its bits 4, 2, 1; the 12 edges join corners differing in one bit
_CORNER_BITS = np.array([[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)], bool)
_EDGES = np.array([(i, i ^ bit) for i in range(8) for bit in (1, 2, 4) if i < i ^ bit])


def _corners(boxes) -> np.ndarray:
    """(n, 8, 3) float64: the boxes' corners, corner i taking hi on the axes of its bits 4, 2, 1."""
    lo_hi = np.array(boxes, np.float64).reshape(-1, 2, 3)
    return np.where(_CORNER_BITS, lo_hi[:, 1:2, :], lo_hi[:, 0:1, :])


def _screen_windows(boxes, cam, rot, size) -> list[tuple[int, int, int, int]]:
    """The rows and columns of the screen each box can cover: the bounding rectangle of the
    projection of the part of the box in front of the camera's near plane (z = 0.05 m), whose
    vertices are the box's corners in front and the crossings of its edges with that plane;
    (0, 0, 0, 0) for a box wholly behind. All boxes at once, in float64, each value by the
    same operations as one box and one corner at a time would take."""
    if not boxes:
        return []
    h, w = size
    fx, fy, cx, cy = camera_intrinsics(size)
    r = rot.tolist()
    near = 0.05
    rel = _corners(boxes) - np.array(cam, np.float64)
    x, y, z = rel[..., 0], rel[..., 1], rel[..., 2]
    pts = np.stack([x * r[0][a] + y * r[1][a] + z * r[2][a] for a in range(3)], axis=-1)  # camera coordinates
    front = pts[..., 2] >= near
    pi, pj = pts[:, _EDGES[:, 0]], pts[:, _EDGES[:, 1]]
    zi, zj = pi[..., 2], pj[..., 2]
    crosses = (zi - near) * (zj - near) < 0  # the edge's ends lie either side of the plane
    with np.errstate(divide="ignore", invalid="ignore"):
        f = (near - zi) / (zj - zi)
        cand = np.concatenate([pts, pi + f[..., None] * (pj - pi)], axis=1)
        valid = np.concatenate([front, crosses], axis=1)
        px = cand[..., 0] / cand[..., 2] * fx + cx
        py = cand[..., 1] / cand[..., 2] * fy + cy
        # rows floor(min y) - 1 to ceil(max y) + 2, columns likewise, within the screen
        rect = np.stack([np.floor(np.where(valid, py, np.inf).min(axis=1)) - 1,
                         np.ceil(np.where(valid, py, -np.inf).max(axis=1)) + 2,
                         np.floor(np.where(valid, px, np.inf).min(axis=1)) - 1,
                         np.ceil(np.where(valid, px, -np.inf).max(axis=1)) + 2], axis=1)
    rect = np.clip(rect, 0, [h, h, w, w])
    rect[~valid.any(axis=1)] = 0
    return [tuple(win) for win in rect.astype(np.intp).tolist()]


def _rays(rot: np.ndarray, size: tuple[int, int]):
    """Ray directions with camera z = 1 (so a hit's parameter is its z-depth): component a of
    pixel (row, col)'s direction is rays[a][0][col] + rays[a][1][row] + rays[a][2]; with the
    (min, max) of the per-column term."""
    h, w = size
    fx, fy, cx, cy = camera_intrinsics(size)
    u = (np.arange(w, dtype=np.float32) + np.float32(0.5 - cx)) / np.float32(fx)
    v = (np.arange(h, dtype=np.float32) + np.float32(0.5 - cy)) / np.float32(fy)
    r = rot.tolist()
    out = []
    for a in range(3):
        ru = np.float32(r[a][0]) * u
        out.append((ru, np.float32(r[a][1]) * v, np.float32(r[a][2]), (float(ru.min()), float(ru.max()))))
    return out


def render_room(seed: int, index: int, size: tuple[int, int] = (480, 640)) -> tuple[np.ndarray, np.ndarray]:
    """Render room ``index`` of scene seed ``seed``: RGB uint8 (H, W, 3), depth float32 metres (H, W)."""
    return _render(seed, index, size, _BAND)


def _render(seed: int, index: int, size: tuple[int, int], band_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`render_room`, shading ``band_rows`` rows at a time.

    Every pixel's ray, hit and shading are computed on their own, and the steps that look at
    other pixels (the shadow map, the exposure, the blur) run on whole frames, so the pixels do
    not depend on ``band_rows``. Bands that keep the working maps in the cache are faster than
    whole-frame arrays (``benchmarks/rooms.py``).
    """
    scene = room_scene(seed, index)
    h, w = size
    cam, rot = scene.camera, scene.rotation
    ws = _workspace(size)
    rays = _rays(rot, size)
    d, inv = _directions(rays, ws["d"], ws["inv"])
    depth = np.empty((h, w), np.float32)
    windows = _screen_windows(scene.boxes, cam, rot, size)
    bands = [(r0, min(h, r0 + band_rows), 0, w) for r0 in range(0, h, band_rows)]
    surf, normal_axis = _cast(depth, d, inv, scene.room_size, cam, scene.boxes, windows, _window_signs(rays, windows),
                              scene.fronts, ws, band_rows, _window_signs(rays, bands))
    if not np.isfinite(depth.max()):  # max is inf or NaN where any value is
        raise SourceError(f"rooms renderer produced an infinite depth (seed {seed}, frame {index})")
    tables = _tables(scene)
    direct, ambient = _light_maps(scene, depth, d, surf, normal_axis, tables, ws["vignette"], ws["light"])
    texels = _texture_atlas()
    linear = ws["linear"]  # planes: every later step is per value
    glow_rows = _glow_rows(scene, tables, windows)
    for r0 in range(0, h, band_rows):
        r1 = min(h, r0 + band_rows)
        band = np.s_[r0: r1]
        _shade(linear[:, band], depth[band], [da[band] for da in d], surf[band], normal_axis[band], direct[band],
               ambient[band], scene, tables, texels, any(g0 < r1 and r0 < g1 for g0, g1 in glow_rows))
    return _camera_response(linear, scene, ws), depth


def _glow_rows(scene: RoomScene, tables: _Tables, windows) -> list[tuple[int, int]]:
    """The rows each light source (a surface with emission) may cover: its box's screen
    rectangle's; all rows for a room plane."""
    n_boxes = len(scene.boxes)
    box_of = {sid: k for k, _, sid in scene.fronts}
    rows = []
    for sid in np.flatnonzero(tables.emission > 0).tolist():
        if sid < 6:
            return [(0, 1 << 30)]
        r0, r1, c0, c1 = windows[sid - 6 if sid < 6 + n_boxes else box_of[sid]]
        if r0 < r1 and c0 < c1:
            rows.append((r0, r1))
    return rows


class _Workspaces(threading.local):
    """Whole-frame scratch maps kept per frame size, with the maps that depend on the size only
    (vignetting, the noise field): fresh multi-megabyte arrays for every frame cost more in page
    faults than the arithmetic done in them."""

    def __init__(self):
        self.by_size: dict[tuple[int, int], dict[str, Any]] = {}


_workspaces = _Workspaces()


def _workspace(size: tuple[int, int]) -> dict[str, Any]:
    if size not in _workspaces.by_size:
        h, w = size
        _workspaces.by_size.clear()  # one size at a time is the common case
        _workspaces.by_size[size] = {
            "d": [np.empty((h, w), np.float32) for _ in range(3)],
            "inv": [np.empty((h, w), np.float32) for _ in range(3)],
            "planes": [np.empty((h, w), np.float32) for _ in range(3)],
            "f32": [np.empty(h * w, np.float32) for _ in range(5)],
            "u8": [np.empty((h, w), np.uint8) for _ in range(4)],
            "bool": [np.empty((h, w), bool) for _ in range(6)],
            "light": [np.empty((h, w), np.float32) for _ in range(2)],
            "linear": np.empty((3, h, w), np.float32),
            "scratch": np.empty((3 * h, w), np.float32),
            "codes": [np.empty((3 * h, w), np.uint8) for _ in range(2)],
            "vignette": _vignette(size),
            "noise": _noise_field(size),
        }
    return _workspaces.by_size[size]


def _window_signs(rays, windows) -> list[tuple[int, int, int]]:
    """Per screen rectangle of ``windows`` and per axis, the sign every ray direction in it
    has (+1, -1), or 0 where they may differ. From the 1-d terms of :func:`_rays`, which are
    monotonic in the column and the row (a rotation's coefficient times an increasing
    coordinate), so their bounds over the rectangle are at its edges; with a margin far above
    float32 rounding, and above the 1e-7 that :func:`_directions` puts in for directions
    near 0. All rectangles at once, in float64."""
    if not windows:
        return []
    win = np.array(windows, np.intp).reshape(-1, 4)
    empty = (win[:, 0] >= win[:, 1]) | (win[:, 2] >= win[:, 3])
    r0, r1, c0, c1 = (np.where(empty, 0, win[:, i]) for i in range(4))
    r1, c1 = np.where(empty, 1, r1), np.where(empty, 1, c1)
    signs = []
    for ru, rv, rc, _ in rays:
        u0, u1 = ru[c0].astype(np.float64), ru[c1 - 1].astype(np.float64)
        v0, v1 = rv[r0].astype(np.float64), rv[r1 - 1].astype(np.float64)
        low = np.minimum(u0, u1) + np.minimum(v0, v1) + float(rc)
        high = np.maximum(u0, u1) + np.maximum(v0, v1) + float(rc)
        signs.append(np.where(empty, 0, np.where(low > 1e-5, 1, np.where(high < -1e-5, -1, 0))))
    return list(zip(*(a.tolist() for a in signs)))


def _directions(rays, out_d=None, out_inv=None):
    """Per-pixel ray directions and their reciprocals (rays kept off 1 / 0), into ``out_d``
    and ``out_inv`` (lists of three maps) when given."""
    d = []
    for a, (ru, rv, rc, (ru_min, ru_max)) in enumerate(rays):
        da = np.add(ru[None, :], rv[:, None], out=None if out_d is None else out_d[a])
        da += rc
        # keep rays off 1 / 0, only in the rectangle of rows and columns where a direction may
        # be near 0 on this axis: bounds from the 1-d terms, with a margin far above float32
        # rounding (a row's values lie between its 1-d term plus the column term's extremes,
        # a column's likewise)
        rc64, rv64, ru64 = float(rc), rv.astype(np.float64), ru.astype(np.float64)
        rows = np.flatnonzero((rv64 + (ru_min + rc64) < 1e-5) & (rv64 + (ru_max + rc64) > -1e-5))
        cols = np.flatnonzero((ru64 + (float(rv.min()) + rc64) < 1e-5) & (ru64 + (float(rv.max()) + rc64) > -1e-5))
        if len(rows) and len(cols):
            part = da[rows[0]: rows[-1] + 1, cols[0]: cols[-1] + 1]
            np.copyto(part, np.float32(1e-7), where=np.abs(part) < 1e-7)
        d.append(da)
    return d, [np.divide(np.float32(1.0), da, out=None if out_inv is None else out_inv[a]) for a, da in enumerate(d)]


def _cast(t_out, d, inv, room_hi, cam, boxes, windows, signs, fronts, ws, band_rows: int = _BAND,
          band_signs=None):
    """First hits of the rays: writes the z-depth into ``t_out``; returns the surface id (0-5
    room planes: x lo/hi walls, floor, ceiling, z lo/hi walls; 6 + k box k; then the boxes'
    front faces, ``fronts`` as in :class:`RoomScene`) and the hit plane's normal axis, as
    uint8 maps of the workspace ``ws`` (every map here is one of its buffers: no page faults).

    ``windows`` are the boxes' screen rectangles, ``signs`` the signs of the rays' directions
    there (:func:`_window_signs`): where a sign is known, the slab's near plane along that axis
    is known too, and the two products need no min and max (a product with a positive number
    keeps the order of its operands even after rounding, so the values are the same).
    ``band_signs`` are those signs for the bands of ``band_rows`` rows that the room's planes
    are worked out in (None: unknown)."""
    planes, f32, u8, b8 = ws["planes"], ws["f32"], ws["u8"], ws["bool"]
    h = t_out.shape[0]
    normal_axis, surf = u8[0], u8[1]
    t = t_out
    # Room: the ray starts inside, so it leaves through the nearest of the three far planes;
    # along each axis that is the plane ahead (the positive one of the two plane distances).
    # Band by band (the values do not depend on the bands), each band's maps still in the
    # cache for the next step; where a band's rays all run one way along an axis (``band_signs``,
    # as :func:`_window_signs`), the plane ahead is known: the product with the positive
    # distance (the two products have opposite signs, so the max is that one, bit for bit).
    hi_cam = [np.float32(room_hi[a] - cam[a]) for a in range(3)]
    lo_cam = [np.float32(-cam[a]) for a in range(3)]
    for k, r0 in enumerate(range(0, h, band_rows)):
        band = np.s_[r0: min(h, r0 + band_rows)]
        sign = (0, 0, 0) if band_signs is None else band_signs[k]
        tb = t[band]
        pl = [planes[a][band] for a in range(3)]
        for a in range(3):
            if sign[a]:
                np.multiply(inv[a][band], hi_cam[a] if sign[a] > 0 else lo_cam[a], out=pl[a])
            else:
                np.multiply(inv[a][band], hi_cam[a], out=pl[a])
                np.multiply(inv[a][band], lo_cam[a], out=tb)
                np.maximum(pl[a], tb, out=pl[a])
        np.minimum(pl[0], pl[1], out=tb)
        np.minimum(tb, pl[2], out=tb)
        on0, on1, other = b8[0][band], b8[1][band], b8[3][band]
        np.equal(pl[0], tb, out=on0)
        np.equal(pl[1], tb, out=on1)
        np.greater(on1, on0, out=on1)  # on1 and not on0 (bools: a > b is a and not b)
        np.logical_or(on0, on1, out=other)
        ahead = b8[2][band]
        if sign[2] > 0:  # d[2] > 0: ahead is "not other"
            np.logical_not(other, out=ahead)
        elif sign[2] < 0:
            ahead.fill(False)
        else:
            np.greater(d[2][band], 0, out=ahead)
            np.greater(ahead, other, out=ahead)  # the ray runs in +axis: the high wall of that axis
        for on, a in ((on0, 0), (on1, 1)):
            if sign[a] > 0:
                ahead |= on
            elif sign[a] == 0:
                np.greater(d[a][band], 0, out=other)
                other &= on
                ahead |= other
        na = normal_axis[band]
        na.fill(2)
        na -= on1.view(np.uint8)
        na -= on0.view(np.uint8)
        na -= on0.view(np.uint8)
        sb = np.add(na, na, out=surf[band])
        sb += ahead.view(np.uint8)

    # Boxes: slab test, only over the box's screen rectangle, in views of flat scratch buffers.
    # The hit plane's axis is the last axis whose entry is later than the ones before it:
    # max(2 later2, later1) as uint8 (later1, later2: the y and z entries are later); masked
    # writes go through cv2.copyTo (a mask's nonzero bytes; several times numpy's where=).
    front_of = {k: (axis, sid) for k, axis, sid in fronts}
    t_bits = t.view(np.uint32)
    f0, f1, f2, f3, f4 = f32
    u2, u3 = u8[2].reshape(-1), u8[3].reshape(-1)
    b3, b4, b5 = b8[3].reshape(-1), b8[4].reshape(-1), b8[5].reshape(-1)
    for k, ((lo, hi), (r0, r1, c0, c1), sign) in enumerate(zip(boxes, windows, signs)):
        if r0 >= r1 or c0 >= c1:
            continue
        win = np.s_[r0:r1, c0:c1]
        shape = (r1 - r0, c1 - c0)
        n = shape[0] * shape[1]
        tmin, tmax, t1, t2, near = (f0[:n].reshape(shape), f1[:n].reshape(shape), f2[:n].reshape(shape),
                                    f3[:n].reshape(shape), f4[:n].reshape(shape))
        axis, ids = u2[:n].reshape(shape), u3[:n].reshape(shape)
        later2, later, hit = b3[:n].reshape(shape), b4[:n].reshape(shape), b5[:n].reshape(shape)
        for a in range(3):
            ia = inv[a][win]
            lo_a, hi_a = np.float32(lo[a] - cam[a]), np.float32(hi[a] - cam[a])
            entry, leave = (tmin, tmax) if a == 0 else (near, t1)
            if sign[a]:  # the near plane is lo for rays running in +a, else hi
                np.multiply(ia, lo_a if sign[a] > 0 else hi_a, out=entry)
                np.multiply(ia, hi_a if sign[a] > 0 else lo_a, out=leave)
            else:
                np.multiply(ia, lo_a, out=t1)
                np.multiply(ia, hi_a, out=t2)
                np.minimum(t1, t2, out=entry)
                np.maximum(t1, t2, out=leave)
            if a == 0:
                continue
            np.minimum(tmax, t1, out=tmax)
            np.greater(near, tmin, out=later if a == 1 else later2)
            np.maximum(tmin, near, out=tmin)
        np.add(later2.view(np.uint8), later2.view(np.uint8), out=axis)
        np.maximum(axis, later.view(np.uint8), out=axis)
        # a hit: tmin <= tmax, 0 < tmin < t. Where tmin <= tmax, tmin is not 0 (nor -0): the
        # camera is at least 0.35 m off the box along some axis (:func:`room_scene`), and that
        # axis's two slab distances have one sign, so tmin > 0 there or tmax < 0. So
        # 0 < tmin < t is tmin < t compared as unsigned bit patterns (t > 0: a negative
        # tmin's pattern is above any positive float's)
        np.less_equal(tmin, tmax, out=hit)
        np.less(tmin.view(np.uint32), t_bits[win], out=later)
        hit &= later
        mask = hit.view(np.uint8)
        cv2.copyTo(tmin, mask, t[win])
        cv2.copyTo(axis, mask, normal_axis[win])
        if k in front_of:  # ids: the front's id on its axis, else the box's
            f_axis, f_id = front_of[k]
            np.equal(axis, f_axis, out=later)
            np.multiply(later.view(np.uint8), np.uint8(f_id - 6 - k), out=ids)
            ids += np.uint8(6 + k)
        else:
            ids.fill(6 + k)
        cv2.copyTo(ids, mask, surf[win])
    return surf, normal_axis


def _light_maps(scene: RoomScene, depth: np.ndarray, d, surf: np.ndarray, normal_axis: np.ndarray,
                tables: _Tables, vignette: np.ndarray, out: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The smooth parts of the light, worked out on every 4th pixel in each direction and
    blended up to full size, (H, W) float32 each, into ``out``: the lamp's light that reaches a
    pixel but for the cosine's numerator (shadow, fall-off, the lens's vignetting), and the
    indirect light (with the vignetting).

    Shadow rays from the hits to the lamp are tested against the boxes that cast shadows;
    blending the 0/1 result up softens the shadows' edges as a lamp of some size does. The
    indirect light is ``ambient`` times the occlusion of the room's corners and edges (it
    falls to 40 % at an edge: min(1, 0.4 + 2 e) at e metres from it, along both in-plane
    axes), halved in the furniture's shadow."""
    h, w = depth.shape
    sub = np.s_[_SHADOW_STEP // 2:: _SHADOW_STEP, _SHADOW_STEP // 2:: _SHADOW_STEP]
    cam, lamp = scene.camera, scene.lamp
    t = depth[sub] * np.float32(0.999)  # pulled a hair towards the camera: no surface shadows itself
    origin = [t * d[a][sub] + np.float32(cam[a]) for a in range(3)]
    inv_l = []
    to_lamp = []
    for a in range(3):
        ta = np.float32(lamp[a]) - origin[a]
        to_lamp.append(ta.copy())
        np.copyto(ta, np.float32(1e-7), where=np.abs(ta) < 1e-7)
        inv_l.append(np.float32(1.0) / ta)
    blocked = np.zeros(t.shape, bool)
    for k in scene.casters:
        lo, hi = scene.boxes[k]
        tmin = np.zeros(t.shape, np.float32)
        tmax = np.ones(t.shape, np.float32)  # the segment ends at the lamp
        for a in range(3):
            t1 = (np.float32(lo[a]) - origin[a]) * inv_l[a]
            t2 = (np.float32(hi[a]) - origin[a]) * inv_l[a]
            np.maximum(tmin, np.minimum(t1, t2), out=tmin)
            np.minimum(tmax, np.maximum(t1, t2, out=t1), out=tmax)
        blocked |= tmin < tmax
    lit = np.where(blocked, np.float32(0.0), np.float32(1.0))
    # the lamp's light at distance r falls off as 1 / (r^2 + 1) (a lamp of some size), and the
    # cosine's 1 / r: power cos / (r^2 + 1) = power (n . (lamp - p)) / (r (r^2 + 1)), whose
    # n . (lamp - p) is a constant of each face (:func:`_face_light`)
    r2 = to_lamp[0] * to_lamp[0]  # (not cv2.magnitude: its SIMD path may fuse the multiply-adds)
    r2 += to_lamp[1] * to_lamp[1]
    r2 += to_lamp[2] * to_lamp[2]
    r = np.sqrt(r2)
    direct = lit / (r * (r2 + np.float32(1.0)))

    s_surf, s_axis = surf[sub], normal_axis[sub]
    first = np.where(s_axis == 0, origin[2], origin[0])
    second = np.where(s_axis == 1, origin[2], origin[1])
    ambient = _edge_light(first, np.take(tables.extent_u, s_surf))
    ambient *= _edge_light(second, np.take(tables.extent_v, s_surf))
    ambient *= lit * np.float32(0.5 * scene.ambient) + np.float32(0.5 * scene.ambient)
    for m, dst in zip((direct, ambient), out):
        _upsample(m, _SHADOW_STEP, dst)
        dst *= vignette
    return out[0], out[1]


def _upsample(m: np.ndarray, step: int, out: np.ndarray) -> None:
    """Blend the samples ``m``, taken at pixels ``k step + step // 2`` along each axis, up to the
    whole ``out`` (H, W) float32: linear between neighbouring samples, constant beyond the
    outermost. The weights are multiples of 1 / step (exact in float32) and each value is
    ``a (1 - f) + b f`` in IEEE float32, rows then columns: the same bits on every machine,
    which cv2.resize does not promise (its SIMD paths round differently)."""
    h, w = out.shape

    def taps(n: int, n_samples: int):
        pos = (np.arange(n) - step // 2) / step  # float64, exact
        i0 = np.clip(np.floor(pos), 0, n_samples - 1).astype(np.intp)
        f = np.clip(pos - i0, 0.0, 1.0)
        f[i0 == n_samples - 1] = 0.0
        return i0, np.minimum(i0 + 1, n_samples - 1), f.astype(np.float32)

    c0, c1, fc = taps(w, m.shape[1])
    cols = np.take(m, c0, axis=1)
    cols *= np.float32(1.0) - fc
    part = np.take(m, c1, axis=1)
    part *= fc
    cols += part
    r0, r1, fr = taps(h, m.shape[0])
    np.take(cols, r0, axis=0, out=out)
    out *= (np.float32(1.0) - fr)[:, None]
    part = np.take(cols, r1, axis=0)
    part *= fr[:, None]
    out += part


def _vignette(size: tuple[int, int]) -> np.ndarray:
    """cos^4 falloff of a lens with the NYU camera's field of view, (H, W) float32."""
    h, w = size
    fx, fy, cx, cy = camera_intrinsics(size)
    x = (np.arange(w) + 0.5 - cx) / fx
    y = (np.arange(h) + 0.5 - cy) / fy
    r2 = x[None, :] ** 2 + y[:, None] ** 2
    return (1.0 / (1.0 + r2) ** 2).astype(np.float32)


@dataclasses.dataclass(frozen=True)
class _Tables:
    """A scene's materials as per-surface lookup tables (index: surface id, uint8)."""

    tex_base: np.ndarray  # intp: index of the texture's first texel
    tpm_u: np.ndarray
    tpm_v: np.ndarray
    off_u: np.ndarray
    off_v: np.ndarray
    extent_u: np.ndarray  # the room's size along the surface's first and second in-plane axes
    extent_v: np.ndarray
    emission: np.ndarray  # radiance of lights (0 elsewhere)
    face_light: list[np.ndarray]  # per normal axis: power max(0, n . (lamp - p)) of each surface's face
    face_light_by_key: np.ndarray | None  # the same, indexed 3 surface + axis (uint8: up to 85 surfaces)
    albedo: list[np.ndarray]  # per channel: linear albedo times the light's colour / 255 (texels are 0..255)


def _tables(scene: RoomScene) -> _Tables:
    n = len(scene.materials)
    W, H, D = scene.room_size
    mats = scene.materials

    def table(values, dtype=np.float32):
        out = np.zeros(256, dtype)
        out[:n] = values
        return out

    # the room planes' extents along their in-plane axes (x walls: z, y; floor and ceiling:
    # x, z; z walls: x, y); boxes get a far one, so only the room's own planes darken them
    extent_u, extent_v = np.full(256, 1e3, np.float32), np.full(256, 1e3, np.float32)
    extent_u[:6], extent_v[:6] = [D, D, W, W, W, W], [H, H, D, D, H, H]
    face_light = _face_light(scene)
    return _Tables(
        tex_base=table([_T[m.texture] << (2 * _TEX_BITS) for m in mats], np.intp),
        tpm_u=table([m.texels_per_metre[0] for m in mats]), tpm_v=table([m.texels_per_metre[1] for m in mats]),
        off_u=table([m.offset[0] for m in mats]), off_v=table([m.offset[1] for m in mats]),
        extent_u=extent_u, extent_v=extent_v,
        emission=table([m.emission for m in mats]),
        face_light=[np.ascontiguousarray(face_light[a::3]) for a in range(3)],
        face_light_by_key=np.ascontiguousarray(face_light[:256]) if 3 * n <= 256 else None,
        albedo=[table([m.tint[c] * (1.0 if m.emission > 0 else scene.light_colour[c]) / 255.0 for m in mats])
                for c in range(3)],
    )


def _face_light(scene: RoomScene) -> np.ndarray:
    """Per face (index 3 surface + normal axis) the lamp's power times n . (lamp - p), which is
    the same all over a face: p's coordinate on the face's axis is the face's plane, and n
    points from it towards the camera (a box shows the camera only the faces on its side; the
    room its inner sides). Faces turned away from the lamp get 0."""
    out = np.zeros(256 * 3, np.float32)
    lamp, cam = scene.lamp, scene.camera
    planes = [(0.0, 1.0), (scene.room_size[0], -1.0), (0.0, 1.0), (scene.room_size[1], -1.0), (0.0, 1.0),
              (scene.room_size[2], -1.0)]  # the room's planes, normals inwards
    for k, (c, n) in enumerate(planes):
        out[3 * k + k // 2] = scene.lamp_power * max(0.0, n * (lamp[k // 2] - c))
    for k, (lo, hi) in enumerate(scene.boxes):
        for a in range(3):
            if cam[a] < lo[a]:
                value = lo[a] - lamp[a]  # the lo face, normal -e_a
            elif cam[a] > hi[a]:
                value = lamp[a] - hi[a]
            else:
                continue  # the camera sees neither face on this axis
            out[3 * (6 + k) + a] = scene.lamp_power * max(0.0, value)
    for k, axis, sid in scene.fronts:  # a front face lit as its box's face on that axis
        out[3 * sid + axis] = out[3 * (6 + k) + axis]
    return out


def _shade(out, depth, d, surf, normal_axis, direct, ambient, scene: RoomScene, tables: _Tables, texels,
           glow: bool = True):
    """Linear RGB radiance of a band's hits into ``out`` (3, rows, W), given the band's lamp
    light but for each face's constant and its indirect light (:func:`_light_maps`); ``glow``:
    whether the band may show a light source (a surface with emission)."""
    n_rows, w = depth.shape
    cam = scene.camera
    on0 = normal_axis == 0
    on1 = normal_axis == 1
    p = []
    for a in range(3):
        pa = np.multiply(depth, d[a])
        pa += np.float32(cam[a])
        p.append(pa)
    # texture coordinates: the two world axes that lie in the hit surface's plane, scaled and
    # shifted per surface
    first = p[0]
    cv2.copyTo(p[2], on0.view(np.uint8), first)  # numpy's copyto(where=), several times faster
    second = p[1]
    cv2.copyTo(p[2], on1.view(np.uint8), second)
    first *= cv2.LUT(surf, tables.tpm_u)
    first += cv2.LUT(surf, tables.off_u)
    second *= cv2.LUT(surf, tables.tpm_v)
    second += cv2.LUT(surf, tables.off_v)
    ju = first.astype(np.int32)  # |coordinate| < 2^31: texels per metre and offsets are far below 2^20
    ju &= _TEX - 1
    jv = second.astype(np.int32)
    jv &= _TEX - 1
    jv <<= _TEX_BITS
    jv |= ju
    jv |= cv2.LUT(surf, tables.tex_base)
    # (the indices are in range: "clip" only spares numpy's checks)
    texel = cv2.split(np.take(texels, jv, mode="clip").view(np.uint8).reshape(n_rows, w, 4))

    # the lamp's light: the face's n . (lamp - p) (:func:`_face_light`) times the rest; one
    # lookup by 3 surface + axis where that fits in a byte
    if tables.face_light_by_key is not None:
        key = np.multiply(surf, np.uint8(3))
        key += normal_axis
        light = cv2.LUT(key, tables.face_light_by_key)
    else:
        light = cv2.LUT(surf, tables.face_light[2])
        cv2.copyTo(cv2.LUT(surf, tables.face_light[0]), on0.view(np.uint8), light)
        cv2.copyTo(cv2.LUT(surf, tables.face_light[1]), on1.view(np.uint8), light)
    light *= direct
    light += ambient
    if glow:  # lights glow, unlit (elsewhere the max is light itself: light > 0, emission 0)
        np.maximum(light, cv2.LUT(surf, tables.emission), out=light)
    for c in range(3):
        shade = cv2.LUT(surf, tables.albedo[c])
        shade *= light
        cv2.multiply(texel[c], shade, dst=out[c], dtype=cv2.CV_32F)  # texel (exact as float32) x shade


def _edge_light(x: np.ndarray, extent: np.ndarray) -> np.ndarray:
    """min(1, 0.4 + 2 e) for the distance e from ``x`` to the nearer end of [0, extent]."""
    e = np.subtract(extent, x)
    np.minimum(e, x, out=e)
    e *= np.float32(2.0)
    e += np.float32(0.4)
    np.clip(e, 0.4, 1.0, out=e)
    return e


def _noise_field(size: tuple[int, int]) -> np.ndarray:
    """Unit Gaussian noise, flat float32 of 3 * (H + 32) * W values, fixed per size; a frame
    reads 3 * H * W of them from an offset."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([_DRAWS_VERSION, 0xBEEF, *size])))
    # drawn in float64 and rounded to float32: the float32 sampler's rare tail and rejection
    # steps call libm's logf and expf, whose last bit differs between CPUs' code paths; a
    # float64 value that differs in its last bit rounds to another float32 about once in 2^29
    return rng.standard_normal(3 * (size[0] + 32) * size[1]).astype(np.float32)


def _tone_curve(black_level: float) -> np.ndarray:
    """uint8 -> uint8: a value encoded with gamma 2 (the square root of linear radiance) to
    display gamma 2.2 with ``black_level`` cut off and the rest stretched to 0..255."""
    v = np.arange(256) / 255.0
    out = (v ** (2 / 2.2) - black_level) / (1.0 - black_level)
    return np.rint(np.clip(out, 0.0, 1.0) * 255).astype(np.uint8)


def _camera_response(linear: np.ndarray, scene: RoomScene, ws) -> np.ndarray:
    """Auto exposure, gamma, sensor noise, 8 bits, black level and a slight optical blur, on
    the whole frame: (3, H, W) linear planes -> (H, W, 3) uint8.

    The square root (gamma 2, cheap) carries the noise and the rounding to 8 bits; an 8-bit
    table then brings it to display gamma 2.2 and cuts the black level. Every step is IEEE
    float32 arithmetic (one rounding per operation), a float64 sum in NumPy's fixed pairwise
    order, or integers: no OpenCV float routine, whose SIMD paths may fuse or reorder."""
    _, h, w = linear.shape
    planes = linear.reshape(3 * h, w)
    mean = float(np.add.reduce(planes.reshape(-1), dtype=np.float64)) / planes.size
    gain = scene.exposure / max(mean, 1e-6)
    np.sqrt(planes, out=planes)
    planes *= np.float32(math.sqrt(gain))  # sqrt(gain x) = sqrt(gain) sqrt(x)
    oy, ox = scene.noise_offset
    start = (oy * w + ox) * 3
    noise = ws["noise"][start: start + 3 * h * w].reshape(3 * h, w)
    scratch = ws["scratch"]
    np.multiply(noise, np.float32(scene.noise), out=scratch)
    planes += scratch
    # to 8 bits: |255 x| rounded half to even, at most 255 (the few noisy values below 0 are
    # mirrored; the black level sends them to 0)
    planes *= np.float32(255.0)
    np.abs(planes, out=planes)
    np.minimum(planes, np.float32(255.0), out=planes)
    np.rint(planes, out=planes)
    codes = ws["codes"][0]
    np.copyto(codes, planes, casting="unsafe")  # whole numbers 0..255: exact
    code = cv2.LUT(codes, _tone_curve(scene.black_level), dst=ws["codes"][1]).reshape(3, h, w)
    return _blur3(code)


# the 3-tap Gaussian of sigma 0.6, exp(-x^2 / 0.72) normalised ([0.1664, 0.6672, 0.1664]), in
# 256ths
_BLUR_TAPS = (43, 170, 43)


def _blur3(planes: np.ndarray) -> np.ndarray:
    """The slight optical blur: a separable 3 x 3 Gaussian (sigma 0.6) of the (3, H, W) uint8
    planes in integers, mirrored borders (reflect-101), rounded half up; a new (H, W, 3) uint8
    image (the frame's own: callers keep it). Integer arithmetic: the same bytes on every
    machine (the same bytes as OpenCV's fixed-point 8-bit GaussianBlur gives here)."""
    side, mid, _ = _BLUR_TAPS
    _, h, w = planes.shape
    p = planes.astype(np.uint32)
    if w > 1:
        rows = p * np.uint32(mid)
        rows[:, :, 1:-1] += (p[:, :, :-2] + p[:, :, 2:]) * np.uint32(side)
        rows[:, :, 0] += p[:, :, 1] * np.uint32(2 * side)
        rows[:, :, -1] += p[:, :, -2] * np.uint32(2 * side)
    else:
        rows = p * np.uint32(256)
    if h > 1:
        full = rows * np.uint32(mid)
        full[:, 1:-1] += (rows[:, :-2] + rows[:, 2:]) * np.uint32(side)
        full[:, 0] += rows[:, 1] * np.uint32(2 * side)
        full[:, -1] += rows[:, -2] * np.uint32(2 * side)
    else:
        full = rows * np.uint32(256)
    full += np.uint32(1 << 15)
    full >>= np.uint32(16)
    return cv2.merge([full[0].astype(np.uint8), full[1].astype(np.uint8), full[2].astype(np.uint8)])
