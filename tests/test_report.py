"""Comparison grids, haze-density plots and the demo."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from hazebench import open_dataset
from hazebench.cli import main
from hazebench.harness import evaluate
from hazebench.report import _LABEL_H, comparison_grid
from tests.support import small_rooms_dataset


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    small_rooms_dataset(tmp, train=2, test=4, size=(96, 128), frames_per_shard=2)
    return tmp, evaluate("hazy", tmp / "data", out=tmp / "hazy").out, evaluate("dcp", tmp / "data", out=tmp / "dcp").out


def test_grid_panels_are_hazy_models_truth_in_order(runs, tmp_path):
    tmp, hazy, dcp = runs
    path = comparison_grid([hazy, dcp], tmp_path / "g.png", ids=["00003_1", "00004_0"], panel=(60, 80))
    grid = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
    assert grid.shape == (2 * (60 + _LABEL_H), 4 * 80, 3)
    view = open_dataset(tmp / "data")["test"]
    sample = next(view[i] for i in range(len(view)) if view[i].tuple_id == "00004_0")
    u8 = lambda a: np.rint(np.clip(a, 0, 1) * 255).astype(np.uint8)  # noqa: E731
    fit = lambda a: cv2.resize(a, (80, 60), interpolation=cv2.INTER_AREA)  # noqa: E731
    row = grid[60 + 2 * _LABEL_H:]  # second row, below its labels
    np.testing.assert_array_equal(row[:, :80], fit(u8(sample.hazy)))  # column 1: the hazy input
    np.testing.assert_array_equal(row[:, 240:], fit(u8(sample.clear)))  # last column: ground truth
    hazy_model = row[:, 80:160].astype(int)  # the identity model: the hazy image again (resized twice)
    assert np.abs(hazy_model - fit(u8(sample.hazy)).astype(int)).mean() < 3
    assert np.abs(row[:, 160:240].astype(int) - hazy_model).mean() > 5  # DCP changed it


@pytest.mark.parametrize("kind", ["transmission", "depth"])
def test_grid_of_maps(runs, tmp_path, kind):
    _, hazy, dcp = runs
    result = CliRunner().invoke(main, ["show", str(dcp), "--out", str(tmp_path / f"{kind}.png"), "--kind", kind,
                                       "--random", "2", "--seed", "3"])
    assert result.exit_code == 0, result.output
    img = cv2.imread(str(tmp_path / f"{kind}.png"))
    columns = 3 * 256 + (64 if kind == "depth" else 0)  # hazy, dcp, truth (+ colour bar in metres)
    assert img.shape == (2 * (192 + _LABEL_H), columns, 3)


def test_best_worst_selection(runs, tmp_path):
    _, hazy, dcp = runs
    result = CliRunner().invoke(main, ["show", str(hazy), str(dcp), "--out", str(tmp_path / "bw.png"), "--best-worst"])
    assert result.exit_code == 0, result.output
    assert cv2.imread(str(tmp_path / "bw.png")).shape[0] >= 2 * (192 + _LABEL_H)


def test_plot_writes_png_and_svg(runs, tmp_path):
    pytest.importorskip("matplotlib")
    _, hazy, dcp = runs
    result = CliRunner().invoke(main, ["plot", str(hazy), str(dcp), "--out", str(tmp_path / "p.png"), "--bins", "3"])
    assert result.exit_code == 0, result.output
    png = cv2.imread(str(tmp_path / "p.png"))
    assert png.shape == (418, 1100, 3)
    assert (tmp_path / "p.svg").read_text().lstrip().startswith("<?xml")
    bad = CliRunner().invoke(main, ["plot", str(hazy), "--out", str(tmp_path / "q.png"), "--metric", "ssim"])
    assert bad.exit_code == 2 and "unknown metric" in bad.output


@pytest.mark.slow
def test_demo_end_to_end(tmp_path):
    result = CliRunner().invoke(main, ["demo", "--out", str(tmp_path / "demo"), "--limit", "3"])
    assert result.exit_code == 0, result.output
    for name in ("leaderboard.csv", "leaderboard.parquet", "grid.png", "grid_depth.png", "ssim_vs_haze.png"):
        assert (tmp_path / "demo" / name).exists(), name
    assert "dcp" in result.output and "hazy" in result.output and "ssim_dehazed" in result.output
    site = tmp_path / "demo" / "site" / "index.html"  # issue 28: the demo ends with its site
    assert f"site: {site} (open it in a browser)" in result.output
    index = site.read_text()
    assert 'href="boards/leaderboard.html"' in index and index.count('href="runs/') >= 3
    assert index.count('<img src="pictures/') == 3  # the two grids and the plot
    from hazebench.leaderboard import read_leaderboard

    board = read_leaderboard(tmp_path / "demo" / "leaderboard.csv").set_index("model")
    if "joint" in board.index:  # torch installed: every network of the zoo, with its shipped weights
        assert {"hazy", "dcp", "cap", "aodnet", "joint", "rgbdepth"} <= set(board.index)
        for metric in ("ssim_dehazed", "psnr_dehazed", "ssim_transmission", "airlight_abs_error", "depth_rmse",
                       "depth_delta1"):
            assert board.loc["joint", metric] == board.loc["joint", metric], f"joint has no {metric}"
    # the demo scores its models two at a time, in threads: each one's scores must be what a
    # run of its own gives
    import pandas as pd

    for name in ("dcp", "aodnet"):
        alone = evaluate(name, tmp_path / "demo" / "rooms", out=tmp_path / f"alone-{name}").out
        side_by_side = tmp_path / "demo" / "results" / name
        pd.testing.assert_frame_equal(pd.read_parquet(side_by_side / "tuples.parquet"),
                                      pd.read_parquet(alone / "tuples.parquet"))


# -- found in review: what is drawn must be what was scored -----------------------------------


def test_grid_refuses_weights_changed_since_evaluation(runs, tmp_path):
    pytest.importorskip("torch")
    import shutil

    from hazebench.models import load_model

    tmp, _, _ = runs
    weights = tmp_path / "aod.pt"
    shutil.copy(load_model("aodnet").weights_path, weights)
    res = evaluate("aodnet", tmp / "data", out=tmp_path / "aod", weights=str(weights), limit=2).out
    comparison_grid([res], tmp_path / "ok.png", random=1)
    weights.write_bytes(weights.read_bytes() + b"\0")  # retrained, say
    with pytest.raises(ValueError, match=r"aod.pt is missing or changed since it was evaluated"):
        comparison_grid([res], tmp_path / "g.png", random=1)


def test_grid_and_plot_refuse_results_of_other_data_or_splits(runs, tmp_path):
    tmp, hazy, _ = runs
    train = evaluate("hazy", tmp / "data", split="train", out=tmp_path / "train").out
    with pytest.raises(ValueError, match=r"different data or splits .*split train"):
        comparison_grid([hazy, train], tmp_path / "g.png")
    result = CliRunner().invoke(main, ["plot", str(hazy), str(train), "--out", str(tmp_path / "p.png")])
    assert result.exit_code == 2 and "different data or splits" in result.output


def test_grid_refuses_data_regenerated_since_the_scores(tmp_path):
    """The grid reruns the models on the data the run record names: data made again otherwise
    in that place (another fingerprint) would draw panels that do not match the scores."""
    import shutil

    for name in ("a", "b"):
        (tmp_path / name).mkdir()
    small_rooms_dataset(tmp_path / "a", train=1, test=2, size=(32, 32))
    small_rooms_dataset(tmp_path / "b", train=1, test=2, size=(32, 32), draws=1)
    data = tmp_path / "a" / "data"
    res = evaluate("hazy", data, out=tmp_path / "r").out
    comparison_grid([res], tmp_path / "ok.png", random=1)
    shutil.rmtree(data)
    shutil.copytree(tmp_path / "b" / "data", data)
    with pytest.raises(ValueError, match=r"no longer the data the results were scored on"):
        comparison_grid([res], tmp_path / "g.png", random=1)


def test_no_rows_and_no_metric_are_said_plainly(runs, tmp_path):
    pytest.importorskip("matplotlib")
    from hazebench.report import haze_density_plot

    _, hazy, _ = runs
    with pytest.raises(ValueError, match=r"no rows to draw: no model predicts depth"):
        comparison_grid([hazy], tmp_path / "g.png", kind="depth", best_worst=True)
    with pytest.raises(ValueError, match=r"none of the results has 'depth_rmse'"):
        haze_density_plot([hazy], tmp_path / "p.png", metric="depth_rmse")


def test_the_plot_writes_the_formats_asked_for(runs, tmp_path):
    """PNG and SVG by default; ``formats=("png",)`` (the site's) the PNG alone, a real PNG; an
    unknown format is refused before anything is written."""
    pytest.importorskip("matplotlib")
    from hazebench.report import haze_density_plot

    _, hazy, _ = runs
    both = haze_density_plot([hazy], tmp_path / "a.png")
    assert [p.name for p in both] == ["a.png", "a.svg"] and all(p.is_file() for p in both)
    only = haze_density_plot([hazy], tmp_path / "b.png", formats=("png",))
    assert only == [tmp_path / "b.png"] and not (tmp_path / "b.svg").exists()
    assert only[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match=r"figure formats must be some of png, svg, got \['pdf'\]"):
        haze_density_plot([hazy], tmp_path / "c.png", formats=("pdf",))
    assert not list(tmp_path.glob("c.*"))


def test_two_runs_of_one_model_are_told_apart(runs, tmp_path):
    from hazebench.harness import load_results
    from hazebench.report import _run_labels

    tmp, hazy, _ = runs
    again = evaluate("hazy", tmp / "data", out=tmp_path / "hazy-again").out
    results = [load_results(d) for d in (hazy, again)]
    assert _run_labels(results, [hazy, again]) == ["hazy (hazy)", "hazy (hazy-again)"]


@pytest.mark.slow
def test_demo_again_with_another_limit_says_so(tmp_path):
    from hazebench.demo import demo_models, run_demo

    out = str(tmp_path / "demo")
    stages = []
    made = run_demo(out, limit=1, on_progress=lambda stage, done, total: stages.append((stage, done, total)))
    names = list(demo_models())  # every registered model that needs no weights
    assert made.models == names and [p.name for p in made.results] == names
    assert {"hazy", "dcp", "cap"} <= set(names)  # and, with torch, the networks with their shipped weights
    assert made.leaderboard.exists() and all(p.exists() for p in made.grids + made.plots)
    assert list(dict.fromkeys(s for s, _, _ in stages)) == ["generate rooms/test", f"evaluate {', '.join(names)}"]
    assert stages[-1][1:] == (2 * len(names), 2 * len(names))  # one frame, two haze draws, every model
    result = CliRunner().invoke(main, ["demo", "--out", out, "--limit", "2"])
    assert result.exit_code == 2 and "made with another --limit: use another --out, or delete" in result.output


def test_learning_curves_mark_the_kept_epoch_and_a_budget(tmp_path):
    """One panel per validation curve the logs hold, a line per log; a log without any is refused."""
    pytest.importorskip("matplotlib")
    pytest.importorskip("torch")  # best_epoch lives with the training loop
    import pandas as pd

    from hazebench.report import learning_curves

    logs = {}
    for k, values in enumerate(([0.80, 0.85, 0.84], [0.70, 0.90, 0.88])):
        logs[f"seed {k}"] = tmp_path / f"log{k}.csv"
        pd.DataFrame({"epoch": [1, 2, 3], "val_total": [1.0, 0.9, 0.95], "val_ssim_dehazed": values}).to_csv(
            logs[f"seed {k}"], index=False)
    written = learning_curves(logs, tmp_path / "c.png", title="t", select="val_ssim_dehazed", budget=2)
    assert [p.suffix for p in written] == [".png", ".svg"] and all(p.stat().st_size > 0 for p in written)
    assert written[1].read_text().count("epoch 2") >= 1  # the budget's line is labelled
    pd.DataFrame({"epoch": [1], "total": [1.0]}).to_csv(tmp_path / "none.csv", index=False)
    with pytest.raises(ValueError, match="hold no validation curve"):
        learning_curves({"x": tmp_path / "none.csv"}, tmp_path / "n.png", title="t")
