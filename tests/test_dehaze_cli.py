"""`hazebench dehaze` on the real hazy photographs in ../shared/data/real_hazy."""

from __future__ import annotations

import cv2
import numpy as np
from click.testing import CliRunner

from hazebench.cli import main
from tests.support import SHARED_DATA, require_shared


def test_dehaze_real_photos_any_size(tmp_path):
    require_shared()
    photos = [SHARED_DATA / "real_hazy" / n for n in ("berman_train_input.png", "anhenghuang_city.png",
                                                       "mayank_test17.bmp")]
    result = CliRunner().invoke(main, ["dehaze", *map(str, photos), "--model", "dcp", "--out", str(tmp_path),
                                       "--max-side", "700"])
    assert result.exit_code == 0, result.output
    for photo in photos:
        original = cv2.imread(str(photo), cv2.IMREAD_COLOR)
        out = cv2.imread(str(tmp_path / f"{photo.stem}_dehazed.png"), cv2.IMREAD_COLOR)
        t = cv2.imread(str(tmp_path / f"{photo.stem}_transmission.png"), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(tmp_path / f"{photo.stem}_depth.png"), cv2.IMREAD_COLOR)
        assert out.shape == original.shape and t.shape == original.shape[:2] and depth.shape == original.shape
        assert np.load(tmp_path / f"{photo.stem}_depth.npy").shape == original.shape[:2]
        assert np.abs(out.astype(int) - original.astype(int)).mean() > 2, "DCP changed the photo"


def test_dehaze_with_a_dehazed_only_model(tmp_path):
    require_shared()
    photo = SHARED_DATA / "real_hazy" / "berman_pumpkins_input.png"
    result = CliRunner().invoke(main, ["dehaze", str(photo), "--model", "hazy", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    out = cv2.imread(str(tmp_path / "berman_pumpkins_input_dehazed.png"), cv2.IMREAD_COLOR)
    np.testing.assert_array_equal(out, cv2.imread(str(photo), cv2.IMREAD_COLOR))
    assert not (tmp_path / "berman_pumpkins_input_depth.png").exists()


def test_dehaze_errors(tmp_path):
    bad = tmp_path / "x.png"
    bad.write_bytes(b"not an image")
    result = CliRunner().invoke(main, ["dehaze", str(bad), "--model", "hazy", "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "x.png: not a PNG, JPEG or BMP image" in result.output, result.output


def test_dehaze_refuses_a_photo_with_transparency(tmp_path):
    """A soft alpha edge (3594 pixels): flattened onto some background, those pixels would show a
    colour no camera saw, so the photo is refused, saying how to fix it."""
    require_shared()
    photo = SHARED_DATA / "real_hazy" / "anhenghuang_trees.png"
    result = CliRunner().invoke(main, ["dehaze", str(photo), "--model", "hazy", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "anhenghuang_trees.png: has transparency (3594 of 777948 pixels not fully opaque); flatten it" in (
        result.output)


def test_dehaze_refuses_two_photos_of_one_name(tmp_path):
    img = np.zeros((20, 30, 3), np.uint8)
    for name in ("p.png", "p.jpg"):
        cv2.imwrite(str(tmp_path / name), img)
    result = CliRunner().invoke(main, ["dehaze", str(tmp_path / "p.png"), str(tmp_path / "p.jpg"), "--model", "hazy",
                                       "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "would write the same outputs (p_*.png)" in result.output
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
