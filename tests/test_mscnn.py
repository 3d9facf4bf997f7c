"""MSCNN (Ren et al. 2016): the published layer table, its airlight rule and recovery on pixels
computed by hand, its training through the shared loop, and loading its weights."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hazebench.baselines.mscnn import (  # noqa: E402
    MSCNN,
    MSCNNModel,
    MSCNNTask,
    airlight_from_transmission,
    recover,
)
from hazebench.models import ModelError  # noqa: E402
from hazebench.train import TrainConfig, export_weights, load_checkpoint, train  # noqa: E402
from tests.support import task_loss_on_a_real_batch  # noqa: E402

# Ren et al., ECCV 2016, Fig. 2: (input maps, output maps, kernel) of each convolution
COARSE = ((3, 5, 11), (5, 5, 9), (5, 10, 7), (10, 1, 1))
FINE = ((3, 4, 7), (4 + 1, 5, 5), (5, 10, 3), (10, 1, 1))  # the coarse map joins after the first


def _count(layers) -> int:
    return sum(c_in * c_out * k * k + c_out for c_in, c_out, k in layers)


def test_parameters_are_the_published_layer_table():
    net = MSCNN()
    assert sum(p.numel() for p in [*net.coarse.parameters(), *net.coarse_out.parameters()]) == _count(COARSE)
    fine = [*net.fine_in.parameters(), *net.fine.parameters(), *net.fine_out.parameters()]
    assert sum(p.numel() for p in fine) == _count(FINE)
    assert _count(COARSE) + _count(FINE) == 8014 == MSCNNTask().describe()["parameters"]
    kernels = [m.kernel_size[0] for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    assert kernels == [11, 9, 7, 1, 7, 5, 3, 1]


def test_both_maps_keep_the_input_size_and_lie_in_0_1():
    with torch.no_grad():
        t_c, t_f = MSCNN().eval()(torch.rand(2, 3, 30, 44))
    assert t_c.shape == t_f.shape == (2, 1, 30, 44)
    assert float(t_f.min()) > 0 and float(t_f.max()) < 1
    with pytest.raises(ValueError, match="even H and W"):
        MSCNN()(torch.rand(1, 3, 31, 44))


def test_the_fine_net_reads_the_coarse_map():
    """Changing only the coarse net changes the fine output (t_c is concatenated into it)."""
    torch.manual_seed(0)
    net = MSCNN().eval()
    x = torch.rand(1, 3, 16, 16)
    before = net(x)[1].clone()
    with torch.no_grad():
        net.coarse_out.bias += 3.0
    assert not torch.allclose(net(x)[1], before)


def test_airlight_is_the_brightest_hazy_pixel_among_the_lowest_transmission():
    """2,000 pixels: the 0.1 % darkest in t are 2 pixels; the brighter of their hazy colours wins,
    even though a brighter pixel elsewhere has higher t."""
    t = np.linspace(0.2, 0.9, 2000).reshape(40, 50)
    hazy = np.full((40, 50, 3), 0.3)
    hazy[0, 0] = (0.5, 0.6, 0.7)  # t 0.2: mean 0.6
    hazy[0, 1] = (0.9, 0.8, 0.7)  # t 0.20035: mean 0.8, the airlight
    hazy[10, 10] = (1.0, 1.0, 1.0)  # bright, but t is high there
    np.testing.assert_array_equal(airlight_from_transmission(hazy, t), [0.9, 0.8, 0.7])


def test_recovery_on_a_hand_computed_pixel():
    """J = (I - A) / max(t, 0.1) + A: I = 0.6, A = 0.9, t = 0.5 gives 0.3; t = 0.05 is bounded
    to 0.1: (0.85 - 0.9) / 0.1 + 0.9 = 0.4; results are clipped to [0, 1]."""
    hazy = np.array([[[0.6, 0.6, 0.6], [0.85, 0.85, 0.85], [0.1, 0.1, 0.1]]], np.float32)
    t = np.array([[0.5, 0.05, 0.2]], np.float32)
    j = recover(hazy, t, np.array([0.9, 0.9, 0.9]))
    np.testing.assert_allclose(j[0, :, 0], [0.3, 0.4, 0.0], atol=1e-6)
    assert j.dtype == np.float32


def test_task_loss_is_both_scales_mse_and_reaches_every_parameter(train_data):
    net, batch, terms = task_loss_on_a_real_batch(MSCNNTask(), train_data, (32, 32))
    with torch.no_grad():
        t_c, t_f = net(batch["hazy"])
        t = batch["transmission"].mean(dim=1, keepdim=True)
        torch.testing.assert_close(terms["coarse"], ((t_c - t) ** 2).mean())
        torch.testing.assert_close(terms["fine"], ((t_f - t) ** 2).mean())
    torch.testing.assert_close(terms["total"].detach(), (terms["coarse"] + terms["fine"]).detach())


def test_a_short_training_lowers_the_loss_and_the_weights_load_alone(train_data, tmp_path):
    state = train(MSCNNTask(), train_data, tmp_path / "run",
                  TrainConfig(epochs=5, size=(32, 32), limit=4, batch_size=4, lr=3e-3, val_fraction=0,
                              augment=False))
    losses = [row["total"] for row in state["history"]]
    assert all(b < a for a, b in zip(losses, losses[1:])) and losses[-1] < 0.95 * losses[0], losses
    export_weights(tmp_path / "run" / "last.pt", tmp_path / "slim.pt", note="test")
    assert load_checkpoint(tmp_path / "slim.pt")["optimizer"] == {}
    x = np.random.default_rng(0).random((30, 46, 3)).astype(np.float32)
    a = MSCNNModel(weights=str(tmp_path / "run" / "last.pt")).predict(x)
    b = MSCNNModel(weights=str(tmp_path / "slim.pt")).predict(x)
    np.testing.assert_array_equal(a.dehazed, b.dehazed)
    assert a.dehazed.shape == (30, 46, 3) and a.transmission.shape == (30, 46) and a.airlight.shape == (3,)


def test_weights_of_another_network_are_one_line(tmp_path, train_data):
    from hazebench.baselines.aodnet import AODNetTask

    train(AODNetTask(), train_data, tmp_path / "aod", TrainConfig(epochs=1, size=(32, 32), limit=2))
    with pytest.raises(ModelError, match="aodnet") as err:
        MSCNNModel(weights=str(tmp_path / "aod" / "last.pt"))
    assert "\n" not in str(err.value)
