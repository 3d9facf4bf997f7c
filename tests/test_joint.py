"""The joint network of Lee et al. 2020: architecture, losses, the training loop, inference."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from hazebench.baselines.joint.losses import consistency_loss, joint_loss  # noqa: E402
from hazebench.baselines.joint.model import JointModel, JointTask, loss_weights_from  # noqa: E402
from hazebench.baselines.joint.network import (  # noqa: E402
    PAPER,
    SMALL,
    Encoder,
    JointNet,
    JointOutput,
    load_densenet_weights,
)
from hazebench.harness import evaluate  # noqa: E402
from hazebench.models import ModelError  # noqa: E402
from hazebench.protocol import load_protocol  # noqa: E402
from hazebench.train import TrainConfig, augment_batch, load_checkpoint, train  # noqa: E402
from tests.support import generate_rooms, small_rooms_protocol, task_loss_on_a_real_batch  # noqa: E402

# The training tests below train at 32 x 32 (the least the network takes) on the session's
# small rooms dataset (conftest.train_data); that the loop overfits is tested for every network
# in test_training.py.
SIZE = (32, 32)


@pytest.fixture(scope="module")
def one_epoch_run(train_data, tmp_path_factory):
    """A run of one epoch on two tuples: its checkpoints, for the tests that only read them."""
    run = tmp_path_factory.mktemp("joint-run") / "run"
    train(JointTask("small"), train_data, run, TrainConfig(epochs=1, size=SIZE, limit=2))
    return run


# -- architecture ----------------------------------------------------------------------------------


@pytest.mark.slow
def test_encoder_matches_densenet201_through_transition_3():
    """docs/references.md, section 6: 11,110,528 parameters, and the shapes of Table I at 512 x 512."""
    enc = Encoder(PAPER)
    assert sum(p.numel() for p in enc.features.parameters()) == 11_110_528
    x = torch.zeros(1, 3, 512, 512)
    shapes = {}
    h = x
    with torch.no_grad():
        for name, layer in enc.features.named_children():
            h = layer(h)
            shapes[name] = tuple(h.shape[1:])
        block4 = enc.block4(h)
        out = enc.transition4(block4)
    assert shapes["pool0"] == (64, 128, 128) and shapes["denseblock1"] == (256, 128, 128)
    assert shapes["transition1"] == (128, 64, 64) and shapes["denseblock2"] == (512, 64, 64)
    assert shapes["transition2"] == (256, 32, 32) and shapes["denseblock3"] == (1792, 32, 32)
    assert shapes["transition3"] == (896, 16, 16)
    assert tuple(block4.shape[1:]) == (1344, 16, 16) and tuple(out.shape[1:]) == (256, 32, 32)


@pytest.mark.parametrize("size", [(64, 64), (96, 128), (128, 64)])
@pytest.mark.parametrize("cfg", [SMALL, pytest.param(PAPER, marks=pytest.mark.slow)], ids=["small", "paper"])
def test_output_shapes_and_ranges(cfg, size):
    net = JointNet(cfg).eval()
    x = torch.rand(2, 3, *size)
    with torch.no_grad():
        o = net(x)
    assert o.j_direct.shape == (2, 3, *size) and o.j_recon.shape == (2, 3, *size)
    assert o.transmission.shape == (2, 1, *size) and o.depth.shape == (2, 1, *size)
    assert o.airlight.shape == (2, 3)
    assert 0 < o.transmission.min() and o.transmission.max() <= 1 and o.depth.min() > 0
    assert 0 <= o.j_direct.min() and o.j_direct.max() <= 1


def test_reconstruction_is_eq2():
    net = JointNet(SMALL).eval()
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        o = net(x)
    a = o.airlight[:, :, None, None]
    torch.testing.assert_close(o.j_recon, (x - a) / o.transmission.clamp(min=0.1) + a)


def test_error_input_not_a_multiple_of_32():
    with pytest.raises(ValueError, match=r"multiples of 32, got \(1, 3, 50, 64\)"):
        JointNet(SMALL)(torch.rand(1, 3, 50, 64))


@pytest.mark.slow
def test_densenet_weights_in_torchvision_layout_load():
    """A state dict in torchvision's densenet201 layout, old key names (``norm.1``), the
    ``features.`` prefix and a classifier, built here since weights cannot be downloaded."""
    src = Encoder(PAPER)
    torch.manual_seed(1)
    for p in src.parameters():
        p.data.normal_()
    state = {}
    for k, v in src.features.state_dict().items():
        k = (
            k.replace("norm1.", "norm.1.").replace("norm2.", "norm.2.")
            .replace("conv1.", "conv.1.").replace("conv2.", "conv.2.")
        )
        state["features." + k] = v
    state["classifier.weight"] = torch.zeros(1000, 1920)
    # keys and shapes of torchvision's densenet201-c1103571.pth (docs/references.md, section 6)
    for key, shape in (("features.conv0.weight", (64, 3, 7, 7)), ("features.norm0.running_var", (64,)),
                       ("features.denseblock1.denselayer1.norm.1.weight", (64,)),
                       ("features.denseblock3.denselayer48.conv.2.weight", (32, 128, 3, 3)),
                       ("features.transition3.conv.weight", (896, 1792, 1, 1))):
        assert tuple(state[key].shape) == shape, key
    state["features.norm5.weight"] = torch.zeros(1920)
    dst = Encoder(PAPER)
    loaded = load_densenet_weights(dst, state)
    assert len(loaded) == len(src.features.state_dict())
    # old files have no BatchNorm step counters at all
    old = {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}
    assert len(load_densenet_weights(Encoder(PAPER), old)) < len(loaded)
    for (k, a), b in zip(src.features.state_dict().items(), dst.features.state_dict().values()):
        torch.testing.assert_close(a, b, msg=k)
    with pytest.raises(ValueError, match=r"lack .* encoder tensors"):
        load_densenet_weights(Encoder(PAPER), {"features.conv0.weight": state["features.conv0.weight"]})


# -- losses ----------------------------------------------------------------------------------------


def _truth(n=2, h=32, w=32, k=0.3):
    torch.manual_seed(0)
    clear = torch.rand(n, 3, h, w)
    depth = 1 + 4 * torch.rand(n, 1, h, w)
    t = torch.exp(-k * depth)
    a = torch.tensor([[0.8, 0.8, 0.8], [0.6, 0.7, 0.9]])[:n]
    hazy = clear * t + a[:, :, None, None] * (1 - t)
    return {"hazy": hazy, "clear": clear, "transmission": t, "depth": depth, "airlight": a}


def test_every_term_is_zero_at_the_ground_truth():
    b = _truth()  # t = exp(-0.3 d) >= 0.22 > t_min, so Eq. 2 inverts Eq. 1 exactly
    a = b["airlight"][:, :, None, None]
    j_recon = (b["hazy"] - a) / b["transmission"].clamp(min=0.1) + a
    out = JointOutput(j_direct=b["clear"], airlight=b["airlight"], transmission=b["transmission"], depth=b["depth"],
                      j_recon=j_recon)
    terms = joint_loss(out, b)
    for k, v in terms.items():
        assert float(v) == pytest.approx(0.0, abs=1e-10), k


def test_depth_loss_ignores_missing_depth():
    b = _truth()
    b["depth"][:, :, :4] = 0  # missing measurements
    out = JointOutput(j_direct=b["clear"], airlight=b["airlight"], transmission=b["transmission"],
                      depth=torch.where(b["depth"] > 0, b["depth"], torch.full_like(b["depth"], 7.0)),
                      j_recon=b["clear"])
    assert float(joint_loss(out, b)["depth"]) == 0.0


def test_ablation_without_decoder_d():
    net = JointNet(dataclasses.replace(SMALL, depth_decoder=False)).eval()
    with torch.no_grad():
        o = net(torch.rand(1, 3, 64, 64))
    assert o.depth is None and net.decoder_d is None
    b = {k: v[:1] for k, v in _truth(h=64, w=64).items()}
    terms = joint_loss(o, b)
    assert float(terms["depth"]) == 0.0 and float(terms["consistency"]) == 0.0


def test_consistency_is_zero_for_constant_k_and_positive_otherwise():
    b = _truth(k=0.7)
    assert float(consistency_loss(b["transmission"], b["depth"])) == pytest.approx(0.0, abs=1e-12)
    wrong_t = torch.exp(-0.7 * b["depth"] ** 2)  # k varies with depth
    assert float(consistency_loss(wrong_t, b["depth"])) > 1e-3


def test_consistency_hand_value():
    """C = ln t / D = [-1, -3] over two pixels: population std 1, squared 1."""
    t = torch.tensor([[[[np.exp(-1.0), np.exp(-3.0)]]]], dtype=torch.float32)
    d = torch.ones(1, 1, 1, 2)
    assert float(consistency_loss(t, d)) == pytest.approx(1.0, rel=1e-6)


def test_loss_weights_select_terms():
    b = _truth()
    out = JointOutput(j_direct=b["clear"] * 0.5, airlight=b["airlight"], transmission=b["transmission"],
                      depth=b["depth"] + 1, j_recon=b["clear"])
    full = joint_loss(out, b)
    no_depth = joint_loss(out, b, loss_weights_from("depth=0,consistency=0"))
    assert float(full["depth"]) == pytest.approx(1.0) and float(full["total"]) > float(no_depth["total"])
    assert float(no_depth["total"]) == pytest.approx(float(full["dehaze_direct"] + full["rehaze"]), rel=1e-6)
    with pytest.raises(ValueError, match=r"unknown loss term 'dept'"):
        loss_weights_from("dept=0")


# -- training --------------------------------------------------------------------------------------


def test_augmentation_moves_every_map_together():
    """With a constant depth (so a constant t per image) Eq. 1 is linear in J, and one shared
    warp keeps it exact: a warp that differed between hazy and clear would break it. Depth is
    divided by the zoom factor s in [1, 1.5]; t and airlight are unchanged."""
    n, h, w = 3, 64, 96
    torch.manual_seed(0)
    clear = torch.rand(n, 3, h, w)
    depth = torch.full((n, 1, h, w), 4.0)
    t = torch.full((n, 1, h, w), 0.6)
    a = torch.tensor([[0.8, 0.8, 0.8], [0.6, 0.7, 0.9], [0.9, 0.9, 0.9]])
    hazy = clear * t + a[:, :, None, None] * (1 - t)
    b = {"hazy": hazy, "clear": clear, "transmission": t, "depth": depth, "airlight": a}
    aug = augment_batch(b, torch.Generator().manual_seed(3))
    residual = aug["hazy"] - (aug["clear"] * aug["transmission"] + a[:, :, None, None] * (1 - aug["transmission"]))
    assert float(residual.abs().max()) < 1e-5
    assert not torch.allclose(aug["clear"], clear), "something was warped"
    s = 4.0 / aug["depth"][:, 0, h // 2, w // 2]
    assert torch.all((s >= 1.0 - 1e-6) & (s <= 1.5 + 1e-6))
    torch.testing.assert_close(aug["depth"], 4.0 / s[:, None, None, None].expand(n, 1, h, w))
    torch.testing.assert_close(aug["transmission"], t)
    again = augment_batch(b, torch.Generator().manual_seed(3))
    torch.testing.assert_close(aug["hazy"], again["hazy"])


def test_augmentation_keeps_missing_depth_missing():
    b = {k: v[:1] for k, v in _truth(h=64, w=64).items()}
    b["depth"][..., 20:40, 20:40] = 0
    aug = augment_batch(b, torch.Generator().manual_seed(0))
    d = aug["depth"]
    assert (d == 0).any() and float(d[d > 0].min()) > 0.5  # no blend of 0 with real depths


def test_rotation_is_a_rotation_on_non_square_images():
    """A disk in a 64 x 192 image stays a disk after the augmentation (zoom and rotation are a
    similarity in pixels); a rotation written in normalised coordinates would shear it into an
    ellipse."""
    yy, xx = torch.meshgrid(torch.arange(64.0), torch.arange(192.0), indexing="ij")
    disk = (((yy - 31.5) ** 2 + (xx - 95.5) ** 2) < 18**2).float()[None, None]
    b = {"hazy": disk.repeat(1, 3, 1, 1), "clear": disk.repeat(1, 3, 1, 1), "transmission": disk,
         "depth": torch.ones_like(disk), "airlight": torch.ones(1, 3)}
    for seed in range(5):
        m = augment_batch(b, torch.Generator().manual_seed(seed))["transmission"][0, 0]
        w = m / m.sum()
        my, mx = (w * yy).sum(), (w * xx).sum()
        cov = torch.tensor([[(w * (yy - my) ** 2).sum(), (w * (yy - my) * (xx - mx)).sum()],
                            [(w * (yy - my) * (xx - mx)).sum(), (w * (xx - mx) ** 2).sum()]])
        ev = torch.linalg.eigvalsh(cov)
        assert float(ev[1] / ev[0]) < 1.05, (seed, ev)


def test_task_loss_reaches_every_parameter(train_data):
    """The joint task's loss on a real batch is finite, has every term, and gives every
    parameter of all four decoders and the encoder a gradient (the loop itself is tested in
    test_training.py)."""
    _, _, terms = task_loss_on_a_real_batch(JointTask("small"), train_data, SIZE)
    assert set(terms) >= {"dehaze_direct", "rehaze", "depth", "consistency", "total"}


@pytest.mark.slow
def test_checkpoint_round_trip_and_exact_resume(train_data, tmp_path):
    data = train_data
    cfg = TrainConfig(epochs=2, batch_size=2, size=SIZE, limit=4)
    full = train(JointTask("small"), data, tmp_path / "full", cfg)
    half = TrainConfig(epochs=1, batch_size=2, size=SIZE, limit=4)
    train(JointTask("small"), data, tmp_path / "cut", half)
    # extending the run to the full schedule (only --epochs and --device may change on resume)
    resumed = train(JointTask("small"), data, tmp_path / "cut", cfg, resume=True)
    for k, v in full["model"].items():
        torch.testing.assert_close(resumed["model"][k], v, msg=k)
    assert [r["total"] for r in resumed["history"]] == [r["total"] for r in full["history"]]
    assert (tmp_path / "full" / "log.csv").read_text().count("\n") == 3
    # save, load, predict: identical
    m1, m2 = (
        JointModel(weights=str(tmp_path / "full" / "last.pt")),
        JointModel(weights=str(tmp_path / "full" / "last.pt")),
    )
    x = np.random.default_rng(0).random((64, 64, 3)).astype(np.float32)
    p1, p2 = m1.predict(x), m2.predict(x)
    np.testing.assert_array_equal(p1.dehazed, p2.dehazed)
    net = JointNet(SMALL).eval()
    net.load_state_dict(full["model"])
    with torch.no_grad():
        ref = net(torch.from_numpy(x).permute(2, 0, 1)[None]).j_recon.clamp(0, 1)[0].permute(1, 2, 0).numpy()
    np.testing.assert_allclose(p1.dehazed, ref, atol=1e-6)


@pytest.mark.slow
def test_resume_refuses_another_configuration(train_data, tmp_path):
    data = train_data
    train(JointTask("small"), data, tmp_path / "run", TrainConfig(epochs=1, size=SIZE, limit=2))
    with pytest.raises(ValueError, match=r"already holds a training run"):
        train(JointTask("small"), data, tmp_path / "run", TrainConfig(epochs=1, size=SIZE, limit=2))
    with pytest.raises(ValueError, match=r"another configuration"):
        train(JointTask("small"), data, tmp_path / "run", TrainConfig(epochs=2, size=SIZE, limit=3), resume=True)
    done = train(JointTask("small"), data, tmp_path / "run", TrainConfig(epochs=1, size=SIZE, limit=2), resume=True)
    assert done["epoch"] == 0, "resuming a finished run returns its state"


@pytest.mark.slow
def test_best_checkpoint_is_the_lowest_validation_loss(train_data, tmp_path):
    state = train(JointTask("small"), train_data, tmp_path / "run", TrainConfig(epochs=3, size=SIZE, limit=4, lr=3e-3))
    vals = [r["val_total"] for r in state["history"]]
    best = load_checkpoint(tmp_path / "run" / "best.pt")
    assert best["epoch"] == int(np.argmin(vals)) and best["best"] == min(vals)


def test_cli_train_joint(train_data, tmp_path):
    from click.testing import CliRunner

    from hazebench.cli import main

    data = train_data
    result = CliRunner().invoke(main, ["train", "joint", "--data", str(data), "--out", str(tmp_path / "run"),
                                       "--variant", "small", "--epochs", "1", "--size", "32", "32", "--limit", "2"])
    assert result.exit_code == 0, result.output
    assert "epoch 1/1: total" in result.output and "Jd " in result.output and (tmp_path / "run" / "best.pt").exists()
    bad = CliRunner().invoke(
        main, ["train", "joint", "--data", str(data), "--out", str(tmp_path / "x"), "--size", "50", "64"]
    )
    assert bad.exit_code == 2 and "multiples of 32" in bad.output


@pytest.mark.slow
def test_checkpoint_loads_with_weights_only_and_evaluates(one_epoch_run, train_data, tmp_path):
    state = torch.load(one_epoch_run / "best.pt", weights_only=True)
    assert state["task"]["variant"] == "small" and state["train_config"]["size"] == [32, 32]
    result = evaluate("joint", train_data, weights=str(one_epoch_run / "best.pt"), out=tmp_path / "res", limit=2)
    t = result.tuples
    for column in ("ssim_dehazed", "ssim_transmission", "airlight_abs_error", "depth_rmse"):
        assert t[column].notna().all()
    assert (t.depth_scaling == "none").all()
    assert result.record["model"]["weights"]["sha256"]


def test_joint_model_pads_inputs_that_are_not_multiples_of_32(one_epoch_run):
    model = JointModel(weights=str(one_epoch_run / "last.pt"))
    p = model.predict(np.random.default_rng(1).random((50, 70, 3)).astype(np.float32))
    assert p.dehazed.shape == (50, 70, 3) and p.transmission.shape == (50, 70) and p.depth.shape == (50, 70)
    batch = model.predict_batch([np.zeros((64, 64, 3), np.float32)] * 3)
    assert len(batch) == 3 and batch[0].airlight.shape == (3,)


def test_joint_without_weights_and_none_shipped_says_so(monkeypatch):
    monkeypatch.setattr(JointModel, "shipped_weights", None)
    with pytest.raises(ModelError, match=r"model 'joint' needs --weights"):
        JointModel()


@pytest.mark.slow
def test_distributed_training_with_two_cpu_processes(train_data, tmp_path):
    script = tmp_path / "ddp.py"
    script.write_text(
        "import sys\n"
        "from hazebench.baselines.joint.model import JointTask\n"
        "from hazebench.train import TrainConfig, train\n"
        "train(JointTask('small'), sys.argv[1], sys.argv[2],"
        " TrainConfig(epochs=2, batch_size=4, size=(32, 32), limit=5,"
        " device='cpu'))\n"
    )
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29531",
           str(script), str(train_data), str(tmp_path / "ddp")]
    result = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, cwd=Path(__file__).parents[1])
    assert result.returncode == 0, result.stderr[-3000:]
    state = load_checkpoint(tmp_path / "ddp" / "last.pt")  # 5 tuples in batches of 4: a last batch of 1 < 2 ranks
    assert state["epoch"] == 1 and all(np.isfinite(r["total"]) for r in state["history"])
    # the stopping rule: only rank 0 validates, so it decides for both (ranks that stopped apart
    # would wait on each other's all-reduce for ever)
    stop = tmp_path / "stop.py"
    stop.write_text(
        "import math, os, torch.distributed as dist\n"
        "from hazebench.train import TrainConfig, _stop_now\n"
        "dist.init_process_group('gloo')\n"
        "rank = int(os.environ['RANK'])\n"
        "history = [{'val_total': v if rank == 0 else math.nan} for v in (0.5, 0.7)]\n"
        "assert _stop_now(history, TrainConfig(patience=1), 2, 'cpu') is True, rank\n"
        "assert _stop_now(history, TrainConfig(patience=2), 2, 'cpu') is False, rank\n"
        "dist.destroy_process_group()\n"  # a group alive at exit can abort the process
    )
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29533", str(stop)]
    result = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120, cwd=Path(__file__).parents[1])
    assert result.returncode == 0, result.stderr[-3000:]



@pytest.mark.slow
def test_small_variant_trained_briefly_beats_the_hazy_baseline(tmp_path):
    """About 40 s on 2 cores: the small network, trained for 5 epochs on 16 rooms frames at
    64 x 64 (scored at that size too), dehazes the 8 held-out frames' tuples better than leaving
    them hazy (measured: SSIM 0.85 against 0.74; at 96 x 128 and 12 epochs the same point took
    six minutes)."""
    path = small_rooms_protocol(tmp_path, train=16, test=8, size=(64, 64), name="tiny")
    text = (path.read_text().replace("input_size = [512, 512]", "input_size = [64, 64]")
            .replace("image_score_size = [512, 512]", "image_score_size = [64, 64]")
            .replace("depth_score_size = [480, 640]", "depth_score_size = [64, 64]"))
    path.write_text(text)
    proto = load_protocol(path)
    generate_rooms(proto, tmp_path / "data", frames_per_shard=8)
    cfg = TrainConfig(epochs=5, batch_size=8, lr=3e-3, size=(64, 64), lr_step=1000)
    train(JointTask("small"), tmp_path / "data", tmp_path / "run", cfg)
    hazy = evaluate("hazy", tmp_path / "data", out=tmp_path / "h").record["aggregates"]["ssim_dehazed"]["mean"]
    joint = evaluate("joint", tmp_path / "data", weights=str(tmp_path / "run" / "best.pt"),
                     out=tmp_path / "j").record["aggregates"]["ssim_dehazed"]["mean"]
    assert joint > hazy, (joint, hazy)
