"""A model's own parameters from the command line (issue 14, part 4): `--set NAME=VALUE`, typed
as the model's defaults, validated by the model, recorded, and a row of their own."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from hazebench.cli import main
from hazebench.leaderboard import read_leaderboard
from hazebench.models import ModelError, load_model, model_parameters, params_text, parse_model_params
from tests.support import small_rooms_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return small_rooms_dataset(tmp_path_factory.mktemp("params"), train=2, test=2, draws=1)


def test_the_parameters_of_a_prior_are_its_methods():
    from hazebench.baselines.dcp import DarkChannelPrior

    assert model_parameters(DarkChannelPrior) == {"patch": 15, "omega": 0.95, "top": 0.001, "t0": 0.1, "radius": 60,
                                                  "eps": 1e-4}


def test_values_are_typed_as_the_defaults():
    assert parse_model_params("dcp", ["omega=0.8", "patch=7"]) == {"omega": 0.8, "patch": 7}
    assert isinstance(parse_model_params("dcp", ["omega=1"])["omega"], float)
    assert params_text({"patch": 7, "omega": 0.8}) == "omega=0.8,patch=7"
    assert params_text({}) == ""


@pytest.mark.parametrize("pairs,match", [
    (["omga=0.8"], r"model 'dcp' has no parameter 'omga'; its parameters \(with defaults\): patch=15, omega=0.95, "),
    (["patch=7.5"], r"model 'dcp': patch='7.5' is not a int \(the default is 15\)"),
    (["omega"], r"--set 'omega': write NAME=VALUE"),
    (["omega=0.8", "omega=0.9"], r"--set omega given twice"),
])
def test_bad_parameters_are_named(pairs, match):
    with pytest.raises(ModelError, match=match):
        parse_model_params("dcp", pairs)


@pytest.mark.parametrize("params,match", [
    ({"omega": 2.0}, r"model 'dcp' could not be built: dcp: omega must lie in \(0.0, 1.0\], got 2.0"),
    ({"patch": 0}, r"dcp: patch must be a whole number in \[1, 1001\], got 0"),
])
def test_the_model_validates_the_values(params, match):
    with pytest.raises(ModelError, match=match):
        load_model("dcp", params=params)


def test_cap_checks_its_own():
    with pytest.raises(ModelError, match=r"cap: beta must lie in \(0.0, 100.0\], got -1.0"):
        load_model("cap", params={"beta": -1.0})


def test_a_sweep_is_a_shell_loop_with_a_row_per_value(dataset, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for omega in ("0.8", "0.95"):
        res = CliRunner().invoke(main, ["evaluate", "--model", "dcp", "--data", str(dataset), "--set",
                                        f"omega={omega}", "--set", "patch=7", "--leaderboard", "board.csv"])
        assert res.exit_code == 0, res.output
    runs = sorted(p.name for p in (tmp_path / "results").iterdir())
    assert runs == ["dcp_small_test_omega0.8_patch7", "dcp_small_test_omega0.95_patch7"]
    rec = json.loads((tmp_path / "results" / runs[0] / "run.json").read_text())
    assert rec["model"]["params"] == {"omega": 0.8, "patch": 7}
    board = read_leaderboard(tmp_path / "board.csv")
    assert sorted(board.model_params) == ["omega=0.8,patch=7", "omega=0.95,patch=7"]
    assert board.ssim_dehazed.nunique() == 2
    shown = CliRunner().invoke(main, ["leaderboard", "show", "--file", "board.csv"])
    assert "dcp (omega=0.8,patch=7)" in shown.output, shown.output


def test_other_parameters_may_not_overwrite_a_run(dataset, tmp_path):
    from hazebench.harness import evaluate

    evaluate("dcp", dataset, out=tmp_path / "r", params={"omega": 0.8})
    with pytest.raises(ModelError, match=r"another run \(parameters \{'omega': 0.8\} there, \{'omega': 0.9\} now\)"):
        evaluate("dcp", dataset, out=tmp_path / "r", params={"omega": 0.9})


def test_dehaze_takes_them_too(tmp_path):
    import cv2
    import numpy as np

    photo = tmp_path / "p.png"
    rng = np.random.default_rng(0)
    cv2.imwrite(str(photo), (rng.random((40, 48, 3)) * 255).astype(np.uint8))
    res = CliRunner().invoke(main, ["dehaze", str(photo), "--model", "dcp", "--set", "patch=3", "--out",
                                    str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    bad = CliRunner().invoke(main, ["dehaze", str(photo), "--model", "dcp", "--set", "wings=2", "--out",
                                    str(tmp_path / "o")])
    assert bad.exit_code == 2 and "model 'dcp' has no parameter 'wings'" in bad.output


def test_show_and_plot_use_the_recorded_parameters(dataset, tmp_path):
    pytest.importorskip("matplotlib")
    from hazebench.harness import evaluate
    from hazebench.report import comparison_grid, parameter_plot

    runs = [evaluate("dcp", dataset, out=tmp_path / f"omega{w}", params={"omega": w}).out for w in (0.6, 0.8, 0.95)]
    grid = comparison_grid(runs[:2], tmp_path / "grid.png", random=1)  # the panels are each run's own model again
    assert grid.exists()
    paths = parameter_plot(runs, tmp_path / "sweep.png", parameter="omega")
    assert [p.suffix for p in paths] == [".png", ".svg"] and all(p.stat().st_size > 1000 for p in paths)
    with pytest.raises(ValueError, match=r"run without a numeric --set patch=\.\.\. \(its parameters: omega=0.6\)"):
        parameter_plot(runs, tmp_path / "x.png", parameter="patch")
    res = CliRunner().invoke(main, ["plot", *map(str, runs), "--against", "omega", "--out", str(tmp_path / "c.png")])
    assert res.exit_code == 0 and (tmp_path / "c.png").exists(), res.output
