r"""The atmospheric scattering model of Lee et al. (ICRA 2020), Eq. 1-3.

.. math::

    I(x) = J(x)\,t(x) + \alpha\,(1 - t(x)), \qquad
    t(x) = \exp\!\left(-\beta\,\frac{d(x)}{\max_x d(x)}\right)

``I`` is the hazy image, ``J`` the clear scene radiance, ``alpha`` the global
atmospheric light (airlight), ``t`` the transmission, ``beta`` the scattering
coefficient and ``d`` the depth. Following the paper (Sec. IV-A), depth is normalised
by its own per-scene maximum, so ``beta`` is dimensionless and ``t`` does not change
when the whole depth map is scaled.

Conventions used everywhere in hazebench:

- images are H x W x 3 RGB, floating point, in [0, 1]; maps are H x W;
- depth is in metres; a depth of exactly 0 marks a missing measurement;
- outputs are float32 unless ``dtype=np.float64`` is asked for (the generator does, so
  that its 8-bit hazy images are exactly ``round(255 I)``); the same input gives the same
  bytes on every run.

Pure numpy: no file access, no printing, no torch.
"""

from __future__ import annotations

import numpy as np

from hazebench import _checks

__all__ = [
    "transmission",
    "transmission_of",
    "synthesize_haze",
    "quantised_haze",
    "check_depth",
    "recover_radiance",
    "depth_from_transmission",
    "as_airlight",
]


