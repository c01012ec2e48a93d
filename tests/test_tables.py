"""Output-table schemas, conforming, atomic writes and path-safe identifiers."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.errors import UnsafeNameError
from pipeline.io.tables import (
    TableSchemaError,
    atomic_write_table,
    conform,
    load_schema,
    safe_component,
    schema_dir,
    schema_names,
)


def test_every_schema_file_loads_and_documents_its_columns():
    names = schema_names()
    assert "runs" in names
    for name in names:
        schema = load_schema(name)
        spec = json.loads((schema_dir() / "tables" / f"{name}.json").read_text())
        assert spec["name"] == name
        assert [f["name"] for f in spec["fields"]] == schema.names
        assert all(f.get("description") for f in spec["fields"]), name


def _runs_row(**over):
    row = {
        "run_id": "r", "started_utc": "t", "source": "s", "participant": "P01", "session": "1",
        "trial": "t1", "trial_status": "ok", "stage": "sync", "status": "hit", "seconds": 0.5,
        "cache_key": "k", "reason": "",
    }
    row.update(over)
    return {k: [v] for k, v in row.items()}


def test_conform_casts_and_orders_columns():
    t = pa.table(_runs_row(seconds=1))  # int -> float64
    cols = list(reversed(t.column_names))
    out = conform(t.select(cols), "runs")
    assert out.schema.equals(load_schema("runs"))


def test_conform_rejects_missing_extra_and_nulls():
    with pytest.raises(TableSchemaError, match="missing"):
        conform(pa.table(_runs_row()).drop(["stage"]), "runs")
    with pytest.raises(TableSchemaError, match="unexpected"):
        conform(pa.table({**_runs_row(), "bogus": [1]}), "runs")
    with pytest.raises(TableSchemaError, match="null"):
        conform(pa.table({**_runs_row(), "stage": pa.array([None], pa.string())}), "runs")


def test_atomic_write_leaves_no_temp_and_keeps_metadata(tmp_path):
    t = conform(pa.table(_runs_row()), "runs")
    path = tmp_path / "a" / "b.parquet"
    atomic_write_table(path, t, {"ttpipe": '{"version": "x"}'})
    assert [p.name for p in path.parent.iterdir()] == ["b.parquet"]
    back = pq.read_table(path)
    assert back.schema.metadata[b"ttpipe"] == b'{"version": "x"}'
    assert back.drop([]).equals(t.replace_schema_metadata(back.schema.metadata))


@pytest.mark.parametrize(
    "bad",
    ["", " ", "..", ".hidden", "a/b", "a\\b", "x\x00y", "tab\there", "-rf", "a" * 200, "P01 ",
     "CON", "nul.txt", "com1"],
)
def test_unsafe_identifiers_are_refused(bad):
    with pytest.raises(UnsafeNameError) as err:
        safe_component(bad, "participant", "f.mcap")
    assert "f.mcap" in str(err.value) and "participant" in str(err.value)


@pytest.mark.parametrize("good", ["P01", "sujet-3", "Zoé_2", "sprint 1"])
def test_safe_identifiers_pass_unchanged(good):
    assert safe_component(good) == good


def test_dictionary_strings_are_written_as_plain_strings(tmp_path):
    # ids given as one-entry dictionary arrays are written without hashing each row; readers
    # must see exactly the file pyarrow writes from plain string columns (the reference)
    from pipeline.io.tables import dictionary_column

    n = 5
    plain = pa.table(
        {"s": pa.array(["P01"] * n), "v": pa.array(np.arange(n, dtype=np.float64))},
        schema=pa.schema([pa.field("s", pa.string(), False, {"unit": "-"}), pa.field("v", pa.float64())]),
    )
    dict_field = plain.schema.field("s").with_type(pa.dictionary(pa.int32(), pa.string()))
    encoded = pa.table([dictionary_column("P01", n), plain.column("v")], schema=plain.schema.set(0, dict_field))
    atomic_write_table(tmp_path / "ours.parquet", encoded, {"prov": "x"})
    pq.write_table(plain.replace_schema_metadata({"prov": "x"}), tmp_path / "ref.parquet")
    ours, ref = pq.read_table(tmp_path / "ours.parquet"), pq.read_table(tmp_path / "ref.parquet")
    assert ours.schema.equals(ref.schema, check_metadata=True)
    assert ours.equals(ref)
    meta = pq.read_metadata(tmp_path / "ours.parquet").metadata
    assert meta[b"ARROW:schema"] == pq.read_metadata(tmp_path / "ref.parquet").metadata[b"ARROW:schema"]
    assert meta[b"prov"] == b"x"
    assert pd.read_parquet(tmp_path / "ours.parquet")["s"].tolist() == ["P01"] * n


def test_partition_tables_skip_fsync_and_the_state_save_is_a_barrier(tmp_path, monkeypatch):
    # the durability protocol: partition tables are written without fsync; RunState.save
    # makes a barrier for the files written since the last save (syncfs, or an fsync of each
    # of them) before it writes the state that lists them, fsynced
    import os

    from pipeline import runner
    from pipeline.io import tables

    events: list[str] = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(runner, "sync_filesystem", lambda p, files: events.append(f"barrier {p} {sorted(files)}"))
    t = pa.table({"x": [1.0, 2.0]})
    tables.atomic_write_table(tmp_path / "a" / "t.parquet", t, durable=False)
    assert events == [] and pq.read_table(tmp_path / "a" / "t.parquet").equals(t)
    state = runner.RunState(tmp_path)
    state.save(["a/t.parquet"])
    assert events == [f"barrier {tmp_path} {[tmp_path / 'a' / 't.parquet']}", "fsync"]
    events.clear()
    state.save()  # nothing changed, nothing written: no barrier, no rewrite
    assert events == []
    assert tables.sync_filesystem(tmp_path, [tmp_path / "a" / "t.parquet"]) in ("syncfs", "fsync")


def test_barrier_without_syncfs_fsyncs_each_file_and_its_folder(tmp_path, monkeypatch):
    # where the C library has no syncfs (macOS, Windows, ...) the barrier fsyncs every file
    # it is given and, on POSIX, their folders (so that the renames are durable too)
    import os

    from pipeline.io import tables

    for name in ("a/x.parquet", "a/y.parquet", "b/z.parquet"):
        tables.atomic_write_bytes(tmp_path / name, b"data", durable=False)
    synced: list[str] = []
    real_fsync, real_open = os.fsync, os.open
    opened: dict[int, str] = {}

    def spy_open(path, flags, *args, **kwargs):
        fd = real_open(path, flags, *args, **kwargs)
        opened[fd] = os.path.relpath(os.fspath(path), tmp_path)
        return fd

    monkeypatch.setattr(tables, "_SYNCFS", False)  # as on a system without syncfs
    monkeypatch.setattr(os, "open", spy_open)
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(opened[fd]), real_fsync(fd))[1])
    files = [tmp_path / "a/x.parquet", tmp_path / "b/z.parquet", tmp_path / "gone.parquet"]
    assert tables.sync_filesystem(tmp_path, files) == "fsync"
    expected = ["a/x.parquet", "b/z.parquet"] + (["a", "b"] if os.name == "posix" else [])
    assert synced == expected  # a file removed since (gone.parquet) is skipped


def test_parquet_stream_of_many_tables_reads_as_their_concatenation(tmp_path):
    # a participant's trials streamed into one file: the same rows, types and metadata as
    # pyarrow's writer gives for the concatenated plain table; dictionaries of the trials'
    # id columns unified; one row group per ~row_group_rows rows
    from pipeline.io.tables import ParquetStream, dictionary_column

    schema = pa.schema([pa.field("trial", pa.string(), False), pa.field("v", pa.float64())])
    dict_schema = schema.set(0, schema.field("trial").with_type(pa.dictionary(pa.int32(), pa.string())))
    parts = [pa.table([dictionary_column(f"t{i}", 7 + i), pa.array(np.arange(7 + i, dtype=np.float64) * i)],
                      schema=dict_schema) for i in range(6)]
    stream = ParquetStream(tmp_path / "p" / "angles.parquet", {"prov": "x"}, row_group_rows=20)
    for p in parts:
        stream.write(p)
    stream.metadata["late"] = "y"  # provenance may be completed until close
    stream.close()
    got = pq.read_table(tmp_path / "p" / "angles.parquet")
    plain = pa.table({"trial": sum(([f"t{i}"] * (7 + i) for i in range(6)), []),
                      "v": np.concatenate([np.arange(7 + i, dtype=np.float64) * i for i in range(6)])},
                     schema=schema)
    assert got.equals(plain) and got.schema.field("trial").type == pa.string()
    assert got.schema.metadata[b"prov"] == b"x" and got.schema.metadata[b"late"] == b"y"
    pq.write_table(plain.replace_schema_metadata({"prov": "x", "late": "y"}), tmp_path / "ref.parquet")
    ours = pq.read_metadata(tmp_path / "p" / "angles.parquet").metadata
    assert ours == pq.read_metadata(tmp_path / "ref.parquet").metadata  # ARROW:schema included
    assert pq.ParquetFile(tmp_path / "p" / "angles.parquet").metadata.num_row_groups == 3
    aborted = ParquetStream(tmp_path / "q.parquet")
    aborted.write(parts[0])
    aborted.abort()
    assert not list(tmp_path.glob("q.parquet")) and not list(tmp_path.glob(".q.parquet*"))
