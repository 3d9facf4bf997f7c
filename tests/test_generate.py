"""The generator and the dataset reader, end to end."""

from __future__ import annotations

import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from hazebench import open_dataset
from hazebench.cli import main
from hazebench.dataset import DatasetError, SplitView
from hazebench.generate import BadFrameError, GenerateError, generate
from hazebench.haze import draw_parameters
from hazebench.protocol import load_protocol
from hazebench.sources import FolderSource, NYUSource, RoomsSource
from tests.support import (
    check_shared_frames,
    generate_rooms,
    nyu_real_frames,
    require_shared,
    small_rooms_protocol,
    write_nyu_mat,
)


def rooms_run(tmp_path, out_name="out", **kw):
    proto = load_protocol(small_rooms_protocol(tmp_path))
    source = RoomsSource(seed=proto.rooms.seed, size=proto.rooms.size)
    kw.setdefault("frames_per_shard", 2)
    return generate(proto, source, tmp_path / out_name, **kw), proto


def interrupt_after(n: int):
    """An on_progress callback that simulates Ctrl-C once ``n`` tuples are done."""

    def callback(done, total):
        if done >= n:
            raise KeyboardInterrupt

    return callback


def data_files(folder: Path) -> dict[str, bytes]:
    """Every file's bytes, dataset.json without its creation time."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            data = p.read_bytes()
            if p.name == "dataset.json":
                info = json.loads(data)
                info.pop("created")
                data = json.dumps(info, sort_keys=True).encode()
            out[str(p.relative_to(folder))] = data
    return out


@pytest.fixture(scope="module")
def nyu_full_mat(tmp_path_factory):
    """A 1449-frame file in the real layout whose frames cycle over the four real NYU frames."""
    require_shared()
    return write_nyu_mat(tmp_path_factory.mktemp("nyu") / "nyu_depth_v2_labeled.mat", nyu_real_frames(), n_frames=1449)


@pytest.fixture(scope="module")
def lee2020_dataset(nyu_full_mat, tmp_path_factory):
    out = tmp_path_factory.mktemp("lee") / "nyu-haze"
    generate(load_protocol("lee2020"), NYUSource(nyu_full_mat), out, limit=3, workers=1)
    return out


# -- the numbers -----------------------------------------------------------------------------


def plain_image(stored: np.ndarray) -> np.ndarray:
    """docs/dataset-format.md's numpy for the images, written out: 2-D running sums of the
    gradient residuals modulo 256, then green added to red and blue."""
    img = np.cumsum(np.cumsum(stored, axis=0, dtype=np.uint8), axis=1, dtype=np.uint8)
    img[..., [0, 2]] += img[..., 1:2]
    return img


def plain_depth(stored: np.ndarray) -> np.ndarray:
    """The same for the depth: un-zigzag the bits, then their 2-D running sums modulo 2^32."""
    z = stored.view(np.uint32)
    r = (z >> 1) ^ -(z & 1)
    return np.cumsum(np.cumsum(r, axis=1, dtype=np.uint32), axis=0, dtype=np.uint32).view(np.float32)


def test_every_hazy_pixel_is_rounded_scattering_model(lee2020_dataset, nyu_full_mat):
    """Read with plain h5py, per docs/dataset-format.md (the 8-bit images are stored as
    residuals of the gradient predictor: summed back in 2-D, modulo 256): hazy ==
    round(255 (J t + A (1 - t))) with J = clear / 255, t = exp(-beta d / max d), from the
    stored clear image, depth, airlight, beta."""
    manifest = pd.read_parquet(lee2020_dataset / "manifest.parquet")
    source = NYUSource(nyu_full_mat)
    assert len(manifest) == 2 * 3 * 4  # two splits x 3 frames x 4 draws
    for r in manifest.itertuples():
        with h5py.File(lee2020_dataset / r.file, "r") as f:
            assert f["hazy"].attrs["filter"] == f["clear"].attrs["filter"] == "green-gradient"
            hazy = plain_image(f["hazy"][r.row])
            clear = plain_image(f["clear"][r.frame_row])
            assert f["depth"].attrs["filter"] == "gradient-bits"  # float32 bits, predicted, zigzagged
            depth = plain_depth(f["depth"][r.frame_row])
            assert f["tuple_frame"][r.row] == r.frame and f["draw"][r.row] == r.draw
            np.testing.assert_array_equal(f["airlight"][r.row], [r.airlight_r, r.airlight_g, r.airlight_b])
            assert f["beta"][r.row] == r.beta
        frame = source.read(r.frame)  # stored frames are the source's, upright, in metres
        np.testing.assert_array_equal(clear, frame.rgb)
        np.testing.assert_array_equal(depth, frame.depth)
        j = clear / 255.0
        t = np.exp(-r.beta * depth.astype(np.float64) / float(depth.max()))
        a = np.array([r.airlight_r, r.airlight_g, r.airlight_b])
        expected = np.rint(255 * (j * t[..., None] + a * (1 - t[..., None])))
        np.testing.assert_array_equal(hazy, expected.astype(np.uint8))


def test_lee2020_uses_the_protocol_frames(lee2020_dataset):
    p = load_protocol("lee2020")
    m = pd.read_parquet(lee2020_dataset / "manifest.parquet")
    assert sorted(m[m.split == "train"].frame.unique()) == list(p.splits["train"][:3])
    assert sorted(m[m.split == "test"].frame.unique()) == list(p.splits["test"][:3])
    info = json.loads((lee2020_dataset / "dataset.json").read_text())
    assert info["protocol"]["name"] == "lee2020" and info["protocol"]["version"] == p.version
    assert info["source"]["kind"] == "nyu" and len(info["source"]["fingerprint"]) == 64


def test_reader_gives_exact_transmission_and_unit_images(lee2020_dataset):
    ds = open_dataset(lee2020_dataset)
    s = ds["test"][0]
    t = np.exp(-s.beta * s.depth.astype(np.float64) / float(s.depth.max()))
    np.testing.assert_array_equal(s.transmission, t.astype(np.float32))
    assert s.hazy.dtype == np.float32 and 0 <= s.hazy.min() and s.hazy.max() <= 1
    with h5py.File(lee2020_dataset / ds["test"].rows.file.iat[0], "r") as f:  # unit images: v / 255, bit for bit
        row = ds["test"].rows.iloc[0]
        hazy8, clear8 = (plain_image(f[k][int(row[c])]) for k, c in (("hazy", "row"), ("clear", "frame_row")))
    np.testing.assert_array_equal(s.hazy, hazy8.astype(np.float32) / np.float32(255))
    np.testing.assert_array_equal(s.clear, clear8.astype(np.float32) / np.float32(255))
    assert s.clear.shape == (480, 640, 3) and s.depth.shape == (480, 640)
    assert 0 < s.transmission.min() and s.transmission.max() <= 1
    resized = ds.split("test", size="input")[0]
    assert resized.hazy.shape == (512, 512, 3) and resized.depth.shape == (512, 512)
    assert ds.split("test", size=(240, 320))[1].transmission.shape == (240, 320)


@pytest.mark.parametrize("size", [None, (240, 320)])
def test_shared_frames_hand_out_one_read_only_clear_image_and_depth_per_frame(lee2020_dataset, size):
    check_shared_frames(lee2020_dataset, size)


def test_png_reader_decodes_a_frame_once_for_its_draws(tmp_path, monkeypatch):
    """As the HDF5 reader does: a frame's clear and depth PNGs are decoded and checked once for
    the draws read one after another; each draw's hazy image and transmission every time."""
    from hazebench import store

    png, _ = rooms_run(tmp_path, "png", fmt="png")
    view = open_dataset(png.out)["test"]
    read = store.read_png
    decoded: list[str] = []

    def counted(path, colour):
        decoded.append(Path(path).parent.name)
        return read(path, colour)

    monkeypatch.setattr(store, "read_png", counted)
    frames = [view[i].frame for i in range(len(view))]
    n_frames, n_tuples = len(set(frames)), len(frames)
    assert n_frames < n_tuples
    assert sorted(set(decoded)) == ["clear", "depth", "hazy", "transmission"]
    assert [decoded.count(k) for k in ("clear", "depth", "hazy", "transmission")] == [n_frames, n_frames, n_tuples,
                                                                                      n_tuples]


