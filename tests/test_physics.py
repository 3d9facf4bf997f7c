"""The atmospheric scattering model (Eq. 1-3 of Lee et al. 2020)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hazebench import physics
from tests.support import TOL_F32


def _scene(seed=0, h=48, w=64):
    rng = np.random.default_rng(seed)
    clear = rng.random((h, w, 3))
    depth = rng.uniform(0.5, 10.0, (h, w))
    return clear, depth


# -- values from outside the code: the definitions, evaluated by hand -------------------------


def test_transmission_hand_values():
    """t = exp(-beta d / max d), evaluated by hand.

    depth [[1, 2], [4, 0]] m (0 = missing), max over measured pixels 4 m, beta 1:
    t = exp(-1/4), exp(-1/2), exp(-1) = 0.36787944117144233 (1/e), and 1 at the hole.
    """
    depth = np.array([[1.0, 2.0], [4.0, 0.0]])
    t = physics.transmission(depth, beta=1.0)
    expected = np.array([[math.exp(-0.25), math.exp(-0.5)], [0.36787944117144233, 1.0]])
    np.testing.assert_allclose(t, expected, rtol=TOL_F32, atol=0)
    assert t.dtype == np.float32


def test_transmission_of_a_frame_is_transmission_to_the_bit():
    """``transmission_of(depth)(beta)``, made once for a frame's draws, is ``transmission``
    beta by beta, float32 and float64; it keeps a copy of the depth, and refuses what
    ``transmission`` refuses."""
    _, depth = _scene()
    for dtype in (np.float32, np.float64):
        of = physics.transmission_of(depth, dtype=dtype)
        for beta in (0.0, 0.4, 1.0, 1.6):
            t = of(beta)
            assert t.dtype == dtype and t.tobytes() == physics.transmission(depth, beta=beta, dtype=dtype).tobytes()
    kept = depth.copy()
    of = physics.transmission_of(depth, dtype=np.float64)
    depth *= 2.0  # the caller's array changes afterwards: the maker's copy does not
    depth[0, 0] = 0.0
    assert of(1.0).tobytes() == physics.transmission(kept, beta=1.0, dtype=np.float64).tobytes()
    with pytest.raises(ValueError, match="beta must be >= 0"):
        of(-0.1)
    with pytest.raises(ValueError, match="zero everywhere"):
        physics.transmission_of(np.zeros((4, 4)))


def test_transmission_of_another_dtypes_depth_is_the_converted_depths():
    """A float32 depth scored in float64 (the generator's case) gives the bits of the depth
    widened first, and a float64 depth in float32 those of the depth rounded first, its maximum
    the rounded values' (the product is taken in the result's dtype either way)."""
    _, depth = _scene()
    d32 = (depth * 1.37).astype(np.float32)
    want = np.exp(d32.astype(np.float64) * -np.float64(1.3 / float(d32.max())))
    assert physics.transmission(d32, beta=1.3, dtype=np.float64).tobytes() == want.tobytes()
    r = depth.astype(np.float32)  # depth's float64 values are not float32 ones: rounding moves them
    want = np.exp(r * -np.float32(1.3 / float(r.max())))
    got = physics.transmission(depth, beta=1.3, dtype=np.float32)
    assert got.dtype == np.float32 and got.tobytes() == want.tobytes()


def test_haze_hand_value():
    """One pixel by hand: J = 0.2, A = 0.9, t = exp(-0.8): I = 0.2 t + 0.9 (1 - t)."""
    clear = np.full((1, 2, 3), 0.2)
    depth = np.array([[5.0, 10.0]])  # the far pixel has d / max d = 1
    hazy, t = physics.synthesize_haze(clear, depth, airlight=0.9, beta=0.8)
    t_far = math.exp(-0.8)
    assert hazy[0, 1, 0] == pytest.approx(0.2 * t_far + 0.9 * (1 - t_far), abs=TOL_F32)
    assert t[0, 1] == pytest.approx(t_far, rel=TOL_F32)


# -- properties ------------------------------------------------------------------------------


def test_transmission_in_unit_interval_and_monotone():
    _, depth = _scene()
    t = physics.transmission(depth, beta=1.6)
    assert t.min() > 0 and t.max() <= 1
    order = np.argsort(depth, axis=None)
    assert np.all(np.diff(t.ravel()[order]) <= 0), "t must fall as depth grows"
    assert t.min() == pytest.approx(math.exp(-1.6), rel=TOL_F32)


def test_transmission_does_not_change_when_depth_is_scaled():
    """Depth is normalised by its own maximum (docs/references.md, section 2)."""
    _, depth = _scene()
    np.testing.assert_allclose(
        physics.transmission(depth, beta=1.0), physics.transmission(depth * 3.7, beta=1.0), rtol=TOL_F32
    )


def test_missing_depth_is_kept_out_of_the_maximum():
    depth = np.array([[0.0, 2.0], [4.0, 0.0]])
    t = physics.transmission(depth, beta=2.0)
    assert t[1, 0] == pytest.approx(math.exp(-2.0), rel=TOL_F32)
    assert t[0, 0] == 1.0 and t[1, 1] == 1.0


def test_beta_zero_gives_the_clear_image():
    clear, depth = _scene()
    hazy, t = physics.synthesize_haze(clear, depth, airlight=0.7, beta=0.0)
    assert np.all(t == 1)
    np.testing.assert_allclose(hazy, clear, atol=TOL_F32)


@pytest.mark.parametrize("airlight", [0.5, 1.0, (0.6, 0.8, 0.95)])
def test_hazy_pixel_lies_between_clear_and_airlight(airlight):
    clear, depth = _scene(1)
    hazy, _ = physics.synthesize_haze(clear, depth, airlight=airlight, beta=1.2)
    a = np.broadcast_to(np.asarray(airlight, dtype=np.float64), (3,))
    lo = np.minimum(clear, a) - TOL_F32
    hi = np.maximum(clear, a) + TOL_F32
    assert np.all(hazy >= lo) and np.all(hazy <= hi)
    assert hazy.dtype == np.float32 and hazy.shape == clear.shape


def test_haze_matches_float64_formula_on_real_frame(nyu_frame):
    """Eq. 1 on real NYU frames, against the formula written out in float64."""
    rgb, depth = nyu_frame
    clear = rgb / 255.0
    hazy, t = physics.synthesize_haze(clear, depth, airlight=0.83, beta=1.1)
    t64 = np.exp(-1.1 * depth.astype(np.float64) / depth.max())
    i64 = clear * t64[..., None] + 0.83 * (1 - t64[..., None])
    np.testing.assert_allclose(t, t64, atol=TOL_F32)
    np.testing.assert_allclose(hazy, i64, atol=TOL_F32)


def test_recover_radiance_inverts_haze_where_t_is_above_t_min(nyu_frame):
    rgb, depth = nyu_frame
    clear = rgb / 255.0
    hazy, t = physics.synthesize_haze(clear, depth, airlight=(0.7, 0.75, 0.8), beta=1.6)
    recovered = physics.recover_radiance(hazy, t, airlight=(0.7, 0.75, 0.8), t_min=0.1)
    ok = t >= 0.1
    assert ok.mean() > 0.9
    # float32 haze: an error of ~1e-7 in I is amplified by 1 / t <= 10.
    np.testing.assert_allclose(recovered[ok], clear[ok], atol=1e-5)


def test_recover_radiance_bounds_t_below():
    hazy = np.full((2, 2, 3), 0.5)
    t = np.array([[0.0, 0.05], [0.1, 1.0]])
    out = physics.recover_radiance(hazy, t, airlight=0.8, t_min=0.1)
    # (0.5 - 0.8) / max(t, 0.1) + 0.8
    expected = np.array([[-2.2, -2.2], [-2.2, 0.5]])
    np.testing.assert_allclose(out[..., 0], expected, atol=TOL_F32)


def test_depth_from_transmission_inverts_eq3(nyu_frame):
    _, depth = nyu_frame
    t = physics.transmission(depth, beta=0.9)
    back = physics.depth_from_transmission(t, beta=0.9, depth_max=float(depth.max()))
    np.testing.assert_allclose(back, depth, rtol=1e-5)
    assert back.dtype == np.float32 and back.min() >= 0


def test_as_airlight():
    np.testing.assert_array_equal(physics.as_airlight(0.5), np.float32([0.5, 0.5, 0.5]))
    np.testing.assert_array_equal(physics.as_airlight([0.6, 0.7, 1.0]), np.float32([0.6, 0.7, 1.0]))


# -- one test per documented error -----------------------------------------------------------


def test_error_shapes_do_not_match():
    clear, depth = _scene()
    with pytest.raises(ValueError, match=r"same height and width.*\(48, 64, 3\).*\(48, 63\)"):
        physics.synthesize_haze(clear, depth[:, :-1], airlight=0.8, beta=1.0)


def test_error_clear_not_rgb():
    _, depth = _scene()
    with pytest.raises(ValueError, match=r"clear must be an H x W x 3 RGB image, got shape \(48, 64\)"):
        physics.synthesize_haze(depth / depth.max(), depth, airlight=0.8, beta=1.0)


def test_error_depth_not_a_map():
    clear, depth = _scene()
    with pytest.raises(ValueError, match=r"depth must be an H x W map, got shape \(48, 64, 1\)"):
        physics.transmission(depth[..., None], beta=1.0)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_error_non_finite_depth(bad):
    _, depth = _scene()
    depth[3, 4] = bad
    with pytest.raises(ValueError, match=r"depth has 1 non-finite value"):
        physics.transmission(depth, beta=1.0)


def test_error_non_finite_clear():
    clear, depth = _scene()
    clear[0, 0, 1] = np.nan
    with pytest.raises(ValueError, match=r"clear has 1 non-finite value"):
        physics.synthesize_haze(clear, depth, airlight=0.8, beta=1.0)


def test_error_negative_depth():
    _, depth = _scene()
    depth[0, 0] = -0.5
    with pytest.raises(ValueError, match=r"depth must be >= 0 metres.*-0.5"):
        physics.transmission(depth, beta=1.0)


def test_error_all_zero_depth():
    with pytest.raises(ValueError, match=r"depth is zero everywhere"):
        physics.transmission(np.zeros((4, 4)), beta=1.0)


@pytest.mark.parametrize("scale", [255.0, -1.0])
def test_error_clear_outside_unit_range(scale):
    clear, depth = _scene()
    with pytest.raises(ValueError, match=r"clear must lie in \[0, 1\]"):
        physics.synthesize_haze(clear * scale, depth, airlight=0.8, beta=1.0)


def test_error_clear_uint8_is_not_guessed():
    clear, depth = _scene()
    with pytest.raises(ValueError, match=r"clear must be a floating-point array, got dtype uint8.*255"):
        physics.synthesize_haze((clear * 255).astype(np.uint8), depth, airlight=0.8, beta=1.0)


def test_error_depth_not_float():
    with pytest.raises(ValueError, match=r"depth must be a floating-point array, got dtype uint16"):
        physics.transmission(np.full((4, 4), 1000, np.uint16), beta=1.0)


def test_error_beta_beyond_float32():
    _, depth = _scene()
    with pytest.raises(ValueError, match=r"beta must be <= 80"):
        physics.transmission(depth, beta=200.0)


def test_error_recover_bad_hazy():
    clear, depth = _scene()
    hazy, t = physics.synthesize_haze(clear, depth, airlight=0.8, beta=1.0)
    with pytest.raises(ValueError, match=r"hazy must lie in \[0, 1\]"):
        physics.recover_radiance(hazy * 2, t, airlight=0.8)
    with pytest.raises(ValueError, match=r"hazy must be an H x W x 3 RGB image"):
        physics.recover_radiance(hazy[..., 0], t, airlight=0.8)
    with pytest.raises(ValueError, match=r"same height and width"):
        physics.recover_radiance(hazy, t[:-1], airlight=0.8)
    bad = hazy.copy()
    bad[1, 1, 1] = np.nan
    with pytest.raises(ValueError, match=r"hazy has 1 non-finite value"):
        physics.recover_radiance(bad, t, airlight=0.8)
    bad_t = t.copy()
    bad_t[2, 2] = np.nan
    with pytest.raises(ValueError, match=r"transmission has 1 non-finite value"):
        physics.recover_radiance(hazy, bad_t, airlight=0.8)


def test_error_negative_beta():
    _, depth = _scene()
    with pytest.raises(ValueError, match=r"beta must be >= 0, got -0.1"):
        physics.transmission(depth, beta=-0.1)


@pytest.mark.parametrize("airlight", [0.0, 1.2, -0.3, (0.5, 1.5, 0.5), (0.5, 0.5), np.nan, "white"])
def test_error_airlight_outside_unit_interval(airlight):
    clear, depth = _scene()
    with pytest.raises(ValueError, match=r"airlight must"):
        physics.synthesize_haze(clear, depth, airlight=airlight, beta=1.0)


def test_error_recover_t_min_out_of_range():
    clear, depth = _scene()
    hazy, t = physics.synthesize_haze(clear, depth, airlight=0.8, beta=1.0)
    with pytest.raises(ValueError, match=r"t_min must lie in \(0, 1\]"):
        physics.recover_radiance(hazy, t, airlight=0.8, t_min=0.0)


def test_error_recover_transmission_out_of_range():
    clear, depth = _scene()
    hazy, t = physics.synthesize_haze(clear, depth, airlight=0.8, beta=1.0)
    with pytest.raises(ValueError, match=r"transmission must lie in \[0, 1\]"):
        physics.recover_radiance(hazy, t * 2, airlight=0.8)


def test_error_depth_from_transmission_bad_parameters():
    t = np.full((3, 3), 0.5)
    with pytest.raises(ValueError, match=r"beta must be > 0, got 0.0"):
        physics.depth_from_transmission(t, beta=0.0, depth_max=5.0)
    with pytest.raises(ValueError, match=r"depth_max must be > 0 metres"):
        physics.depth_from_transmission(t, beta=1.0, depth_max=0.0)
    with pytest.raises(ValueError, match=r"transmission must lie in \(0, 1\]"):
        physics.depth_from_transmission(np.zeros((3, 3)), beta=1.0, depth_max=5.0)
    with pytest.raises(ValueError, match=r"transmission must lie in \(0, 1\]"):
        physics.depth_from_transmission(np.full((3, 3), 1.5), beta=1.0, depth_max=5.0)
    with pytest.raises(ValueError, match=r"transmission has 1 non-finite value"):
        physics.depth_from_transmission(np.array([[0.5, np.inf]]), beta=1.0, depth_max=5.0)


def test_float64_haze_matches_the_formula_to_rounding(nyu_frame):
    rgb, depth = nyu_frame
    clear = rgb / 255.0
    hazy, t = physics.synthesize_haze(clear, depth, airlight=(0.6, 0.7, 0.8), beta=1.3, dtype=np.float64)
    assert hazy.dtype == np.float64 and t.dtype == np.float64
    t64 = np.exp(-1.3 * depth.astype(np.float64) / float(depth.max()))
    np.testing.assert_allclose(t, t64, rtol=1e-15)
    expected = clear * t64[..., None] + np.array([0.6, 0.7, 0.8]) * (1 - t64[..., None])
    np.testing.assert_allclose(hazy, expected, atol=1e-15)


def test_error_dtype():
    _, depth = _scene()
    with pytest.raises(ValueError, match=r"dtype must be float32 or float64, got float16"):
        physics.transmission(depth, beta=1.0, dtype=np.float16)


def test_quantised_haze_is_rounded_float64_haze(nyu_frame):
    """The generator's 8-bit haze: round(255 I) with I from synthesize_haze in float64."""
    rgb, depth = nyu_frame
    for airlight in (0.73, (0.55, 0.8, 0.95)):
        hazy8, t = physics.quantised_haze(rgb, depth, airlight=airlight, beta=1.1)
        ref, t_ref = physics.synthesize_haze(rgb / 255.0, depth, airlight=airlight, beta=1.1, dtype=np.float64)
        np.testing.assert_array_equal(hazy8, np.rint(ref * 255).astype(np.uint8))
        np.testing.assert_array_equal(t, t_ref)
        assert hazy8.dtype == np.uint8 and t.dtype == np.float64


