"""Jobs K of N: `generate --shard K/N` and `evaluate --shard K/N`, then `merge`, give what one
machine gives, byte for byte (in `dataset.json` all but `created`; in `run.json` all but the
date, the timings and the jobs' own record); and every way of getting there wrong is refused,
named."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from hazebench import open_dataset
from hazebench.cli import main
from hazebench.dataset import DatasetError
from hazebench.generate import GenerateError
from hazebench.harness import evaluate
from hazebench.jobs import Job, JobError, job_of, parse_job
from hazebench.leaderboard import read_leaderboard
from hazebench.merge import merge
from hazebench.models import ModelError
from hazebench.protocol import load_protocol
from hazebench.results import load_results, merge_results
from hazebench.store import JOBS_FILE, PLAN_FILE, file_entry
from tests.support import generate_rooms, small_rooms_protocol
from tests.test_generate import data_files, interrupt_after

CLI = [sys.executable, "-m", "hazebench.cli"]
PER_SHARD = 2  # 6 train + 4 test frames: 5 shards, so 3 jobs take 1, 2 and 2 of them
# what differs between any two runs of one evaluation: when, how fast, and (merged) each job's own record
RUN_TIMING = ("date", "seconds_per_image", "harness_seconds_per_image", "jobs", "timing")


@pytest.fixture
def proto(tmp_path) -> Path:
    return small_rooms_protocol(tmp_path, train=6, test=4, draws=2, size=(60, 80))


def one_run(proto: Path, out: Path, **kw):
    return generate_rooms(load_protocol(proto), out, frames_per_shard=PER_SHARD, **kw)


def job(proto: Path, out: Path, shard: str, **kw):
    return generate_rooms(load_protocol(proto), out, frames_per_shard=PER_SHARD, shard=shard, **kw)


def run_processes(commands: list[list[str]]) -> None:
    """Start every command at once, as a scheduler starts an array's jobs; all must succeed."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    procs = [subprocess.Popen(CLI + c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for c in commands]
    for c, p in zip(commands, procs):
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, f"{c}: {err}"


def error_line(result) -> str:
    """The CLI's one error line (progress lines aside); no traceback."""
    assert result.exit_code == 2, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("hazebench: error:")]
    assert len(errors) == 1 and "Traceback" not in result.output, result.output
    return errors[0]


# -- K/N -----------------------------------------------------------------------------------------


def test_blocks_cover_every_item_once_and_differ_by_one_at_most():
    for count in (0, 1, 5, 7, 100):
        for n in (1, 2, 3, 8, 13):
            blocks = [Job(k, n).block(count) for k in range(1, n + 1)]
            assert [i for b in blocks for i in b] == list(range(count))
            assert max(map(len, blocks)) - min(map(len, blocks)) <= 1
            assert all(job_of(i, count, n) == Job(k, n) for k, b in enumerate(blocks, 1) for i in b)


@pytest.mark.parametrize("text, message", [
    ("4/3", "K must be 1 to 3"), ("0/3", "K is 1-based"), ("-1/3", "K must be 1 to 3"), ("1/0", "N, the number"),
    ("3", "--shard takes K/N"), ("a/3", "--shard takes K/N"), ("1/3/4", "--shard takes K/N"),
    # issue 23, finding 5: other scripts' digits were read as 1/3; N had no bound
    ("\u0661/\u0663", "--shard takes K/N"), ("1/99999999999999999999", "--shard takes K/N"),
    ("1/1000000", "N, the number of jobs, must be 1 to 100000"),
])
def test_a_job_outside_1_to_n_is_refused(text, message):
    with pytest.raises(JobError, match=message):
        parse_job(text)
    assert parse_job(" 2 / 3 ") == Job(2, 3) and str(Job(2, 3)) == "2/3" and parse_job(None) is None


@pytest.mark.parametrize("command", ["generate", "evaluate"])
def test_the_cli_refuses_4_of_3_in_one_line_before_writing(tmp_path, proto, command):
    out = tmp_path / "out"
    args = (["generate", "--protocol", str(proto)] if command == "generate"
            else ["evaluate", "--model", "hazy", "--data", str(tmp_path / "none")])
    line = error_line(CliRunner().invoke(main, args + ["--out", str(out), "--shard", "4/3"]))
    assert "--shard 4/3: K must be 1 to 3" in line
    assert not out.exists()


# -- generate ------------------------------------------------------------------------------------


