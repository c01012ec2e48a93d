"""The content-addressed stage cache: keys, verified entries, tampering, gc, digest memo."""

from __future__ import annotations

import os
import time

import pyarrow as pa

from pipeline.cache import Cache, DigestMemo, file_digest, stage_key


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
    data = next(tmp_path.glob("angles/*/*.arrow"))
    blob = bytearray(data.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    data.write_bytes(bytes(blob))
    assert cache.get("angles", key) is None
    assert not cache.has("angles", key)  # removed, so it will be recomputed


def test_truncated_entry_is_detected(tmp_path):
    cache = Cache(tmp_path)
    key = "d" * 64
    cache.put("angles", key, _table())
    data = next(tmp_path.glob("angles/*/*.arrow"))
    data.write_bytes(data.read_bytes()[:-10])
    assert cache.get("angles", key) is None


def test_gc_keeps_live_and_recent_entries(tmp_path):
    cache = Cache(tmp_path)
    for k in ("1" * 64, "2" * 64, "3" * 64):
        cache.put("frames", k, _table())
    old = time.time() - 30 * 86400
    for side in tmp_path.glob("frames/*/*.json"):
        if side.stem != "3" * 64:
            os.utime(side, (old, old))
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


def test_entries_are_arrow_ipc_readable_by_pyarrow(tmp_path):
    # an entry is a plain Arrow IPC (Feather V2) file: any Arrow reader opens it
    import pyarrow.feather as feather

    cache = Cache(tmp_path)
    cache.put("sync", "e" * 64, _table())
    data = next(tmp_path.glob("sync/*/*.arrow"))
    assert feather.read_table(data).equals(_table())


def test_legacy_parquet_entry_is_a_miss_and_gc_removes_it(tmp_path):
    import pyarrow.parquet as pq

    cache = Cache(tmp_path)
    key = "f" * 64
    folder = tmp_path / "frames" / key[:2]
    folder.mkdir(parents=True)
    pq.write_table(_table(), folder / f"{key}.parquet")
    (folder / f"{key}.json").write_text('{"size": 1, "sha256": "x", "stage": "frames"}')
    assert cache.get("frames", key) is None  # an older format is never read
    assert cache.gc(set(), keep_days=0) == 1
    assert not any(folder.iterdir())
