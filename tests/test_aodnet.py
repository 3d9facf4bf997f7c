"""AOD-Net: the published network, its training through the shared loop, the shipped weights."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hazebench.baselines.aodnet import AODNet, AODNetModel, AODNetTask  # noqa: E402
from hazebench.harness import evaluate  # noqa: E402
from hazebench.models import load_model  # noqa: E402
from hazebench.protocol import load_protocol  # noqa: E402
from hazebench.train import TrainConfig, export_weights, load_checkpoint, train  # noqa: E402
from tests.test_generate import generate_rooms, small_rooms_dataset  # noqa: E402


def test_parameter_count_is_the_published_1761():
    """Li et al. 2017: 1,761 parameters (REFERENCE.md section 6)."""
    assert sum(p.numel() for p in AODNet().parameters()) == 1761


def test_output_is_relu_k_i_minus_k_plus_1():
    net = AODNet().eval()
    x = torch.rand(1, 3, 20, 30)
    with torch.no_grad():
        j = net(x)
        r = torch.relu
        x1 = r(net.conv1(x))
        x2 = r(net.conv2(x1))
        x3 = r(net.conv3(torch.cat([x1, x2], 1)))
        x4 = r(net.conv4(torch.cat([x2, x3], 1)))
        k = r(net.conv5(torch.cat([x1, x2, x3, x4], 1)))
    torch.testing.assert_close(j, r(k * x - k + 1))
    assert j.shape == x.shape and j.min() >= 0


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return small_rooms_dataset(tmp_path_factory.mktemp("aod"), train=4, test=2, size=(48, 64))


def test_a_few_dozen_steps_overfit_four_tuples(data, tmp_path):
    cfg = TrainConfig(epochs=40, batch_size=4, lr=1e-2, size=(48, 64), augment=False, limit=4, val_fraction=0,
                      lr_step=1000)
    state = train(AODNetTask(), data, tmp_path / "run", cfg)
    assert state["history"][-1]["total"] < 0.5 * state["history"][0]["total"]


def test_checkpoint_round_trip_and_export(data, tmp_path):
    train(AODNetTask(), data, tmp_path / "run", TrainConfig(epochs=1, size=(48, 64), limit=4))
    export_weights(tmp_path / "run" / "last.pt", tmp_path / "slim.pt", note="test")
    slim = load_checkpoint(tmp_path / "slim.pt")
    assert slim["optimizer"] == {} and slim["provenance"]["note"] == "test"
    assert (tmp_path / "slim.pt").stat().st_size < 20_000
    x = np.random.default_rng(0).random((48, 64, 3)).astype(np.float32)
    a = AODNetModel(weights=str(tmp_path / "run" / "last.pt")).predict(x).dehazed
    b = AODNetModel(weights=str(tmp_path / "slim.pt")).predict(x).dehazed
    np.testing.assert_array_equal(a, b)


def test_shipped_weights_are_labelled():
    model = load_model("aodnet")
    p = model.provenance
    assert p["protocol"].startswith("rooms v") and len(p["dataset_fingerprint"]) == 64 and p["note"]


def test_shipped_weights_beat_the_hazy_baseline_on_fresh_rooms(tmp_path):
    """The packaged weights, on a freshly generated rooms test split (the protocol's own sizes)."""
    proto = load_protocol("rooms")
    generate_rooms(proto, tmp_path / "rooms", splits=["test"], limit=12, workers=1)
    hazy = evaluate("hazy", tmp_path / "rooms", out=tmp_path / "h").record["aggregates"]["ssim_dehazed"]["mean"]
    aod = evaluate("aodnet", tmp_path / "rooms", out=tmp_path / "a").record["aggregates"]["ssim_dehazed"]["mean"]
    assert aod > hazy, (aod, hazy)
