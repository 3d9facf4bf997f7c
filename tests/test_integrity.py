"""A dataset, a protocol and a leaderboard cannot claim what they are not (issue 13, finding 2).

Each test makes one of the edits a hostile or careless user made, and checks that it is refused
with a line naming what was edited, before anything is scored or written."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from hazebench import open_dataset
from hazebench.cli import main
from hazebench.dataset import DatasetError
from hazebench.leaderboard import COLUMNS, read_leaderboard, update_leaderboard
from hazebench.protocol import ProtocolError, builtin_protocols, load_protocol, recorded_protocol
from tests.support import small_rooms_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return small_rooms_dataset(tmp_path_factory.mktemp("integrity"))


def _copy(dataset: Path, tmp_path: Path) -> Path:
    import shutil

    out = tmp_path / "copy"
    shutil.copytree(dataset, out)
    return out


def _edit_info(data: Path, change) -> None:
    info = json.loads((data / "dataset.json").read_text())
    change(info)
    (data / "dataset.json").write_text(json.dumps(info))


def _retext(info: dict, old: str, new: str) -> None:
    """Edit the protocol's text and bring its sha256 and its fields along: a careful forgery."""
    p = info["protocol"]
    assert old in p["text"]
    p["text"] = p["text"].replace(old, new)
    p["sha256"] = hashlib.sha256(p["text"].encode()).hexdigest()


def _rehash_manifest(data: Path, manifest: pd.DataFrame) -> None:
    manifest.to_parquet(data / "manifest.parquet", index=False)
    _edit_info(data, lambda info: info["manifest"].update(
        sha256=hashlib.sha256((data / "manifest.parquet").read_bytes()).hexdigest()))


def test_an_intact_dataset_opens(dataset):
    ds = open_dataset(dataset)
    assert ds.protocol.text == Path(ds.protocol.path).read_text()


# -- the protocol recorded in dataset.json ----------------------------------------------------


@pytest.mark.parametrize("field,value,named", [
    (("scoring", "ssim_flavour"), "global", "scoring.ssim_flavour"),
    (("scoring", "input_size"), [64, 64], "scoring.input_size"),
    (("haze", "beta"), [9.0, 9.0], "haze.beta"),
    (("name",), "lee2020", "name"),
    (("version",), 7, "version"),
])
def test_a_hand_edited_protocol_field_is_refused(dataset, tmp_path, field, value, named):
    data = _copy(dataset, tmp_path)

    def change(info):
        table = info["protocol"]
        for k in field[:-1]:
            table = table[k]
        table[field[-1]] = value

    _edit_info(data, change)
    with pytest.raises(DatasetError, match=rf"differs from its own text in .*{named}.*: the record was edited"):
        open_dataset(data)


def test_an_edited_protocol_text_is_refused_by_its_sha256(dataset, tmp_path):
    data = _copy(dataset, tmp_path)
    _edit_info(data, lambda info: info["protocol"].update(
        text=info["protocol"]["text"].replace('ssim_flavour = "wang2004"', 'ssim_flavour = "global"')))
    with pytest.raises(DatasetError, match=r"the protocol's text does not have its recorded sha256: it was edited"):
        open_dataset(data)


def test_renamed_to_a_builtin_protocol_is_refused_even_when_forged_carefully(dataset, tmp_path):
    """The edit that put 16 rooms tuples into leaderboards/lee2020.csv: text, fields and sha256 all
    changed together. Only the built-in file itself may carry the name."""
    data = _copy(dataset, tmp_path)

    def change(info):
        _retext(info, 'name = "small"', 'name = "lee2020"')
        info["protocol"]["name"] = "lee2020"

    _edit_info(data, change)
    with pytest.raises(DatasetError, match=r"protocol 'lee2020' v3 \(sha256 \w+\) is not this hazebench's built-in "
                                           r"'lee2020' \(sha256 \w+\): a protocol of your own needs a name of its own"):
        open_dataset(data)


