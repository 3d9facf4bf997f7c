"""Built-in procedural rooms with exact metric depth: the default source, no download needed.

Each frame is a box-shaped room (walls, floor, ceiling) with furniture-like boxes, textured
(plaster walls, wooden or tiled floors, painted furniture), lit by a ceiling lamp and ambient
light, seen through a pinhole camera with the NYU Kinect's colour intrinsics
(fx 518.86, fy 519.47, cx 325.58, cy 253.74 at 640 x 480, scaled for other sizes). Depth is
the camera z-distance of the first surface each pixel's ray meets, as Kinect depth is, so it
is exact: the renderer casts rays (vectorised numpy), it does not rasterise.

Frame ``i`` is a pure function of ``(seed, i)``; rendering one 640 x 480 frame takes about
20 ms on one core. :data:`RENDERER_VERSION` changes whenever the pictures would.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import cv2
import numpy as np

from hazebench.sources.base import Frame, Source, SourceError

__all__ = ["RoomsSource", "RoomScene", "room_scene", "render_room", "camera_intrinsics", "RENDERER_VERSION", "NYU_INTRINSICS"]

RENDERER_VERSION = 1
NYU_INTRINSICS = (518.86, 519.47, 325.58, 253.74)  # fx, fy, cx, cy at 640 x 480
_TEX_BITS = 7
_TEX = 1 << _TEX_BITS  # texture tile size in texels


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


def _rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """World-from-camera rotation. Camera axes: x right, y down, z forward; world: y up."""
    cy, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cr, sr = math.cos(roll), math.sin(roll)
    flip = np.diag([1.0, -1.0, 1.0])  # camera y down -> world y up
    r_roll = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    r_pitch = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    r_yaw = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return r_yaw @ r_pitch @ flip @ r_roll


_TEXTURE_NAMES = ("plaster", "grain", "tiles", "fabric")
_texture_cache: dict[int, np.ndarray] = {}


def _texture_stack() -> np.ndarray:
    """The detail textures, (n, T, T) float32, built once per process from a fixed seed
    (frames differ by colours, offsets and geometry)."""
    if RENDERER_VERSION not in _texture_cache:
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([RENDERER_VERSION, 0xC0FFEE])))
        tex = _textures(rng)
        _texture_cache[RENDERER_VERSION] = np.stack([tex[n] for n in _TEXTURE_NAMES])
    return _texture_cache[RENDERER_VERSION]


def _textures(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Tileable greyscale detail textures in about [0.8, 1.2]."""

    def smooth_noise(octaves):
        out = np.zeros((_TEX, _TEX))
        for cells, amp in octaves:
            grid = rng.random((cells, cells))
            reps = _TEX // cells
            up = np.kron(grid, np.ones((reps, reps)))
            # circular box blur to soften cell edges, keeping the tile seamless
            for axis in (0, 1):
                up = sum(np.roll(up, s, axis=axis) for s in range(-reps // 2, reps // 2 + 1)) / (reps + 1)
            out += amp * (up - 0.5)
        return out

    yy, xx = np.mgrid[0:_TEX, 0:_TEX]
    plaster = 1.0 + smooth_noise([(8, 0.10), (32, 0.06)])
    grain = 1.0 + 0.12 * np.sin(2 * np.pi * (yy / _TEX * 3 + 0.15 * smooth_noise([(8, 1.0)]))) + smooth_noise([(64, 0.05)])
    tiles = np.where((xx % 64 < 3) | (yy % 64 < 3), 0.55, 1.0) * (1.0 + smooth_noise([(16, 0.06)]))
    fabric = 1.0 + 0.06 * np.sign(np.sin(xx * np.pi / 2)) * np.sign(np.sin(yy * np.pi / 2)) + smooth_noise([(16, 0.08)])
    return {k: np.clip(v, 0.4, 1.6).astype(np.float32) for k, v in
            {"plaster": plaster, "grain": grain, "tiles": tiles, "fabric": fabric}.items()}


def _palette(rng: np.random.Generator, kind: str) -> np.ndarray:
    if kind == "wall":
        base = np.array([0.82, 0.80, 0.74]) + rng.uniform(-0.12, 0.08, 3)
    elif kind == "ceiling":
        base = np.array([0.90, 0.90, 0.88]) + rng.uniform(-0.05, 0.05, 3)
    elif kind == "floor":
        base = np.array([0.55, 0.38, 0.22]) * rng.uniform(0.6, 1.4) + rng.uniform(-0.05, 0.05, 3)
    else:  # furniture: anything from dark wood to bright paint
        base = rng.uniform(0.1, 0.9, 3)
    return np.clip(base, 0.03, 0.97)


@dataclasses.dataclass(frozen=True)
class RoomScene:
    """The geometry of one room, in metres: the room is the box [0, room_size] (y up), the
    camera sits at ``camera`` with world-from-camera rotation ``rotation`` (camera x right,
    y down, z forward), and ``boxes`` are furniture as (low corner, high corner) pairs."""

    room_size: tuple[float, float, float]
    camera: tuple[float, float, float]
    rotation: np.ndarray
    boxes: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...]


def _streams(seed: int, index: int) -> tuple[np.random.Generator, np.random.Generator]:
    geometry, looks = np.random.SeedSequence([RENDERER_VERSION, seed, index]).spawn(2)
    return np.random.Generator(np.random.PCG64(geometry)), np.random.Generator(np.random.PCG64(looks))


def room_scene(seed: int, index: int) -> RoomScene:
    """The geometry of room ``index`` of scene seed ``seed`` (what :func:`render_room` draws)."""
    rng, _ = _streams(seed, index)
    room_hi = [rng.uniform(3.0, 6.0), rng.uniform(2.4, 3.1), rng.uniform(4.0, 8.0)]
    cam = [rng.uniform(0.3, 0.7) * room_hi[0], rng.uniform(1.0, 1.7), rng.uniform(0.3, 1.0)]
    # camera y points down, so a positive pitch looks down a little, as a hand-held Kinect does
    rot = _rotation(rng.uniform(-0.55, 0.55), rng.uniform(-0.05, 0.3), rng.uniform(-0.04, 0.04))
    boxes = []
    cam_np = np.array(cam)
    for _ in range(int(rng.integers(3, 7))):
        for _attempt in range(10):
            bw, bd, bh = rng.uniform(0.4, 2.0), rng.uniform(0.4, 1.1), rng.uniform(0.4, 2.0)
            against = rng.random() < 0.6  # most furniture stands against a side wall
            x0 = (0.0 if rng.random() < 0.5 else room_hi[0] - bw) if against else rng.uniform(0.0, room_hi[0] - bw)
            z0 = rng.uniform(1.2, room_hi[2] - bd)
            shelf = rng.random() < 0.15  # a wall shelf instead of floor-standing furniture
            y0 = rng.uniform(0.8, 1.6) if shelf else 0.0
            lo = np.array([x0, y0, z0])
            hi = np.minimum(lo + [bw, 0.3 if shelf else bh, bd], np.array(room_hi) - 1e-3)
            if np.all(cam_np > lo - 0.4) and np.all(cam_np < hi + 0.4):
                continue  # keep the camera out of (and not glued to) furniture
            boxes.append((tuple(lo.tolist()), tuple(hi.tolist())))
            break
    return RoomScene(tuple(room_hi), tuple(cam), rot, tuple(boxes))


def render_room(seed: int, index: int, size: tuple[int, int] = (480, 640)) -> tuple[np.ndarray, np.ndarray]:
    """Render room ``index`` of scene seed ``seed``: RGB uint8 (H, W, 3), depth float32 metres (H, W)."""
    scene = room_scene(seed, index)
    _, rng = _streams(seed, index)
    h, w = size
    fx, fy, cx, cy = camera_intrinsics(size)
    # python floats: numpy float64 scalars would promote the float32 arrays
    room_hi, cam, rot = list(scene.room_size), list(scene.camera), scene.rotation
    boxes = [(list(lo), list(hi)) for lo, hi in scene.boxes]
    cam_np = np.array(cam)

    # -- rays (world direction with camera z = 1, so the hit parameter is the z-depth) -------
    u = (np.arange(w, dtype=np.float32) + np.float32(0.5 - cx)) / np.float32(fx)
    v = (np.arange(h, dtype=np.float32) + np.float32(0.5 - cy)) / np.float32(fy)
    r = rot.tolist()
    d = []
    for a in range(3):
        da = np.float32(r[a][0]) * u[None, :] + np.float32(r[a][1]) * v[:, None] + np.float32(r[a][2])
        da[np.abs(da) < 1e-7] = 1e-7
        d.append(da)
    inv = [np.float32(1.0) / da for da in d]

    # Room: the ray starts inside, so it leaves through the nearest of the three far planes;
    # along each axis that is the plane ahead (the positive one of the two plane distances).
    ts = [np.maximum((room_hi[a] - cam[a]) * inv[a], (-cam[a]) * inv[a]) for a in range(3)]
    t = np.minimum(np.minimum(ts[0], ts[1]), ts[2])
    normal_axis = np.where(ts[0] == t, 0, np.where(ts[1] == t, 1, 2)).astype(np.uint8)
    ahead = np.where(normal_axis == 0, d[0], np.where(normal_axis == 1, d[1], d[2])) > 0
    # 0/1 x lo/hi walls, 2/3 floor/ceiling, 4/5 z lo/hi walls, 6 + k box k
    surf = (2 * normal_axis + ahead).astype(np.uint8)

    # Boxes: slab test, only over the box's bounding rectangle on screen when it is in front.
    for k, (lo, hi) in enumerate(boxes):
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        cam_pts = (corners - cam_np) @ rot  # camera coordinates
        if np.all(cam_pts[:, 2] > 0.05):
            px = cam_pts[:, 0] / cam_pts[:, 2] * fx + cx
            py = cam_pts[:, 1] / cam_pts[:, 2] * fy + cy
            c0, c1 = max(0, int(px.min()) - 1), min(w, int(px.max()) + 2)
            r0, r1 = max(0, int(py.min()) - 1), min(h, int(py.max()) + 2)
            if c0 >= c1 or r0 >= r1:
                continue
        else:
            r0, r1, c0, c1 = 0, h, 0, w
        win = np.s_[r0:r1, c0:c1]
        tmin = np.zeros((r1 - r0, c1 - c0), np.float32)
        tmax = np.full((r1 - r0, c1 - c0), np.inf, np.float32)
        axis = np.zeros((r1 - r0, c1 - c0), np.uint8)
        for a in range(3):
            t1 = (lo[a] - cam[a]) * inv[a][win]
            t2 = (hi[a] - cam[a]) * inv[a][win]
            near = np.minimum(t1, t2)
            np.minimum(tmax, np.maximum(t1, t2), out=tmax)
            later = near > tmin
            tmin[later] = near[later]
            axis[later] = a
        hit = (tmin <= tmax) & (tmin > 0) & (tmin < t[win])
        t[win][hit] = tmin[hit]
        surf[win][hit] = 6 + k
        normal_axis[win][hit] = axis[hit]

    depth = t
    if not np.all(np.isfinite(depth)):
        raise SourceError(f"rooms renderer produced an infinite depth (seed {seed}, frame {index})")

    # -- shading, vectorised over all surfaces through per-surface lookup tables ------------
    # (cv2.LUT maps the uint8 surface ids through 256-entry tables in one pass.)
    texstack = _texture_stack()
    floor_tex = 1 if rng.random() < 0.6 else 2  # grain or tiles
    tex_lut = np.zeros(256, np.uint8)
    tex_lut[: 6 + len(boxes)] = [0, 0, floor_tex, 0, 0, 0] + [int(rng.integers(0, 4)) for _ in boxes]
    wall = _palette(rng, "wall")
    colour_lut = np.zeros((256, 1, 3), np.float32)
    colour_lut[: 6 + len(boxes), 0] = (
        [wall, wall, _palette(rng, "floor"), _palette(rng, "ceiling"), wall, wall * rng.uniform(0.85, 1.05)]
        + [_palette(rng, "furniture") for _ in boxes]
    )
    offset = [int(x) for x in rng.integers(0, _TEX, 2)]
    p = [cam[a] + depth * d[a] for a in range(3)]
    # texture coordinates: the two world axes that lie in the hit surface's plane
    first = np.where(normal_axis == 0, p[2], p[0])
    second = np.where(normal_axis == 1, p[2], p[1])
    texels_per_metre = np.float32(96.0)
    iu = ((first * texels_per_metre).astype(np.int32) + offset[0]) & (_TEX - 1)
    iv = ((second * texels_per_metre).astype(np.int32) + offset[1]) & (_TEX - 1)
    flat = (cv2.LUT(surf, tex_lut).astype(np.int32) << (2 * _TEX_BITS)) | (iv << _TEX_BITS) | iu
    detail = texstack.reshape(-1)[flat]

    lamp = [room_hi[0] * rng.uniform(0.3, 0.7), room_hi[1] - 0.05, room_hi[2] * rng.uniform(0.3, 0.7)]
    to_lamp = [lamp[a] - p[a] for a in range(3)]
    dist2 = to_lamp[0] * to_lamp[0] + to_lamp[1] * to_lamp[1] + to_lamp[2] * to_lamp[2]
    # Lambert term with the surface normal facing the camera (against the ray on its axis)
    toward = np.where(normal_axis == 0, to_lamp[0], np.where(normal_axis == 1, to_lamp[1], to_lamp[2]))
    along = np.where(normal_axis == 0, d[0], np.where(normal_axis == 1, d[1], d[2]))
    cos = np.where(along > 0, -toward, toward) / np.sqrt(dist2)
    np.clip(cos, 0.0, 1.0, out=cos)
    light = np.float32(0.30) + np.float32(rng.uniform(5.0, 10.0)) * cos / (np.float32(1.0) + dist2)
    light *= detail
    colour_lut *= (np.array([1.0, 0.96, 0.88]) * rng.uniform(0.95, 1.05)).astype(np.float32)  # warm light
    surf3 = cv2.merge([surf, surf, surf])
    rgb = cv2.multiply(cv2.LUT(surf3, colour_lut), cv2.merge([light, light, light]))
    np.clip(rgb, 0.0, 1.0, out=rgb)
    rgb = cv2.pow(rgb, 1 / 2.2)  # display gamma
    rgb *= 255
    np.rint(rgb, out=rgb)
    return rgb.astype(np.uint8), depth
