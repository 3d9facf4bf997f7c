"""The built-in rooms against the real indoor frames of ../shared/data (issue 11's bar).

The reference ranges are computed here, from the real frames, every run: nothing measured
once is written down. Rooms renderer v1 failed both tests (8 of the 9 statistics outside the
real range, hazy-input SSIM 0.966 against 0.835; see docs/realism.md); the last test shows
that the same rule rejects frames made smooth and bright the way v1's were.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hazebench import realism
from hazebench.protocol import load_protocol
from hazebench.sources.rooms import RoomsSource
from tests.support import SHARED_DATA, require_shared_root

ROOMS = load_protocol("rooms")
LEE2020 = load_protocol("lee2020")
N_FRAMES = 40
DRAWS = 8  # haze draws per frame, the same for both sets


@pytest.fixture(scope="module")
def reference():
    require_shared_root()
    return list(realism.reference_frames(SHARED_DATA))


@pytest.fixture(scope="module")
def rooms_frames():
    src = RoomsSource(seed=ROOMS.rooms.seed, size=ROOMS.rooms.size)
    return [src.read(i) for i in ROOMS.frames("test")[:N_FRAMES]]


@pytest.fixture(scope="module")
def report(reference, rooms_frames):
    return realism.realism_report(rooms_frames, reference, LEE2020, draws=DRAWS)


@pytest.mark.slow
def test_rooms_statistics_lie_inside_the_real_frames_range(report):
    """Each statistic's mean over 40 rooms test frames lies within the real frames' range (min
    to max over the real frames, widened by 10 % of its width on each side)."""
    rows = {r["name"]: r for r in report.rows()}
    outside = {name: (round(rows[name]["candidate"]["mean"], 4), [round(b, 4) for b in rows[name]["bounds"]])
               for name in realism.STATISTICS if not rows[name]["inside"]}
    assert not outside, f"rooms statistics outside the real frames' range: {outside}"
    assert report.candidate.n_dense == N_FRAMES and report.reference.n_dense == 5


@pytest.mark.slow
def test_rooms_hazy_input_ssim_is_within_004_of_the_real_frames(report):
    """lee2020's haze distribution, the same draws for both sets, scored as the ``hazy``
    baseline is: the rooms mean lies within 0.04 of the real frames' mean."""
    real = report.reference.values(realism.SSIM_ROW).mean()
    rooms = report.candidate.values(realism.SSIM_ROW).mean()
    assert abs(rooms - real) <= realism.SSIM_TOLERANCE, f"rooms {rooms:.4f} against real {real:.4f}"
    # the haze did something to both: neither set is left near SSIM 1
    assert real < 0.95 and rooms < 0.95


@pytest.mark.slow
def test_the_rule_rejects_smooth_bright_frames(reference, rooms_frames):
    """Frames made the way v1's looked (no fine texture, walls near the airlight) fail: the
    test above is not one that any rendered frame passes."""
    smooth = []
    for f in rooms_frames[:10]:
        x = cv2.GaussianBlur(f.rgb.astype(np.float32), (0, 0), 4.0)
        x = 255 - 0.45 * (255 - x)  # washed out towards white
        smooth.append((np.clip(np.rint(x), 0, 255).astype(np.uint8), f.depth))
    rep = realism.realism_report(smooth, reference, LEE2020, draws=2)
    inside = {r["name"]: r["inside"] for r in rep.rows()}
    failed = [n for n in ("local_std_mean", "gradient_mean", "intensity_mean", "dark_share", realism.SSIM_ROW)
              if not inside[n]]
    assert len(failed) >= 4, inside