def test_other_haze_forged_into_text_fields_and_sha256_is_refused_by_the_draws(dataset, tmp_path):
    """haze.beta = [9, 9] written consistently everywhere in dataset.json: the manifest's betas are
    not what that protocol draws, so the claim falls apart at the first tuple."""
    data = _copy(dataset, tmp_path)

    def change(info):
        _retext(info, "beta = [0.4, 1.6]", "beta = [9.0, 9.0]")
        info["protocol"]["haze"]["beta"] = [9.0, 9.0]

    _edit_info(data, change)
    with pytest.raises(DatasetError, match=r"has airlight .* and beta .* in the manifest, but protocol 'small' draws "
                                           r".* and 9.0 for it"):
        open_dataset(data)


def test_a_zeroed_fingerprint_is_refused(dataset, tmp_path):
    data = _copy(dataset, tmp_path)
    _edit_info(data, lambda info: info.update(fingerprint="0" * 64))
    with pytest.raises(DatasetError, match=r"the fingerprint in dataset.json is not the manifest's"):
        open_dataset(data)


@pytest.mark.parametrize("edit,match", [
    (lambda m: m.assign(beta=m.beta.where(m.index != 3, 1.0)), r"tuple \S+ has airlight .* and beta 1.0 in the "
                                                                r"manifest, but protocol 'small' draws"),
    (lambda m: m.assign(airlight_g=m.airlight_g.where(m.index != 0, 0.5)), r"has airlight \[.*0.5.*\]"),
    (lambda m: m.assign(frame=m.frame.where(m.index != 0, 99)), r"\(frame 99, draw \d\) is not one of protocol "
                                                                r"'small'"),
    (lambda m: m.assign(draw=m.draw.where(m.index != 0, 5)), r"\(frame \d+, draw 5\) is not one of"),
    (lambda m: pd.concat([m, m.iloc[[0]]], ignore_index=True), r"the manifest lists a tuple twice"),
])
def test_a_manifest_edited_with_its_checksums_updated_is_refused(dataset, tmp_path, edit, match):
    """The manifest rewritten, dataset.json's manifest sha256 and fingerprint brought along."""
    from hazebench.store import dataset_fingerprint

    data = _copy(dataset, tmp_path)
    m = edit(pd.read_parquet(data / "manifest.parquet"))
    _rehash_manifest(data, m)
    _edit_info(data, lambda info: info.update(fingerprint=dataset_fingerprint(m)))
    with pytest.raises(DatasetError, match=match):
        open_dataset(data)


def test_evaluate_refuses_an_edited_dataset_in_one_line(dataset, tmp_path):
    data = _copy(dataset, tmp_path)
    _edit_info(data, lambda info: info["protocol"]["scoring"].update(ssim_flavour="global"))
    res = CliRunner().invoke(main, ["evaluate", "--model", "hazy", "--data", str(data), "--out",
                                    str(tmp_path / "res"), "--no-leaderboard"])
    assert res.exit_code != 0
    assert res.output.count("\n") == 1 and "scoring.ssim_flavour" in res.output, res.output
    assert not (tmp_path / "res").exists()


# -- protocol files -------------------------------------------------------------------------


def test_a_file_of_your_own_may_not_take_a_builtin_name(tmp_path):
    text = builtin_protocols()["rooms"].read_text().replace("draws_per_frame = 2", "draws_per_frame = 3")
    path = tmp_path / "rooms.toml"
    path.write_text(text)
    with pytest.raises(ProtocolError, match=r"rooms.toml: protocol 'rooms' v3 .* is not this hazebench's built-in "
                                            r"'rooms'"):
        load_protocol(path)
    same = tmp_path / "same.toml"
    same.write_bytes(builtin_protocols()["rooms"].read_bytes())
    assert load_protocol(same).sha256 == load_protocol("rooms").sha256  # the file itself, anywhere, is fine


def test_a_recorded_protocol_round_trips():
    p = load_protocol("lee2020")
    assert recorded_protocol(p.as_dict(), "record") == p


# -- leaderboards ---------------------------------------------------------------------------


