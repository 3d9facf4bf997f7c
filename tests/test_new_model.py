"""Adding a network is one file and its entry point (issue 25, part 3).

A toy dehazer, written here as a third party would write its own file, declares its shipped
weights, its demo budget and its training task with one option of its own; registered by an
entry point and nothing else, it is trained by ``hazebench train toy``, exported to the file it
ships, scored by ``hazebench evaluate --model toy`` with no ``--weights`` and chosen by the demo
with its own budget. Nothing in hazebench is edited or patched for it.
"""

from __future__ import annotations

import importlib.metadata
import sys

import pytest

torch = pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

from hazebench import models  # noqa: E402
from hazebench.cli import main  # noqa: E402

TOY = '''
"""toy: one 3 x 3 convolution from the hazy image to the dehazed one (a third party's file)."""
from pathlib import Path

import numpy as np
import torch

from hazebench.contract import Model, Prediction, TaskOption
from hazebench.inference import images_to_batch, load_for_inference, load_state_into

SHIPPED = str(Path(__file__).with_name("toy-weights.pt"))


class ToyNet(torch.nn.Module):
    def __init__(self, width):
        super().__init__()
        self.width = width
        self.conv = torch.nn.Sequential(torch.nn.Conv2d(3, width, 3, padding=1), torch.nn.ReLU(),
                                        torch.nn.Conv2d(width, 3, 1))

    def forward(self, x):
        return torch.sigmoid(self.conv(x))


class ToyTask:
    """A toy dehazer: MSE to the clear image."""

    name = "toy"
    schedule = {"epochs": 2, "batch_size": 2, "lr": 1e-2, "size": (32, 32)}
    options = (TaskOption("width", "4", "channels of the hidden layer", choices=("4", "8")),)
    term_labels = {"dehaze": "J"}

    def __init__(self, width=4):
        self.width = int(width)

    def build(self):
        return ToyNet(self.width)

    def loss(self, model, batch):
        mse = torch.nn.functional.mse_loss(model(batch["hazy"]), batch["clear"])
        return {"dehaze": mse, "total": mse}

    def describe(self):
        return {"name": self.name, "width": self.width}


class ToyModel(Model):
    name = "toy"
    outputs = ("dehazed",)
    task = ToyTask
    shipped_weights = SHIPPED
    demo_tuples = 2

    def __init__(self, weights=None, device="cpu"):
        self.device, state = load_for_inference(weights, "toy", device, shipped=self.shipped_weights)
        self.weights_path = state["path"]
        self.net = ToyNet(state["task"]["width"]).eval()
        load_state_into(self.net, state["model"], state["path"], "toy")

    def predict(self, hazy):
        with torch.no_grad():
            x, _, _ = images_to_batch([hazy], self.device)
            out = self.net(x)
        return Prediction(dehazed=out[0].permute(1, 2, 0).numpy().astype(np.float32))
'''


def test_a_new_network_is_one_file_and_its_entry_point(train_data, tmp_path, monkeypatch):
    from hazebench.demo import demo_models

    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "toy_model.py").write_text(TOY)
    monkeypatch.syspath_prepend(str(tmp_path / "pkg"))
    real = models.registered_models()
    entry = importlib.metadata.EntryPoint("toy", "toy_model:ToyModel", models.ENTRY_POINT_GROUP)
    monkeypatch.setattr(models, "registered_models", lambda: {**real, "toy": entry})  # its entry point
    run = CliRunner().invoke

    listed = run(main, ["train", "--help"])
    assert listed.exit_code == 0 and "A toy dehazer: MSE to the clear image" in listed.output
    help_text = run(main, ["train", "toy", "--help"]).output
    assert "--width [4|8]" in help_text and "[default: 2; x>=1]" in help_text  # its option, its schedule's epochs

    trained = run(main, ["train", "toy", "--data", str(train_data), "--out", str(tmp_path / "run"),
                         "--width", "8", "--val-fraction", "0"])
    assert trained.exit_code == 0, trained.output
    assert "epoch 2/2" in trained.output and "J " in trained.output  # its loss term, by its own label
    shipped = sys.modules["toy_model"].SHIPPED
    exported = run(main, ["train", "export", str(tmp_path / "run" / "best.pt"), shipped])
    assert exported.exit_code == 0, exported.output

    scored = run(main, ["evaluate", "--model", "toy", "--data", str(train_data), "--out", str(tmp_path / "res"),
                        "--no-leaderboard"])
    assert scored.exit_code == 0, scored.output
    assert "ssim_dehazed" in scored.output
    assert demo_models()["toy"] == 2  # chosen by the demo (it loads with its shipped weights), with its budget