def test_shared_frames_in_the_png_format(tmp_path):
    png, _ = rooms_run(tmp_path, "png", fmt="png")
    check_shared_frames(png.out, None)


def test_draws_fall_in_the_protocol_ranges(tmp_path):
    summary, proto = rooms_run(tmp_path)
    m = pd.read_parquet(summary.out / "manifest.parquet")
    assert m.airlight.between(0.5, 1.0).all() and m.beta.between(0.4, 1.6).all()
    assert (m.airlight_r == m.airlight_g).all() and (m.airlight_g == m.airlight_b).all()  # grey
    assert m[["airlight", "beta"]].drop_duplicates().shape[0] == len(m)
    for r in m.itertuples():  # the seed rule as docs/dataset-format.md states it, written out here
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([proto.seed, r.frame, r.draw])))
        air = rng.uniform(*proto.haze.airlight)
        assert air == r.airlight and rng.uniform(*proto.haze.beta) == r.beta


def test_rgb_airlight_draws_one_value_per_channel(tmp_path):
    proto = load_protocol(small_rooms_protocol(tmp_path))
    import dataclasses

    rgb_proto = dataclasses.replace(proto, haze=dataclasses.replace(proto.haze, airlight_channels="rgb"))
    air, _ = draw_parameters(rgb_proto, 3, 1)
    assert len(set(air.tolist())) == 3 and all(0.5 <= a <= 1.0 for a in air)


def test_train_and_test_never_share_a_frame(tmp_path):
    summary, _ = rooms_run(tmp_path)
    m = pd.read_parquet(summary.out / "manifest.parquet")
    assert not set(m[m.split == "train"].frame) & set(m[m.split == "test"].frame)


# -- reproducibility ----------------------------------------------------------------------------


def test_output_is_byte_identical_across_runs_and_worker_counts(tmp_path):
    one, _ = rooms_run(tmp_path, "one", workers=1)
    two, _ = rooms_run(tmp_path, "two", workers=2)
    again, _ = rooms_run(tmp_path, "again", workers=1)
    a, b, c = data_files(one.out), data_files(two.out), data_files(again.out)
    assert a == b == c
    assert sum(name.endswith(".h5") for name in a) == 5  # 3 train + 2 test shards


@pytest.mark.slow  # 20 s
def test_twenty_runs_write_the_same_bytes(tmp_path):
    """The README's promise, tried the way it once failed (ISA-L wrote one chunk a byte longer in
    about 1 run in 16): 20 generations of the same data, in this process and in spawned
    workers, with the heap in a different state each time, compared file by file. Frames of
    240 x 320 make chunks of tens of kB, as real ones are."""
    proto = load_protocol(small_rooms_protocol(tmp_path, train=4, test=2, draws=2, size=(240, 320)))
    source = RoomsSource(seed=proto.rooms.seed, size=proto.rooms.size)
    reference = None
    clutter = []
    for run in range(20):
        clutter.append(np.full(int(1e5 * (run + 1)) % 700_001 + 1, run, np.uint8))  # a different heap
        out = tmp_path / f"run{run}"
        generate(proto, source, out, frames_per_shard=2, workers=2 if run % 5 == 4 else 1)
        files = data_files(out)
        if reference is None:
            reference = files
            assert sum(name.endswith(".h5") for name in files) == 3
        assert files.keys() == reference.keys()
        differ = [name for name in files if files[name] != reference[name]]
        assert not differ, f"run {run} wrote different bytes in {differ}"


