"""The weights shipped for the joint network and the RGB-only regressor (issue 14, part 1): they
load with no --weights, are named for what they were trained on, and on a freshly generated
rooms test split the joint network beats the hazy input on dehazed SSIM and both beat a
constant depth (the training split's mean) on depth RMSE."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hazebench.harness import evaluate  # noqa: E402
from hazebench.inference import shipped_weights  # noqa: E402
from hazebench.models import Model, Prediction, load_model, registered_models  # noqa: E402
from hazebench.protocol import load_protocol  # noqa: E402
from tests.support import generate_rooms  # noqa: E402


def test_every_network_ships_weights_named_for_their_training_data():
    """Each network declares its shipped file (``shipped_weights``); it is there, holds that
    network's task and names the data it was trained on."""
    shipping = {name: ep.load() for name, ep in registered_models().items()}
    shipping = {name: target for name, target in shipping.items() if getattr(target, "shipped_weights", None)}
    assert {"joint", "rgbdepth", "aodnet"} <= set(shipping)
    for task, target in shipping.items():
        path = shipped_weights(target.shipped_weights)
        assert path is not None and path.name == target.shipped_weights and "rooms" in path.name, task
        state = torch.load(path, weights_only=True)
        assert state["task"]["name"] == task
        assert state["provenance"]["protocol"].startswith("rooms v"), state["provenance"]
        assert path.stat().st_size < 30e6


@pytest.mark.parametrize("name", ["joint", "rgbdepth"])
def test_the_networks_load_without_weights(name):
    model = load_model(name)
    assert model.weights_path == str(shipped_weights(type(model).shipped_weights))
    pred = model.predict(np.full((64, 64, 3), 0.5, np.float32))
    assert pred.depth.shape == (64, 64) and np.isfinite(pred.depth).all()


@pytest.mark.parametrize("name", ["mscnn", "dcpdn"])
def test_the_table_iv_dehazers_ship_labelled_weights_and_join_the_demo(name):
    """MSCNN and DCPDN (issue 26) load their shipped file with no --weights, say what they were
    trained on with a note, and the demo scores each on its declared 16 tuples."""
    from hazebench.demo import demo_models

    model = load_model(name)
    p = model.provenance
    assert p["protocol"].startswith("rooms v") and len(p["dataset_fingerprint"]) == 64 and p["note"]
    assert model.weights_path.endswith(type(model).shipped_weights) and demo_models()[name] == 16


class ConstantDepth(Model):
    """The training split's mean depth everywhere: the floor a depth network must beat."""

    name = "constant-depth"
    outputs = ("depth",)

    def __init__(self, depth: float):
        self.depth = depth

    def predict(self, hazy):
        return Prediction(depth=np.full(hazy.shape[:2], self.depth, np.float32))


@pytest.fixture(scope="module")
def fresh_rooms(tmp_path_factory):
    """The rooms protocol's first train and test frames, made anew."""
    tmp = tmp_path_factory.mktemp("fresh")
    proto = load_protocol("rooms")
    data = tmp / "rooms"
    generate_rooms(proto, data, splits=["train"], limit=8)
    generate_rooms(proto, tmp / "test", splits=["test"], limit=4)
    return data, tmp / "test"


@pytest.mark.slow  # the joint network at 512 x 512 on a CPU: seconds a tuple
def test_the_shipped_networks_beat_the_floors_on_fresh_rooms(fresh_rooms, tmp_path):
    from hazebench.dataset import open_dataset

    train, test = fresh_rooms
    view = open_dataset(train).split("train")
    mean_depth = float(np.mean([view[i].depth.mean() for i in range(len(view))]))
    hazy = evaluate("hazy", test, out=tmp_path / "hazy").record["aggregates"]
    joint = evaluate("joint", test, out=tmp_path / "joint").record["aggregates"]
    rgbdepth = evaluate("rgbdepth", test, out=tmp_path / "rgbdepth").record["aggregates"]
    floor = evaluate("constant", test, model=ConstantDepth(mean_depth), out=tmp_path / "c").record["aggregates"]
    assert joint["ssim_dehazed"]["mean"] > hazy["ssim_dehazed"]["mean"], (joint["ssim_dehazed"], hazy["ssim_dehazed"])
    for net in (joint, rgbdepth):
        assert net["depth_rmse"]["mean"] < floor["depth_rmse"]["mean"], (net["depth_rmse"], floor["depth_rmse"])
    assert all(joint[m]["n"] > 0 for m in ("ssim_transmission", "airlight_abs_error", "depth_delta1"))