@pytest.mark.parametrize("band_values", [1, 3 * 13 * 2, 3 * 13 * 5 + 7, 1 << 16])
def test_quantised_haze_whatever_the_band(monkeypatch, band_values):
    """The haze is made a band of rows at a time: bands of one row, of two, of a height that
    does not divide the image's, and the whole image in one give the rounded float64 haze of
    the formula written out, grey and per-channel airlight, float32 and float64 depth."""
    monkeypatch.setattr(physics, "_HAZE_BAND_VALUES", band_values)
    rng = np.random.default_rng(5)
    rgb = rng.integers(0, 256, (11, 13, 3), dtype=np.uint8)
    for depth in (rng.uniform(0, 9, (11, 13)), rng.uniform(0, 9, (11, 13)).astype(np.float32)):
        for airlight in (0.8, (0.6, 0.75, 0.95)):
            hazy8, t = physics.quantised_haze(rgb, depth, airlight=airlight, beta=1.3)
            t_want = np.exp(-1.3 * depth.astype(np.float64) / float(depth.max()))
            a255 = np.broadcast_to(np.asarray(airlight, np.float64) * 255.0, (3,))
            value = rgb * t_want[..., None] + (1.0 - t_want[..., None]) * a255
            want = np.rint(value)
            np.testing.assert_allclose(t, t_want, rtol=1e-15, atol=0)
            # the bytes: equal wherever the formula is not within rounding error of a half
            near_half = np.abs(value % 1 - 0.5) < 1e-9
            assert np.array_equal(hazy8[~near_half], want.astype(np.uint8)[~near_half])