def test_three_jobs_as_processes_in_one_folder_then_merge_equal_one_run(tmp_path, proto):
    """The SLURM case: three processes started together write one shared folder; none writes
    dataset.json; `hazebench merge` (a process too) makes every file one machine makes."""
    shared = tmp_path / "shared"
    args = ["generate", "--protocol", str(proto), "--frames-per-shard", str(PER_SHARD), "--workers", "1",
            "--out", str(shared), "--resume"]  # --resume, as a script that a requeued job reruns has it
    run_processes([args + ["--shard", f"{k}/3"] for k in (1, 2, 3)])
    assert not (shared / "dataset.json").exists() and (shared / JOBS_FILE).exists()
    with pytest.raises(DatasetError, match="hazebench merge"):
        open_dataset(shared)
    ref = one_run(proto, tmp_path / "ref")
    result = CliRunner().invoke(main, ["merge", str(shared)])
    assert result.exit_code == 0 and "is now a complete dataset: 20 tuples from 10 frames" in result.output
    assert data_files(shared) == data_files(ref.out)  # jobs file, plan and temporaries gone too
    assert open_dataset(shared).fingerprint == open_dataset(ref.out).fingerprint
    open_dataset(shared).verify()


@pytest.mark.parametrize("fmt", ["hdf5", "png"])
def test_jobs_in_folders_of_their_own_merge_with_out(tmp_path, proto, fmt):
    ref = one_run(proto, tmp_path / "ref", fmt=fmt)
    parts = [tmp_path / f"job{k}" for k in (1, 2, 3)]
    made = [job(proto, p, f"{k}/3", fmt=fmt) for k, p in enumerate(parts, 1)]
    assert [s.job for s in made] == ["1/3", "2/3", "3/3"] and sum(s.tuples for s in made) == ref.tuples
    before = [data_files(p) for p in parts]
    summary = merge(parts, tmp_path / "merged")
    assert summary.tuples == ref.tuples and not summary.already_complete
    assert data_files(tmp_path / "merged") == data_files(ref.out)
    assert [data_files(p) for p in parts] == before  # the parts are left as they were
    assert merge(parts, tmp_path / "merged").already_complete
    # into one of the parts: its own shards stay, the others come
    merge(parts, parts[1])
    assert data_files(parts[1]) == data_files(ref.out)


def test_a_missing_shard_is_named_with_its_job(tmp_path, proto):
    shared = tmp_path / "shared"
    job(proto, shared, "1/3")
    job(proto, shared, "3/3")
    line = error_line(CliRunner().invoke(main, ["merge", str(shared)]))
    assert "2 of 5 shards are not there or not intact" in line
    assert "train/shard-0001 (job 2/3, missing), train/shard-0002 (job 2/3, missing)" in line
    assert "run job 2/3 (again, with --resume)" in line
    assert not (shared / "dataset.json").exists()
    job(proto, shared, "2/3")
    merge([shared])
    assert data_files(shared) == data_files(one_run(proto, tmp_path / "ref").out)


def test_a_damaged_shard_is_named_and_its_job_remakes_it(tmp_path, proto):
    shared = tmp_path / "shared"
    for k in (1, 2, 3):
        job(proto, shared, f"{k}/3")
    h5 = shared / "train" / "shard-0002.h5"
    data = bytearray(h5.read_bytes())
    data[-100] ^= 0xFF
    h5.write_bytes(bytes(data))
    with pytest.raises(GenerateError, match=r"train/shard-0002 \(job 2/3, train/shard-0002.h5 does not match its "
                                            r"record\)"):
        merge([shared])
    summary = job(proto, shared, "2/3", resume=True)
    assert summary.tuples == 8 and not summary.already_complete  # remade, the intact one kept
    record = json.loads((shared / "train" / "shard-0002.json").read_text())
    assert file_entry(h5) == record["files"]["train/shard-0002.h5"]  # the damaged file was made again
    merge([shared])
    assert data_files(shared) == data_files(one_run(proto, tmp_path / "ref").out)


def test_an_interrupted_job_resumes_and_a_finished_one_does_nothing(tmp_path, proto):
    shared = tmp_path / "shared"
    with pytest.raises(KeyboardInterrupt):
        job(proto, shared, "2/3", on_progress=interrupt_after(6))  # in its second shard
    with pytest.raises(GenerateError, match="job 2/3 has made 1 of its 2 shards already .* pass --resume"):
        job(proto, shared, "2/3")
    assert not job(proto, shared, "2/3", resume=True).already_complete
    assert job(proto, shared, "2/3", resume=True).already_complete  # a requeued job that had finished
    job(proto, shared, "1/3")
    job(proto, shared, "3/3", workers=2)
    merge([shared])
    assert data_files(shared) == data_files(one_run(proto, tmp_path / "ref").out)
    assert job(proto, shared, "3/3", resume=True).already_complete  # after the merge: the dataset's


