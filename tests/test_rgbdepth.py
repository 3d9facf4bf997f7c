"""The RGB-only depth regressor of Ma and Karaman (ResNet encoder, up-projection decoder)."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hazebench.baselines.rgbdepth import (  # noqa: E402
    ResNetEncoder,
    RGBDepthModel,
    RGBDepthNet,
    RGBDepthTask,
    load_resnet_weights,
)
from hazebench.harness import evaluate  # noqa: E402
from hazebench.train import TrainConfig, train  # noqa: E402
from tests.support import task_loss_on_a_real_batch  # noqa: E402


@pytest.mark.parametrize("arch,count", [("resnet50", 23_508_032), ("resnet18", 11_176_512)])
def test_encoder_parameters_equal_torchvisions_resnet_without_fc(arch, count):
    """torchvision's resnet50 has 25,557,032 parameters, 2,049,000 of them in fc; resnet18
    11,689,512 with 513,000 in fc."""
    assert sum(p.numel() for p in ResNetEncoder(arch).parameters()) == count


@pytest.mark.slow
def test_resnet50_upproj_has_fcrns_size():
    """Laina et al. (FCRN, 3DV 2016) give 63.6 M parameters for ResNet-50 with up-projections,
    the decoder Ma and Karaman reuse."""
    n = sum(p.numel() for p in RGBDepthNet("resnet50", "upproj").parameters())
    assert round(n / 1e6, 1) == 63.6


@pytest.mark.parametrize("encoder,decoder", [("resnet18", "upproj"), ("resnet18", "deconv3"),
                                             pytest.param("resnet50", "upproj", marks=pytest.mark.slow)])
def test_output_is_one_channel_at_the_input_size(encoder, decoder):
    net = RGBDepthNet(encoder, decoder).eval()
    with torch.no_grad():
        y = net(torch.rand(2, 3, 96, 128))
    assert y.shape == (2, 1, 96, 128)


def test_torchvision_weights_load():
    src = ResNetEncoder("resnet18")
    for p in src.parameters():
        p.data.normal_()
    state = dict(src.state_dict())
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)
    assert tuple(state["layer4.1.conv2.weight"].shape) == (512, 512, 3, 3)  # torchvision's name and shape
    dst = ResNetEncoder("resnet18")
    load_resnet_weights(dst, state)
    for k, v in src.state_dict().items():
        torch.testing.assert_close(dst.state_dict()[k], v)
    with pytest.raises(ValueError, match=r"lack"):
        load_resnet_weights(ResNetEncoder("resnet18"), {})


def test_l1_ignores_missing_depth():
    task = RGBDepthTask("resnet18", "deconv3")
    net = task.build().eval()
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        pred = net(x)
    depth = pred.clone()
    depth[..., :10, :] = 0
    with torch.no_grad():
        assert float(task.loss(net, {"hazy": x, "depth": depth})["total"]) == pytest.approx(0.0, abs=1e-6)


def test_task_loss_reaches_every_parameter(train_data):
    """On a real batch the task's loss is finite and gives every parameter of encoder and
    decoder a gradient (that the shared loop lowers it is tested in test_training.py)."""
    task_loss_on_a_real_batch(RGBDepthTask("resnet18", "deconv3"), train_data, (32, 32))


@pytest.mark.slow
def test_checkpoint_evaluates_as_metric_depth(train_data, tmp_path):
    data = train_data
    train(RGBDepthTask("resnet18", "deconv3"), data, tmp_path / "run", TrainConfig(epochs=1, size=(32, 32), limit=2))
    m1 = RGBDepthModel(weights=str(tmp_path / "run" / "last.pt"))
    m2 = RGBDepthModel(weights=str(tmp_path / "run" / "last.pt"))
    x = np.random.default_rng(0).random((50, 70, 3)).astype(np.float32)
    np.testing.assert_array_equal(m1.predict(x).depth, m2.predict(x).depth)
    assert m1.predict(x).depth.shape == (50, 70)
    result = evaluate("rgbdepth", data, weights=str(tmp_path / "run" / "last.pt"), out=tmp_path / "res", limit=2)
    assert result.tuples.depth_rmse.notna().all() and result.tuples.ssim_dehazed.isna().all()
    assert (result.tuples.depth_scaling == "none").all()
    assert RGBDepthModel().weights_path.endswith("rgbdepth-resnet18-rooms.pt")  # without weights: the shipped
