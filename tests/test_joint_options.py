"""The paper's choices as options (issue 14, part 2): the rehazing loss's J, the airlight head,
the --paper preset, and checkpoints from before the options."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

from hazebench.baselines.joint.losses import joint_loss  # noqa: E402
from hazebench.baselines.joint.model import JointModel, JointTask  # noqa: E402
from hazebench.baselines.joint.network import SMALL, JointNet, JointOutput  # noqa: E402
from hazebench.cli import main  # noqa: E402
from hazebench.inference import CHECKPOINT_FORMAT  # noqa: E402
from tests.support import tensor_batch  # noqa: E402


def _tiny():
    """One 1 x 2 image, every value chosen by hand."""
    clear = torch.tensor([[[[0.2, 0.6]], [[0.4, 0.8]], [[0.1, 0.9]]]])  # N=1, C=3, H=1, W=2
    t_true = torch.tensor([[[[0.5, 0.8]]]])
    a_true = torch.tensor([[0.9, 0.9, 0.9]])
    hazy = clear * t_true + 0.9 * (1 - t_true)
    batch = {"hazy": hazy, "clear": clear, "transmission": t_true, "depth": torch.tensor([[[[2.0, 1.0]]]]),
             "airlight": a_true}
    out = JointOutput(j_direct=torch.full_like(clear, 0.5), airlight=torch.tensor([[0.7, 0.7, 0.7]]),
                      transmission=torch.tensor([[[[0.4, 0.9]]]]), depth=torch.tensor([[[[1.5, 1.0]]]]),
                      j_recon=torch.zeros_like(clear))
    return batch, out


def _hand_rehaze(batch, out, j):
    """mean over the 6 values of (J t_pred + A_pred (1 - t_pred) - I)^2, in numpy."""
    t = out.transmission.numpy()[0, 0]
    a = float(out.airlight[0, 0])
    i = batch["hazy"].numpy()[0]
    recon = j[0] * t + a * (1 - t)
    return float(np.mean((recon - i) ** 2))


def test_the_rehazing_term_by_hand():
    batch, out = _tiny()
    terms = joint_loss(out, batch)  # the paper's reading: the ground-truth J
    assert float(terms["rehaze"]) == pytest.approx(_hand_rehaze(batch, out, batch["clear"].numpy()), rel=1e-6)
    direct = joint_loss(out, batch, rehaze_from="direct")
    assert float(direct["rehaze"]) == pytest.approx(_hand_rehaze(batch, out, np.full((1, 3, 1, 2), 0.5)), rel=1e-6)
    assert float(terms["rehaze"]) != pytest.approx(float(direct["rehaze"]))
    # the other terms do not depend on the choice
    for k in ("dehaze_direct", "airlight", "transmission", "depth", "consistency"):
        assert float(terms[k]) == float(direct[k])
    assert float(terms["airlight"]) == pytest.approx(0.2 ** 2)
    assert float(terms["transmission"]) == pytest.approx((0.1 ** 2 + 0.1 ** 2) / 2)
    with pytest.raises(ValueError, match=r"rehaze_from must be one of clear, direct, got 'recon'"):
        joint_loss(out, batch, rehaze_from="recon")


def test_the_depth_term_in_metres_and_over_the_scene_max_by_hand():
    """Issue 24, part 4: depth (2, 1) m against a prediction (1.5, 1): 0.125 m^2 in metres (the
    paper's); over the image's deepest pixel (2 m), (0.75 - 1)^2 / 2 = 0.03125. The other terms,
    the consistency term included, are the same either way."""
    batch, out = _tiny()
    metres = joint_loss(out, batch)
    scaled = joint_loss(out, batch, depth_term="scene-max")
    assert float(metres["depth"]) == pytest.approx(0.25 / 2, rel=1e-6)
    assert float(scaled["depth"]) == pytest.approx(0.0625 / 2, rel=1e-6)
    for k in ("dehaze_direct", "rehaze", "airlight", "transmission", "consistency"):
        assert float(metres[k]) == float(scaled[k])
    with pytest.raises(ValueError, match=r"depth_term must be one of metres, scene-max, got 'km'"):
        joint_loss(out, batch, depth_term="km")
    assert "depth_term" not in JointTask("small").describe()  # the paper's: recorded as before the option
    assert JointTask("small", depth_term="scene-max").describe()["depth_term"] == "scene-max"
    # without decoder D there is no depth term: the same training (and run) under either, and a
    # record made before it was left out (it said "scene-max") is still this task's
    baseline = JointTask("small", depth_decoder=False)
    assert JointTask("small", depth_decoder=False, depth_term="scene-max").describe() == baseline.describe()
    assert baseline.same_task({**baseline.describe(), "depth_term": "scene-max"})
    assert not JointTask("small").same_task({**JointTask("small").describe(), "depth_term": "scene-max"})


def test_the_rehazing_term_with_the_ground_truth_does_not_train_the_j_decoder():
    """From the ground truth, the rehazing gradient reaches t and A only; from J_direct, J too."""
    batch, out = _tiny()
    for rehaze, reaches_j in (("clear", False), ("direct", True)):
        j = out.j_direct.clone().requires_grad_(True)
        o = dataclasses.replace(out, j_direct=j, transmission=out.transmission.clone().requires_grad_(True))
        joint_loss(o, batch, rehaze_from=rehaze)["rehaze"].backward()
        assert (j.grad is not None and bool(j.grad.abs().sum() > 0)) == reaches_j


@pytest.mark.parametrize("channels", [1, 3])
def test_the_airlight_head(channels):
    net = JointNet(dataclasses.replace(SMALL, airlight_channels=channels)).eval()
    assert net.decoder_a.head.out_channels == channels
    with torch.no_grad():
        a = net(torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(0))).airlight
    assert a.shape == (2, 3)
    grey = bool(torch.all(a[:, :1] == a))
    assert grey == (channels == 1)
    with pytest.raises(ValueError, match=r"airlight_channels must be 1 \(grey, the paper's\) or 3, got 2"):
        dataclasses.replace(SMALL, airlight_channels=2)


@pytest.mark.slow  # 4 x 4 s
@pytest.mark.parametrize("channels", [1, 3])
@pytest.mark.parametrize("rehaze", ["clear", "direct"])
def test_a_few_steps_with_each_option_lower_the_loss(train_data, channels, rehaze):
    torch.manual_seed(0)
    task = JointTask("small", airlight_channels=channels, rehaze_from=rehaze)
    assert task.describe()["rehaze_from"] == rehaze and task.describe()["config"]["airlight_channels"] == channels
    net = task.build().train()
    batch = tensor_batch(train_data, 2, (32, 32))
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(6):
        opt.zero_grad()
        total = task.loss(net, batch)["total"]
        total.backward()
        opt.step()
        losses.append(float(total.detach()))
    assert all(np.isfinite(losses)) and losses[-1] < losses[0], losses


def test_a_checkpoint_from_before_the_options_loads_with_its_three_channel_head(tmp_path):
    old_cfg = dataclasses.replace(SMALL, airlight_channels=3)
    net = JointNet(old_cfg)
    config = old_cfg.as_dict()
    del config["airlight_channels"]  # as checkpoints written before the option recorded it
    task = {"name": "joint", "variant": "small", "config": config}
    torch.save({"format": CHECKPOINT_FORMAT, "task": task, "model": net.state_dict()}, tmp_path / "old.pt")
    model = JointModel(weights=str(tmp_path / "old.pt"))
    assert model.cfg.airlight_channels == 3
    pred = model.predict(np.full((32, 32, 3), 0.5, np.float32))
    assert pred.airlight.shape == (3,)


def _train_paper(train_data, tmp_path, *extra):
    return CliRunner().invoke(main, ["train", "joint", "--paper", "--data", str(train_data), "--out",
                                     str(tmp_path / "run"), *extra])


def test_the_paper_preset_requires_imagenet_weights(train_data, tmp_path):
    res = _train_paper(train_data, tmp_path)
    assert res.exit_code == 2
    assert "--paper starts from ImageNet weights: pass --encoder-weights densenet201-c1103571.pth" in res.output
    assert not (tmp_path / "run").exists()


def test_the_paper_preset_refuses_what_would_change_it(train_data, tmp_path):
    res = _train_paper(train_data, tmp_path, "--epochs", "5", "--variant", "small", "--val-fraction", "0.1")
    assert res.exit_code == 2
    assert "--paper fixes --variant, --val-fraction, --epochs to the paper's values" in res.output, res.output
    stops = _train_paper(train_data, tmp_path, "--patience", "3")  # the paper trains every one of its epochs
    assert stops.exit_code == 2 and "--paper fixes --patience to the paper's values" in stops.output, stops.output
    same = _train_paper(train_data, tmp_path, "--epochs", "100")  # the paper's own value is not a change
    assert "--paper fixes" not in same.output and "--encoder-weights densenet201" in same.output


def test_the_paper_preset_trains_on_lee2020_only(train_data, tmp_path):
    weights = tmp_path / "densenet201-c1103571.pth"
    torch.save({"features.conv0.weight": torch.zeros(1)}, weights)  # read only after the protocol check
    res = _train_paper(train_data, tmp_path, "--encoder-weights", str(weights))
    assert res.exit_code == 2
    assert "--paper trains on the lee2020 protocol's 1000 training frames" in res.output, res.output
