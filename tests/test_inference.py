"""Inference outside the training loop (hazebench.inference), the schedules tasks declare, and
the models the demo picks (needs_weights)."""

from __future__ import annotations

import importlib.metadata

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from hazebench.cli import main
from hazebench.inference import dehaze_photo, dehaze_photos, depth_colour
from hazebench.models import Model, ModelError, Prediction, describe_registered, registered_task


class _Halves(Model):
    """Dehazed = hazy / 2; transmission 0.5; depth = row index: maps to follow through resizing."""

    name = "halves"

    def predict(self, hazy):
        h, w = hazy.shape[:2]
        return Prediction(dehazed=hazy / 2, transmission=np.full((h, w), 0.5, np.float32),
                          depth=np.repeat(np.arange(h, dtype=np.float32)[:, None], w, 1) + 1)


class NeedsWeights(Model):
    """A registered model that cannot be built without weights (for the demo's choice)."""

    name = "needs-weights"
    outputs = ("dehazed",)
    needs_weights = True

    def __init__(self, weights=None):
        if weights is None:
            raise ModelError("needs --weights")


# -- photographs ---------------------------------------------------------------------------------


def test_dehaze_photo_is_at_the_photo_size_and_scaled_for_the_model():
    seen = []

    class Spy(_Halves):
        def predict(self, hazy):
            seen.append(hazy.shape)
            return super().predict(hazy)

    photo = np.random.default_rng(0).integers(0, 256, (300, 200, 3), dtype=np.uint8)
    pred = dehaze_photo(Spy(), photo, max_side=150)
    assert seen == [(150, 100, 3)]
    assert pred.dehazed.shape == (300, 200, 3) and pred.transmission.shape == (300, 200)
    assert pred.depth.shape == (300, 200) and pred.depth.dtype == np.float32
    np.testing.assert_allclose(pred.transmission, 0.5)
    assert np.all(np.diff(pred.depth[:, 0]) >= 0), "depth rows keep their order when scaled back"
    small = dehaze_photo(Spy(), photo, max_side=1024)  # no larger side: the photo as it is
    assert seen[-1] == (300, 200, 3)
    np.testing.assert_allclose(small.dehazed, photo.astype(np.float32) / 255 / 2, atol=1e-6)


def test_dehaze_photo_refuses_what_is_not_an_rgb_photo():
    with pytest.raises(ValueError, match=r"photo must be H x W x 3 uint8 RGB, got shape \(4, 4\) of uint8"):
        dehaze_photo(_Halves(), np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match=r"got shape \(4, 4, 3\) of float32"):
        dehaze_photo(_Halves(), np.zeros((4, 4, 3), np.float32))
    with pytest.raises(ValueError, match=r"max_side must be at least 1, got 0"):
        dehaze_photo(_Halves(), np.zeros((4, 4, 3), np.uint8), max_side=0)


def test_depth_colour_is_turbo_near_blue_far_red():
    depth = np.repeat(np.linspace(1, 5, 64, dtype=np.float32)[None], 8, 0)
    bgr = depth_colour(depth)
    assert bgr.shape == (8, 64, 3) and bgr.dtype == np.uint8
    near, far = bgr[0, 0].astype(int), bgr[0, -1].astype(int)
    assert near[0] > near[2] and far[2] > far[0]
    assert depth_colour(np.full((4, 4), 2.0, np.float32)).shape == (4, 4, 3)  # flat depth: no division by 0


def test_dehaze_photos_writes_every_predicted_map(tmp_path):
    photo = tmp_path / "p.png"
    cv2.imwrite(str(photo), np.full((20, 30, 3), 200, np.uint8))
    done = []
    written = dehaze_photos(_Halves(), [photo], tmp_path / "out", on_progress=lambda k, n: done.append((k, n)))
    assert sorted(p.name for p in written) == ["p_dehazed.png", "p_depth.npy", "p_depth.png", "p_transmission.png"]
    assert done == [(1, 1)]
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "out" / "p_dehazed.png")), 100)
    assert np.load(tmp_path / "out" / "p_depth.npy").shape == (20, 30)


# -- networks (torch) ----------------------------------------------------------------------------


def test_images_to_batch_pads_to_the_multiple_and_says_the_size():
    torch = pytest.importorskip("torch")
    from hazebench.inference import images_to_batch

    imgs = [np.random.default_rng(i).random((20, 30, 3), dtype=np.float32) for i in range(2)]
    x, h, w = images_to_batch(imgs, torch.device("cpu"), multiple=32)
    assert x.shape == (2, 3, 32, 32) and (h, w) == (20, 30) and x.dtype == torch.float32
    np.testing.assert_array_equal(x[1, :, :20, :30].permute(1, 2, 0).numpy(), imgs[1])
    np.testing.assert_array_equal(x[0, :, 20, :30].numpy(), x[0, :, 18, :30].numpy())  # reflected
    tiny, _, _ = images_to_batch([np.ones((2, 2, 3), np.float32)], torch.device("cpu"), multiple=8)
    assert tiny.shape == (1, 3, 8, 8) and float(tiny.min()) == 1.0  # too small to reflect: replicated
    same, _, _ = images_to_batch(imgs, torch.device("cpu"))
    assert same.shape == (2, 3, 20, 30)