def _row(**changes) -> dict:
    p = load_protocol("rooms")
    row = {c: None for c in COLUMNS}
    row.update(source="measured", model="hazy", model_spec="hazy", reference="hazebench", weights=None,
               weights_sha256="", protocol=p.name, protocol_version=p.version, protocol_sha256=p.sha256,
               dataset_fingerprint="f" * 64, split="test", n_tuples=80, ssim_dehazed=0.8, date="2026-12-16")
    row.update(changes)
    return row


def test_a_board_holds_one_protocol(tmp_path):
    board = tmp_path / "mine.csv"
    update_leaderboard(board, _row(protocol="small", protocol_version=1, protocol_sha256="a" * 64))
    before = board.read_bytes(), board.with_suffix(".parquet").read_bytes()
    for other, said in [(dict(protocol_version=2), r"small v2"),
                        (dict(protocol_sha256="b" * 64), r"small v1 \(sha256 bbbbbbbbbbbb\)"),
                        (dict(protocol="other"), r"other v1")]:
        row = _row(**{"protocol": "small", "protocol_version": 1, "protocol_sha256": "a" * 64, "model": "x", **other})
        with pytest.raises(ValueError, match=rf"holds rows of protocol small v1 \(sha256 aaaaaaaaaaaa\); this row is "
                                             rf"{said}.*one board holds one protocol.*nothing was written"):
            update_leaderboard(board, row)
    assert (board.read_bytes(), board.with_suffix(".parquet").read_bytes()) == before


def test_a_builtin_board_takes_only_its_protocol_as_shipped(tmp_path):
    board = tmp_path / "lee2020.csv"
    with pytest.raises(ValueError, match=r"lee2020.csv is the leaderboard of protocol 'lee2020'; this row is rooms v3"):
        update_leaderboard(board, _row())
    with pytest.raises(ValueError, match=r"this row is rooms v3 \(sha256 cccccccccccc\), but the built-in 'rooms' is "
                                         r"v3 \(sha256 \w+\)"):
        update_leaderboard(tmp_path / "rooms.csv", _row(protocol_sha256="c" * 64))
    assert not board.exists() and not (tmp_path / "rooms.csv").exists()


def test_a_lee2020_row_must_score_exactly_the_test_tuples(tmp_path):
    p = load_protocol("lee2020")
    board = tmp_path / "lee2020.csv"
    row = _row(protocol="lee2020", protocol_version=p.version, protocol_sha256=p.sha256, n_tuples=16)
    with pytest.raises(ValueError, match=r"must score all 400 test tuples of the protocol; this one scored 16"):
        update_leaderboard(board, row)
    assert not board.exists()
    update_leaderboard(board, dict(row, n_tuples=400))
    df = read_leaderboard(board)
    assert (df.source == "reported").sum() > 0 and df[df.source == "measured"].protocol_sha256.tolist() == [p.sha256]


def test_the_shipped_boards_record_their_protocols_sha256():
    root = Path(__file__).resolve().parents[1] / "leaderboards"
    for name in ("rooms", "lee2020"):
        df = read_leaderboard(root / f"{name}.csv")
        measured = df[df.source == "measured"]
        assert (measured.protocol_sha256 == load_protocol(name).sha256).all()
        assert not any(isinstance(v, float) and math.isnan(v) for v in df.protocol_sha256)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["rooms", "rooms-realistic"])
def test_the_shipped_rooms_boards_were_measured_on_the_data_this_machine_makes(tmp_path, name):
    """What `hazebench demo` and `generate --split test` make here is the data every measured
    row of the shipped board was scored on (its fingerprint), whatever the machine: the rooms
    and their haze are the same bytes on every CPU (tests/test_same_world.py)."""
    from hazebench.generate import generate
    from hazebench.sources.rooms import RoomsSource

    p = load_protocol(name)
    generate(p, RoomsSource(p.rooms.seed, tuple(p.rooms.size)), tmp_path / "d", splits=["test"])
    made = json.loads((tmp_path / "d" / "dataset.json").read_text())["fingerprint"]
    board = read_leaderboard(Path(__file__).resolve().parents[1] / "leaderboards" / f"{name}.csv")
    measured = board[board.source == "measured"]
    assert len(measured) >= 6 and (measured.dataset_fingerprint == made).all()
    assert (measured.protocol_version == p.version).all()
