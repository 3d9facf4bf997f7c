"""DCPDN (Zhang and Patel 2018): the published and released layer sizes, the physics-embedded
reconstruction on a hand-computed pixel, the joint discriminator's two losses reaching only their
own player, a short training, and loading its weights."""

from __future__ import annotations

import gc

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from torch import nn  # noqa: E402

from hazebench.baselines.dcpdn import DCPDN, PAPER, SMALL, DCPDNModel, DCPDNNet, DCPDNTask, differences  # noqa: E402
from hazebench.baselines.joint.network import DenseBlock  # noqa: E402
from hazebench.models import ModelError  # noqa: E402
from hazebench.train import TrainConfig, export_weights, train  # noqa: E402
from tests.support import task_loss_on_a_real_batch, tensor_batch  # noqa: E402


def _convs(module):
    return [m for m in module.modules() if isinstance(m, nn.Conv2d | nn.ConvTranspose2d)]


def test_the_encoder_is_densenet121():
    """torchvision's DenseNet-121 has 7,978,856 parameters (its documentation's model table):
    the encoder's blocks, completed with dense block 4 (16 layers), norm5 and the 1000-class
    classifier, have exactly as many."""
    features = DCPDNNet(PAPER).transmission.features
    assert [n for n, _ in features.named_children()][-2:] == ["denseblock3", "transition3"]
    rest = [DenseBlock(16, 512, 32, 4), nn.BatchNorm2d(1024), nn.Linear(1024, 1000)]
    assert sum(p.numel() for m in [features, *rest] for p in m.parameters()) == 7_978_856


def test_the_decoder_and_refinement_have_the_released_channel_counts():
    """hezhangsprinter/DCPDN, models/dehaze22.py (class Dense): BottleneckBlock(512, 256),
    TransitionBlock(768, 128), (384, 256), (640, 128), (256, 128), (384, 64), (64, 64), (128, 32),
    (32, 32), (64, 16), then conv_refin 19 -> 20 and refine3 24 -> out."""
    t = DCPDNNet(PAPER).transmission
    pairs = []
    for stage in t.stages:
        layer, up = stage
        pairs.append((layer.conv1.in_channels, layer.conv2.out_channels))
        pairs.append((_convs(up)[0].in_channels, _convs(up)[0].out_channels))
    assert pairs == [(512, 256), (768, 128), (384, 256), (640, 128), (256, 128), (384, 64), (64, 64), (128, 32),
                     (32, 32), (64, 16)]
    assert (t.fuse.in_channels, t.fuse.out_channels) == (19, 20)
    assert (t.pyramid.out.in_channels, t.pyramid.out.out_channels) == (24, 1)


def test_the_airlight_unet_and_the_discriminator_have_the_released_sizes():
    """G2(nf=8): 8 stride-2 levels of 8, 16, 32, 64, 64, 64, 64, 64 maps; D(nf=64) is a PatchGAN
    whose output is 30 x 30 on a 256 x 256 input (the released code's comment)."""
    net = DCPDN(PAPER)
    down = [_convs(layer)[0].out_channels for layer in net.generator.airlight.down]
    assert down == [8, 16, 32, 64, 64, 64, 64, 64]
    with torch.no_grad():
        assert net.discriminator(torch.rand(1, 4, 256, 256)).shape == (1, 1, 30, 30)


def test_outputs_keep_the_size_and_lie_in_range():
    with torch.no_grad():
        out = DCPDN(SMALL).eval()(torch.rand(2, 3, 64, 96))
    assert out.dehazed.shape == (2, 3, 64, 96) and out.transmission.shape == (2, 1, 64, 96)
    assert out.airlight.shape == (2, 3)
    for x in (out.dehazed, out.transmission):
        assert float(x.min()) >= 0 and float(x.max()) <= 1
    with pytest.raises(ValueError, match="multiples of 32"):
        DCPDN(SMALL)(torch.rand(1, 3, 48, 64))


class _Constant(nn.Module):
    def __init__(self, value, shape):
        super().__init__()
        self.value, self.shape = value, shape

    def forward(self, x):
        return torch.full((x.shape[0], *self.shape(x)), self.value)


def test_the_physics_embedded_reconstruction_on_a_hand_computed_pixel():
    """I = 0.6, t = 0.5, A = 0.9: J = (0.6 - 0.9) / 0.5 + 0.9 = 0.3; t = 0.05 is bounded to 0.1:
    (0.6 - 0.9) / 0.1 + 0.9 = -2.1 (unclipped: the refinement sees it as it is)."""
    net = DCPDNNet(SMALL).eval()
    hazy = torch.full((1, 3, 32, 32), 0.6)
    net.airlight = _Constant(0.9, lambda x: (3,))
    for t, j in ((0.5, 0.3), (0.05, -2.1)):
        net.transmission = _Constant(t, lambda x: (1, *x.shape[-2:]))
        with torch.no_grad():
            torch.testing.assert_close(net(hazy).j_physics, torch.full_like(hazy, j))


