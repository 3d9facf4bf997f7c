"""Where `evaluate` writes, and what is left when it cannot (issue 13, finding 6): --out never
overwrites a dataset or another run's results, and a write that fails names its file and leaves
nothing that looks like a result."""

from __future__ import annotations

import errno
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from hazebench import _io
from hazebench.cli import main
from hazebench.harness import evaluate
from hazebench.models import ModelError
from tests.support import small_rooms_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return small_rooms_dataset(tmp_path_factory.mktemp("results"), train=2, test=2, draws=2)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_out_may_not_be_the_dataset_or_inside_it(dataset):
    before = _snapshot(dataset)
    with pytest.raises(ModelError, match=r"--out .* is the dataset .*: results go in a folder of their own"):
        evaluate("hazy", dataset, out=dataset)
    with pytest.raises(ModelError, match=r"--out .* is inside the dataset"):
        evaluate("hazy", dataset, out=dataset / "test")
    assert _snapshot(dataset) == before


def test_out_may_not_hold_another_runs_results(dataset, tmp_path):
    out = tmp_path / "res"
    evaluate("hazy", dataset, out=out)
    before = _snapshot(out)
    with pytest.raises(ModelError, match=r"holds the results of another run \(model 'hazy' there, 'dcp' now\): "
                                         r"pass another --out"):
        evaluate("dcp", dataset, out=out)
    with pytest.raises(ModelError, match=r"\(tuples 4 there, 2 now\)"):
        evaluate("hazy", dataset, out=out, limit=2)
    assert _snapshot(out) == before
    evaluate("hazy", dataset, out=out)  # the same run again replaces its own results
    assert sorted(_snapshot(out)) == ["run.json", "tuples.parquet"]


def test_out_may_not_be_a_folder_of_other_things(dataset, tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ModelError, match=r"is not a results folder \(it holds notes.txt\)"):
        evaluate("hazy", dataset, out=tmp_path)
    other = tmp_path / "other"
    other.mkdir()
    (other / "dataset.json").write_text("{}")
    with pytest.raises(ModelError, match=r"holds a dataset"):
        evaluate("hazy", dataset, out=other)


def test_a_failed_write_names_its_file_and_leaves_no_result(dataset, tmp_path, monkeypatch):
    """The disk fills up after tuples.parquet: run.json cannot be written, and the tuples go too."""

    def full(path, obj):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_io, "atomic_write_json", full)
    out = tmp_path / "res"
    with pytest.raises(OSError, match=r"cannot write .*res/run.json: No space left on device; nothing of this run"):
        evaluate("hazy", dataset, out=out)
    assert [p.name for p in out.iterdir()] == []
    res = CliRunner().invoke(main, ["evaluate", "--model", "hazy", "--data", str(dataset), "--out", str(out),
                                    "--no-leaderboard"])
    assert res.exit_code == 2
    errors = [line for line in res.output.splitlines() if not line.startswith("evaluate hazy [")]  # progress
    assert len(errors) == 1 and "run.json: No space left on device" in errors[0], res.output


def test_a_real_write_limit_on_the_cli(dataset, tmp_path):
    """Files may not grow past 2 kB (RLIMIT_FSIZE, as a full quota does): the real write fails
    inside pyarrow, the CLI says which file in one line, and nothing is left behind."""
    out = tmp_path / "res"

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (2048, 2048))

    proc = subprocess.run([sys.executable, "-m", "hazebench.cli", "evaluate", "--model", "hazy", "--data", str(dataset),
                           "--out", str(out), "--no-leaderboard"], capture_output=True, text=True, preexec_fn=limit,
                          env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("hazebench: error: cannot write ") and "tuples.parquet" in lines[-1], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not out.exists() or [p.name for p in out.iterdir()] == []


def test_the_run_record_view_reads_records_written_before_its_keys_existed(dataset, tmp_path):
    """RunRecord answers for a record of today and for one written before ``flavour``,
    ``depth_scoring`` and model parameters were recorded: the protocol's flavour, the default
    depth options and no parameters, as the leaderboard row of such a record says."""
    import copy

    from hazebench.depth_options import DepthOptions
    from hazebench.leaderboard import leaderboard_row
    from hazebench.run_record import RunRecord

    run = evaluate("dcp", dataset, out=tmp_path / "r", limit=2)
    today = RunRecord(run.record)
    assert today.model_name == "dcp" and today.tuples_scored == 2 and today.split == "test"
    assert today.in_own_flavour and not today.scored_pairs and today.data_set == ""
    old_json = copy.deepcopy(run.record)
    for key in ("flavour", "depth_scoring"):
        del old_json[key]
    del old_json["model"]["params"]
    old = RunRecord(old_json)
    assert old.flavour == run.record["protocol"]["scoring"]["ssim_flavour"] and old.in_own_flavour
    assert old.depth_options == DepthOptions() and old.model_params == {}
    a, b = leaderboard_row(run.record), leaderboard_row(old_json)
    assert a == b
    assert old.open_scored(check_pixels=False).fingerprint == run.record["dataset"]["fingerprint"]