def test_a_subset_gives_the_same_tuples(tmp_path):
    full, _ = rooms_run(tmp_path, "full")
    part, _ = rooms_run(tmp_path, "part", limit=3)
    mf = pd.read_parquet(full.out / "manifest.parquet").set_index("tuple_id")
    mp = pd.read_parquet(part.out / "manifest.parquet").set_index("tuple_id")
    assert len(mp) == 2 * 3 * 2
    assert (mp.hazy_sha256 == mf.loc[mp.index].hazy_sha256).all()
    assert (mp.beta == mf.loc[mp.index].beta).all()


def test_interrupted_run_resumes_to_identical_output(tmp_path):
    reference, _ = rooms_run(tmp_path, "reference")

    with pytest.raises(KeyboardInterrupt):  # two shards of 4 tuples done, the third half made
        rooms_run(tmp_path, "resumed", on_progress=interrupt_after(10))
    out = tmp_path / "resumed"
    # nothing half-written looks complete
    assert not (out / "dataset.json").exists() and not (out / "manifest.parquet").exists()
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]
    for h5 in out.rglob("*.h5"):
        assert h5.with_suffix(".json").exists(), f"{h5} has no completion record"
    assert len(list(out.rglob("shard-*.json"))) == 2
    with pytest.raises(DatasetError, match=r"interrupted generation: finish it with .*--resume"):
        open_dataset(out)
    with pytest.raises(GenerateError, match=r"holds an interrupted generation: pass --resume"):
        rooms_run(tmp_path, "resumed")
    summary, _ = rooms_run(tmp_path, "resumed", resume=True)
    assert summary.tuples == 20
    assert data_files(out) == data_files(reference.out)
    again, _ = rooms_run(tmp_path, "resumed", resume=True)
    assert again.already_complete


def test_resume_remakes_a_shard_whose_file_was_damaged(tmp_path):
    reference, _ = rooms_run(tmp_path, "reference")
    with pytest.raises(KeyboardInterrupt):
        rooms_run(tmp_path, "cut", on_progress=interrupt_after(10))
    shard = tmp_path / "cut" / "train" / "shard-0000.h5"
    data = bytearray(shard.read_bytes())
    data[-100] ^= 0xFF
    shard.write_bytes(bytes(data))
    rooms_run(tmp_path, "cut", resume=True)
    assert data_files(tmp_path / "cut") == data_files(reference.out)


