"""Dehaze first, then estimate depth: ``--model DEHAZER+DEPTH`` as one model."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from hazebench.cli import main
from hazebench.harness import evaluate
from hazebench.models import ModelError, Prediction, load_model, parse_model_params
from tests.support import small_rooms_dataset


class BrightnessDepth:
    """A toy depth model: depth = 1 + 4 x the image's mean over channels (metres)."""

    name = "brightness-depth"
    outputs = ("depth",)

    def predict(self, image):
        return Prediction(depth=(1.0 + 4.0 * image.mean(axis=2)).astype(np.float32))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return small_rooms_dataset(tmp_path_factory.mktemp("pipe"), train=1, test=2, size=(48, 64))


def test_the_depth_model_sees_the_dehazed_image(data, tmp_path):
    """The pipeline's depth is the depth model's on DCP's output, clipped to [0, 1]: scored
    here by hand from those two models run one after the other."""
    from hazebench import open_dataset
    from hazebench.contract import check_prediction
    from hazebench.scoring import score_tuple, unit_at

    spec = "dcp+tests.test_pipelines:BrightnessDepth"
    res = evaluate(spec, data, out=tmp_path / "r")
    assert res.record["model"]["name"] == "dcp+brightness-depth"
    ds = open_dataset(data)
    sc = ds.protocol.scoring
    dcp = load_model("dcp")
    for i, row in res.tuples.iterrows():
        sample = ds["test"][i]
        hazy = unit_at(sample.hazy, sc.input_size, sc.image_resize)
        first = check_prediction("dcp", sample.tuple_id, dcp.predict(hazy), sc.input_size)
        depth = BrightnessDepth().predict(np.clip(first.dehazed, 0, 1)).depth
        want = score_tuple(sample, Prediction(dehazed=first.dehazed, transmission=first.transmission,
                                              airlight=first.airlight, depth=depth), sc)
        for m in ("ssim_dehazed", "ssim_transmission", "depth_rmse", "depth_delta1"):
            assert row[m] == pytest.approx(want[m], rel=1e-12), m
    direct = evaluate("tests.test_pipelines:BrightnessDepth", data, out=tmp_path / "d")
    assert not np.allclose(direct.tuples["depth_rmse"], res.tuples["depth_rmse"])  # the dehazing changed depth


def test_stage_parameters_reach_their_stage(data, tmp_path):
    spec = "dcp+tests.test_pipelines:BrightnessDepth"
    params = parse_model_params(spec, ["dcp.omega=0.7"])
    assert params == {"dcp.omega": 0.7}
    a = evaluate(spec, data, out=tmp_path / "a", params=params)
    b = evaluate(spec, data, out=tmp_path / "b")
    assert a.record["model"]["params"] == {"dcp.omega": 0.7}
    assert not np.allclose(a.tuples["ssim_dehazed"], b.tuples["ssim_dehazed"])
    with pytest.raises(ModelError, match="has no parameter 'omega'"):
        parse_model_params(spec, ["omega=0.7"])


def test_bad_pipelines_are_named():
    with pytest.raises(ModelError, match="does not predict depth"):
        load_model("dcp+aodnet")
    with pytest.raises(ModelError, match="DEHAZER\\+DEPTH"):
        load_model("dcp+cap+dcp")
    with pytest.raises(ModelError, match="unknown model 'dpc'"):
        load_model("dpc+tests.test_pipelines:BrightnessDepth")
    with pytest.raises(ModelError, match="does not predict a dehazed image"):
        load_model("tests.test_pipelines:BrightnessDepth+tests.test_pipelines:BrightnessDepth")


def test_a_pipeline_row_and_a_plot_beside_the_depth_model(data, tmp_path):
    """One leaderboard row each, on the same tuples, and depth error against beta for both."""
    board = tmp_path / "board.csv"
    runner = CliRunner()
    for spec, out in (("dcp+tests.test_pipelines:BrightnessDepth", "pipe"), ("tests.test_pipelines:BrightnessDepth",
                                                                              "raw")):
        res = runner.invoke(main, ["evaluate", "--model", spec, "--data", str(data), "--out", str(tmp_path / out),
                                   "--leaderboard", str(board)])
        assert res.exit_code == 0, res.output
    from hazebench.leaderboard import read_leaderboard

    rows = read_leaderboard(board)
    assert sorted(rows["model"]) == ["brightness-depth", "dcp+brightness-depth"]
    assert rows["dataset_fingerprint"].nunique() == 1
    pytest.importorskip("matplotlib")
    res = runner.invoke(main, ["plot", str(tmp_path / "pipe"), str(tmp_path / "raw"), "--metric", "depth_rmse",
                               "--bins", "2", "--out", str(tmp_path / "beta.png")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "beta.png").stat().st_size > 1000
    rec = json.loads((tmp_path / "pipe/run.json").read_text())
    assert rec["model"]["spec"] == "dcp+tests.test_pipelines:BrightnessDepth"