def test_load_for_inference_errors(tmp_path):
    pytest.importorskip("torch")
    from hazebench.inference import load_checkpoint, load_for_inference, resolve_device
    from hazebench.models import load_model

    with pytest.raises(ModelError, match=r"'mine' needs --weights \(a checkpoint from `hazebench train mine`\)"):
        load_for_inference(None, "mine")  # a network that ships no weights
    aod = load_model("aodnet").weights_path
    with pytest.raises(ModelError, match=r"holds a 'aodnet' checkpoint, not 'joint'"):
        load_for_inference(aod, "joint", "cpu")
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "none.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="is not a readable checkpoint"):
        load_checkpoint(tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"device must be auto, cpu or cuda, got 'tpu'"):
        resolve_device("tpu")


@pytest.mark.slow
def test_a_batch_is_the_torch_split_items_stacked(tmp_path):
    torch = pytest.importorskip("torch")
    from hazebench import open_dataset
    from hazebench._torch_data import TENSOR_KEYS, TorchSplit, batch
    from tests.support import small_rooms_dataset

    small_rooms_dataset(tmp_path, train=2, test=1, size=(24, 32))
    view = open_dataset(tmp_path / "data").split("train")
    items = TorchSplit(view)
    got = batch(view, [2, 0])
    assert list(got) == list(TENSOR_KEYS)
    for k in TENSOR_KEYS:
        torch.testing.assert_close(got[k], torch.stack([items[2][k], items[0][k]]), rtol=0, atol=0)
    assert got["hazy"].shape == (2, 3, 24, 32) and got["depth"].shape == (2, 1, 24, 32) and got["beta"].shape == (2,)


# -- schedules -----------------------------------------------------------------------------------


def test_tasks_declare_their_schedule():
    pytest.importorskip("torch")
    from hazebench.baselines.rgbdepth import MA_KARAMAN, RGBDepthTask
    from hazebench.train import TrainConfig

    assert registered_task("rgbdepth") is RGBDepthTask
    cfg = TrainConfig.for_task(RGBDepthTask)
    got = (cfg.optimizer, cfg.lr, cfg.lr_step, cfg.lr_gamma, cfg.batch_size, cfg.epochs)
    assert got == ("sgd", 0.01, 5, 0.1, 8, 15)
    assert {k: getattr(cfg, k) for k in MA_KARAMAN} == MA_KARAMAN
    assert TrainConfig.for_task(RGBDepthTask, epochs=2).epochs == 2
    # the joint network's paper is the loop's default schedule
    assert TrainConfig.for_task(registered_task("joint")) == TrainConfig()
    assert TrainConfig.for_task(registered_task("aodnet")) == TrainConfig()

    class Odd:
        name = "odd"
        schedule = {"epochs": 3, "warmup": 2}

    with pytest.raises(ValueError, match=r"task 'odd' declares a schedule with unknown fields warmup"):
        TrainConfig.for_task(Odd)
    with pytest.raises(ModelError, match=r"model 'dcp' declares no training task"):
        registered_task("dcp")


@pytest.mark.parametrize("name", ["joint", "aodnet", "rgbdepth"])
def test_train_cli_defaults_are_the_tasks_schedule(name):
    pytest.importorskip("torch")
    import click

    from hazebench.cli import train
    from hazebench.train import TrainConfig

    cmd = train.get_command(click.Context(train), name)  # made from the task's declared facts
    ctx = click.Context(cmd)
    defaults = {p.name: p.get_default(ctx) for p in cmd.get_params(ctx) if isinstance(p, click.Option)}
    cfg = TrainConfig.for_task(registered_task(name))
    for field in ("epochs", "batch_size", "lr", "weight_decay", "lr_step", "lr_gamma", "optimizer", "momentum",
                  "size", "val_fraction", "seed", "device", "limit"):
        assert defaults[field] == getattr(cfg, field), field
    assert defaults["no_augment"] is (not cfg.augment)
    assert len(cmd.get_params(ctx)) == len(defaults)  # the loop's options are added once


def test_registered_networks_say_whether_they_need_weights():
    rows = {r["name"]: r for r in describe_registered()}
    if any(rows[n]["error"] for n in ("joint", "rgbdepth", "aodnet")):
        pytest.skip("the torch models do not load here")
    # every network of the zoo ships weights trained on rooms
    assert not any(rows[n]["needs_weights"] for n in ("joint", "rgbdepth", "aodnet", "dcp", "cap", "hazy"))


def test_the_demo_leaves_out_models_that_need_weights(monkeypatch):
    from hazebench import models
    from hazebench.demo import demo_models

    real = models.registered_models()
    extra = importlib.metadata.EntryPoint("needs-weights", f"{__name__}:NeedsWeights", models.ENTRY_POINT_GROUP)
    monkeypatch.setattr(models, "registered_models", lambda: {**real, "needs-weights": extra})
    chosen = demo_models()
    assert "needs-weights" not in chosen
    assert {"hazy", "dcp", "cap"} <= set(chosen)
    out = CliRunner().invoke(main, ["models", "list"]).output
    assert "needs-weights" in out and "(needs --weights)" in out.split("needs-weights", 1)[1].splitlines()[0]


def test_the_demo_reads_each_models_own_tuple_budget(monkeypatch):
    """A slow model declares how many test tuples the demo scores (``demo_tuples``); the demo
    has no list of its own."""
    from hazebench import models
    from hazebench.demo import demo_models

    real = models.registered_models()
    extra = importlib.metadata.EntryPoint("slow-one", f"{__name__}:SlowOne", models.ENTRY_POINT_GROUP)
    monkeypatch.setattr(models, "registered_models", lambda: {**real, "slow-one": extra})
    chosen = demo_models()
    assert chosen["slow-one"] == 3 and chosen["dcp"] is None


class SlowOne(Model):
    name = "slow-one"
    outputs = ("dehazed",)
    demo_tuples = 3

    def predict(self, hazy):
        return Prediction(dehazed=hazy)
