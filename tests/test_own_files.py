"""A dataset reads only its own files (issue 23, finding 2): manifest file columns and
dataset.json's file list edited to ``../outside``, an absolute path or a symbolic link out are
refused by open_dataset, verify and evaluate, naming the row, and the message says nothing of
the outside file (its size, whether it exists)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from hazebench import open_dataset
from hazebench.cli import main
from hazebench.dataset import DatasetError
from tests.test_integrity import _edit_info, _rehash_manifest


@pytest.fixture(scope="module", params=["hdf5", "png"])
def dataset(request, tmp_path_factory) -> Path:
    from hazebench.protocol import load_protocol
    from tests.support import generate_rooms, small_rooms_protocol

    tmp = tmp_path_factory.mktemp(f"own-{request.param}")
    generate_rooms(load_protocol(small_rooms_protocol(tmp, train=2, test=2, size=(32, 32))), tmp / "data",
                   fmt=request.param)
    return tmp / "data"


def _copy(dataset: Path, tmp_path: Path) -> Path:
    out = tmp_path / "box" / "copy"
    shutil.copytree(dataset, out)
    return out


def _outside(tmp_path: Path, data: Path, rel: str) -> Path:
    """A copy of the dataset's own file ``rel`` outside it (so that a read would succeed)."""
    target = tmp_path / "outside" / Path(rel).name
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(data / rel, target)
    return target


def _refused(data: Path, match: str) -> None:
    with pytest.raises(DatasetError, match=match) as err:
        open_dataset(data)
    assert "bytes" not in str(err.value) and "outside/" not in str(err.value).split("names")[0]
    for args in (["verify", str(data)], ["evaluate", "--model", "hazy", "--data", str(data), "--no-leaderboard",
                                         "--out", str(data.parent / "res")]):
        res = CliRunner().invoke(main, args)
        assert res.exit_code == 2 and "intact" not in res.output, res.output
    assert not (data.parent / "res").exists()


@pytest.mark.parametrize("column", ["file", "clear_file", "depth_file"])
@pytest.mark.parametrize("how", ["dotdot", "absolute"])
def test_a_manifest_row_pointing_outside_is_refused(dataset, tmp_path, column, how):
    data = _copy(dataset, tmp_path)
    m = pd.read_parquet(data / "manifest.parquet")
    target = _outside(tmp_path, data, m.loc[0, column])
    m.loc[0, column] = "../../outside/" + target.name if how == "dotdot" else str(target)
    _rehash_manifest(data, m)
    _refused(data, rf"tuple {m.loc[0, 'tuple_id']}'s {column} names .*not a relative path inside the dataset")


def test_a_symbolic_link_out_of_the_dataset_is_refused(dataset, tmp_path):
    data = _copy(dataset, tmp_path)
    rel = sorted(json.loads((data / "dataset.json").read_text())["files"])[0]
    target = _outside(tmp_path, data, rel)
    (data / rel).unlink()
    (data / rel).symlink_to(target)
    _refused(data, r"leads outside the dataset \(a symbolic link\)")


def test_a_row_naming_a_file_the_dataset_does_not_list_is_refused(dataset, tmp_path):
    """Inside the folder but not one of dataset.json's hashed files: verify could not vouch for it."""
    data = _copy(dataset, tmp_path)
    m = pd.read_parquet(data / "manifest.parquet")
    shutil.copy(data / m.loc[0, "file"], data / "stray.bin")
    m.loc[0, "file"] = "stray.bin"
    _rehash_manifest(data, m)
    _refused(data, r"names 'stray.bin', which is not one of dataset.json's data files")


@pytest.mark.parametrize("rel", ["/etc/passwd", "../../../../etc/passwd", "a/../../x"])
def test_dataset_json_listing_an_outside_file_is_refused_without_disclosing_it(dataset, tmp_path, rel):
    """The attack that was refused but disclosed /etc/passwd's size."""
    data = _copy(dataset, tmp_path)
    _edit_info(data, lambda info: info["files"].update({rel: {"bytes": 1, "sha256": "0" * 64}}))
    _refused(data, r"dataset.json's list of data files names .*not a relative path inside the dataset")


def test_the_manifest_path_must_be_the_datasets_own(dataset, tmp_path):
    data = _copy(dataset, tmp_path)
    shutil.copy(data / "manifest.parquet", tmp_path / "box" / "manifest.parquet")
    _edit_info(data, lambda info: info["manifest"].update(path="../manifest.parquet"))
    _refused(data, r"dataset.json's manifest names '../manifest.parquet'")
