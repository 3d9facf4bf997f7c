"""The manifest's columns are declared once (hazebench.manifest, issue 25, part 1): the writer,
the fingerprint, the reader's file checks and the published-pairs reader all take them from
there, so adding a column is one entry."""

from __future__ import annotations

import pandas as pd

from hazebench import manifest, open_dataset, store
from hazebench.dataset import FILE_COLUMNS
from tests.support import small_rooms_dataset


def test_adding_a_column_is_one_entry_and_every_reader_has_it(tmp_path, monkeypatch):
    """A column made from each tuple's frame record reaches manifest.parquet, the opened
    dataset, a split's rows and the rows of a dataset joined from two jobs, and leaves the
    fingerprint alone (it is not declared part of it)."""
    from click.testing import CliRunner

    from hazebench.cli import main

    for folder in ("plain", "one"):
        (tmp_path / folder).mkdir()
    plain = open_dataset(small_rooms_dataset(tmp_path / "plain", train=2, test=1, size=(32, 32)))
    pixels = manifest.Column("pixels", lambda split, t, fi: fi["height"] * fi["width"], "stored pixels")
    monkeypatch.setattr(manifest, "COLUMNS", (*manifest.COLUMNS, pixels))
    data = small_rooms_dataset(tmp_path / "one", train=2, test=1, size=(32, 32))
    ds = open_dataset(data)
    assert list(ds.manifest.columns) == [c.name for c in manifest.COLUMNS]
    assert (ds.manifest["pixels"] == ds.manifest["height"] * ds.manifest["width"]).all()
    assert (pd.read_parquet(data / "manifest.parquet")["pixels"] == 32 * 32).all()
    assert (ds.split("train").rows["pixels"] == 32 * 32).all()
    assert ds.fingerprint == plain.fingerprint
    protocol = tmp_path / "one" / "small.toml"
    jobs = tmp_path / "jobs"
    for k in (1, 2):
        r = CliRunner().invoke(main, ["generate", "--protocol", str(protocol), "--out", str(jobs), "--workers", "1",
                                      "--frames-per-shard", "1", "--shard", f"{k}/2"])
        assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["merge", str(jobs)])
    assert r.exit_code == 0, r.output
    joined = open_dataset(jobs)
    assert (joined.manifest["pixels"] == 32 * 32).all() and joined.fingerprint == ds.fingerprint


def test_the_fingerprint_covers_exactly_the_columns_declared_for_it(tmp_path):
    """Edit a manifest column: the fingerprint moves exactly when the column is declared part of
    it; the reader's file columns are the declared ones that name files."""
    (tmp_path / "d").mkdir()
    m = open_dataset(small_rooms_dataset(tmp_path / "d", train=1, test=1, size=(32, 32))).manifest
    base = store.dataset_fingerprint(m)
    for column in manifest.COLUMNS:
        edited = m.copy()
        value = edited[column.name].iloc[0]
        numeric = pd.api.types.is_numeric_dtype(edited[column.name]) and not pd.api.types.is_bool_dtype(
            edited[column.name])
        edited.loc[0, column.name] = value + 1 if numeric else f"{value}x"
        assert (store.dataset_fingerprint(edited) != base) == column.fingerprint, column.name
    assert set(FILE_COLUMNS) == {c.name for c in manifest.COLUMNS if c.names_file}
    assert all(str(m[c].iloc[0]).endswith((".h5", ".png")) for c in FILE_COLUMNS if m[c].notna().all())


def test_the_dataset_record_is_one_typed_owner_read_by_every_reader(tmp_path):
    """dataset.json is written and read through store.DatasetRecord: what generate wrote reads
    back as the record the reader, merge and the demo see, its totals agree with the folder
    itself, and a record edited out of shape is refused by name, not with a KeyError."""
    import json

    import pytest

    data = small_rooms_dataset(tmp_path, train=1, test=2, size=(32, 32))
    rec = store.DatasetRecord.read(data)
    ds = open_dataset(data, check_pixels=False)
    assert ds.record == rec and ds.fingerprint == rec.fingerprint and ds.splits == list(rec.splits)
    assert rec.tuples == len(ds.manifest) and rec.frames == ds.manifest["frame"].nunique()
    on_disk = sum((data / rel).stat().st_size for rel in rec.files) + (data / rec.manifest["path"]).stat().st_size
    assert rec.data_bytes == on_disk
    done, interrupted = store.recorded_plan(data)
    assert done == rec and interrupted is None
    assert json.loads((data / store.INFO_FILE).read_text()) == rec.as_json()

    raw = json.loads((data / store.INFO_FILE).read_text())
    del raw["files"]
    (data / store.INFO_FILE).write_text(json.dumps(raw))
    with pytest.raises(store.RecordError, match="has no 'files'"):
        store.DatasetRecord.read(data)
    raw["files"], raw["hazebench_dataset"] = rec.files, 2
    (data / store.INFO_FILE).write_text(json.dumps(raw))
    with pytest.raises(store.RecordError, match="dataset format version 2; this hazebench reads version"):
        store.DatasetRecord.read(data)
    # generating into that folder again would meet the same record: say so, and where to go instead
    from hazebench.generate import GenerateError, generate
    from hazebench.protocol import load_protocol
    from hazebench.sources import open_source

    proto = load_protocol(tmp_path / "small.toml")  # the protocol small_rooms_dataset made it with
    with pytest.raises(GenerateError, match="holds a dataset this hazebench cannot read .*choose another folder"):
        generate(proto, open_source(proto), data, resume=True)