def test_jobs_with_other_arguments_are_refused(tmp_path, proto):
    shared = tmp_path / "shared"
    job(proto, shared, "1/3")
    with pytest.raises(GenerateError, match=r"differs in: frames_per_shard\): start every job with the same"):
        generate_rooms(load_protocol(proto), shared, frames_per_shard=3, shard="2/3")
    with pytest.raises(GenerateError, match="differs in: frames, limit"):
        job(proto, shared, "2/3", limit=4)
    with pytest.raises(GenerateError, match="being made without --skip-bad"):
        job(proto, shared, "2/3", skip_bad=True)
    with pytest.raises(GenerateError, match=r"being made by 3 jobs \(--shard K/3\), but this job is 2/4"):
        job(proto, shared, "2/4")
    (tmp_path / "other").mkdir()
    other = small_rooms_protocol(tmp_path / "other", train=6, test=4, draws=3, size=(60, 80))
    with pytest.raises(GenerateError, match="differs in: protocol"):
        job(other, shared, "2/3")
    with pytest.raises(GenerateError, match=r"being made by 3 jobs .* then `hazebench merge"):
        one_run(proto, shared, resume=True)
    # folders of their own, merged: parts of another plan are refused, nothing is written
    job(proto, tmp_path / "a", "1/2")
    generate_rooms(load_protocol(proto), tmp_path / "b", frames_per_shard=3, shard="2/2")
    with pytest.raises(GenerateError, match="made with other arguments .*differs in: frames_per_shard"):
        merge([tmp_path / "a", tmp_path / "b"], tmp_path / "ab")
    assert not (tmp_path / "ab").exists()
    job(proto, tmp_path / "c", "2/3")
    with pytest.raises(GenerateError, match="made by 3 jobs, .* by 2"):
        merge([tmp_path / "a", tmp_path / "c"], tmp_path / "ac")


def test_folders_that_are_not_jobs_work_are_refused(tmp_path, proto):
    with pytest.raises(KeyboardInterrupt):  # an interrupted one-machine run
        one_run(proto, tmp_path / "cut", on_progress=interrupt_after(4))
    with pytest.raises(GenerateError, match="interrupted generation made without --shard"):
        job(proto, tmp_path / "cut", "1/3")
    with pytest.raises(GenerateError, match="without --shard: finish it with `hazebench generate ... --resume`"):
        merge([tmp_path / "cut"])
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "notes.txt").write_text("mine")
    with pytest.raises(GenerateError, match="is not empty"):
        job(proto, tmp_path / "full", "1/3")
    with pytest.raises(GenerateError, match="holds no generation of jobs"):
        merge([tmp_path / "full"])
    job(proto, tmp_path / "j1", "1/3")
    with pytest.raises(GenerateError, match="need --out"):
        merge([tmp_path / "j1", tmp_path / "j1"])
    assert (tmp_path / "j1" / PLAN_FILE).exists()


# -- evaluate ------------------------------------------------------------------------------------


@pytest.fixture
def data(tmp_path, proto) -> Path:
    return one_run(proto, tmp_path / "data").out


def same_run_record(a: Path, b: Path) -> None:
    ra, rb = (json.loads((p / "run.json").read_text()) for p in (a, b))
    assert {k: v for k, v in ra.items() if k not in RUN_TIMING} == {k: v for k, v in rb.items() if k not in RUN_TIMING}


