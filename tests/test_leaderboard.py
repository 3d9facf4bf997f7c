"""Leaderboards: rows of run records, keys, concurrent updates, the paper's reported rows, tables."""

from __future__ import annotations

import math
import multiprocessing
import os
import re
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from hazebench.cli import main
from hazebench.harness import evaluate
from hazebench.leaderboard import KEY, leaderboard_row, read_leaderboard, reported_rows, update_leaderboard
from hazebench.models import load_model
from tests.support import small_rooms_dataset

LEADERBOARDS = Path(__file__).resolve().parents[1] / "leaderboards"


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A small rooms dataset: 4 test frames x 2 draws at 96 x 128."""
    return small_rooms_dataset(tmp_path_factory.mktemp("leaderboard"), train=2, test=4, frames_per_shard=2)


def test_a_limited_run_does_not_replace_the_full_row(data, tmp_path):
    board = tmp_path / "lb.csv"
    update_leaderboard(board, leaderboard_row(evaluate("hazy", data, out=tmp_path / "a").record))
    update_leaderboard(board, leaderboard_row(evaluate("hazy", data, out=tmp_path / "b", limit=2).record))
    assert sorted(read_leaderboard(board).n_tuples) == [2, 8]


def test_leaderboard_rerun_replaces_its_row(data, tmp_path):
    board = tmp_path / "lb.csv"
    rec = evaluate("hazy", data, out=tmp_path / "a").record
    update_leaderboard(board, leaderboard_row(rec))
    update_leaderboard(board, leaderboard_row(rec))
    update_leaderboard(board, leaderboard_row(evaluate("cap", data, out=tmp_path / "b").record))
    df = read_leaderboard(board)
    assert sorted(df.model) == ["cap", "hazy"]
    pq = pd.read_parquet(board.with_suffix(".parquet"))
    assert sorted(pq.model) == ["cap", "hazy"]
    row = df[df.model == "hazy"].iloc[0]
    assert row.protocol == "small" and row.dataset_fingerprint == rec["dataset"]["scored_fingerprint"]
    assert row.ssim_dehazed_n == 8 and row.depth_rmse_n == 0
    assert row.ssim_dehazed == pytest.approx(rec["aggregates"]["ssim_dehazed"]["mean"])
    assert row.ssim_dehazed_ci_low <= row.ssim_dehazed <= row.ssim_dehazed_ci_high
    assert math.isnan(row.depth_rmse)


def _update_many(args):
    board, record, start = args
    for k in range(start, start + 10):
        row = leaderboard_row(record)
        row["model"] = f"m{k:02d}"
        update_leaderboard(Path(board), row)


@pytest.mark.slow
def test_concurrent_updates_lose_nothing(data, tmp_path):
    rec = evaluate("hazy", data, out=tmp_path / "a", limit=2).record
    board = tmp_path / "lb.csv"
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(2) as pool:
        pool.map(_update_many, [(str(board), rec, 0), (str(board), rec, 10)])
    df = read_leaderboard(board)
    assert sorted(df.model) == [f"m{k:02d}" for k in range(20)]
    assert not list(tmp_path.glob(".*tmp-*"))


def test_paper_rows_are_marked_reported():
    rows = reported_rows("lee2020")
    joint = next(r for r in rows if r["model"] == "joint")
    assert joint["source"] == "reported" and "Table" in joint["reference"]
    dcp = next(r for r in rows if r["model"] == "dcp")
    assert math.isnan(dcp["depth_rmse"])  # Table IV has no depth column
    assert reported_rows("rooms") == []
    assert set(KEY) <= set(rows[0])


def test_every_reported_number_is_printed_in_the_table_its_row_cites():
    """Against the paper itself (its full text in ../shared/seeds), not a copy of the TOML: each
    number of protocols/reported/lee2020.toml appears, as printed, among the cells of a table its
    row's reference names (the text gives each table's cells just before its caption)."""
    from hazebench.metrics.records import METRICS
    from tests.support import SHARED_DATA

    paper = SHARED_DATA.parent / "seeds" / "000_927fadba1372f355.txt"
    if not paper.is_file():
        if os.environ.get("HAZEBENCH_REQUIRE_DATA"):
            raise AssertionError(f"the paper's text is missing: {paper}")
        pytest.skip(f"the paper's text is not here ({paper})")
    lines = paper.read_text().splitlines()
    captions = [(i, m.group(1)) for i, line in enumerate(lines) if (m := re.match(r"TABLE ([IVX]+):", line))]
    cells = {name: " ".join(lines[(captions[k - 1][0] + 1 if k else 0):i]) for k, (i, name) in enumerate(captions)}
    names = {"III": ["III"], "IV": ["IV"], "V": ["V"], "III-V": ["III", "IV", "V"]}
    checked = 0
    for row in reported_rows("lee2020"):
        tables = names[re.search(r"Tables? ([IV-]+)", row["reference"]).group(1)]
        for metric in METRICS:
            value = row[metric]
            if isinstance(value, float) and not math.isnan(value):
                printed = {repr(value), f"{value:.3f}", f"{value:.4f}"}
                assert any(re.search(rf"(?<![\d.]){re.escape(p)}(?!\d)", cells[t]) for t in tables for p in printed), (
                    row["model"], metric, value, tables)
                checked += 1
    assert checked >= 20


def test_repository_leaderboards_hold_reported_and_measured_rows():
    """leaderboards/ in the repository: the paper's rows for lee2020, measured rows for rooms."""
    root = LEADERBOARDS
    lee = read_leaderboard(root / "lee2020.csv")
    assert {"joint", "dcp", "aodnet", "rgbdepth"} <= set(lee[lee.source == "reported"].model)
    rooms = read_leaderboard(root / "rooms.csv")
    assert {"hazy", "dcp", "cap"} <= set(rooms[rooms.source == "measured"].model)
    assert (root / "lee2020.parquet").exists() and (root / "rooms.parquet").exists()


