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

from typing import Any

from hazebench.sources.base import Frame, Source, SourceError
from hazebench.sources.rooms.camera import NYU_INTRINSICS, RENDERER_VERSION, camera_intrinsics
from hazebench.sources.rooms.layout import Material, RoomScene, room_scene
from hazebench.sources.rooms.shading import render_room

__all__ = ["RoomsSource", "RoomScene", "Material", "room_scene", "render_room", "camera_intrinsics",
           "RENDERER_VERSION", "NYU_INTRINSICS"]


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