@pytest.mark.slow  # three processes that import the harness (2 s each); in one process: the test below
def test_three_evaluation_jobs_as_processes_then_merge_equal_one_run(tmp_path, data):
    """dcp scored by three processes into one results folder, merged: tuples.parquet is the
    one-machine run's byte for byte, run.json too but for the date and timings; the parts are
    no result, and only the merged run reaches the leaderboard."""
    shared = tmp_path / "dcp"
    run_processes([["evaluate", "--model", "dcp", "--data", str(data), "--out", str(shared), "--shard", f"{k}/3"]
                   for k in (1, 2, 3)])
    assert sorted(p.name for p in shared.iterdir()) == ["part-1-of-3.json", "part-2-of-3.json", "part-3-of-3.json"]
    with pytest.raises(ModelError, match="no run.json"):
        load_results(shared)  # what the leaderboard, compare, show and plot read
    ref = evaluate("dcp", data, out=tmp_path / "ref")
    board = tmp_path / "board.csv"
    result = CliRunner().invoke(main, ["merge", str(shared), "--leaderboard", str(board)])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in shared.iterdir()) == ["run.json", "tuples.parquet"]
    assert (shared / "tuples.parquet").read_bytes() == (ref.out / "tuples.parquet").read_bytes()
    same_run_record(shared, ref.out)
    record = json.loads((shared / "run.json").read_text())
    assert [j["job"] for j in record["jobs"]] == ["1/3", "2/3", "3/3"] and sum(j["tuples"] for j in record["jobs"]) == 8
    row = read_leaderboard(board).iloc[0]
    assert row["n_tuples"] == 8 and row["ssim_dehazed"] == ref.record["aggregates"]["ssim_dehazed"]["mean"]


def test_evaluation_parts_in_folders_of_their_own(tmp_path, data):
    ref = evaluate("hazy", data, out=tmp_path / "ref", limit=7)
    parts = [tmp_path / f"p{k}" for k in (1, 2, 3)]
    made = [evaluate("hazy", data, out=p, limit=7, shard=f"{k}/3") for k, p in enumerate(parts, 1)]
    assert [len(m.tuples) for m in made] == [2, 2, 3]
    merged = merge_results(parts, tmp_path / "merged")
    assert merged.limit == 7 and merged.record["dataset"]["tuples_scored"] == 7
    assert (tmp_path / "merged" / "tuples.parquet").read_bytes() == (ref.out / "tuples.parquet").read_bytes()
    same_run_record(tmp_path / "merged", ref.out)
    assert all((p / f"part-{k}-of-3.json").exists() for k, p in enumerate(parts, 1))  # left as they were
    # more jobs than tuples: a job may have none
    many = tmp_path / "many"
    for k in range(1, 10):
        evaluate("hazy", data, out=many, limit=7, shard=f"{k}/9")
    assert merge_results([many]).tuples.equals(ref.tuples)
    assert (many / "tuples.parquet").read_bytes() == (ref.out / "tuples.parquet").read_bytes()


def test_evaluation_parts_missing_or_of_another_run_are_refused(tmp_path, data):
    shared = tmp_path / "r"
    evaluate("hazy", data, out=shared, shard="1/3")
    evaluate("hazy", data, out=shared, shard="3/3")
    line = error_line(CliRunner().invoke(main, ["merge", str(shared), "--no-leaderboard"]))
    assert "1 of 3 parts are missing (--shard 2/3)" in line
    with pytest.raises(ModelError, match=r"holds a part \(part-1-of-3.json\) of another run \(model 'hazy' there, "
                                         r"'dcp' now\)"):
        evaluate("dcp", data, out=shared, shard="2/3")
    with pytest.raises(ModelError, match="a part of 3 jobs, not 4"):
        evaluate("hazy", data, out=shared, shard="2/4")
    with pytest.raises(ModelError, match=r"holds the parts of jobs .*`hazebench merge"):
        evaluate("hazy", data, out=shared)  # a one-machine run into the jobs' folder
    evaluate("hazy", data, out=tmp_path / "other", shard="2/3", limit=5)
    with pytest.raises(ModelError, match="parts of different runs"):
        merge_results([shared, tmp_path / "other"], tmp_path / "x")
    with pytest.raises(ModelError, match="holds no parts of an evaluation"):
        merge_results([data])
    evaluate("hazy", data, out=shared, shard="2/3")
    assert merge_results([shared]).record["dataset"]["tuples_scored"] == 8


# -- merge checks what it merges (issue 23, finding 3) -------------------------------------------


def _three_jobs(proto, shared):
    for k in (1, 2, 3):
        job(proto, shared, f"{k}/3")
    return shared


def _edit_record(path: Path, change) -> None:
    rec = json.loads(path.read_text())
    change(rec)
    path.write_text(json.dumps(rec))


