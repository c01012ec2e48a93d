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


def test_trial_tables_skip_fsync_and_the_state_save_is_a_barrier(tmp_path, monkeypatch):
    # the durability protocol: per-trial tables are written without fsync; RunState.save
    # flushes the filesystem (syncfs) before it writes the state that lists them
    import os

    from pipeline import runner
    from pipeline.io import tables

    events: list[str] = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (events.append("fsync"), real_fsync(fd))[1])
    monkeypatch.setattr(runner, "sync_filesystem", lambda p: events.append(f"syncfs {p}"))
    t = pa.table({"x": [1.0, 2.0]})
    tables.atomic_write_table(tmp_path / "a" / "t.parquet", t, durable=False)
    assert events == [] and pq.read_table(tmp_path / "a" / "t.parquet").equals(t)
    state = runner.RunState(tmp_path)
    state.save()
    assert events == [f"syncfs {tmp_path}", "fsync"]  # barrier first, then the durable state
    tables.sync_filesystem(tmp_path)  # the real barrier runs here (syncfs or os.sync)