def test_cli_evaluate_writes_table_results_and_leaderboard(data, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(main, ["evaluate", "--model", "dcp", "--data", str(data)])
    assert result.exit_code == 0, result.output
    assert re.search(r"ssim_dehazed\s+0\.\d{4}\s+\[0\.\d{4}, 0\.\d{4}\]\s+8", result.output)
    assert "depth scaling: median" in result.output
    assert (tmp_path / "results" / "dcp_small_test" / "tuples.parquet").exists()
    assert (tmp_path / "leaderboards" / "small.csv").exists() and (tmp_path / "leaderboards" / "small.parquet").exists()
    shown = CliRunner().invoke(main, ["leaderboard", "show", "small", "--sort", "ssim_dehazed", "--markdown"])
    assert (
        shown.exit_code == 0 and shown.output.startswith("| model | source |") and "| dcp | measured |" in shown.output
    )


def test_default_weights_are_recorded_and_key_the_row(data, tmp_path):
    pytest.importorskip("torch")
    shipped = load_model("aodnet").weights_path
    a = evaluate("aodnet", data, out=tmp_path / "a", limit=2)
    b = evaluate("aodnet", data, out=tmp_path / "b", limit=2, weights=shipped)
    assert a.record["model"]["weights"] == b.record["model"]["weights"]
    assert len(a.record["model"]["weights"]["sha256"]) == 64
    assert a.record["model"]["weights"]["name"] == "hazebench.baselines/weights/aodnet-rooms.pt"  # any machine
    board = tmp_path / "lb.csv"
    for r in (a, b):
        update_leaderboard(board, leaderboard_row(r.record))
    assert len(read_leaderboard(board)) == 1


def test_table_shows_table_v_and_never_ranks_the_paper_among_measured_rows():
    from hazebench.leaderboard import format_table

    board = read_leaderboard(LEADERBOARDS / "rooms.csv")
    mixed = pd.concat([board, pd.DataFrame(reported_rows("lee2020"))], ignore_index=True)
    text = format_table(mixed, sort="depth_rmse")
    lines = text.splitlines()
    assert "depth_delta2" in lines[0] and "depth_delta3" in lines[0]  # Table V's columns
    sources = [line.split()[1] for line in lines[1:]]
    assert sources == sorted(sources, key=lambda s: s != "measured"), "measured rows first, the paper's after"
    reported = [line.split()[0] for line in lines[1:] if line.split()[1] == "reported"]
    assert reported[:3] == ["joint", "joint-no-consistency", "rgbdepth"]  # ranked among themselves
    assert "psnr_dehazed" in format_table(board, sort="psnr_dehazed", metrics=["ssim_dehazed"]).splitlines()[0]



def test_reported_numbers_are_data_beside_their_protocol(tmp_path, monkeypatch):
    """protocols/reported/NAME.toml holds a protocol's published numbers; any protocol may
    have one, for the version it was measured under, and a misspelt metric is refused."""
    from hazebench import leaderboard

    assert {r["model"] for r in reported_rows("lee2020")} >= {"dcp", "aodnet", "joint", "rgbdepth"}
    assert reported_rows("lee2020", 1) == reported_rows("lee2020") and reported_rows("lee2020", 2) == []
    (tmp_path / "reported").mkdir()
    (tmp_path / "reported" / "mine.toml").write_text(
        'protocol = "mine"\nprotocol_version = 3\nsplit = "test"\nn_tuples = 10\n'
        '[[row]]\nmodel = "x"\nreference = "a paper"\nssim_dehazed = 0.5\n')
    monkeypatch.setattr(leaderboard, "PROTOCOL_DIR", tmp_path)
    (row,) = reported_rows("mine")
    assert (row["protocol_version"], row["n_tuples"], row["ssim_dehazed"], row["ssim_dehazed_n"]) == (3, 10, 0.5, 10)
    assert math.isnan(row["depth_rmse"]) and row["depth_rmse_n"] == 0
    (tmp_path / "reported" / "mine.toml").write_text(
        'protocol = "mine"\nprotocol_version = 3\nsplit = "test"\nn_tuples = 10\n'
        '[[row]]\nmodel = "x"\nreference = "a paper"\nssim = 0.5\n')
    with pytest.raises(ValueError, match=r"row 'x' has unknown metrics \['ssim'\]"):
        reported_rows("mine")


# -- damage: a board that does not parse completely, or disagrees with its twin, is refused -------


def _damaged_copy(tmp_path, cut):
    """The repository's rooms board and its parquet twin, copied; ``cut`` turns the CSV's text
    into the damaged one. Returns the paths and the bytes of both files as damaged."""
    import shutil

    repo = Path(__file__).resolve().parents[1] / "leaderboards"
    csv_path = tmp_path / "rooms.csv"
    shutil.copy(repo / "rooms.parquet", tmp_path / "rooms.parquet")
    csv_path.write_text(cut((repo / "rooms.csv").read_text()))
    return csv_path, (csv_path.read_bytes(), (tmp_path / "rooms.parquet").read_bytes())


@pytest.mark.parametrize("cut, message", [
    (lambda t: t[: len(t) - 40], r"ends in the middle of a line \(cut short\?\)"),
    (lambda t: "".join(t.splitlines(keepends=True)[:-1]), r"rooms.csv and .*rooms.parquet disagree"),
    (lambda t: t.replace(t.splitlines()[1], ",".join(t.splitlines()[1].split(",")[:5])), r"line 2 has 5 fields"),
], ids=["cut-mid-row", "last-row-lost", "fields-lost"])
def test_a_damaged_board_is_refused_and_nothing_is_overwritten(tmp_path, cut, message):
    path, before = _damaged_copy(tmp_path, cut)
    with pytest.raises(ValueError, match=message):
        read_leaderboard(path)
    row = read_leaderboard(Path(__file__).resolve().parents[1] / "leaderboards" / "rooms.csv").iloc[0].to_dict()
    with pytest.raises(ValueError, match=message):
        update_leaderboard(path, row)
    assert (path.read_bytes(), path.with_suffix(".parquet").read_bytes()) == before, "a refused update wrote"
    result = CliRunner().invoke(main, ["leaderboard", "show", "--file", str(path)])
    assert result.exit_code != 0 and result.output.count("\n") == 1 and "nothing was written" in result.output


def test_an_intact_board_and_twin_read_as_before(tmp_path):
    path, _ = _damaged_copy(tmp_path, lambda t: t)
    assert len(read_leaderboard(path)) == len(pd.read_parquet(path.with_suffix(".parquet")))


def test_the_questions_asked_of_a_run_record_have_one_answer_each():
    """Own flavour and published pairs are asked in hazebench.run_record only, for records of
    every age: one written before evaluate --flavour has no "flavour" and is in its own."""
    from hazebench import run_record

    old = {"protocol": {"name": "rooms", "version": 3, "scoring": {"ssim_flavour": "wang2004"}},
           "dataset": {"split": "test"}}
    assert run_record.flavour(old) == "wang2004" and run_record.in_own_flavour(old)
    other = {**old, "flavour": "matlab"}
    assert not run_record.in_own_flavour(other) and run_record.flavour(other) == "matlab"
    assert not run_record.scored_pairs(old) and run_record.scored_on(old) == "rooms v3 / test"
    pairs = {**old, "dataset": {"set": "sots-indoor", "layout": "sots", "pairs": 500}}
    assert run_record.scored_pairs(pairs)
    assert run_record.scored_on(pairs) == "sots-indoor (sots layout, protocol rooms v3)"
