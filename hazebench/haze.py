r"""The haze of one tuple, from its protocol: the draws, the transmission, the 8-bit image.

This is the one place where a protocol's ``[haze]`` table becomes pixels; ``hazebench
generate``, the dataset reader (which recomputes the transmission) and the on-the-fly datasets
(:mod:`hazebench.online`) all call it, so they cannot disagree.

The paper's model (Lee et al., ICRA 2020, Eq. 1-3) is the default:

.. math:: I = J\,t + A\,(1 - t), \qquad t = \exp(-\beta\, d / \max d)

with one grey airlight ``A`` and one ``beta`` per tuple. The options beyond it, each off unless
the protocol names it (so that ``lee2020`` makes the same bytes as before they existed):

- ``depth_normalisation = "metric"``: :math:`t = \exp(-\beta d)` with ``beta`` per metre, as
  RESIDE's ITS and Foggy Cityscapes make haze; or ``visibility = [lo, hi]`` metres, with
  :math:`\beta = -\ln(0.02) / V = 3.912 / V` (Koschmieder's law with the 2 % contrast
  threshold of meteorological visibility, as FoHIS uses).
- ``airlight_channels = "tint"``: :math:`A_c = \min(1, \alpha (1 + u_c))`, ``u_c`` uniform in
  ``airlight_tint`` per channel (RIDCP's per-channel airlight offsets, made multiplicative so
  that the airlight's brightness stays the drawn ``alpha``); ``"temperature"``:
  :math:`A = \alpha\, w(T)` with ``w(T)`` the sRGB colour of a black body at ``T`` kelvin,
  brightest channel 1 (:func:`blackbody_rgb`); ``"rgb"``: three independent draws.
- ``beta_channel_ratio``: :math:`\beta_c = \beta\, r_c`, ``r_c`` uniform in the channel's
  range: wavelength-dependent scattering, so the transmission has one plane per channel.
- ``[haze.heterogeneity]``: :math:`\beta(x) = \beta\,(1 + a\, n(x))`, ``n`` a fractal Perlin
  field scaled to [-1, 1] (:func:`perlin_field`), as HazeFlow's spatially varying beta and
  FoHIS's Perlin haze; the transmission is :math:`\exp(-\beta(x)\, d(x) / \max d)`.
- ``[haze.camera]``, after the haze, in this order: gamma :math:`I \to I^\gamma`; noise
  :math:`I + \sqrt{g I + \sigma^2}\, n`, ``n`` standard normal per pixel and channel
  (``gaussian``: ``g = 0``; ``poisson-gaussian``: the heteroscedastic model of Foi et al.,
  IEEE TIP 2008); clipping to [0, 1] and rounding to 8 bits; then JPEG at a quality drawn from
  ``jpeg_quality`` (OpenCV's libjpeg), the stored hazy image being the decoded JPEG (RIDCP's
  online haze applies the same three).

Every draw comes from ``SeedSequence([protocol seed, frame, draw])``: the paper's airlight and
beta from that sequence itself, exactly as before the options existed, each option from its
own child (``spawn_key``), so turning one option on never moves another's draws. Fresh draws
for training (:func:`tuple_key` with ``fresh``) add a tag, a seed and an epoch to the key.

The stored ground truth is the transmission actually used: per pixel, and per channel where
beta is. Camera effects change the image, never the transmission.
"""

from __future__ import annotations

import dataclasses
import decimal
from typing import TYPE_CHECKING

import numpy as np

from hazebench import physics
from hazebench.physics import KOSCHMIEDER

if TYPE_CHECKING:  # the haze reads a protocol it is given; the protocol module never needs this one
    from hazebench.protocol import Protocol

__all__ = [
    "HazeDraw",
    "draw_haze",
    "draw_parameters",
    "tuple_key",
    "transmission",
    "frame_transmission",
    "beta_field",
    "perlin_field",
    "render",
    "camera",
    "composite",
    "blackbody_rgb",
    "planckian_xy",
    "describe",
    "jpeg",
    "manifest_columns",
    "EXTRA_COLUMNS",
    "per_channel",
]

# the children of a tuple's SeedSequence that each option draws from (never renumber: the
# numbers are part of every dataset made with the option)
STREAM_COLOUR, STREAM_BETA_RATIO, STREAM_FIELD, STREAM_CAMERA, STREAM_NOISE = 1, 2, 3, 4, 5
# marks a fresh draw's key; SeedSequence pads short entropy with zeros, so a nonzero tag in the
# fourth word keeps [seed, frame, draw, tag, ...] apart from every protocol key [seed, frame, draw]
FRESH_TAG = 0x68617A65  # "haze"
# the manifest columns the options add (only where a protocol uses them), in this order
EXTRA_COLUMNS = ("visibility", "airlight_temperature", "beta_r", "beta_g", "beta_b", "gamma", "noise_sigma",
                 "noise_gain", "jpeg_quality")


