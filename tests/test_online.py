"""Haze made on the fly (hazebench.online): the protocol's tuples bit for bit as generate stores
them, in NumPy and in torch; fresh draws reproducible and never repeated across DataLoader
workers; and train --online."""

from __future__ import annotations

import re

import numpy as np
import pytest

from hazebench import open_dataset
from hazebench.online import OnlineHaze, dataset_frames, haze_batch, source_frames
from hazebench.protocol import builtin_protocols, load_protocol
from hazebench.sources import RoomsSource
from tests.support import generate_rooms, small_rooms_protocol

torch = pytest.importorskip("torch")


def _protocol(tmp_path, realistic: bool):
    path = small_rooms_protocol(tmp_path, train=3, test=2, draws=2, size=(48, 64))
    if realistic:  # every option at once: metric, temperature, per-channel, field, camera with JPEG
        text = builtin_protocols()["rooms-realistic"].read_text()
        table = text[text.index("[haze]"):text.index("[scoring]")]
        path.write_text(re.sub(r"\[haze\].*?(?=\[scoring\])", lambda m: table, path.read_text(), flags=re.S))
    return load_protocol(path)


@pytest.fixture(scope="module", params=[False, True], ids=["paper", "realistic"])
def made(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("online")
    p = _protocol(tmp, request.param)
    generate_rooms(p, tmp / "d", frames_per_shard=2)
    return p, open_dataset(tmp / "d")


def test_every_tuple_equals_the_stored_one(made):
    """NumPy path and torch path (on the CPU), from the dataset's frames and from the source."""
    p, ds = made
    for split in ds.splits:
        view = ds[split]
        for frames in (dataset_frames(ds, split), source_frames(RoomsSource(seed=1, size=(48, 64)), p, split)):
            online = OnlineHaze(frames, p, split=split)
            assert len(online) == len(view)
            items = online.torch()
            batch = haze_batch(torch.utils.data.default_collate([items[i] for i in range(len(online))]), p)
            for i in range(len(view)):
                stored, made_now = view[i], online[i]
                assert made_now.tuple_id == stored.tuple_id
                assert (made_now.frame, made_now.draw, made_now.beta) == (stored.frame, stored.draw, stored.beta)
                assert np.array_equal(made_now.airlight, stored.airlight)
                assert np.array_equal(made_now.hazy, stored.hazy)
                assert np.array_equal(made_now.clear, stored.clear)
                assert np.array_equal(made_now.transmission, stored.transmission)
                hazy8 = batch["hazy8"][i].permute(1, 2, 0).numpy()
                assert np.array_equal(hazy8, np.rint(stored.hazy * 255).astype(np.uint8))
                t = batch["transmission"][i].permute(1, 2, 0).numpy()
                assert np.array_equal(t.squeeze(-1) if t.shape[-1] == 1 else t, stored.transmission)
                assert torch.equal(batch["hazy"][i], torch.from_numpy(stored.hazy).permute(2, 0, 1))


def test_fresh_draws_are_reproducible_new_each_epoch_and_not_the_protocols(made):
    p, ds = made
    frames = dataset_frames(ds, "train")
    a, b = OnlineHaze(frames, p, fresh_seed=3), OnlineHaze(frames, p, fresh_seed=3)
    own = OnlineHaze(frames, p)
    assert np.array_equal(a[1].hazy, b[1].hazy)
    assert a[1].beta != own[1].beta and a.tuple_id(1) == "00000_1_s3e0"
    first = [a.draw(i).beta for i in range(len(a))]
    a.set_epoch(1)
    assert all(x != y for x, y in zip(first, [a.draw(i).beta for i in range(len(a))]))
    assert [OnlineHaze(frames, p, fresh_seed=4).draw(i).beta for i in range(len(a))] != first


def test_two_dataloader_workers_never_repeat_a_draw(made):
    """Over two epochs with 2 workers: every tuple's draws differ from every other's, and they
    are those of one process."""
    p, ds = made
    online = OnlineHaze(dataset_frames(ds, "train"), p, fresh_seed=11)
    items = online.torch()

    def epoch_draws(workers):
        seen = []
        for epoch in range(2):
            items.set_epoch(epoch)
            loader = torch.utils.data.DataLoader(items, batch_size=2, shuffle=False, num_workers=workers)
            for batch in loader:
                made_ = haze_batch(batch, p)
                for tid, beta, air, hazy in zip(batch["tuple_id"], batch["beta"].tolist(), batch["airlight"].tolist(),
                                                made_["hazy8"]):
                    seen.append((tid, beta, tuple(air), hazy.numpy().tobytes()))
        return seen

    two = epoch_draws(2)
    assert len(two) == 2 * len(online)
    assert len({s[0] for s in two}) == len(two)  # tuple ids name the seed and epoch
    assert len({s[1] for s in two}) == len(two) and len({s[2] for s in two}) == len(two)
    assert len({s[3] for s in two}) == len(two)
    assert two == epoch_draws(0)


def test_bad_arguments_are_named(made, tmp_path):
    p, ds = made
    frames = dataset_frames(ds, "train")
    with pytest.raises(ValueError, match="fresh_seed"):
        OnlineHaze(frames, p, fresh_seed=-1)
    with pytest.raises(ValueError, match="epoch"):
        OnlineHaze(frames, p).set_epoch(-2)
    with pytest.raises(IndexError):
        OnlineHaze(frames, p)[len(ds["train"])]
    class Other:  # a source of another kind
        kind = "folder"

    with pytest.raises(ValueError, match="numbers frames of the 'rooms' source"):
        source_frames(Other(), p, "train")


def test_train_online_makes_new_haze_every_epoch(made, tmp_path):
    from hazebench.train import TrainConfig, _online_batches

    p, ds = made
    view = ds.split("train", size=(32, 32))
    cfg = TrainConfig(size=(32, 32), online=True, seed=5)
    batch = _online_batches(ds, "train", view, cfg, torch.device("cpu"))
    e0, again, e1 = batch([0, 1], 0), batch([0, 1], 0), batch([0, 1], 1)
    assert e0["hazy"].shape == (2, 3, 32, 32) and e0["depth"].shape == (2, 1, 32, 32)
    assert torch.equal(e0["hazy"], again["hazy"]) and not torch.equal(e0["hazy"], e1["hazy"])
    assert torch.equal(e0["clear"], e1["clear"])  # the same frames, other haze


@pytest.mark.slow
def test_hazebench_train_online_runs(made, tmp_path):
    from click.testing import CliRunner

    from hazebench.cli import main

    p, ds = made
    res = CliRunner().invoke(main, ["train", "joint", "--variant", "small", "--data", str(ds.path), "--out",
                                    str(tmp_path / "run"), "--epochs", "1", "--size", "32", "32", "--batch-size",
                                    "2", "--online"])
    assert res.exit_code == 0, res.output
    state = torch.load(tmp_path / "run/last.pt", weights_only=False)
    assert state["train_config"]["online"] is True


def test_set_epoch_reaches_persistent_workers(made):
    """With persistent_workers=True the workers keep their copy of the dataset across epochs:
    epoch 1 repeated epoch 0's draws (issue 23, finding 5)."""
    p, ds = made
    items = OnlineHaze(dataset_frames(ds, "train"), p, fresh_seed=5).torch()
    loader = torch.utils.data.DataLoader(items, batch_size=2, shuffle=False, num_workers=1, persistent_workers=True)
    ids = []
    for epoch in range(2):
        items.set_epoch(epoch)
        ids.append([tid for batch in loader for tid in batch["tuple_id"]])
    assert all(tid.endswith("e0") for tid in ids[0]) and all(tid.endswith("e1") for tid in ids[1]), ids
