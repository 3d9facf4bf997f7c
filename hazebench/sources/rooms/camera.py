"""The rooms' camera (a pinhole with the NYU Kinect's colour intrinsics), the renderer's
version and the constants the layout, textures and shading share; the camera's angles by a
Taylor series of our own (the same bits on every CPU)."""

from __future__ import annotations

import numpy as np

RENDERER_VERSION = 3
# the version whose random draws (scenes, textures, sensor noise) the renderer makes: version 3
# draws version 2's rooms and renders them with arithmetic that rounds alike on every CPU
DRAWS_VERSION = 2
NYU_INTRINSICS = (518.86, 519.47, 325.58, 253.74)  # fx, fy, cx, cy at 640 x 480
TEX_BITS = 8
TEX = 1 << TEX_BITS  # texture tile size in texels
SHADOW_STEP = 4  # shadow rays are traced on every 4th pixel in each direction
MAX_BOXES = 200  # surface ids are uint8: 6 room planes, the boxes and their front faces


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


def camera_rotation(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """World-from-camera rotation. Camera axes: x right, y down, z forward; world: y up."""
    sy, cy = _sin_cos(yaw)
    sp, cp = _sin_cos(pitch)
    sr, cr = _sin_cos(roll)
    flip = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]]  # camera y down -> world y up
    r_roll = [[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]]
    r_pitch = [[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]]
    r_yaw = [[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]]
    return np.array(_matmul3(_matmul3(_matmul3(r_yaw, r_pitch), flip), r_roll))
