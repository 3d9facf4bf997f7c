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
from tests.support import generate_rooms, task_loss_on_a_real_batch  # noqa: E402


def test_parameter_count_is_the_published_1761():
    """Li et al. 2017: 1,761 parameters (docs/references.md, section 6)."""
    assert sum(p.numel() for p in AODNet().parameters()) == 1761


def _with_constant_k(k) -> AODNet:
    """An AOD-Net whose K-estimation module outputs ``k`` (one value per channel) at every pixel:
    every convolution's weights zero, the last one's bias ``k`` (K = ReLU(k) = k for k >= 0)."""
    net = AODNet().eval()
    convs = [m for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert len(convs) == 5
    with torch.no_grad():
        for conv in convs:
            conv.weight.zero_()
            conv.bias.zero_()
        convs[-1].bias.copy_(torch.tensor(k, dtype=torch.float32))
    return net


def test_output_is_the_papers_k_formula_on_a_hand_computed_pixel():
    """Li et al. (ICCV 2017), Eq. 4-5: J = K I - K + b with b = 1 and
    K = [(I - A) / t + (A - b)] / (I - 1). By hand, a grey pixel I = 0.6 under airlight
    A = 0.8 with t = 0.5 was J = (I - A) / t + A = 0.4, and K = (-0.4 - 0.2) / (-0.4) = 1.5;
    with K = 1.5, J = 1.5 I - 0.5 is 1 for I = 1 (white stays white, whatever K: b = 1) and
    -0.2 for I = 0.2, which the final ReLU makes 0."""
    i, a, t, b = 0.6, 0.8, 0.5, 1.0
    k = ((i - a) / t + (a - b)) / (i - 1)
    assert k == pytest.approx(1.5)
    net = _with_constant_k([k, k, k])
    x = torch.tensor([0.6, 1.0, 0.2]).view(1, 1, 1, 3).expand(1, 3, 1, 3).contiguous()
    with torch.no_grad():
        j = net(x)
    expected = torch.tensor([0.4, 1.0, 0.0]).view(1, 1, 1, 3).expand(1, 3, 1, 3)
    torch.testing.assert_close(j, expected, rtol=0, atol=1e-6)


def test_the_right_k_recovers_the_clear_image():
    """Under white airlight (A = 1) the paper's K is 1 / t whatever the pixel; a network whose
    K is 1 / t per channel returns the clear image that Eq. 1 hazed, to float32 precision."""
    torch.manual_seed(0)
    clear = torch.rand(2, 3, 16, 24)
    t = torch.tensor([0.5, 0.25, 0.8]).view(1, 3, 1, 1)
    hazy = clear * t + 1.0 * (1 - t)
    net = _with_constant_k((1 / t).flatten().tolist())
    with torch.no_grad():
        j = net(hazy)
    torch.testing.assert_close(j, clear, rtol=0, atol=1e-5)


def test_output_keeps_the_shape_and_is_non_negative():
    torch.manual_seed(0)
    x = torch.rand(1, 3, 20, 30)
    with torch.no_grad():
        j = AODNet().eval()(x)
    assert j.shape == x.shape and j.min() >= 0


def test_task_loss_is_the_mse_and_reaches_every_parameter(train_data):
    """The task's loss is the MSE between J and the clear image (the paper's), and gives every
    parameter a gradient (that the shared loop lowers it is tested in test_training.py)."""
    net, batch, terms = task_loss_on_a_real_batch(AODNetTask(), train_data, (32, 32))
    with torch.no_grad():
        mse = ((net(batch["hazy"]) - batch["clear"]) ** 2).mean()
    torch.testing.assert_close(terms["total"].detach(), mse)


def test_checkpoint_round_trip_and_export(train_data, tmp_path):
    data = train_data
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


@pytest.mark.slow
def test_shipped_weights_beat_the_hazy_baseline_on_fresh_rooms(tmp_path):
    """The packaged weights, on a freshly generated rooms test split (the protocol's own sizes)."""
    proto = load_protocol("rooms")
    generate_rooms(proto, tmp_path / "rooms", splits=["test"], limit=12, workers=1)
    hazy = evaluate("hazy", tmp_path / "rooms", out=tmp_path / "h").record["aggregates"]["ssim_dehazed"]["mean"]
    aod = evaluate("aodnet", tmp_path / "rooms", out=tmp_path / "a").record["aggregates"]["ssim_dehazed"]["mean"]
    assert aod > hazy, (aod, hazy)