@pytest.mark.slow
def test_ctrl_c_on_the_cli_then_resume(tmp_path):
    """A real SIGINT to `hazebench generate` with two workers: exit 130, the message, then
    --resume finishes byte-identical to an uninterrupted run."""
    proto = small_rooms_protocol(tmp_path, train=24, test=8, size=(240, 320))
    args = [sys.executable, "-m", "hazebench.cli", "generate", "--protocol", str(proto),
            "--frames-per-shard", "1", "--workers", "2"]
    ref = subprocess.run(args + ["--out", str(tmp_path / "ref")], capture_output=True, text=True)
    assert ref.returncode == 0, ref.stderr
    out = tmp_path / "cut"
    # a test run started in the background (`pytest &`) inherits SIGINT ignored, and Python
    # then never turns it into KeyboardInterrupt: give the child the default disposition, as
    # a terminal's Ctrl-C finds it (a clean-clone CI run started with & got exit 0 here)
    proc = subprocess.Popen(args + ["--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 60
    while len(list(out.rglob("shard-*.json"))) < 3 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    assert proc.poll() is None, "the run ended before it could be interrupted: give it more frames"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "--resume" in err
    assert not (out / "dataset.json").exists()
    done = subprocess.run(args + ["--out", str(out), "--resume"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert data_files(out) == data_files(tmp_path / "ref")


# -- the PNG format ----------------------------------------------------------------------------


def test_png_format_holds_the_same_tuples(tmp_path):
    h5, _ = rooms_run(tmp_path, "h5")
    png, _ = rooms_run(tmp_path, "png", fmt="png")
    mh = pd.read_parquet(h5.out / "manifest.parquet")
    mp = pd.read_parquet(png.out / "manifest.parquet")
    assert (mh.hazy_sha256 == mp.hazy_sha256).all()
    assert (png.out / "test" / "hazy" / "6_1.png").exists() and (png.out / "test" / "clear" / "6.png").exists()
    a, b = open_dataset(h5.out)["test"][3], open_dataset(png.out)["test"][3]
    np.testing.assert_array_equal(a.hazy, b.hazy)
    np.testing.assert_array_equal(a.clear, b.clear)
    np.testing.assert_allclose(b.depth, a.depth, atol=0.5e-3 + 1e-6)  # millimetre PNG
    np.testing.assert_allclose(b.transmission, a.transmission, atol=0.5 / 65535 + 1e-7)  # 16-bit PNG


# -- the reader refuses what does not match ----------------------------------------------------


def test_reader_refuses_a_changed_manifest(tmp_path):
    summary, _ = rooms_run(tmp_path)
    m = pd.read_parquet(summary.out / "manifest.parquet")
    m.loc[0, "beta"] = 1.0
    m.to_parquet(summary.out / "manifest.parquet", index=False)
    with pytest.raises(DatasetError, match=r"manifest.parquet is missing or does not match the checksum"):
        open_dataset(summary.out)


def test_reader_refuses_changed_data(tmp_path):
    summary, _ = rooms_run(tmp_path)
    shard = summary.out / "test" / "shard-0000.h5"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF  # same size, different bytes
    shard.write_bytes(bytes(data))
    ds = open_dataset(summary.out)
    with pytest.raises(DatasetError, match=r"test/shard-0000.h5 does not match its checksum"):
        ds.verify()
    with open(shard, "ab") as fh:
        fh.write(b"x")
    with pytest.raises(DatasetError, match=r"test/shard-0000.h5 has \d+ bytes, dataset.json records"):
        open_dataset(summary.out)


def test_reader_checks_each_hazy_image(tmp_path):
    summary, _ = rooms_run(tmp_path)
    ds = open_dataset(summary.out)
    ds.manifest.loc[ds.manifest.tuple_id == "00006_0", "hazy_sha256"] = "0" * 64
    with pytest.raises(DatasetError, match=r"hazy image of tuple 00006_0 does not match its checksum"):
        ds["test"][0]


def test_reader_errors(tmp_path):
    with pytest.raises(DatasetError, match=r"dataset folder not found"):
        open_dataset(tmp_path / "none")
    summary, _ = rooms_run(tmp_path)
    ds = open_dataset(summary.out)
    with pytest.raises(DatasetError, match=r"has no split 'val'; it has train, test"):
        ds.split("val")
    with pytest.raises(DatasetError, match=r'size must be None, "input" or \(height, width\)'):
        ds.split("test", size=(0, 5))
    with pytest.raises(IndexError, match=r"split 'test' has 8 tuples"):
        ds["test"][8]


def test_torch_adapter(tmp_path):
    torch = pytest.importorskip("torch")
    summary, _ = rooms_run(tmp_path)
    item = open_dataset(summary.out).split("test").torch()[0]
    assert item["hazy"].shape == (3, 96, 128) and item["depth"].shape == (1, 96, 128)
    assert item["hazy"].dtype == torch.float32 and item["tuple_id"] == "00006_0"
    import warnings

    with warnings.catch_warnings():  # torch warns of a tensor made from a read-only array
        warnings.simplefilter("error")
        shared = open_dataset(summary.out).split("test", shared_frames=True).torch()
        for i in (0, 1):  # the frame's two draws
            a, b = shared[i], open_dataset(summary.out).split("test").torch()[i]
            for k in ("hazy", "clear", "transmission", "depth", "airlight"):
                assert torch.equal(a[k], b[k]), k
            a["depth"][0, 0, 0] = -1.0  # the tensor is its own: the frame's shared depth is untouched
            assert shared.view[i].depth[0, 0] > 0


# -- errors before anything is written --------------------------------------------------------


def test_error_out_not_empty(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "x").write_text("mine")
    with pytest.raises(GenerateError, match=r"is not empty"):
        rooms_run(tmp_path)
    assert (tmp_path / "out" / "x").read_text() == "mine"


def test_error_complete_dataset_is_not_overwritten(tmp_path):
    rooms_run(tmp_path)
    with pytest.raises(GenerateError, match=r"already holds a complete dataset; choose another --out"):
        rooms_run(tmp_path)


def test_error_resume_with_other_arguments(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        rooms_run(tmp_path, on_progress=interrupt_after(4))
    with pytest.raises(GenerateError, match=r"made with other arguments \(differs in: frames, limit\)"):
        rooms_run(tmp_path, resume=True, limit=2)


def test_error_protocol_and_source_disagree(tmp_path):
    with pytest.raises(GenerateError, match=r"made for the 'nyu' source, got a 'rooms' source"):
        generate(load_protocol("lee2020"), RoomsSource(), tmp_path / "x")


def test_error_frame_beyond_the_source_before_writing(tmp_path):
    require_shared()
    small = write_nyu_mat(tmp_path / "small.mat", nyu_real_frames())
    with pytest.raises(GenerateError, match=r"uses frame 1448, but the source has only 4 frames"):
        generate(load_protocol("lee2020"), NYUSource(small), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def _bad_folder(tmp_path) -> Path:
    folder = tmp_path / "rgbd"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for name in ("a", "b", "c"):
        np.save(folder / f"{name}_rgb.npy", rng.integers(0, 256, (32, 40, 3), dtype=np.uint8))
        depth = rng.uniform(1, 5, (32, 40)).astype(np.float32)
        if name == "b":
            depth[3, 4] = np.nan
        np.save(folder / f"{name}_depth.npy", depth)
    return folder


def test_error_bad_frame_stops_with_its_name(tmp_path):
    with pytest.raises(BadFrameError, match=r"frame 1 \(b\): depth has 1 non-finite value"):
        generate(load_protocol("folder"), FolderSource(_bad_folder(tmp_path)), tmp_path / "out")


def test_skip_bad_skips_and_lists(tmp_path):
    summary = generate(load_protocol("folder"), FolderSource(_bad_folder(tmp_path)), tmp_path / "out", skip_bad=True)
    assert summary.tuples == 2 * 4 and [s["name"] for s in summary.skipped] == ["b"]
    info = json.loads((tmp_path / "out" / "dataset.json").read_text())
    assert info["skipped"][0]["frame"] == 1 and "non-finite" in info["skipped"][0]["reason"]
    ds = open_dataset(tmp_path / "out")
    assert sorted(ds.manifest.frame.unique()) == [0, 2]
    assert ds["test"][7].frame == 2


# -- the CLI -----------------------------------------------------------------------------------


def test_cli_generate_default_rooms(tmp_path):
    result = CliRunner().invoke(main, ["generate", "--out", str(tmp_path / "demo"), "--limit", "2", "--workers", "1"])
    assert result.exit_code == 0, result.output
    assert "made 8 tuples from 4 frames of protocol rooms v3" in result.output
    assert "elapsed" in result.output and "left" in result.output  # the progress bar, not only the summary
    ds = open_dataset(tmp_path / "demo")
    assert ds.splits == ["train", "test"] and ds["train"][0].hazy.shape == (480, 640, 3)
    again = CliRunner().invoke(main, ["generate", "--out", str(tmp_path / "demo"), "--limit", "2", "--workers", "1",
                                      "--resume"])
    assert again.exit_code == 0 and "already complete" in again.output


def test_cli_generate_nyu(nyu_full_mat, tmp_path):
    result = CliRunner().invoke(main, ["generate", "--protocol", "lee2020", "--nyu", str(nyu_full_mat),
                                       "--out", str(tmp_path / "nyu-haze"), "--limit", "1", "--split", "test"])
    assert result.exit_code == 0, result.output
    assert open_dataset(tmp_path / "nyu-haze").splits == ["test"]


def test_cli_generate_usage_errors(tmp_path):
    r = CliRunner().invoke(main, ["generate", "--source", "nyu", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "the nyu source needs the labeled .mat (--nyu nyu_depth_v2_labeled.mat" in r.output
    r = CliRunner().invoke(
        main, ["generate", "--protocol", "lee2020", "--source", "rooms", "--out", str(tmp_path / "x")]
    )
    assert r.exit_code == 2 and "indexes frames of the 'nyu' source" in r.output
    r = CliRunner().invoke(main, ["generate", "--nyu", str(tmp_path / "none.mat"), "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and r.output.startswith("hazebench: error: NYU file not found")
    assert not (tmp_path / "x").exists()


# -- review follow-ups: failures mid-run and odd inputs ---------------------------------------------


class DyingSource(RoomsSource):
    """Rooms whose frame 3 kills the process reading it, as the out-of-memory killer would."""

    def read(self, index):
        if index == 3 and multiprocessing.current_process().name != "MainProcess":
            os._exit(9)
        return super().read(index)


@pytest.mark.slow
def test_a_dead_worker_stops_the_run_with_a_message(tmp_path):
    proto = load_protocol(small_rooms_protocol(tmp_path))
    source = DyingSource(seed=proto.rooms.seed, size=proto.rooms.size)
    with pytest.raises(GenerateError, match=r"a worker process died .* (train|test)/shard-\d{4} among them.*--resume"):
        generate(proto, source, tmp_path / "out", workers=2, frames_per_shard=2)
    assert not (tmp_path / "out" / "dataset.json").exists()


def test_a_worker_error_comes_back_with_two_workers(tmp_path):
    with pytest.raises(BadFrameError, match=r"frame 1 \(b\): depth has 1 non-finite value.*--skip-bad"):
        generate(load_protocol("folder"), FolderSource(_bad_folder(tmp_path)), tmp_path / "out", workers=2,
                 frames_per_shard=1)


def test_resume_may_add_skip_bad_after_a_bad_frame_stop(tmp_path):
    folder = _bad_folder(tmp_path)
    with pytest.raises(BadFrameError):
        generate(load_protocol("folder"), FolderSource(folder), tmp_path / "out", frames_per_shard=1)
    summary = generate(load_protocol("folder"), FolderSource(folder), tmp_path / "out", frames_per_shard=1,
                       resume=True, skip_bad=True)
    assert summary.tuples == 8 and [s["name"] for s in summary.skipped] == ["b"]


@pytest.mark.parametrize("value,match", [(-1.0, r"depth must be >= 0 metres"), (0.0, r"depth is zero everywhere")])
def test_negative_or_empty_depth_is_a_bad_frame(tmp_path, value, match):
    folder = tmp_path / "rgbd"
    folder.mkdir()
    np.save(folder / "a_rgb.npy", np.zeros((8, 8, 3), np.uint8))
    depth = np.full((8, 8), 0.0 if value == 0.0 else 2.0, np.float32)
    depth[0, 0] = value
    np.save(folder / "a_depth.npy", depth)
    with pytest.raises(BadFrameError, match=match):
        generate(load_protocol("folder"), FolderSource(folder), tmp_path / "out")


def test_frames_of_different_sizes_are_refused_before_writing(tmp_path):
    """The shared NYU folder also holds a 425 x 560 crop: mixing it with 640 x 480 frames is
    refused at the start, naming the odd frame, whatever the shard size."""
    require_shared()
    from tests.support import NYU_DENSE

    source = FolderSource(NYU_DENSE, depth_scale=10000, depth_suffix="_depth_filled")
    assert len(source) == 5
    with pytest.raises(GenerateError, match=r"different sizes .*frames \[0\] differ from the most common 640 x 480"):
        generate(load_protocol("folder"), source, tmp_path / "out", frames_per_shard=1)
    assert not (tmp_path / "out").exists()


def test_our_own_temporaries_do_not_make_a_folder_non_empty(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / ".hazebench-generate.json.tmp-12345").write_text("{")
    summary, _ = rooms_run(tmp_path)
    assert summary.tuples == 20 and not (out / ".hazebench-generate.json.tmp-12345").exists()


@pytest.mark.slow
def test_png_output_is_byte_identical_across_workers_and_resume(tmp_path):
    one, _ = rooms_run(tmp_path, "one", fmt="png", workers=1)
    two, _ = rooms_run(tmp_path, "two", fmt="png", workers=2)
    with pytest.raises(KeyboardInterrupt):
        rooms_run(tmp_path, "cut", fmt="png", on_progress=interrupt_after(10))
    rooms_run(tmp_path, "cut", fmt="png", resume=True)
    assert data_files(one.out) == data_files(two.out) == data_files(tmp_path / "cut")


def test_split_view_pickles_after_reading(tmp_path):
    import pickle

    summary, _ = rooms_run(tmp_path)
    view = open_dataset(summary.out)["test"]
    first = view[0]
    clone = pickle.loads(pickle.dumps(view))
    np.testing.assert_array_equal(clone[0].hazy, first.hazy)


@pytest.mark.parametrize("fmt", ["hdf5", "png"])
def test_reader_checks_every_stored_array(tmp_path, fmt):
    """Each array a tuple is read from has its checksum in the manifest, the PNG depth (in
    millimetres) and transmission (16-bit) included, and each is checked on reading."""
    summary, _ = rooms_run(tmp_path, fmt=fmt)
    columns = ["clear_sha256", "stored_depth_sha256", "hazy_sha256"] + (["transmission_sha256"] if fmt == "png" else [])
    for column, what in zip(columns, ["clear image of frame 6", "depth of frame 6", "hazy image of tuple 00006_0",
                                      "transmission of tuple 00006_0"]):
        ds = open_dataset(summary.out)
        assert ds["test"][0].frame == 6
        ds.manifest.loc[ds.manifest.frame == 6, column] = "0" * 64
        with pytest.raises(DatasetError, match=rf"{what} does not match its checksum"):
            ds["test"][0]
    rows = open_dataset(summary.out).manifest
    if fmt == "hdf5":  # the float32 depth is what is stored; the transmission is recomputed
        assert (rows.stored_depth_sha256 == rows.depth_sha256).all() and rows.transmission_sha256.isna().all()
    else:
        assert (rows.stored_depth_sha256 != rows.depth_sha256).all() and rows.transmission_sha256.notna().all()


def test_reader_reads_where_the_manifest_says(tmp_path):
    """The manifest's file columns, not a naming convention, say where a tuple's images are."""
    summary, _ = rooms_run(tmp_path, fmt="png")
    view = open_dataset(summary.out)["test"]
    first = view[0]
    r = view.rows.iloc[0].copy()
    assert (r.file, r.clear_file, r.depth_file, r.transmission_file) == (
        "test/hazy/6_0.png", "test/clear/6.png", "test/depth/6.png", "test/transmission/6_0.png")
    moved = summary.out / "elsewhere"
    moved.mkdir()
    rows = view.rows.copy()
    for column in ("file", "clear_file", "depth_file", "transmission_file"):
        (summary.out / r[column]).rename(moved / f"{column}.png")
        rows.loc[0, column] = f"elsewhere/{column}.png"
    again = SplitView(view.ds, "test", rows, None)[0]  # a view reads its rows once
    for name in ("hazy", "clear", "depth", "transmission"):
        np.testing.assert_array_equal(getattr(again, name), getattr(first, name))


def test_a_dataset_of_an_older_format_is_refused_saying_so(tmp_path):
    summary, _ = rooms_run(tmp_path)
    info = json.loads((summary.out / "dataset.json").read_text())
    from hazebench.store import DATASET_FORMAT_VERSION as now

    for old in (1, now - 1):  # the first version, and the one before this (4: images under PNG's Up filter)
        info["hazebench_dataset"] = old
        (summary.out / "dataset.json").write_text(json.dumps(info))
        with pytest.raises(DatasetError, match=rf"dataset format version {old}; this hazebench reads version {now} "
                                               r"only: regenerate the dataset with `hazebench generate`"):
            open_dataset(summary.out)


@pytest.mark.slow
def test_kill_9_then_resume(tmp_path):
    """A real crash (SIGKILL, no cleanup at all) in the middle of writing: --resume still ends
    byte-identical to an uninterrupted run."""
    proto = small_rooms_protocol(tmp_path, train=24, test=8, size=(240, 320))
    args = [sys.executable, "-m", "hazebench.cli", "generate", "--protocol", str(proto),
            "--frames-per-shard", "2", "--workers", "1"]
    subprocess.run(args + ["--out", str(tmp_path / "ref")], check=True, capture_output=True)
    out = tmp_path / "cut"
    proc = subprocess.Popen(args + ["--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    while len(list(out.rglob("shard-*.json"))) < 3 and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    proc.kill()
    proc.wait()
    assert not (out / "dataset.json").exists()
    subprocess.run(args + ["--out", str(out), "--resume"], check=True, capture_output=True)
    assert data_files(out) == data_files(tmp_path / "ref")


# -- found in review: a changed source on resume, unreadable frames, damage, names, order -------


def test_resume_refuses_a_source_changed_under_the_kept_shards(tmp_path):
    """Frame 0 is rewritten in place between the interrupted run and the resume: the folder's
    description (names, settings) is unchanged, the frame's pixels are not."""
    folder = _bad_folder(tmp_path)  # frame 1 (b) is bad: the run stops after shard 0
    with pytest.raises(BadFrameError):
        generate(load_protocol("folder"), FolderSource(folder), tmp_path / "out", frames_per_shard=1)
    np.save(folder / "a_depth.npy", np.load(folder / "a_depth.npy") * 1.5)
    with pytest.raises(
        GenerateError, match=r"frame 0 \(a\) of the source is not the one shard test/shard-0000 was made from"
    ):
        generate(load_protocol("folder"), FolderSource(folder), tmp_path / "out", frames_per_shard=1,
                 resume=True, skip_bad=True)


def test_an_unreadable_frame_is_a_bad_frame(tmp_path):
    """A broken file of one frame stops the run naming it, and --skip-bad leaves it out."""
    folder = _bad_folder(tmp_path)
    np.save(folder / "b_depth.npy", np.ones((32, 40), np.float32))  # b is fine now ...
    (folder / "c_rgb.npy").write_bytes(b"\x93NUMPY truncated")  # ... and c cannot be read
    with pytest.raises(BadFrameError, match=r"frame 2: .*c_rgb.npy: not a readable .npy array"):
        generate(load_protocol("folder"), FolderSource(folder), tmp_path / "out")
    summary = generate(load_protocol("folder"), FolderSource(folder), tmp_path / "skip", skip_bad=True)
    assert summary.tuples == 2 * 4 and [s["frame"] for s in summary.skipped] == [2]


def test_a_damaged_chunk_is_a_dataset_error(tmp_path):
    summary, _ = rooms_run(tmp_path)
    shard = summary.out / "test" / "shard-0000.h5"
    with h5py.File(shard, "r") as f:
        offset = f["hazy"].id.get_chunk_info(0).byte_offset
    data = bytearray(shard.read_bytes())
    data[offset + 100] ^= 0xFF
    shard.write_bytes(bytes(data))
    ds = open_dataset(summary.out)  # same size: only reading the row finds it
    with pytest.raises(DatasetError, match=r"shard-0000.h5: hazy row 0 cannot be read, the file is damaged"):
        ds["test"][0]


def test_split_order_asked_does_not_change_the_bytes(tmp_path):
    proto = load_protocol(small_rooms_protocol(tmp_path))
    a = generate_rooms(proto, tmp_path / "a", splits=["train", "test"])
    b = generate_rooms(proto, tmp_path / "b", splits=["test", "train"])
    assert data_files(a.out) == data_files(b.out)


def test_resized_depth_keeps_missing_pixels_missing():
    """A hole (0) in measured depth: bilinear resizing must not invent depths between 0 and
    the truth at its edge; pixels wholly inside measured areas are the plain resize's."""
    import cv2

    from hazebench.dataset import resize_depth

    depth = np.tile(np.linspace(1.0, 4.0, 120, dtype=np.float32), (90, 1))
    depth[30:60, 40:80] = 0.0
    out = resize_depth(depth, (70, 90), cv2.INTER_LINEAR)
    plain = cv2.resize(depth, (90, 70), interpolation=cv2.INTER_LINEAR)
    truth = cv2.resize(np.tile(np.linspace(1.0, 4.0, 120, dtype=np.float32), (90, 1)), (90, 70),
                       interpolation=cv2.INTER_LINEAR)
    measured = out > 0
    assert np.all(np.abs(out[measured] - truth[measured]) < 1e-4)  # no blend with the hole
    assert ((plain > 0) & (plain < 0.95 * truth)).sum() > 20  # which a plain resize makes
    assert not measured[40:45, 40:60].any()
    dense = np.full((90, 120), 2.5, np.float32)
    np.testing.assert_array_equal(resize_depth(dense, (70, 90), cv2.INTER_LINEAR),
                                  cv2.resize(dense, (90, 70), interpolation=cv2.INTER_LINEAR))


@pytest.mark.parametrize("edit, message", [
    (lambda info: info.pop("files"), r"dataset.json has no 'files' \(a dict is needed\)"),
    (lambda info: info.pop("manifest"), r"dataset.json has no 'manifest'"),
    (lambda info: info.update(files=[]), r"dataset.json has a list for 'files'"),
    (lambda info: info["manifest"].pop("sha256"), r"'manifest' needs a path and a sha256"),
], ids=["no-files", "no-manifest", "files-a-list", "manifest-without-sha256"])
def test_a_damaged_dataset_json_is_named_in_one_line(tmp_path, edit, message):
    summary, _ = rooms_run(tmp_path)
    info_path = summary.out / "dataset.json"
    info = json.loads(info_path.read_text())
    edit(info)
    info_path.write_text(json.dumps(info))
    with pytest.raises(DatasetError, match=message):
        open_dataset(summary.out)
    result = CliRunner().invoke(main, ["evaluate", "--model", "hazy", "--data", str(summary.out), "--no-leaderboard"])
    assert result.exit_code != 0 and result.output.count("\n") == 1 and "damaged or was edited" in result.output


def test_verify_and_the_reader_find_a_flipped_byte_no_pixel_checksum_covers(tmp_path):
    """`hazebench verify` checks every file and every tuple: a flipped byte anywhere in a shard
    fails it with one line; a manifest whose haze differs from the shard's record is refused
    on reading."""
    summary, _ = rooms_run(tmp_path)
    ok = CliRunner().invoke(main, ["verify", str(summary.out)])
    assert ok.exit_code == 0 and "intact" in ok.output and "tuples checked" in ok.output, ok.output
    shard = summary.out / "test" / "shard-0000.h5"
    with h5py.File(shard, "r") as f:  # a byte of the beta array, which no pixel checksum covers
        offset = f["beta"].id.get_offset()
    blob = bytearray(shard.read_bytes())
    blob[offset] ^= 0xFF
    shard.write_bytes(bytes(blob))
    bad = CliRunner().invoke(main, ["verify", str(summary.out)])
    assert bad.exit_code != 0 and "test/shard-0000.h5 does not match its checksum" in bad.output
    assert bad.output.count("\n") == 1, bad.output
    with pytest.raises(DatasetError, match=r"tuple 00006_0 in test/shard-0000.h5 does not match the manifest "
                                           r"\(beta .* in the shard, .* in the manifest\)"):
        open_dataset(summary.out)["test"][0]


def test_a_manifest_that_says_other_haze_is_refused_on_reading(tmp_path):
    summary, _ = rooms_run(tmp_path)
    view = open_dataset(summary.out)["test"]
    view.rows.loc[0, "beta"] = view.rows.loc[0, "beta"] + 0.1
    with pytest.raises(DatasetError, match=r"tuple 00006_0 .* does not match the manifest \(beta "):
        view[0]


def test_verify_checks_pixels_even_when_the_dataset_was_opened_without(tmp_path):
    summary, _ = rooms_run(tmp_path)
    ds = open_dataset(summary.out, check_pixels=False)
    assert ds.verify() == len(ds.manifest)
    ds.manifest.loc[ds.manifest.tuple_id == "00006_1", "hazy_sha256"] = "0" * 64
    with pytest.raises(DatasetError, match=r"hazy image of tuple 00006_1 does not match its checksum"):
        ds.verify()


def test_the_image_and_depth_filters_are_undone_exactly():
    """Green differences under the gradient predictor, modulo 256, summed back: every uint8
    colour image comes back, with the wrap-around at both ends of the range, one row, one
    column and many, by OpenCV's integral image and by numpy's running sums alike."""
    from hazebench import store
    from hazebench.store import gradient_filter, gradient_unfilter

    rng = np.random.default_rng(3)
    for shape in ((1, 5, 3), (7, 1, 3), (480, 640, 3), (33, 17, 3)):
        img = rng.integers(0, 256, shape, dtype=np.uint8)
        img[0], img[-1] = 255, 0  # wrap both ways
        res = gradient_filter(img)
        assert res.dtype == np.uint8 and res.shape == img.shape
        np.testing.assert_array_equal(gradient_unfilter(res), img)
        big = store._INTEGRAL_PIXELS
        try:  # the numpy path, taken for images too large for int32 sums
            store._INTEGRAL_PIXELS = 0
            np.testing.assert_array_equal(gradient_unfilter(res), img)
        finally:
            store._INTEGRAL_PIXELS = big
    fortran = np.asfortranarray(rng.integers(0, 256, (6, 5, 3), dtype=np.uint8))  # any memory order
    assert gradient_filter(fortran).flags.c_contiguous
    assert np.array_equal(gradient_unfilter(gradient_filter(fortran)), fortran)
    # a grey ramp in both directions is predicted exactly: all but the first row and column are 0
    ramp = (np.arange(48)[:, None] + 2 * np.arange(64)[None, :]).astype(np.uint8)
    res = gradient_filter(np.repeat(ramp[..., None], 3, axis=2))
    assert not res[1:, 1:].any() and not res[..., [0, 2]].any()  # red and blue equal green
    with pytest.raises(ValueError, match=r"H x W x 3"):
        gradient_filter(ramp)
    from hazebench.store import gradient_bits_filter, gradient_bits_unfilter

    depth = rng.uniform(0.5, 9.0, (48, 64)).astype(np.float32)
    depth[3, :5] = 0.0  # no measurement
    depth[7, 9] = np.float32(np.inf)  # any bit pattern comes back
    depth[8, 9] = np.float32(np.nan)
    depth[9, 9] = -np.float32(0.0)
    back = gradient_bits_unfilter(gradient_bits_filter(depth))
    assert back.dtype == np.float32 and np.array_equal(back.view(np.uint32), depth.view(np.uint32))
    # in place (read_chunk's, in its own inflated buffer): the same bits, in that buffer; not in
    # place, the residuals are left as they were
    res = gradient_bits_filter(depth)
    kept = res.copy()
    assert np.array_equal(gradient_bits_unfilter(res).view(np.uint32), depth.view(np.uint32))
    assert np.array_equal(res.view(np.uint32), kept.view(np.uint32))
    inplace = gradient_bits_unfilter(res, in_place=True)
    assert np.shares_memory(inplace, res) and np.array_equal(inplace.view(np.uint32), depth.view(np.uint32))
    frozen = gradient_bits_filter(depth)
    frozen.flags.writeable = False  # a read-only buffer is copied even when asked to work in place
    assert np.array_equal(gradient_bits_unfilter(frozen, in_place=True).view(np.uint32), depth.view(np.uint32))
    # every sign of residual survives the zigzag: extreme bit patterns side by side
    bits = np.array([[0, 2**32 - 1, 0, 2**31, 2**31 - 1, 1]], np.uint32)
    assert np.array_equal(gradient_bits_unfilter(gradient_bits_filter(bits.view(np.float32))).view(np.uint32), bits)
    # a plane's bit patterns step by whole units: the residuals' high bytes are all zero
    plane = (np.float32(2.0) + np.arange(64, dtype=np.float32)[None, :] * np.float32(2**-20)).repeat(8, axis=0)
    z = gradient_bits_filter(plane).view(np.uint32)
    assert z[1:, 1:].max() < 256


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.uint16, np.uint8, np.complex128])
def test_byte_shuffle_is_hdf5s_own(dtype, tmp_path):
    """byte_shuffle lays bytes out as HDF5's shuffle filter does (h5py writes a chunk with
    shuffle, the raw chunk is inflated here), and read_chunk undoes it: odd sizes, any bits."""
    import zlib

    import h5py

    from hazebench.store import byte_shuffle, byte_unshuffle, read_chunk

    rng = np.random.default_rng(3)
    arr = rng.integers(0, 256, (1, 37, 29 * np.dtype(dtype).itemsize), dtype=np.uint8).view(dtype)
    with h5py.File(tmp_path / "s.h5", "w") as f:
        f.create_dataset("depth", data=arr, chunks=arr.shape, compression="gzip", shuffle=True)
    with h5py.File(tmp_path / "s.h5", "r") as f:
        raw = zlib.decompress(f["depth"].id.read_direct_chunk((0, 0, 0))[1])
        assert byte_shuffle(arr[0]) == raw
        assert byte_unshuffle(raw, arr.itemsize).tobytes() == arr.tobytes()
        assert read_chunk(f["depth"], 0).tobytes() == arr[0].tobytes()
    empty = np.zeros((0, 3), dtype)
    assert byte_shuffle(empty) == b"" and byte_unshuffle(b"", empty.itemsize).size == 0


def test_an_unknown_image_filter_is_refused_naming_the_file(tmp_path):
    import h5py

    from hazebench.store import StoreError, read_chunk

    with h5py.File(tmp_path / "x.h5", "w") as f:
        d = f.create_dataset("hazy", data=np.zeros((1, 4, 4, 3), np.uint8), chunks=(1, 4, 4, 3), compression="gzip")
        d.attrs["filter"] = "paeth"
    with h5py.File(tmp_path / "x.h5", "r") as f, pytest.raises(StoreError, match=r"x\.h5: hazy .*'paeth'"):
        read_chunk(f["hazy"], 0)