@pytest.mark.parametrize("edit,said", [
    (lambda rec: rec["tuples"][0].update(beta=9.0), r"has airlight .* and beta 9.0, but protocol 'small' draws"),
    (lambda rec: rec["tuples"][1].update(airlight=[0.5, 0.5, 0.5]), r"has airlight \[0.5, 0.5, 0.5\]"),
    (lambda rec: rec["tuples"][0].update(tuple_id="99999_0"), r"tuple '99999_0' .* is not one of its tuples"),
    (lambda rec: rec["tuples"][0].update(file="../../elsewhere.h5"), r"names files the shard did not make"),
])
def test_a_shard_record_edited_against_the_protocol_is_not_merged(tmp_path, proto, edit, said):
    shared = _three_jobs(proto, tmp_path / "shared")
    _edit_record(shared / "train" / "shard-0001.json", edit)
    line = error_line(CliRunner().invoke(main, ["merge", str(shared)]))
    assert re.search(said, line) and "train/shard-0001.json" in line and "job 2/3" in line, line
    assert not (shared / "dataset.json").exists()


def test_a_zeroed_pixel_checksum_is_caught_at_merge_not_later(tmp_path, proto):
    shared = _three_jobs(proto, tmp_path / "shared")
    _edit_record(shared / "test" / "shard-0001.json", lambda rec: rec["tuples"][2].update(hazy_sha256="0" * 64))
    line = error_line(CliRunner().invoke(main, ["merge", str(shared)]))
    assert "nothing was merged" in line and "checksum" in line, line
    assert not (shared / "dataset.json").exists() and (shared / ".hazebench-generate.json").exists()
    (shared / "test" / "shard-0001.json").unlink()  # its record is not to be trusted: make the shard again
    job(proto, shared, "3/3", resume=True)
    merge([shared])
    assert data_files(shared) == data_files(one_run(proto, tmp_path / "ref").out)


@pytest.mark.parametrize("extra", ["train/shard-0004.h5", "notes.txt"])
def test_extra_and_stray_files_are_named_not_kept(tmp_path, proto, extra):
    shared = _three_jobs(proto, tmp_path / "shared")
    (shared / extra).write_bytes((shared / "train" / "shard-0000.h5").read_bytes())
    line = error_line(CliRunner().invoke(main, ["merge", str(shared)]))
    assert f"holds 1 file(s) that no shard of the plan made: {extra}" in line, line
    (shared / extra).unlink()
    merge([shared])
    assert data_files(shared) == data_files(one_run(proto, tmp_path / "ref").out)


def _parts(data, shared, model="dcp"):
    for k in (1, 2, 3):
        evaluate(model, data, out=shared, shard=f"{k}/3")
    return shared


def _rewrite_part(path: Path, change, *, rehash: bool = False) -> None:
    from hazebench.results import _rows_sha256

    rec = json.loads(path.read_text())
    change(rec)
    if rehash:  # a careful forger: the checksum brought along
        rec["rows_sha256"] = _rows_sha256(rec)
    path.write_text(json.dumps(rec))


def _set_score(column, value):
    def change(rec):
        rec["rows"][0][rec["columns"].index(column)] = value
    return change


@pytest.mark.parametrize("value", [0.999, float("nan")], ids=["ssim-0.999", "nan"])
def test_an_edited_evaluation_part_is_not_merged(tmp_path, data, value):
    shared = _parts(data, tmp_path / "r")
    _rewrite_part(shared / "part-2-of-3.json", _set_score("ssim_dehazed", value))
    with pytest.raises(ModelError, match=r"part-2-of-3.json: its scores do not match the checksum its job wrote"):
        merge_results([shared])
    assert not (shared / "run.json").exists()


def test_a_nan_among_numbers_is_refused_even_with_its_checksum_forged(tmp_path, data):
    shared = _parts(data, tmp_path / "r")
    _rewrite_part(shared / "part-2-of-3.json", _set_score("ssim_dehazed", float("nan")), rehash=True)
    with pytest.raises(ModelError, match=r"part-2-of-3.json: ssim_dehazed of tuple \S+ is NaN among numbers"):
        merge_results([shared])


def test_a_part_scoring_other_tuples_than_the_datasets_is_refused(tmp_path, data):
    shared = _parts(data, tmp_path / "r")
    _rewrite_part(shared / "part-1-of-3.json", _set_score("tuple_id", "00001_1"), rehash=True)
    with pytest.raises(ModelError, match=r"score a tuple twice|other tuples than the first 8"):
        merge_results([shared])


