"""Rendering a room: rays cast against the room's planes and boxes (vectorised numpy, in bands
of rows that stay in the cache), the lamp's light with soft shadows, ambient light, textures,
vignetting and the camera response (exposure, gamma, black level, noise, a 3 x 3 blur); every
step rounds alike on every CPU (see the package's docstring)."""

from __future__ import annotations

import dataclasses
import math
import threading
from typing import Any

import cv2
import numpy as np

from hazebench.sources.base import SourceError
from hazebench.sources.rooms.camera import DRAWS_VERSION, SHADOW_STEP, TEX, TEX_BITS, camera_intrinsics
from hazebench.sources.rooms.layout import RoomScene, room_scene
from hazebench.sources.rooms.textures import TEXTURE_INDEX, texture_atlas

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
    texels = texture_atlas()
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
    sub = np.s_[SHADOW_STEP // 2:: SHADOW_STEP, SHADOW_STEP // 2:: SHADOW_STEP]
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
        _upsample(m, SHADOW_STEP, dst)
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
        tex_base=table([TEXTURE_INDEX[m.texture] << (2 * TEX_BITS) for m in mats], np.intp),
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
    ju &= TEX - 1
    jv = second.astype(np.int32)
    jv &= TEX - 1
    jv <<= TEX_BITS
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
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([DRAWS_VERSION, 0xBEEF, *size])))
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
