"""The rooms' colour textures: tileable albedo patterns with natural-image statistics (1/f
fractal noise, wood grain, planks, tiles, carpet, weaves, book spines, paintings, leaves,
drawers), made once per process into one atlas of RGBA8 texels."""

from __future__ import annotations

import math

import numpy as np

from hazebench.sources.rooms.camera import DRAWS_VERSION, RENDERER_VERSION, TEX

# Each is a tileable T x T RGB albedo pattern in [0, 1], indexed [v, u] with v = 0 at the bottom
# (u runs along a wall or a floor's x, v up a wall or along a floor's z), packed as RGBA8 in one
# uint32 per texel so a pixel's texel is one gather.

_TEXTURE_NAMES = ("paint", "planks", "wood", "tiles", "carpet", "stripes", "checks", "books", "art",
                  "photo", "window", "screen", "leaves", "cabinet", "plain", "door")
TEXTURE_INDEX = {name: i for i, name in enumerate(_TEXTURE_NAMES)}
_texture_cache: dict[int, np.ndarray] = {}


def texture_atlas() -> np.ndarray:
    """The textures, flat uint32 (n * T * T,), built once per process from a fixed seed (frames
    differ by tints, scales, offsets and geometry)."""
    if RENDERER_VERSION not in _texture_cache:
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([DRAWS_VERSION, 0xC0FFEE])))
        tex = _textures(rng)
        stack = np.stack([tex[n] for n in _TEXTURE_NAMES])  # (n, T, T, 3) float
        rgba = np.zeros(stack.shape[:3] + (4,), np.uint8)
        # float64 to 8 bits: the FFTs, sines and powers of _textures may differ in their last bits
        # from one CPU to another (NumPy's SIMD paths), which moves a texel only if its value
        # lies within about 1e-13 of a rounding boundary (tests/test_same_world.py compares)
        rgba[..., :3] = np.rint(np.clip(stack, 0.0, 1.0) * 255)
        _texture_cache[RENDERER_VERSION] = np.ascontiguousarray(rgba).view(np.uint32).reshape(-1)
    return _texture_cache[RENDERER_VERSION]


def _fractal(rng: np.random.Generator, alpha: float = 1.0, shape=(TEX, TEX), fmin: float = 1.0,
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
VIVID = np.array([
    [0.55, 0.05, 0.04], [0.05, 0.12, 0.45], [0.06, 0.30, 0.08], [0.65, 0.45, 0.03], [0.02, 0.02, 0.02],
    [0.70, 0.68, 0.62], [0.30, 0.05, 0.30], [0.60, 0.20, 0.02], [0.03, 0.25, 0.35], [0.25, 0.04, 0.03],
    [0.10, 0.08, 0.06], [0.45, 0.45, 0.45], [0.02, 0.05, 0.15], [0.70, 0.60, 0.35], [0.50, 0.02, 0.15],
])


def _textures(rng: np.random.Generator) -> dict[str, np.ndarray]:
    T = TEX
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
        colour = VIVID[rng.integers(len(VIVID))] * rng.uniform(0.6, 1.2)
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
    art[:] = VIVID[rng.integers(len(VIVID))] * 0.8 + 0.1
    for _ in range(14):
        cy, cx, ry, rx = rng.uniform(0, T), rng.uniform(0, T), rng.uniform(8, 70), rng.uniform(8, 70)
        mask = ((vv - cy) / ry) ** 2 + ((uu - cx) / rx) ** 2 < 1
        art[mask] = VIVID[rng.integers(len(VIVID))]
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