def as_airlight(airlight) -> np.ndarray:
    """Validate an airlight and return it as a float32 RGB triple.

    Parameters
    ----------
    airlight : float or sequence of 3 floats
        One grey value for all channels (the paper's protocol) or one per channel,
        each in (0, 1].

    Returns
    -------
    numpy.ndarray
        Shape ``(3,)``, float32.

    Raises
    ------
    ValueError
        If it is not a scalar or a triple, is not finite, or lies outside (0, 1].
    """
    try:
        arr = None if isinstance(airlight, (bool, str)) else np.asarray(airlight, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape not in ((), (3,)):
        raise ValueError(f"airlight must be a scalar or an RGB triple, got {airlight!r}")
    if not np.isfinite(arr).all() or (arr <= 0).any() or (arr > 1).any():
        raise ValueError(f"airlight must lie in (0, 1], got {airlight!r}")
    return np.broadcast_to(arr, (3,)).astype(np.float32)


# Beyond this, exp(-beta) underflows float32's normal range and t would reach 0 at the
# farthest pixel; no haze model uses values within orders of magnitude of it.
BETA_MAX = 80.0

VISIBILITY_CONTRAST = 0.02  # Koschmieder: visibility is where contrast falls to 2 %: beta V = -ln 0.02
# -ln 0.02 = 3.91202300542814605861..., the float nearest to it, written out: libm's log may
# differ in the last bit between CPUs' code paths, and beta goes into every fingerprint
KOSCHMIEDER = 3.912023005428146


def _airlight64(airlight) -> np.ndarray:
    """The validated airlight as float64, without a detour through float32."""
    as_airlight(airlight)
    return np.broadcast_to(np.asarray(airlight, dtype=np.float64), (3,)).copy()


def _check_beta(beta, *, strictly_positive: bool = False) -> float:
    beta = _checks.real_scalar(beta, "beta")
    if beta < 0 or (strictly_positive and beta == 0):
        need = "> 0" if strictly_positive else ">= 0"
        raise ValueError(f"beta must be {need}, got {beta!r}")
    if beta > BETA_MAX:
        raise ValueError(f"beta must be <= {BETA_MAX:g} (exp(-beta) underflows float32 beyond), got {beta!r}")
    return beta


def check_depth(depth) -> np.ndarray:
    """Validate a depth map as :func:`transmission` does (H x W float, finite, >= 0, not zero
    everywhere) and return it; raises ``ValueError`` saying what is wrong."""
    return _check_depth(depth)


def _check_depth(depth) -> np.ndarray:
    depth = _checks.as_float_array(depth, "depth")
    _checks.require_map(depth, "depth")
    _checks.require_finite(depth, "depth")
    lo = float(depth.min())
    if lo < 0:
        raise ValueError(f"depth must be >= 0 metres (0 = missing), got a minimum of {lo:.6g}")
    if float(depth.max()) == 0.0:
        raise ValueError("depth is zero everywhere: no measured pixel to normalise by")
    return depth


def _check_transmission(t, name: str = "transmission", *, allow_zero: bool) -> np.ndarray:
    t = _checks.as_float_array(t, name)
    _checks.require_map(t, name)
    _checks.require_finite(t, name)
    lo, hi = float(t.min()), float(t.max())
    if hi > 1 or lo < 0 or (not allow_zero and lo == 0):
        interval = "[0, 1]" if allow_zero else "(0, 1]"
        raise ValueError(f"{name} must lie in {interval}, got values in [{lo:.6g}, {hi:.6g}]")
    return t


def _check_dtype(dtype):
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    return dtype.type


def transmission(depth, *, beta, dtype=np.float32) -> np.ndarray:
    r"""Transmission map from depth, normalised by the scene's own maximum (Eq. 3).

    .. math:: t(x) = \exp\!\left(-\beta\, d(x) / \max_{d(y) > 0} d(y)\right)

    Parameters
    ----------
    depth : (H, W) float array
        Depth in metres, finite, >= 0. A value of 0 marks a missing measurement.
    beta : float
        Scattering coefficient, in [0, 80] (the paper draws it from U[0.4, 1.6]).
    dtype : {numpy.float32, numpy.float64}
        Precision of the computation and the result (the generator uses float64 so that
        its 8-bit hazy images round exactly).

    Returns
    -------
    numpy.ndarray
        (H, W) in (0, 1]; ``exp(-beta)`` at the farthest pixel.

    Raises
    ------
    ValueError
        Non-2-D, non-float or non-finite depth, negative depth, depth that is zero
        everywhere, or ``beta`` outside [0, 80].

    Notes
    -----
    Missing pixels (depth 0) are kept out of the maximum (only measured depths set the
    normalisation), and the formula gives them ``t = 1``: no haze. Haze generated
    from raw Kinect depth therefore leaves holes clear; use the in-painted NYU
    ``depths`` (dense, no zeros) as the paper does.
    """
    return _transmission(_check_depth(depth), _check_beta(beta), _check_dtype(dtype))


def _transmission(depth: np.ndarray, beta: float, dtype) -> np.ndarray:
    """:func:`transmission` of a checked depth, beta and dtype."""
    # a depth that widens to dtype exactly is scaled as it is (the product is taken in dtype);
    # one that narrows is rounded first, and its maximum taken of the rounded values
    d = depth if np.can_cast(depth.dtype, dtype, "safe") else depth.astype(dtype)
    return _scaled_transmission(d, float(d.max()), beta, dtype)


def transmission_of(depth, *, dtype=np.float32):
    """``of(beta)``: :func:`transmission` of ``depth`` for beta after beta (the draws of one
    frame), the same arrays to the bit, with the depth checked, converted to ``dtype`` (a copy
    of its own: ``depth`` may change meanwhile) and its maximum found once. Raises as
    :func:`transmission`: for the depth and ``dtype`` here, for a beta when ``of`` is called."""
    depth = _check_depth(depth)
    dtype = _check_dtype(dtype)
    d = depth.astype(dtype)
    peak = float(d.max())
    return lambda beta: _scaled_transmission(d, peak, _check_beta(beta), dtype)


def _scaled_transmission(d: np.ndarray, peak: float, beta: float, dtype) -> np.ndarray:
    """Eq. 3 over a checked depth ``d`` in ``dtype`` or one that widens to it exactly, with its
    maximum ``peak``: a new array in ``dtype``, the same bits as ``d.astype(dtype) * -scale``
    exponentiated (the product is taken in ``dtype`` either way; no widened copy is made)."""
    scale = dtype(beta / peak)
    t = np.multiply(d, -scale, dtype=dtype)
    np.exp(t, out=t)
    return t


def synthesize_haze(clear, depth, *, airlight, beta, dtype=np.float32) -> tuple[np.ndarray, np.ndarray]:
    r"""Hazy image from a clear image and its depth (Eq. 1 with Eq. 3).

    .. math:: I = J\,t + \alpha\,(1 - t)

    evaluated as :math:`\alpha + (J - \alpha)\,t` (float32 by default), so ``I`` lies
    between ``J`` and ``alpha`` pixel by pixel.

    Parameters
    ----------
    clear : (H, W, 3) float array
        Clear RGB image J in [0, 1].
    depth : (H, W) float array
        Depth in metres (see :func:`transmission`).
    airlight : float or sequence of 3 floats
        Atmospheric light alpha in (0, 1], grey or per channel.
    beta : float
        Scattering coefficient, >= 0. ``beta = 0`` returns the clear image.
    dtype : {numpy.float32, numpy.float64}
        Precision of the computation and the results.

    Returns
    -------
    hazy : numpy.ndarray
        (H, W, 3) in [0, 1].
    t : numpy.ndarray
        (H, W) transmission in (0, 1].

    Raises
    ------
    ValueError
        Shapes that do not match, non-finite values, clear images outside [0, 1], and
        everything :func:`transmission` and :func:`as_airlight` refuse.
    """
    clear = _checks.as_float_array(clear, "clear")
    _checks.require_image(clear, "clear")
    _checks.require_finite(clear, "clear")
    _checks.require_unit_range(clear, "clear")
    depth = _check_depth(depth)
    _checks.require_same_hw(clear, "clear", depth, "depth")
    dtype = _check_dtype(dtype)
    a = as_airlight(airlight).astype(dtype) if dtype == np.float32 else _airlight64(airlight)
    t = _transmission(depth, _check_beta(beta), dtype)  # the depth checked once, above
    hazy = clear.astype(dtype, copy=True)
    hazy -= a
    hazy *= t[..., None]
    hazy += a
    np.clip(hazy, 0.0, 1.0, out=hazy)
    return hazy, t


def quantised_haze(clear, depth, *, airlight, beta) -> tuple[np.ndarray, np.ndarray]:
    r"""The 8-bit hazy image a camera would record of an 8-bit clear image (Eq. 1 and 3).

    .. math:: I_8 = \operatorname{round}\bigl(255\,(J\,t + \alpha\,(1 - t))\bigr),
              \qquad J = \text{clear} / 255

    computed in float64 as :math:`\text{clear}\cdot t + 255\,\alpha\,(1 - t)` (the same value;
    halves round to even, and no float64 value of this formula falls within rounding error of
    a half in practice). This is what ``hazebench generate`` stores.

    Parameters
    ----------
    clear : (H, W, 3) uint8 array
        The clear image.
    depth, airlight, beta
        As :func:`synthesize_haze`.

    Returns
    -------
    hazy : numpy.ndarray
        (H, W, 3) uint8.
    t : numpy.ndarray
        (H, W) float64 transmission.

    Raises
    ------
    ValueError
        A clear image that is not H x W x 3 uint8, mismatched shapes, and everything
        :func:`transmission` and :func:`as_airlight` refuse.
    """
    clear = np.asarray(clear)
    if clear.dtype != np.uint8:
        raise ValueError(f"clear must be an 8-bit image (uint8), got dtype {clear.dtype}")
    _checks.require_image(clear, "clear")
    depth = _check_depth(depth)
    _checks.require_same_hw(clear, "clear", depth, "depth")
    a255 = _airlight64(airlight) * 255.0
    t = _transmission(depth, _check_beta(beta), np.float64)  # the depth checked once, above
    import cv2

    # in row bands that stay in the cache, with every value of the image beside its own
    # transmission and veil as (rows, 3 W) planes (cv2.merge interleaves them): NumPy's
    # loops over a trailing axis of 3 run several times slower than over whole rows
    h, w = t.shape
    grey = a255[0] == a255[1] == a255[2]
    flat = clear.reshape(h, 3 * w)
    out = np.empty((h, 3 * w), np.uint8)
    rows = max(1, _HAZE_BAND_VALUES // (3 * w))
    band, spread = np.empty((2, rows, 3 * w), np.float64)
    veil = np.empty((rows, w) if grey else (rows, w, 3), np.float64)  # the veil 255 A (1 - t), a band at a time
    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        n = r1 - r0
        b, s, v = band[:n], spread[:n], veil[:n]
        np.multiply(flat[r0:r1], cv2.merge([t[r0:r1]] * 3, dst=s.reshape(n, w, 3)).reshape(n, 3 * w), out=b)
        if grey:
            np.multiply(np.subtract(1.0, t[r0:r1], out=v), a255[0], out=v)
            b += cv2.merge([v] * 3, dst=s.reshape(n, w, 3)).reshape(n, 3 * w)
        else:
            one_minus = np.subtract(1.0, t[r0:r1], out=s.reshape(-1)[: n * w].reshape(n, w))
            np.multiply(one_minus[..., None], a255, out=v)
            b += v.reshape(n, 3 * w)
        np.rint(b, out=b)
        out[r0:r1] = b  # 0..255 after rounding: the cast is exact
    return out.reshape(clear.shape), t


_HAZE_BAND_VALUES = 1 << 16  # float64 values per band of quantised_haze (512 kB)


def recover_radiance(hazy, transmission, *, airlight, t_min=0.1) -> np.ndarray:
    r"""Invert the scattering model for the scene radiance (Eq. 2).

    .. math:: J = \frac{I - \alpha}{\max(t, t_{min})} + \alpha

    Parameters
    ----------
    hazy : (H, W, 3) float array
        Hazy image I in [0, 1].
    transmission : (H, W) float array
        Transmission in [0, 1].
    airlight : float or sequence of 3 floats
        Atmospheric light in (0, 1].
    t_min : float
        Lower bound on t, in (0, 1], that keeps noise from being amplified where the
        haze is dense (He et al. use 0.1).

    Returns
    -------
    numpy.ndarray
        (H, W, 3) float32. Not clipped: where ``t < t_min`` the result is not the exact
        radiance and may leave [0, 1]; clip for display.

    Raises
    ------
    ValueError
        Shapes that do not match, non-finite values, values out of range, ``t_min``
        outside (0, 1].
    """
    hazy = _checks.as_float_array(hazy, "hazy")
    _checks.require_image(hazy, "hazy")
    _checks.require_finite(hazy, "hazy")
    _checks.require_unit_range(hazy, "hazy")
    t = _check_transmission(transmission, allow_zero=True)
    _checks.require_same_hw(hazy, "hazy", t, "transmission")
    a = as_airlight(airlight)
    t_min = _checks.real_scalar(t_min, "t_min")
    if not 0 < t_min <= 1:
        raise ValueError(f"t_min must lie in (0, 1], got {t_min!r}")
    denom = np.maximum(t.astype(np.float32, copy=False), np.float32(t_min))
    out = hazy.astype(np.float32, copy=True)
    out -= a
    out /= denom[..., None]
    out += a
    return out


def depth_from_transmission(transmission, *, beta, depth_max) -> np.ndarray:
    r"""Depth from transmission, the inverse of Eq. 3.

    .. math:: d = -\ln(t)\, d_{max} / \beta

    Parameters
    ----------
    transmission : (H, W) float array
        Transmission in (0, 1].
    beta : float
        The scattering coefficient the haze was made with, > 0.
    depth_max : float
        The scene's maximum depth in metres, > 0 (the normaliser of Eq. 3).

    Returns
    -------
    numpy.ndarray
        (H, W) float32 depth in metres, >= 0.

    Raises
    ------
    ValueError
        Non-finite transmission, values outside (0, 1], ``beta <= 0`` or
        ``depth_max <= 0``.
    """
    t = _check_transmission(transmission, allow_zero=False)
    beta = _check_beta(beta, strictly_positive=True)
    depth_max = _checks.real_scalar(depth_max, "depth_max")
    if depth_max <= 0:
        raise ValueError(f"depth_max must be > 0 metres, got {depth_max!r}")
    # the log in float64 whatever t's dtype: near t = 1, -ln t in float32 keeps only a few
    # digits of a small depth (1e-3 relative at 0.1 mm in a 10 m scene), float64 all of them
    d = np.log(t.astype(np.float64)) * (-depth_max / beta)
    d = d.astype(np.float32)
    # -ln(1) is -0.0; report it as 0.
    d += np.float32(0.0)
    return d