@dataclasses.dataclass(frozen=True, eq=False)
class HazeDraw:
    """Everything drawn for one tuple. ``beta`` is the grey beta (per metre with metric depth);
    ``beta_rgb`` is ``beta`` times each channel's ratio (three times ``beta`` without them).
    Options that are off leave their fields ``None``."""

    key: tuple[int, ...]
    airlight: np.ndarray  # (3,) float64
    beta: float
    beta_rgb: np.ndarray  # (3,) float64
    visibility: float | None = None
    temperature: float | None = None
    gamma: float | None = None
    noise_sigma: float | None = None
    noise_gain: float | None = None
    jpeg_quality: int | None = None

    def stream(self, child: int) -> np.random.Generator:
        """The generator of one option's draws for this tuple."""
        return _stream(self.key, child)


def _stream(key: tuple[int, ...], child: int) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(list(key), spawn_key=(child,))))


def tuple_key(protocol: Protocol, frame: int, draw: int, fresh: tuple[int, int] | None = None) -> tuple[int, ...]:
    """The entropy of tuple ``(frame, draw)``: ``(seed, frame, draw)`` for the protocol's own
    draws; with ``fresh = (seed, epoch)``, a key of a draw the protocol does not make (for haze
    made on the fly), different for every (seed, epoch, frame, draw)."""
    for v, name in ((frame, "frame"), (draw, "draw")):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
    key = (protocol.seed, int(frame), int(draw))
    if fresh is None:
        return key
    seed, epoch = fresh
    if any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0 for v in (seed, epoch)):
        raise ValueError(f"a fresh draw needs an integer seed and epoch >= 0, got {fresh!r}")
    return (*key, FRESH_TAG, int(seed), int(epoch))


def draw_haze(protocol: Protocol, frame: int, draw: int, *, fresh: tuple[int, int] | None = None) -> HazeDraw:
    """The draws of tuple ``(frame, draw)`` (see the module's description of the streams)."""
    key = tuple_key(protocol, frame, draw, fresh)
    h = protocol.haze
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(list(key))))
    lo, hi = h.airlight
    if h.airlight_estimate is not None:  # each frame's own, from its clear image: for_frame
        airlight = np.full(3, np.nan)
    elif h.airlight_channels == "rgb":
        airlight = rng.uniform(lo, hi, 3)
    else:
        airlight = np.full(3, rng.uniform(lo, hi))
    visibility = None
    if h.visibility is not None:
        visibility = float(rng.uniform(*h.visibility))
        beta = KOSCHMIEDER / visibility
    elif h.beta_levels is not None:  # every frame at each level in turn (Foggy Cityscapes' three betas)
        beta = h.beta_levels[draw % len(h.beta_levels)]
    else:
        beta = float(rng.uniform(*h.beta))
    temperature = None
    if h.airlight_channels == "tint":
        u = _stream(key, STREAM_COLOUR).uniform(*h.airlight_tint, 3)
        airlight = np.minimum(1.0, airlight * (1.0 + u))
    elif h.airlight_channels == "temperature":
        temperature = float(_stream(key, STREAM_COLOUR).uniform(*h.airlight_temperature))
        airlight = airlight * blackbody_rgb(temperature)
    beta_rgb = np.full(3, beta)
    if h.beta_channel_ratio is not None:
        r = _stream(key, STREAM_BETA_RATIO)
        beta_rgb = beta * np.array([r.uniform(lo_c, hi_c) for lo_c, hi_c in h.beta_channel_ratio])
    cam = {}
    c = h.camera
    if c is not None:
        r = _stream(key, STREAM_CAMERA)
        # always in this order, each only when asked for
        if c.gamma is not None:
            cam["gamma"] = float(r.uniform(*c.gamma))
        if c.noise is not None:
            cam["noise_sigma"] = float(r.uniform(*c.noise_sigma))
            cam["noise_gain"] = float(r.uniform(*c.noise_gain)) if c.noise_gain is not None else 0.0
        if c.jpeg_quality is not None:
            cam["jpeg_quality"] = int(r.integers(c.jpeg_quality[0], c.jpeg_quality[1] + 1))
    return HazeDraw(key, airlight, beta, beta_rgb, visibility=visibility, temperature=temperature, **cam)