def test_quantised_haze_hand_value():
    """clear 51 (J = 0.2), A = 0.9, t = exp(-0.8) at the far pixel: 255 I = 51 t + 229.5 (1 - t)
    = 149.25..., stored as 149."""
    clear = np.full((1, 2, 3), 51, np.uint8)
    hazy8, _ = physics.quantised_haze(clear, np.array([[5.0, 10.0]]), airlight=0.9, beta=0.8)
    t = math.exp(-0.8)
    assert round(51 * t + 229.5 * (1 - t)) == 149 and hazy8[0, 1, 0] == 149


def test_error_quantised_haze_needs_uint8():
    clear, depth = _scene()
    with pytest.raises(ValueError, match=r"clear must be an 8-bit image \(uint8\), got dtype float64"):
        physics.quantised_haze(clear, depth, airlight=0.8, beta=1.0)


def test_depth_from_transmission_keeps_small_depths_of_float64_transmission():
    """Near t = 1, -ln t taken in float32 kept only ~3 digits of a 0.1 mm depth in a 10 m
    scene; the log is taken in float64, so the float32 result is correctly rounded."""
    depth = np.array([[1e-4, 1e-3, 1e-2, 10.0]])
    t = np.exp(-0.4 * depth / 10.0)
    back = physics.depth_from_transmission(t, beta=0.4, depth_max=10.0)
    np.testing.assert_allclose(back, depth, rtol=1e-6)