def test_merge_messages_say_what_is_wrong(tmp_path, data):
    shared = _parts(data, tmp_path / "r")
    (shared / "part-2-of-3.json").rename(shared / "part-1-of-4.json")
    with pytest.raises(ModelError, match=r"part-1-of-4.json holds the part of job 2/3, not 1/4 as its name says"):
        merge_results([shared])
    (shared / "part-1-of-4.json").rename(shared / "part-2-of-3.json")
    _rewrite_part(shared / "part-2-of-3.json", lambda rec: rec["rows"].pop(), rehash=True)
    with pytest.raises(ModelError, match=r"holds 2 rows for job 2/3's 3 tuples"):
        merge_results([shared])
    done = tmp_path / "done"
    evaluate("dcp", data, out=done)
    line = error_line(CliRunner().invoke(main, ["merge", str(done), "--no-leaderboard"]))
    assert "is a complete results folder (run.json): there is nothing to merge" in line, line


def test_more_jobs_than_shards_are_refused_before_writing(tmp_path, proto):
    """5/5 over 4 shards ran and reported 0 tuples from 0 frames."""
    out = tmp_path / "out"
    args = ["generate", "--protocol", str(proto), "--frames-per-shard", "4", "--out", str(out), "--shard", "5/5"]
    line = error_line(CliRunner().invoke(main, args))
    assert "--shard 5/5: this generation has 3 shard(s) of up to 4 frames" in line and "use N <= 3" in line, line
    assert not out.exists()


def test_an_evaluation_job_with_nothing_to_score_says_so(tmp_path, data):
    """More evaluation jobs than tuples is allowed (an array's size need not follow the data),
    but the job says its share is empty rather than reporting work."""
    res = CliRunner().invoke(main, ["evaluate", "--model", "hazy", "--data", str(data), "--limit", "2",
                                    "--out", str(tmp_path / "r"), "--shard", "1/3"])
    assert res.exit_code == 0 and "job 1/3: nothing to score (3 jobs share 2 tuples" in res.output, res.output


def test_a_full_disk_during_merge_names_the_file_and_leaves_nothing_complete(tmp_path, proto):
    """[Errno 27] (file too large) came without the file's name. The merge copies across file
    systems (/dev/shm is another one), under a file size limit that the first shard exceeds."""
    import shutil

    shm = Path("/dev/shm")
    if not shm.is_dir() or os.stat(shm).st_dev == os.stat(tmp_path).st_dev:
        pytest.skip("needs /dev/shm on another file system than the temporary folder")
    parts = [tmp_path / f"job{k}" for k in (1, 2, 3)]
    for k, p in enumerate(parts, 1):
        job(proto, p, f"{k}/3")
    out = shm / f"hazebench-test-{os.getpid()}-{tmp_path.name}"
    code = ("import resource, signal, sys\n"
            "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
            "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))\n"
            "from hazebench.cli import main\n"
            f"sys.argv = ['hazebench', 'merge', {str(parts[0])!r}, {str(parts[1])!r}, {str(parts[2])!r}, "
            f"'--out', {str(out)!r}]\n"
            "main()\n")
    try:
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        assert res.returncode == 2, res.stderr
        line = [x for x in res.stderr.splitlines() if x.startswith("hazebench: error:")]
        assert len(line) == 1 and "nothing is complete" in line[0] and str(out) in line[0], res.stderr
        assert "[Errno" not in line[0] and not (out / "dataset.json").exists()
    finally:
        shutil.rmtree(out, ignore_errors=True)


def test_a_second_merge_of_a_merged_folder_reports_it_complete(tmp_path, proto):
    shared = _three_jobs(proto, tmp_path / "shared")
    merge([shared])
    res = CliRunner().invoke(main, ["merge", str(shared)])
    assert res.exit_code == 0 and "was already a complete dataset" in res.output, res.output


def test_jobs_of_an_older_dataset_format_are_not_merged(tmp_path, proto):
    """A job's shards made by a hazebench of another dataset format (its plan says which) would
    be labelled with this version: merge refuses them, naming the folder and both versions."""
    from hazebench.store import DATASET_FORMAT_VERSION, PLAN_FILE

    parts = [tmp_path / f"job{k}" for k in (1, 2)]
    for k, p in enumerate(parts, 1):
        job(proto, p, f"{k}/2")
    plan_path = parts[1] / PLAN_FILE
    plan = json.loads(plan_path.read_text())
    plan["hazebench_dataset"] = DATASET_FORMAT_VERSION - 1
    plan_path.write_text(json.dumps(plan))
    with pytest.raises(GenerateError, match=rf"job2 holds jobs' shards of dataset format {DATASET_FORMAT_VERSION - 1}"):
        merge(parts, tmp_path / "merged")
    assert not (tmp_path / "merged").exists()