def for_frame(protocol: Protocol, d: HazeDraw, rgb: np.ndarray | None = None, *,
              estimate: np.ndarray | None = None) -> HazeDraw:
    """Tuple ``d``'s draws completed by what its frame decides: with ``airlight_estimate``, the
    frame's airlight, ``estimate`` where the caller made it once for the frame's draws
    (:func:`frame_airlight`), else estimated from the clear image ``rgb``; else ``d``."""
    if protocol.haze.airlight_estimate is None:
        return d
    return dataclasses.replace(d, airlight=frame_airlight(protocol, rgb) if estimate is None else estimate)


def frame_airlight(protocol: Protocol, rgb: np.ndarray) -> np.ndarray | None:
    """The airlight a protocol with ``airlight_estimate`` takes from a frame's clear image
    (:func:`dark_channel_airlight`); None for a protocol that draws it."""
    return None if protocol.haze.airlight_estimate is None else dark_channel_airlight(rgb)


def draw_matches(protocol: Protocol, d: HazeDraw, airlight, beta: float) -> bool:
    """Whether a recorded tuple's airlight and beta are the protocol's draws ``d``. An
    estimated airlight is no draw: it is checked against the frame's clear image on reading."""
    return beta == d.beta and (protocol.haze.airlight_estimate is not None or list(airlight) == d.airlight.tolist())


DARK_PATCH = 15  # the dark channel's window, pixels (He et al.; Sakaridis et al.'s code)
DARK_TOP = 0.001  # the share of brightest dark-channel pixels the airlight is chosen among


