"""Every protocol number has an upper bound checked when the protocol is read (issue 23,
finding 4): the attacks that gave a bare MemoryError in `protocols show`, numpy tracebacks
with a plan file and a split folder left behind in `generate`, and sizes and depth ranges
accepted only to fail in OpenCV at evaluate, are each refused in one line before any work."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from hazebench.cli import main
from hazebench.protocol import MAX_DRAWS, MAX_FRAMES, MAX_SIDE, ProtocolError, builtin_protocols, load_protocol

ATTACKS = [
    ("frames = { start = 160, stop = 200 }", "frames = { start = 160, stop = 1000000000160 }",
     r"splits.test.frames: spans 1000000000000 frames .* at most"),
    ("count = 40\nframes = { start = 160, stop = 200 }", f"frames = {list(range(160, 160 + 161))}",
     r"splits.test.frames: lists 161 frames; a split holds at most 160"),  # (MAX_FRAMES made 160)
    ("draws_per_frame = 2", "draws_per_frame = 1000000000000", r"haze.draws_per_frame: must lie in \[1, 1000\]"),
    ("[rooms]\nseed = 1\nsize = [480, 640]", "[rooms]\nseed = 1\nsize = [100000, 100000]",
     r"rooms.size: has a side of 100000 pixels, more than 4096"),
    ("input_size = [512, 512]", "input_size = [60000, 60000]", r"scoring.input_size: has a side of 60000"),
    ("image_score_size = [512, 512]", "image_score_size = [60000, 60000]", r"scoring.image_score_size: has a side"),
    ("depth_range = [0.001, 10.0]", "depth_range = [0.001, inf]", r"scoring.depth_range: must satisfy low <= high"),
]


@pytest.mark.parametrize("old,new,match", ATTACKS, ids=[a[2].split(":")[0] for a in ATTACKS])
def test_out_of_bounds_protocols_are_refused_before_any_work(tmp_path, monkeypatch, old, new, match):
    if "lists 161" in match:  # a list longer than the bound, without parsing two million numbers
        monkeypatch.setattr("hazebench.protocol.MAX_FRAMES", 160)
    text = builtin_protocols()["rooms"].read_text()
    assert old in text
    path = tmp_path / "big.toml"
    path.write_text(text.replace('name = "rooms"', 'name = "big"').replace(old, new))
    with pytest.raises(ProtocolError, match=match):
        load_protocol(path)
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    for args in (["protocols", "show", str(path)], ["generate", "--protocol", str(path), "--out", "d"]):
        res = CliRunner().invoke(main, args)
        assert res.exit_code == 2 and res.output.startswith("hazebench: error: ") and res.output.count("\n") == 1
    assert list(work.iterdir()) == []  # no plan file, no split folder


def test_the_bounds_admit_every_built_in_protocol_and_the_largest_values(tmp_path):
    for name in builtin_protocols():
        load_protocol(name)
    text = builtin_protocols()["rooms"].read_text().replace('name = "rooms"', 'name = "edge"')
    text = text.replace("draws_per_frame = 2", f"draws_per_frame = {MAX_DRAWS}").replace(
        "size = [480, 640]", f"size = [{MAX_SIDE}, {MAX_SIDE}]").replace(
        "depth_range = [0.001, 10.0]", "depth_range = [0.001, 10000.0]").replace(
        "frames = { start = 0, stop = 160 }", f"frames = {{ start = 200, stop = {200 + MAX_FRAMES} }}").replace(
        "count = 160\n", "")
    path = tmp_path / "edge.toml"
    path.write_text(text)
    proto = load_protocol(path)
    assert proto.haze.draws_per_frame == MAX_DRAWS and proto.rooms.size == (MAX_SIDE, MAX_SIDE)
    assert len(proto.splits["train"]) == MAX_FRAMES
