"""The content-addressed stage cache: keys, verified one-file entries, tampering, gc, digest memo."""

from __future__ import annotations

import os
import time

import pyarrow as pa

from pipeline.cache import Cache, DigestMemo, file_digest, payload_of, stage_key


def _table(n: int = 5) -> pa.Table:
    return pa.table({"x": pa.array([float(i) for i in range(n)]), "s": [str(i) for i in range(n)]})


def test_keys_depend_on_every_part():
    base = stage_key("landmarks", "1", {"max_gap_frames": 10}, ["abc"])
    assert base == stage_key("landmarks", "1", {"max_gap_frames": 10}, ["abc"])
    others = {
        stage_key("frames", "1", {"max_gap_frames": 10}, ["abc"]),
        stage_key("landmarks", "2", {"max_gap_frames": 10}, ["abc"]),
        stage_key("landmarks", "1", {"max_gap_frames": 11}, ["abc"]),
        stage_key("landmarks", "1", {"max_gap_frames": 10}, ["abd"]),
    }
    assert base not in others and len(others) == 4


def test_put_get_round_trip(tmp_path):
    cache = Cache(tmp_path)
    cache.put("sync", "a" * 64, _table())
    got = cache.get("sync", "a" * 64)
    assert got is not None and got.equals(_table())
    assert cache.get("sync", "b" * 64) is None


def test_tampered_entry_is_detected_and_removed(tmp_path):
    cache = Cache(tmp_path)
    key = "c" * 64
    cache.put("angles", key, _table())
    data = next(tmp_path.glob("angles/*.entry"))
    blob = bytearray(data.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    data.write_bytes(bytes(blob))
    assert cache.get("angles", key) is None
    assert not cache.has("angles", key)  # removed, so it will be recomputed


def test_truncated_entry_is_detected(tmp_path):
    cache = Cache(tmp_path)
    key = "d" * 64
    cache.put("angles", key, _table())
    data = next(tmp_path.glob("angles/*.entry"))
    data.write_bytes(data.read_bytes()[:-10])
    assert cache.get("angles", key) is None


def test_an_entry_copied_to_another_key_is_detected(tmp_path):
    # the digest covers the key: another entry's (valid) file is not valid at this address
    cache = Cache(tmp_path)
    a, b = "a" * 64, "b" * 64
    cache.put("sync", a, _table(3))
    cache.put("sync", b, _table(5))
    cache.path("sync", b).write_bytes(cache.path("sync", a).read_bytes())
    assert cache.get("sync", b) is None and cache.get("sync", a).num_rows == 3


def test_one_file_per_entry(tmp_path):
    cache = Cache(tmp_path)
    cache.put("frames", "e" * 64, _table())
    assert [p.name for p in tmp_path.rglob("*") if p.is_file()] == ["e" * 64 + ".entry"]


def test_gc_keeps_live_and_recent_entries(tmp_path):
    cache = Cache(tmp_path)
    for k in ("1" * 64, "2" * 64, "3" * 64):
        cache.put("frames", k, _table())
    old = time.time() - 30 * 86400
    for entry in tmp_path.glob("frames/*.entry"):
        if entry.stem != "3" * 64:
            os.utime(entry, (old, old))
    removed = cache.gc({"1" * 64}, keep_days=7)
    assert removed == 1  # "2…" is dead and old; "1…" live; "3…" recent
    assert cache.has("frames", "1" * 64) and cache.has("frames", "3" * 64)
    assert not cache.has("frames", "2" * 64)
    assert cache.stats().entries == {"frames": 2}


def test_digest_memo_trusts_stat_and_notices_changes(tmp_path):
    f = tmp_path / "a.mcap"
    f.write_bytes(b"hello")
    memo = DigestMemo(tmp_path / "digests.json")
    d1 = memo.digest(f)
    assert d1 == file_digest(f)
    memo.save()
    f.write_bytes(b"hello world")
    again = DigestMemo(tmp_path / "digests.json")
    assert again.digest(f) == file_digest(f) != d1


def test_entry_payloads_are_arrow_ipc_readable_by_pyarrow(tmp_path):
    # after its header, an entry is a plain Arrow IPC (Feather V2) file: any Arrow reader opens it
    import pyarrow.ipc as ipc

    cache = Cache(tmp_path)
    for compress in (True, False):
        cache.put("sync", "e" * 64, _table(), compress=compress)
        data = next(tmp_path.glob("sync/*.entry"))
        assert ipc.open_file(payload_of(data)).read_all().equals(_table())


def test_legacy_entries_are_misses_and_gc_removes_them(tmp_path):
    import pyarrow.feather as feather
    import pyarrow.parquet as pq

    cache = Cache(tmp_path)
    key, ipc_key = "f" * 64, "9" * 64
    folder = tmp_path / "frames" / key[:2]
    folder.mkdir(parents=True)
    pq.write_table(_table(), folder / f"{key}.parquet")
    (folder / f"{key}.json").write_text('{"size": 1, "sha256": "x", "stage": "frames"}')
    other = tmp_path / "frames" / ipc_key[:2]
    other.mkdir()
    feather.write_feather(_table(), other / f"{ipc_key}.arrow")  # the previous format: .arrow + .json
    (other / f"{ipc_key}.json").write_text('{"format": "arrow-ipc-lz4"}')
    assert cache.get("frames", key) is None and cache.get("frames", ipc_key) is None  # never read
    assert cache.stats().entries == {"frames": 2}
    assert cache.gc({ipc_key}, keep_days=0) == 2  # live keys do not keep an older format
    assert not folder.exists() and not other.exists()  # their emptied fan-out folders too


def _versions(root) -> tuple[str, str]:
    """(partition_version, output_version of the default tables) of the package under ``root``."""
    import subprocess
    import sys

    code = ("from pipeline import graph; "
            "print(graph.partition_version(), graph.output_version(graph.default_tables()))")
    out = subprocess.run([sys.executable, "-c", code], cwd=root, env={"PYTHONPATH": str(root), "PATH": ""},
                         capture_output=True, text=True, check=True)
    return tuple(out.stdout.split())  # type: ignore[return-value]


def test_code_versions_follow_the_writers_constants(tmp_path):
    """A column list of the partition writer or a line of the trial pipeline changed:
    the partition and output versions change, so existing files are rewritten."""
    import shutil
    from pathlib import Path

    import pipeline

    src = Path(pipeline.__file__).resolve().parent
    shutil.copytree(src, tmp_path / "pipeline", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(src.parent / "schemas", tmp_path / "schemas")
    before = _versions(tmp_path)
    cohort = tmp_path / "pipeline" / "cohort.py"
    text = cohort.read_text(encoding="utf-8")
    assert '"max_deg",' in text
    cohort.write_text(text.replace('"max_deg",', "", 1), encoding="utf-8")
    after_cohort = _versions(tmp_path)
    assert after_cohort[0] != before[0] and after_cohort[1] == before[1]
    tp = tmp_path / "pipeline" / "trial_pipeline.py"
    tp.write_text(tp.read_text(encoding="utf-8") + "\n_UNUSED = 1\n", encoding="utf-8")
    after_tp = _versions(tmp_path)
    assert after_tp[1] != after_cohort[1]