def dark_channel_airlight(rgb: np.ndarray) -> np.ndarray:
    """The atmospheric light of a clear image as Foggy Cityscapes estimates it (Sakaridis et al.,
    after Tang et al. and He et al.): the dark channel (each pixel's darkest channel, then the
    darkest over a 15 x 15 window), its brightest 0.1 % pixels (an odd count, at least 1), and
    among them the pixel of median grey level (0.2989 R + 0.5870 G + 0.1140 B); its colour / 255.
    Integer work and stable sorts: the same pixel on every CPU. A black pick counts as 1/255."""
    import cv2

    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    dark = cv2.erode(rgb.min(axis=2), np.ones((DARK_PATCH, DARK_PATCH), np.uint8), borderType=cv2.BORDER_REPLICATE)
    flat = dark.reshape(-1)
    n = max(1, int(DARK_TOP * flat.size))
    n += 1 - n % 2  # odd: one median pixel
    top = np.argsort(-flat.astype(np.int16), kind="stable")[: min(n, flat.size)]
    colours = rgb.reshape(-1, 3)[top].astype(np.float64)
    grey = (0.2989 * colours[:, 0] + 0.5870 * colours[:, 1]) + 0.1140 * colours[:, 2]
    pick = top[np.argsort(grey, kind="stable")[len(top) // 2]]
    return np.maximum(rgb.reshape(-1, 3)[pick].astype(np.float64), 1.0) / 255.0


def needs_haze_depth(protocol: Protocol) -> bool:
    """Whether the haze sees another depth than the stored one (a sky rule or a fill)."""
    h = protocol.haze
    return h is not None and (h.sky_depth is not None or h.fill != "none")


def haze_depth(protocol: Protocol, rgb: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """The depth the haze sees: ``depth`` with the protocol's sky rule (the missing pixels
    connected to the top row get ``sky_depth``: metres, or ``"max"``, the frame's deepest
    measured depth) and then its fill (``"guided"``: :func:`hazebench.fill.fill_depth`) applied;
    ``depth`` itself when the protocol has neither. The stored and scored depth stays ``depth``."""
    h = protocol.haze
    if not needs_haze_depth(protocol):
        return depth
    from hazebench import fill

    out = np.asarray(depth, dtype=np.float32)
    if not (out > 0).any():
        raise ValueError("the depth map has no measured pixel")
    if h.sky_depth is not None:
        sky = fill.sky_mask(out)
        if sky.any():
            value = float(out.max()) if h.sky_depth == "max" else h.sky_depth
            out = np.where(sky, np.float32(value), out)
    if h.fill == "guided":
        out = fill.fill_depth(rgb, out)
    return out


def draw_parameters(protocol: Protocol, frame: int, draw: int) -> tuple[np.ndarray, float]:
    """Airlight (RGB triple, float64) and beta of tuple ``(frame, draw)``: the paper's two
    draws of :func:`draw_haze`. Nothing but the protocol's seed, the frame and the draw enters
    the seed, so a tuple's haze never depends on which other tuples are made, in which order,
    or by which worker."""
    d = draw_haze(protocol, frame, draw)
    return d.airlight, d.beta


def per_channel(protocol: Protocol) -> bool:
    """Whether the protocol's transmission has one plane per colour channel."""
    return protocol.haze.beta_channel_ratio is not None


def manifest_columns(protocol: Protocol, d: HazeDraw) -> dict[str, float | int]:
    """The manifest columns of the options ``protocol`` uses (none for the paper's haze), so a
    dataset lists every value drawn for each of its tuples."""
    h, out = protocol.haze, {}
    if h.visibility is not None:
        out["visibility"] = d.visibility
    if h.airlight_channels == "temperature":
        out["airlight_temperature"] = d.temperature
    if h.beta_channel_ratio is not None:
        out.update(beta_r=float(d.beta_rgb[0]), beta_g=float(d.beta_rgb[1]), beta_b=float(d.beta_rgb[2]))
    if h.camera is not None:
        for k in ("gamma", "noise_sigma", "noise_gain", "jpeg_quality"):
            v = getattr(d, k)
            if v is not None and not (k == "noise_gain" and h.camera.noise_gain is None):
                out[k] = v
    return out


# -- the transmission ------------------------------------------------------------------------------


def perlin_field(shape: tuple[int, int], *, correlation_length: float, octaves: int,
                 rng: np.random.Generator) -> np.ndarray:
    r"""Fractal Perlin (gradient) noise over an image, scaled so that its largest magnitude is 1.

    Octave ``k`` (``k = 0 .. octaves - 1``) is Perlin's improved noise (Perlin, SIGGRAPH 2002:
    random unit gradients on a square lattice, the quintic fade :math:`6s^5 - 15s^4 + 10s^3`)
    with lattice period :math:`L / 2^k` pixels and weight :math:`2^{-k}`, where
    ``L = correlation_length * max(H, W)``: the field varies over about ``L`` pixels. The sum is
    evaluated exactly at every ``step``-th pixel centre, ``step`` the largest that keeps 8
    samples per period of the finest octave (1 for small images or short lengths), and
    interpolated linearly in between: the field is smooth at that scale (at 640 x 480 and
    ``correlation_length = 0.5``, within 0.005 of the sum at every pixel), and it costs about
    30 ms instead of 300. The gradient angles of the octaves are drawn from ``rng``
    in order (octave by octave, lattice row by row), so the same generator state gives the
    same field.

    Returns
    -------
    numpy.ndarray
        (H, W) float64 in [-1, 1] (all zeros only if every octave is, which needs a lattice
        coarser than the image and is not reached within the protocol's bounds).
    """
    h, w = shape
    base = correlation_length * max(h, w)
    step = max(1, int(base / 2.0 ** (octaves - 1) // 8))
    # the coarse samples: pixel centres k * step + 0.5, far enough to cover the last pixel
    ys = np.arange(-(-(h - 1) // step) + 1) * step + 0.5
    xs = np.arange(-(-(w - 1) // step) + 1) * step + 0.5
    coarse = np.zeros((len(ys), len(xs)), np.float64)
    for k in range(octaves):
        period = base / 2.0**k
        y, x = ys / period, xs / period
        y0, x0 = np.floor(y).astype(np.intp), np.floor(x).astype(np.intp)
        fy, fx = y - y0, x - x0
        angles = rng.uniform(0.0, 2.0 * np.pi, (int(y0[-1]) + 2, int(x0[-1]) + 2))
        lattice = (y0, x0, fy, fx, np.sin(angles), np.cos(angles))
        sy = fy * fy * fy * (fy * (fy * 6 - 15) + 10)
        sx = fx * fx * fx * (fx * (fx * 6 - 15) + 10)
        c00, c01, c10, c11 = (_corner(lattice, dy, dx) for dy, dx in ((0, 0), (0, 1), (1, 0), (1, 1)))
        top = c00 + (c01 - c00) * sx[None, :]
        bottom = c10 + (c11 - c10) * sx[None, :]
        coarse += (top + (bottom - top) * sy[:, None]) * 0.5**k
    if step == 1:
        total = coarse[:h, :w].copy()
    else:  # linear between samples, rows then columns (the same bytes everywhere: no BLAS)
        ky, kx = np.arange(h) // step, np.arange(w) // step
        wy, wx = (np.arange(h) % step) / step, (np.arange(w) % step) / step
        rows = coarse[ky] * (1.0 - wy)[:, None] + coarse[ky + 1] * wy[:, None]
        total = rows[:, kx] * (1.0 - wx)[None, :] + rows[:, kx + 1] * wx[None, :]
    peak = float(np.abs(total).max())
    if peak > 0:
        total /= peak
    return total


def _corner(lattice, dy: int, dx: int) -> np.ndarray:
    """The dot product of the lattice corner ``(dy, dx)``'s gradient with each sample's offset
    from that corner (one term of Perlin's noise)."""
    y0, x0, fy, fx, gy, gx = lattice
    rows, cols = y0 + dy, x0 + dx
    return gy[np.ix_(rows, cols)] * (fy - dy)[:, None] + gx[np.ix_(rows, cols)] * (fx - dx)[None, :]


def beta_field(protocol: Protocol, d: HazeDraw, shape: tuple[int, int]) -> np.ndarray | None:
    """The non-homogeneous haze's multiplier of beta, ``1 + amplitude * n(x)`` (H x W float64,
    within [1 - amplitude, 1 + amplitude]), or ``None`` for homogeneous haze."""
    het = protocol.haze.heterogeneity
    if het is None:
        return None
    n = perlin_field(shape, correlation_length=het.correlation_length, octaves=het.octaves,
                     rng=d.stream(STREAM_FIELD))
    n *= het.amplitude
    n += 1.0
    return n


def transmission(protocol: Protocol, d: HazeDraw, depth: np.ndarray, *, rgb: np.ndarray | None = None,
                 seen: np.ndarray | None = None) -> np.ndarray:
    r"""The transmission of tuple ``d`` over ``depth`` (metres, 0 = missing), float64:
    (H, W), or (H, W, 3) with per-channel beta. Where the protocol gives the haze another depth
    than the stored one (:func:`haze_depth`), that depth is ``seen`` or is made from ``depth``
    and the clear image ``rgb``.

    :math:`t_c(x) = \exp(-\beta_c\, m(x)\, d(x) / s)` with ``s = max d`` (``scene-max``) or
    ``s = 1`` (``metric``) and ``m`` the heterogeneity field (1 without it). The paper's case
    is :func:`hazebench.physics.transmission`, called as it is.

    Raises
    ------
    ValueError
        Depth that :func:`hazebench.physics.check_depth` refuses, or an optical depth at the
        deepest pixel beyond :data:`hazebench.physics.BETA_MAX` (metric depth of a deep scene
        with a dense haze).
    """
    h = protocol.haze
    if needs_haze_depth(protocol):
        if seen is None:
            if rgb is None:
                raise ValueError(f"protocol {protocol.name!r} hazes a filled depth: the transmission needs the clear "
                                 "image (rgb=)")
            seen = haze_depth(protocol, rgb, depth)
        depth = seen
    depth = physics.check_depth(depth)
    if _paper_transmission(protocol):
        return physics.transmission(depth, beta=d.beta, dtype=np.float64)
    field = beta_field(protocol, d, depth.shape)
    channels = per_channel(protocol)
    dd = depth.astype(np.float64)
    peak = float(dd.max())
    norm = peak if h.depth_normalisation == "scene-max" else 1.0
    if field is not None:
        dd = dd * field
    betas = d.beta_rgb if channels else d.beta_rgb[:1]
    deepest = float(dd.max()) * float(betas.max()) / norm
    if deepest > physics.BETA_MAX:
        raise ValueError(f"the optical depth at the deepest pixel is {deepest:.4g}, beyond {physics.BETA_MAX:g} "
                         f"(beta {float(betas.max()):.4g}, deepest {peak:.4g} m): exp(-beta d) underflows")
    planes = []
    for b in betas:
        t = dd * -(float(b) / norm)
        np.exp(t, out=t)
        planes.append(t)
    return np.stack(planes, axis=-1) if channels else planes[0]


def _paper_transmission(protocol: Protocol) -> bool:
    """Whether the protocol's transmission is the paper's Eq. 3 (:func:`hazebench.physics.transmission`):
    homogeneous haze, one beta for every channel, depth over the scene's maximum."""
    h = protocol.haze
    return h.heterogeneity is None and not per_channel(protocol) and h.depth_normalisation == "scene-max"


def frame_transmission(protocol: Protocol, depth: np.ndarray, *, seen: np.ndarray | None = None):
    """``of(d, depth) -> transmission(protocol, d, depth, seen=seen)`` for the draws ``d`` of
    one frame of depth ``depth``: the same arrays to the bit, with what the draws share made
    once. For the paper's haze on the stored depth that is
    :func:`hazebench.physics.transmission_of` in float64, and ``of`` ignores its ``depth``."""
    if needs_haze_depth(protocol) or not _paper_transmission(protocol):
        return lambda d, depth: transmission(protocol, d, depth, seen=seen)
    of_beta = physics.transmission_of(depth, dtype=np.float64)
    return lambda d, depth: of_beta(d.beta)


# -- the image ---------------------------------------------------------------------------------


def composite(clear: np.ndarray, t: np.ndarray, airlight: np.ndarray) -> np.ndarray:
    r"""The hazy image before rounding, in 8-bit units, float64:
    :math:`\text{clear}\cdot t + 255 A (1 - t)`, per channel, for a transmission of one or
    three planes (what :func:`hazebench.physics.quantised_haze` rounds)."""
    a255 = np.asarray(airlight, np.float64) * 255.0
    t3 = t if t.ndim == 3 else t[..., None]
    return clear * t3 + (1.0 - t3) * a255


def camera(protocol: Protocol, d: HazeDraw, value: np.ndarray) -> np.ndarray:
    """The camera effects of ``protocol`` on a hazy image in 8-bit units (float64, from
    :func:`composite`): gamma, noise, clip and round, JPEG. Returns the uint8 image.

    Powers and square roots are taken as ``exp(y log x)`` and ``exp(log(v) / 2)``: NumPy's and
    torch's ``exp`` and ``log`` give the same float64 bits on the CPU, their ``**`` and ``sqrt``
    do not always, and the torch path (:mod:`hazebench.online`) must equal this one."""
    c = protocol.haze.camera
    x = value / 255.0
    with np.errstate(divide="ignore"):
        if d.gamma is not None:
            x = np.exp(np.log(x) * d.gamma)
        if d.noise_sigma is not None:
            noise = d.stream(STREAM_NOISE).standard_normal(x.shape)
            std = np.exp(np.log(x * d.noise_gain + d.noise_sigma * d.noise_sigma) * 0.5)
            x = x + std * noise
    np.clip(x, 0.0, 1.0, out=x)
    out = np.rint(x * 255.0).astype(np.uint8)
    if c is not None and d.jpeg_quality is not None:
        out = jpeg(out, d.jpeg_quality)
    return out


def jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """An 8-bit RGB image through OpenCV's JPEG encoder at ``quality`` and back (4:2:0, as
    OpenCV writes by default)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover - OpenCV failure
        raise ValueError("JPEG encoding failed")
    return cv2.cvtColor(cv2.imdecode(buf, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def jpeg_codec() -> str:
    """The JPEG codec's identity (OpenCV's version), recorded where a protocol uses JPEG: its
    output is fixed only for one libjpeg build."""
    import cv2

    return f"OpenCV {cv2.__version__} imencode/imdecode"


def render(protocol: Protocol, d: HazeDraw, rgb: np.ndarray, depth: np.ndarray, *,
           with_camera: bool = True, seen: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The stored hazy image (uint8) and the transmission (float64) of tuple ``d`` of the frame
    ``rgb`` (uint8) and ``depth``; ``with_camera=False`` gives the image before camera effects,
    ``round(255 (J t + A (1 - t)))``. The paper's haze is :func:`hazebench.physics.quantised_haze`.
    ``seen``: :func:`haze_depth` of the frame where the caller made it already (once per frame)."""
    h = protocol.haze
    if not np.isfinite(d.airlight).all():
        raise ValueError(f"protocol {protocol.name!r} estimates each frame's airlight: complete the draw with "
                         "hazebench.haze.for_frame first")
    seen = haze_depth(protocol, rgb, depth) if seen is None else seen
    simple = h.heterogeneity is None and not per_channel(protocol) and h.depth_normalisation == "scene-max"
    if simple and (h.camera is None or not with_camera):
        return physics.quantised_haze(rgb, seen, airlight=d.airlight, beta=d.beta)
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"clear must be an H x W x 3 uint8 image, got {rgb.shape} {rgb.dtype}")
    t = transmission(protocol, d, depth, rgb=rgb, seen=seen)
    if t.shape[:2] != rgb.shape[:2]:
        raise ValueError(f"depth is {t.shape[:2]} but the image is {rgb.shape[:2]}")
    value = composite(rgb, t, d.airlight)
    if h.camera is None or not with_camera:
        return np.rint(value).astype(np.uint8), t
    return camera(protocol, d, value), t


def blackbody_rgb(kelvin: float) -> np.ndarray:
    r"""The sRGB colour of a black body at ``kelvin`` (1667 K to 25000 K), its brightest
    channel 1, gamma-encoded as an 8-bit sRGB image stores it.

    The chromaticity is Kim et al.'s cubic-spline fit to the Planckian locus (Kim, Lee, Kim,
    Lee, Lee, Kim, "Design of advanced color temperature control system for HDTV
    applications", J. Korean Physical Society 41, 2002; within about 1e-3 of the locus);
    ``x, y`` to XYZ at ``Y = 1``, to linear sRGB by IEC 61966-2-1's matrix, negative values
    (out of gamut below about 1900 K) clipped, scaled so the largest is 1, then the sRGB
    transfer curve. 6500 K comes out close to white (the locus passes just below D65).

    The result is an airlight that goes into a dataset's manifest and fingerprint, so it is
    the same float on every machine: products and sums in Python floats in a fixed order (no
    BLAS), the transfer curve's power by :mod:`decimal` (software arithmetic, the same digits
    everywhere) rounded once to a float, never libm's ``pow``, whose last bit depends on the
    CPU's code path."""
    x, y = planckian_xy(kelvin)
    xyz = (x / y, 1.0, (1.0 - x - y) / y)
    m = ((3.2406, -1.5372, -0.4986), (-0.9689, 1.8758, 0.0415), (0.0557, -0.2040, 1.0570))
    rgb = [max(0.0, row[0] * xyz[0] + row[1] * xyz[1] + row[2] * xyz[2]) for row in m]
    top = max(rgb)
    encoded = [v / top for v in rgb]
    encoded = [12.92 * v if v <= 0.0031308 else 1.055 * exact_power(v, _SRGB_EXPONENT) - 0.055 for v in encoded]
    top = max(encoded)
    return np.array([v / top for v in encoded])  # 1.055 - 0.055 is 1 only to within a rounding


_SRGB_EXPONENT = decimal.Decimal(1) / decimal.Decimal("2.4")


def exact_power(x: float, exponent: decimal.Decimal) -> float:
    """``x ** exponent`` for ``x > 0`` in 40-digit decimal arithmetic, rounded once to a float:
    the same float on every machine (libm's ``pow`` and NumPy's ``**`` are not)."""
    with decimal.localcontext(decimal.Context(prec=40)):
        return float(decimal.Decimal(x) ** exponent)


def planckian_xy(kelvin: float) -> tuple[float, float]:
    """CIE 1931 chromaticity ``(x, y)`` of a black body at ``kelvin`` (1667 K to 25000 K), by
    Kim et al.'s cubic splines (see :func:`blackbody_rgb`), in products and sums only (Python's
    ``**`` calls libm's ``pow``)."""
    t = float(kelvin)
    if not 1667.0 <= t <= 25000.0:
        raise ValueError(f"a colour temperature must lie in [1667, 25000] K, got {kelvin!r}")
    t2 = t * t
    t3 = t2 * t
    if t <= 4000.0:
        x = -0.2661239e9 / t3 - 0.2343589e6 / t2 + 0.8776956e3 / t + 0.179910
    else:
        x = -3.0258469e9 / t3 + 2.1070379e6 / t2 + 0.2226347e3 / t + 0.240390
    x2 = x * x
    x3 = x2 * x
    if t <= 2222.0:
        y = -1.1063814 * x3 - 1.34811020 * x2 + 2.18555832 * x - 0.20219683
    elif t <= 4000.0:
        y = -0.9549476 * x3 - 1.37418593 * x2 + 2.09137015 * x - 0.16748867
    else:
        y = 3.0817580 * x3 - 5.87338670 * x2 + 3.75112997 * x - 0.37001483
    return x, y


def describe(protocol: Protocol) -> list[str]:
    """The protocol's haze in words, one line per choice (``hazebench protocols show``)."""
    h = protocol.haze
    if h is None:
        return ["none made: the protocol scores published hazy / clear pairs as they are (evaluate --layout)"]
    lo, hi = h.airlight
    lines = [f"{h.draws_per_frame} draws per frame, each from SeedSequence([seed {protocol.seed}, frame, draw]); "
             f"made at the source's {h.size} size"]
    if h.airlight_estimate is not None:
        lines.append("airlight estimated from each frame's clear image: the median-grey pixel among the brightest "
                     "0.1 % of its 15 x 15 dark channel (Foggy Cityscapes' rule)")
    air = {"grey": f"grey airlight alpha ~ U[{lo:g}, {hi:g}], the same for R, G and B (the paper)",
           "rgb": f"airlight drawn per channel, A_c ~ U[{lo:g}, {hi:g}] each"}
    if h.airlight_channels == "tint":
        a, b = h.airlight_tint
        air["tint"] = (f"tinted airlight: alpha ~ U[{lo:g}, {hi:g}], A_c = min(1, alpha (1 + u_c)) with u_c ~ "
                       f"U[{a:g}, {b:g}] per channel (RIDCP's per-channel offsets)")
    if h.airlight_channels == "temperature":
        a, b = h.airlight_temperature
        air["temperature"] = (f"airlight of a colour temperature: alpha ~ U[{lo:g}, {hi:g}] times the sRGB colour of "
                              f"a black body at T ~ U[{a:g}, {b:g}] K (brightest channel 1)")
    if h.airlight_estimate is None:
        lines.append(air[h.airlight_channels])
    if h.beta_levels is not None:
        norm = "per metre, t = exp(-beta d)" if h.depth_normalisation == "metric" else "t = exp(-beta d / max d)"
        lines.append(f"beta levels {', '.join(f'{b:g}' for b in h.beta_levels)} ({norm}): draw k takes level k mod "
                     f"{len(h.beta_levels)}, so every frame is hazed at each")
    elif h.depth_normalisation == "scene-max":
        lines.append(f"depth normalised by each frame's deepest pixel: t = exp(-beta d / max d), beta ~ "
                     f"U[{h.beta[0]:g}, {h.beta[1]:g}] (the paper)")
    elif h.visibility is not None:
        v0, v1 = h.visibility
        lines.append(f"metric depth: t = exp(-beta d), d in metres, beta = 3.912 / V from a visibility V ~ "
                     f"U[{v0:g}, {v1:g}] m (beta {3.912 / v1:.3g} to {3.912 / v0:.3g} per metre; Koschmieder, "
                     "2 % contrast)")
    else:
        lines.append(f"metric depth: t = exp(-beta d), d in metres, beta ~ U[{h.beta[0]:g}, {h.beta[1]:g}] per metre")
    if h.beta_channel_ratio is not None:
        r = ", ".join(f"{c} U[{a:g}, {b:g}]" for c, (a, b) in zip("RGB", h.beta_channel_ratio))
        lines.append(f"beta per channel (wavelength-dependent scattering): beta_c = beta r_c with {r}; the "
                     "transmission has one plane per channel")
    if h.heterogeneity is not None:
        g = h.heterogeneity
        lines.append(f"non-homogeneous haze: beta(x) = beta (1 + {g.amplitude:g} n(x)), n fractal Perlin noise in "
                     f"[-1, 1], {g.octaves} octaves, correlation length {g.correlation_length:g} x the image's longer "
                     "side")
    else:
        lines.append("homogeneous haze: one beta over the whole image")
    if h.sky_depth is not None:
        value = "the frame's deepest measured depth" if h.sky_depth == "max" else f"{h.sky_depth:g} m"
        lines.append(f"sky: pixels without depth 4-connected to the top row are hazed at {value}")
    if h.fill != "none":
        lines.append("the other pixels without depth are hazed at a guided push-pull fill of the measured depth "
                     "(hazebench.fill); the stored, scored depth stays the measured one")
    c = h.camera
    if c is None:
        lines.append("no camera effects: the stored image is round(255 I)")
    else:
        steps = []
        if c.gamma is not None:
            steps.append(f"gamma I -> I^gamma, gamma ~ U[{c.gamma[0]:g}, {c.gamma[1]:g}]")
        if c.noise == "gaussian":
            steps.append(f"Gaussian noise, sigma ~ U[{c.noise_sigma[0]:g}, {c.noise_sigma[1]:g}]")
        elif c.noise == "poisson-gaussian":
            steps.append(f"Poisson-Gaussian noise, variance g I + sigma^2 with g ~ U[{c.noise_gain[0]:g}, "
                         f"{c.noise_gain[1]:g}], sigma ~ U[{c.noise_sigma[0]:g}, {c.noise_sigma[1]:g}]")
        steps.append("clip and round to 8 bits")
        if c.jpeg_quality is not None:
            steps.append(f"JPEG at quality ~ U{{{c.jpeg_quality[0]}..{c.jpeg_quality[1]}}} (the stored image is the "
                         "decoded JPEG)")
        lines.append("camera, after the haze: " + "; then ".join(steps) + "; the transmission stays the haze's own")
    return lines
