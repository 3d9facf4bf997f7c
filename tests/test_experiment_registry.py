"""Experiments are found as models are (issue 25): through the entry-point group
``hazebench.experiments``. A third party's table, with an option of its own, runs through
``hazebench experiment`` without an edit to the core; no torch is needed for a table whose rows
train nothing."""

from __future__ import annotations

import types

import pytest
from click.testing import CliRunner

from hazebench import experiments as ex
from hazebench.baselines import lee2020_tables
from hazebench.cli import main
from hazebench.contract import TaskOption
from hazebench.leaderboard import read_leaderboard
from hazebench.protocol import builtin_protocols, load_protocol
from tests.support import small_rooms_dataset


def _toy_module(name="toy-table"):
    module = types.ModuleType("toy_tables")
    module.OPTIONS = (TaskOption("toy_knob", "low", "A stranger's option.", choices=("low", "high")),)
    module.EXPERIMENTS = {name: {
        "title": "A stranger's table", "reported": "none", "reported_on": "nothing published",
        "metrics": ("ssim_dehazed",), "select": "val_ssim_dehazed",
        "entries": (lee2020_tables.Entry("hazy", "hazy", None),)}}
    return module


@pytest.fixture
def with_toy(monkeypatch):
    toy = _toy_module()
    monkeypatch.setattr(ex, "_modules", lambda: (lee2020_tables, toy))
    return toy


def test_a_third_partys_table_and_its_option_run_through_the_command(with_toy, tmp_path):
    data = small_rooms_dataset(tmp_path, train=1, test=1, size=(32, 32))
    help_text = CliRunner().invoke(main, ["experiment", "--help"]).output
    assert "--toy-knob [low|high]" in help_text and "toy-table" in help_text
    assert "--variant" in help_text  # hazebench's own tables keep theirs
    r = CliRunner().invoke(main, ["experiment", "toy-table", "--data", str(data), "--out", str(tmp_path / "x"),
                                  "--no-real-frames", "--toy-knob", "high"])
    assert r.exit_code == 0, r.output
    board = read_leaderboard(tmp_path / "x" / "toy-table.csv")
    assert list(board["model"]) == ["hazy"] and 0 < board["ssim_dehazed"].iloc[0] <= 1
    assert "# A stranger's table" in (tmp_path / "x" / "toy-table.md").read_text()
    bad = CliRunner().invoke(main, ["experiment", "toy-table", "--data", str(data), "--out", str(tmp_path / "y"),
                                    "--toy-knob", "medium"])
    assert bad.exit_code == 2 and "medium" in bad.output


def test_without_the_stranger_the_command_forgets_its_table(with_toy, monkeypatch):
    monkeypatch.setattr(ex, "_modules", lambda: (lee2020_tables,))
    r = CliRunner().invoke(main, ["experiment", "--help"])
    assert "toy-knob" not in r.output and "toy-table" not in r.output and "table3" in r.output


def test_two_modules_declaring_one_experiment_are_refused(monkeypatch):
    monkeypatch.setattr(ex, "_modules", lambda: (lee2020_tables, _toy_module("table3")))
    with pytest.raises(ValueError, match="'table3' is declared twice"):
        ex.experiments()


def test_a_declared_option_that_clashes_is_refused(monkeypatch):
    """A stranger's option named like one of the command's own (--epochs), or one option
    declared twice in two ways, is refused by name rather than shadowing the other."""
    clashing = _toy_module()
    clashing.OPTIONS = (TaskOption("epochs", "3", "Shadows the loop's --epochs."),)
    monkeypatch.setattr(ex, "_modules", lambda: (lee2020_tables, clashing))
    r = CliRunner().invoke(main, ["experiment", "--help"])
    assert r.exit_code == 2 and "declares options the command has already: epochs" in r.output
    twice = _toy_module("other-table")
    twice.OPTIONS = (TaskOption("variant", "small", "Another default.", choices=("paper", "small")),)
    monkeypatch.setattr(ex, "_modules", lambda: (lee2020_tables, twice))
    with pytest.raises(ValueError, match="option 'variant' is declared twice, differently"):
        ex.experiment_options()


def test_the_registered_group_finds_the_papers_tables():
    assert {"table3", "table4", "table5"} <= set(ex.experiments())
    assert ex.real_frames_spec("table3") == lee2020_tables.REAL_FRAMES


def test_the_real_frames_protocol_changes_only_what_it_names():
    """Against the same rewrite spelt out as literal replacements (how the protocol was made
    before the spec was declared): the same bytes, comments kept; and it loads."""
    base = builtin_protocols()["folder"].read_text()
    scoring = types.SimpleNamespace(input_size=(64, 96), image_score_size=(64, 96), depth_score_size=None)
    spec = {"base": "folder", "name": "real-nyu", "draws": 8}
    expected = (base.replace('name = "folder"', 'name = "real-nyu"')
                .replace("draws_per_frame = 4", "draws_per_frame = 8")
                .replace("input_size = [512, 512]", "input_size = [64, 96]")
                .replace("image_score_size = [512, 512]", "image_score_size = [64, 96]"))
    assert expected != base
    text = ex.real_frames_protocol(base, spec, scoring)
    assert text == expected
    assert 'depth_score_size = "native"   # score depth' in text


def test_the_real_frames_protocol_loads_with_what_it_was_given(tmp_path):
    base = builtin_protocols()["folder"].read_text()
    scoring = types.SimpleNamespace(input_size=(64, 96), image_score_size=(32, 48), depth_score_size=(16, 24))
    path = tmp_path / "real.toml"
    path.write_text(ex.real_frames_protocol(base, {"base": "folder", "name": "real-x", "draws": 3}, scoring))
    p = load_protocol(path)
    assert (p.name, p.haze.draws_per_frame) == ("real-x", 3)
    assert (tuple(p.scoring.input_size), tuple(p.scoring.image_score_size), tuple(p.scoring.depth_score_size)) == (
        (64, 96), (32, 48), (16, 24))


def test_a_base_protocol_without_haze_draws_is_refused():
    pairs = builtin_protocols()["pairs"].read_text()
    scoring = types.SimpleNamespace(input_size=None, image_score_size=None, depth_score_size=None)
    with pytest.raises(ValueError, match="sets no draws_per_frame"):
        ex.real_frames_protocol(pairs, {"base": "pairs", "name": "real-x", "draws": 3}, scoring)
