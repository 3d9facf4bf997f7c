"""Names that become paths (issue 23, finding 1): protocol names, split names, --set-name and the
default results folder are safe names (hazebench.names), refused in one line before any work;
nothing is written outside the folders a command was given."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from hazebench.cli import main
from hazebench.names import MAX_NAME, UnsafeNameError, check_name, inside, is_safe_name, slug
from hazebench.protocol import ProtocolError, load_protocol
from tests.support import small_rooms_dataset, small_rooms_protocol


def _files(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


@pytest.mark.parametrize("name", ["/tmp/x", "../../../escape", "a/b", "x\nhazebench: ok", "", "x" * 5000, ".hidden",
                                  "..", "tab\there", "naïve"])
def test_unsafe_names_are_refused(name):
    assert not is_safe_name(name)
    with pytest.raises(UnsafeNameError) as err:
        check_name(name, "the name")
    assert "\n" not in str(err.value)  # one line, whatever the name holds


@pytest.mark.parametrize("name", ["lee2020", "rooms-realistic", "dcp+rgbdepth", "a.b_c=d-1", "x" * MAX_NAME])
def test_safe_names_pass(name):
    assert check_name(name, "the name") == name


def test_slug_makes_any_folder_name_safe():
    assert slug("SOTS indoor (v2)") == "SOTS-indoor-v2-"
    for raw in ["SOTS indoor (v2)", "../..", "", "\n", "é" * 300, "-x"]:
        assert is_safe_name(slug(raw)), raw


def test_inside_refuses_a_path_that_leaves_its_folder(tmp_path):
    assert inside(tmp_path, "a", "b.csv") == tmp_path / "a" / "b.csv"
    with pytest.raises(UnsafeNameError, match="outside"):
        inside(tmp_path / "boards", "..", "x.csv")
    (tmp_path / "boards").mkdir()
    (tmp_path / "boards" / "link").symlink_to(tmp_path.parent)
    with pytest.raises(UnsafeNameError, match="outside"):
        inside(tmp_path / "boards", "link", "x.csv")


@pytest.mark.parametrize("name", ["/tmp/x", "../../../escape", "x\\nhazebench: ok", "", "x" * 5000])
def test_a_protocol_with_an_unsafe_name_is_refused_before_any_work(tmp_path, monkeypatch, name):
    """The attacks of finding 1: evaluate wrote /tmp/x.csv, ./escape.csv above leaderboards/, a
    forged 'hazebench: ok' line, leaderboards/.csv; a 5,000-character name failed with Errno 36."""
    path = small_rooms_protocol(tmp_path, train=2, test=1, size=(32, 32))
    path.write_text(path.read_text().replace('name = "small"', f'name = "{name}"'))
    with pytest.raises(ProtocolError, match=r"name: the protocol name .* is not a safe name"):
        load_protocol(path)
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    runner = CliRunner()
    for args in (["protocols", "show", str(path)], ["generate", "--protocol", str(path), "--out", "d"]):
        res = runner.invoke(main, args)
        assert res.exit_code == 2 and "is not a safe name" in res.output
        assert res.output.count("\n") == 1 and res.output.startswith("hazebench: error: ")  # no forged line
    assert _files(work) == set()  # nothing written, not even a plan file


def test_a_dataset_recording_an_unsafe_protocol_name_is_refused(tmp_path):
    data = small_rooms_dataset(tmp_path, train=2, test=1, size=(32, 32))
    info = json.loads((data / "dataset.json").read_text())
    info["protocol"]["name"] = "../../escape"
    info["protocol"]["text"] = info["protocol"]["text"].replace('name = "small"', 'name = "../../escape"')
    (data / "dataset.json").write_text(json.dumps(info))
    from hazebench import open_dataset
    from hazebench.dataset import DatasetError

    with pytest.raises((DatasetError, ProtocolError), match="not a safe name|edited|sha256"):
        open_dataset(data)


def _pairs_folder(root: Path) -> Path:
    rng = np.random.default_rng(0)
    for k in (1, 2):
        clear = cv2.GaussianBlur(rng.integers(0, 256, (32, 48, 3), dtype=np.uint8), (5, 5), 0)
        hazy = np.rint(clear * 0.6 + 255 * 0.8 * 0.4).astype(np.uint8)
        (root / "hazy").mkdir(parents=True, exist_ok=True)
        (root / "GT").mkdir(exist_ok=True)
        cv2.imwrite(str(root / f"hazy/{k}.png"), hazy)
        cv2.imwrite(str(root / f"GT/{k}.png"), clear)
    return root


@pytest.mark.parametrize("set_name", ["../../../pwnset", "/tmp/pwn", "a\nb", ""])
def test_an_unsafe_set_name_is_refused_before_any_work(tmp_path, monkeypatch, set_name):
    pairs = _pairs_folder(tmp_path / "pairs")
    work = tmp_path / "cwd" / "deep" / "deeper"
    work.mkdir(parents=True)
    monkeypatch.chdir(work)
    res = CliRunner().invoke(main, ["evaluate", "--model", "hazy", "--data", str(pairs), "--layout", "same-name",
                                    "--set-name", set_name])
    assert res.exit_code == 2 and "the set name (--set-name)" in res.output and res.output.count("\n") == 1
    assert _files(tmp_path / "cwd") == {"deep", "deep/deeper"}


def test_a_folder_name_that_is_not_safe_becomes_a_safe_set_name(tmp_path, monkeypatch):
    pairs = _pairs_folder(tmp_path / "My pairs (v2)")
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(main, ["evaluate", "--model", "hazy", "--data", str(pairs), "--layout", "same-name"])
    assert res.exit_code == 0, res.output
    assert [p.name for p in (tmp_path / "leaderboards").glob("*.csv")] == ["pairs-My-pairs-v2-.csv"]


def test_a_split_that_is_not_a_safe_name_writes_nothing(tmp_path, monkeypatch):
    data = small_rooms_dataset(tmp_path, train=2, test=1, size=(32, 32))
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    res = CliRunner().invoke(main, ["evaluate", "--model", "dcp", "--data", str(data), "--split", "../../x"])
    assert res.exit_code == 2 and res.output.count("\n") == 1
    assert _files(work) == set()


def test_the_default_results_folder_is_a_safe_name(tmp_path, monkeypatch):
    """A model's registered name (a third party's) or a --set value that is not safe cannot
    become a folder under results/: evaluate asks for --out instead, before any work."""
    from hazebench.harness import evaluate
    from hazebench.models import Model, Prediction

    class Odd(Model):
        name = "../../odd"
        outputs = ("dehazed",)

        def predict(self, hazy):
            return Prediction(dehazed=hazy)

    data = small_rooms_dataset(tmp_path, train=2, test=1, size=(32, 32))
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    with pytest.raises(UnsafeNameError, match=r"the default results folder .* pass --out"):
        evaluate("odd", data, split="test", model=Odd())
    assert _files(work) == set()