def test_the_edge_loss_differences():
    x = torch.tensor([[[[0.0, 1.0, 3.0], [2.0, 2.0, 2.0]]]])
    h, v = differences(x)
    torch.testing.assert_close(h, torch.tensor([[[[1.0, 2.0], [0.0, 0.0]]]]))
    torch.testing.assert_close(v, torch.tensor([[[[2.0, 1.0, 1.0]]]]))


def test_each_player_gets_only_its_own_loss(train_data):
    """The adversarial term trains the generator, never the discriminator; the discriminator's
    term trains the discriminator, never the generator; all of it in one backward pass."""
    net, batch, _ = task_loss_on_a_real_batch(DCPDNTask("small"), train_data, (32, 32))
    task = DCPDNTask("small")
    for term, trained, untouched in (("adversarial", net.generator, net.discriminator),
                                     ("discriminator", net.discriminator, net.generator)):
        net.zero_grad(set_to_none=True)
        task.loss(net, batch)[term].backward()
        assert all(p.grad is None or not p.grad.any() for p in untouched.parameters()), term
        assert any(p.grad is not None and p.grad.any() for p in trained.parameters()), term


def test_steps_lower_the_reconstruction_losses(train_data):
    torch.manual_seed(0)
    task, batch = DCPDNTask("small"), tensor_batch(train_data, 4, (32, 32))
    net = task.build().train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    seen = []
    for _ in range(12):
        terms = task.loss(net, batch)
        seen.append(float((terms["dehaze"] + terms["transmission"] + terms["airlight"]).detach()))
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
    assert seen[-1] < 0.7 * seen[0], seen


def test_vgg_features_join_the_loss_and_a_wrong_file_is_one_line(train_data, tmp_path):
    sizes = {"features.0": (64, 3), "features.2": (64, 64), "features.5": (128, 64), "features.7": (128, 128)}
    state = {}
    for key, (o, i) in sizes.items():
        state[f"{key}.weight"], state[f"{key}.bias"] = torch.randn(o, i, 3, 3) * 0.05, torch.zeros(o)
    torch.save(state, tmp_path / "vgg16.pth")
    task = DCPDNTask("small", vgg_weights=str(tmp_path / "vgg16.pth"))
    net = task.build()
    terms = task.loss(net, tensor_batch(train_data, 2, (32, 32)))
    assert float(terms["feature"].detach()) > 0 and task.describe()["vgg_weights"] == "vgg16.pth"
    del state["features.7.weight"]
    torch.save(state, tmp_path / "short.pth")
    with pytest.raises(ModelError, match="features.7.weight") as err:
        DCPDNTask("small", vgg_weights=str(tmp_path / "short.pth")).loss(net, tensor_batch(train_data, 2, (32, 32)))
    assert "\n" not in str(err.value)


def test_trained_weights_load_alone_and_others_are_refused(train_data, tmp_path):
    train(DCPDNTask("small"), train_data, tmp_path / "run", TrainConfig(epochs=1, size=(32, 32), limit=2))
    export_weights(tmp_path / "run" / "last.pt", tmp_path / "slim.pt", note="test")
    x = np.random.default_rng(0).random((40, 50, 3)).astype(np.float32)
    a = DCPDNModel(weights=str(tmp_path / "run" / "last.pt")).predict(x)
    b = DCPDNModel(weights=str(tmp_path / "slim.pt")).predict(x)
    np.testing.assert_array_equal(a.dehazed, b.dehazed)
    assert a.dehazed.shape == (40, 50, 3) and a.transmission.shape == (40, 50) and a.airlight.shape == (3,)
    from hazebench.baselines.mscnn import MSCNNTask

    train(MSCNNTask(), train_data, tmp_path / "ms", TrainConfig(epochs=1, size=(32, 32), limit=2))
    with pytest.raises(ModelError, match="mscnn") as err:
        DCPDNModel(weights=str(tmp_path / "ms" / "last.pt"))
    assert "\n" not in str(err.value)


def test_the_loss_runs_through_distributed_data_parallel(train_data, tmp_path):
    """Under torchrun the loop hands the loss a DistributedDataParallel wrapper: the whole
    step, discriminator included, runs through its forward (one gloo process here)."""
    import torch.distributed as dist

    dist.init_process_group("gloo", init_method=f"file://{tmp_path / 'rendezvous'}", rank=0, world_size=1)
    ddp = terms = None
    try:
        task = DCPDNTask("small")
        ddp = torch.nn.parallel.DistributedDataParallel(task.build().train())
        terms = task.loss(ddp, tensor_batch(train_data, 2, (32, 32)))
        terms["total"].backward()
        assert all(p.grad is not None for p in ddp.parameters())
    finally:
        # the wrapper's reducer holds the group: let it go first. Freed after the group was
        # destroyed (when the test's frame went), its destructor once waited forever on the
        # group's threads (a clean-clone CI run on 2026-12-21, stuck in ~ProcessGroupGloo)
        del ddp, terms
        gc.collect()
        dist.destroy_process_group()
