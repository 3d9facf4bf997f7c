"""The rooms' scenes: which furniture stands where, as axis-aligned boxes with materials, and
where the camera and the lamp are; :func:`room_scene` is a pure function of ``(seed, index)``."""

from __future__ import annotations

import dataclasses

import numpy as np

from hazebench.sources.base import SourceError
from hazebench.sources.rooms.camera import DRAWS_VERSION, MAX_BOXES, TEX, camera_rotation
from hazebench.sources.rooms.textures import VIVID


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
_WOOD_RGB, _VIVID_RGB, _PAINT_RGB = _WOODS.tolist(), VIVID.tolist(), _WALL_PAINTS.tolist()
_POT_RGB = [[0.45, 0.18, 0.08], [0.05, 0.05, 0.05], [0.7, 0.7, 0.68]]
_CHAIR_RGB = np.concatenate([_WOODS, VIVID[[0, 1, 4, 10]]]).tolist()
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
        off = tuple(self.rng.uniform(0, TEX, 2).tolist())  # drawn even where ``offset`` is given
        if kw:
            tpm = kw.pop("texels_per_metre", tpm)
            off = kw.pop("offset", off)
        t0, t1, t2 = tint
        return Material(texture, (float(t0), float(t1), float(t2)), tpm, off, **kw)

    def decal(self, wall: str, start: float, width: float, y0: float, height: float, texture: str, tint,
              emission: float = 0.0, thickness: float = 0.01) -> None:
        """A flat picture on a wall, its texture fitted to it exactly (posters, windows, doors)."""
        tpm = (TEX / width, TEX / height)  # along the wall both ways: start is the world x or z it starts at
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
        books = Material("books", (0.9, 0.9, 0.9), (rng.uniform(200, 320), TEX / row),
                         (float(rng.uniform(0, TEX)), 0.0))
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
    tpm = (TEX / width, TEX / h)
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
    geometry, looks = np.random.SeedSequence([DRAWS_VERSION, seed, index]).spawn(2)
    return np.random.Generator(np.random.PCG64(geometry)), np.random.Generator(np.random.PCG64(looks))


def room_scene(seed: int, index: int) -> RoomScene:
    """Room ``index`` of scene seed ``seed``: what :func:`render_room` draws.

    The draws' order is part of the pictures: changing it needs a RENDERER_VERSION bump."""
    rng, looks = _streams(seed, index)
    W, H, D = rng.uniform(3.0, 6.0), rng.uniform(2.4, 3.0), rng.uniform(3.2, 7.0)
    room = [W, H, D]
    cam = [rng.uniform(0.3, 0.7) * W, rng.uniform(1.0, 1.6), rng.uniform(0.2, 0.9)]
    # camera y points down, so a positive pitch looks down, as a hand-held Kinect mostly does
    rot = camera_rotation(rng.uniform(-0.6, 0.6), rng.uniform(0.0, 0.4), rng.uniform(-0.04, 0.04))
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
    keep = keep[:MAX_BOXES]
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
