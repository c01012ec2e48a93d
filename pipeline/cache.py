"""Content-addressed cache of stage results (Arrow IPC files, LZ4-compressed; never pickle).

A stage's key is the SHA-256 of its name, its version, its canonical parameters and the keys of
its inputs (for ``load``: the MCAP file's content digest). Same inputs and parameters, same
key: the stored table is reused. Entries are written atomically (temp file + rename) and carry a
sidecar with their length and SHA-256; an entry whose bytes do not match its sidecar (damaged
or tampered with) is discarded and recomputed.

Layout::

    CACHE/<stage>/<key[:2]>/<key>.arrow
    CACHE/<stage>/<key[:2]>/<key>.json      {"size": ..., "sha256": ..., "stage": ..., "format": ...}

Entries are Arrow IPC files (the Feather V2 format: ``pyarrow.ipc.open_file``,
``pyarrow.feather.read_table``, DuckDB's arrow extension read them) with LZ4-compressed buffers:
writing one is little more than a copy and reading it back is zero-copy apart from the LZ4,
several times cheaper than Parquet for these intermediate, read-once tables (measured in
``benchmarks/README.md``). Entries of earlier versions (``<key>.parquet``) are never read; ``gc``
removes them.
    CACHE/digests.json                      input-file digests by (path, size, mtime, inode)

Examples
--------
>>> key = stage_key("sync", "1", {"method": "recorder"}, ["abc"])
>>> len(key), key == stage_key("sync", "1", {"method": "recorder"}, ["abc"])
(64, True)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.ipc as ipc

from pipeline.errors import CacheError
from pipeline.io.tables import atomic_write_bytes

__all__ = ["Cache", "CacheStats", "DigestMemo", "canonical", "file_digest", "stage_key"]

_CHUNK = 1 << 20
#: Data file suffix and format of an entry; the format is recorded in its sidecar.
ENTRY_SUFFIX = ".arrow"
ENTRY_FORMAT = "arrow-ipc-lz4"
_LEGACY_SUFFIXES = (".parquet",)
_IPC_OPTIONS = ipc.IpcWriteOptions(compression="lz4")


def canonical(value: Any) -> Any:
    """A JSON-stable form of parameters: dataclasses to dicts, tuples to lists, floats by repr."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: canonical(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): canonical(v) for k, v in sorted(value.items(), key=lambda kv: str(kv[0]))}
    if isinstance(value, (list, tuple)):
        return [canonical(v) for v in value]
    if isinstance(value, float):
        return repr(value) if not math.isfinite(value) else float(repr(value))
    if value is None or isinstance(value, (bool, int, str)):
        return value
    return str(value)


def stage_key(stage: str, version: str, params: Any, inputs: Sequence[str]) -> str:
    """SHA-256 hex key of a stage run."""
    blob = json.dumps(
        {"stage": stage, "version": version, "params": canonical(params), "inputs": list(inputs)},
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def file_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a file's content (streamed)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(_CHUNK):
            h.update(block)
    return h.hexdigest()


class DigestMemo:
    """Input digests remembered by (absolute path, size, mtime_ns, inode), like git's index.

    A nightly re-run then stats each file instead of re-reading it; ``rehash=True`` ignores the
    memo. The memo is a JSON file written atomically.
    """

    def __init__(self, path: str | os.PathLike[str], rehash: bool = False) -> None:
        self.path = Path(path)
        self._data: dict[str, dict[str, Any]] = {}
        self._dirty = False
        if not rehash and self.path.is_file():
            try:
                data = json.loads(self.path.read_text(encoding="utf-8"))
                if isinstance(data, dict):
                    self._data = data
            except (OSError, ValueError):
                self._data = {}

    @staticmethod
    def signature(file: str | os.PathLike[str]) -> tuple[str, list[int]]:
        """(absolute path, [size, mtime_ns, inode]) of ``file`` (raises OSError)."""
        p = Path(file).resolve()
        st = p.stat()
        return str(p), [st.st_size, st.st_mtime_ns, st.st_ino]

    def unknown(self, files: Iterable[str | os.PathLike[str]]) -> list[tuple[str, str, list[int]]]:
        """(file, absolute path, signature) of the files whose digest is not remembered for
        their current signature (to hash, e.g. in parallel; unreadable files are left out)."""
        todo = []
        for f in files:
            try:
                key, sig = self.signature(f)
            except OSError:
                continue
            if self._remembered(key, sig) is None:
                todo.append((str(f), key, sig))
        return todo

    def _remembered(self, key: str, sig: list[int]) -> str | None:
        rec = self._data.get(key)
        if rec is not None and rec.get("sig") == sig and isinstance(rec.get("sha256"), str):
            return rec["sha256"]
        return None

    def remember(self, key: str, sig: list[int], sha256: str) -> None:
        """Record a digest computed elsewhere for the signature taken before hashing."""
        self._data[key] = {"sig": list(sig), "sha256": sha256}
        self._dirty = True

    def digest(self, file: str | os.PathLike[str]) -> str:
        key, sig = self.signature(file)
        known = self._remembered(key, sig)
        if known is not None:
            return known
        d = file_digest(key)
        self.remember(key, sig, d)
        return d

    def save(self) -> None:
        if self._dirty:
            blob = json.dumps(self._data, sort_keys=True).encode()
            atomic_write_bytes(self.path, blob)
            self._dirty = False


@dataclass(frozen=True)
class CacheStats:
    """Entries and bytes per stage."""

    entries: Mapping[str, int]
    bytes: Mapping[str, int]

    @property
    def total_entries(self) -> int:
        return sum(self.entries.values())

    @property
    def total_bytes(self) -> int:
        return sum(self.bytes.values())


class Cache:
    """A folder of verified Arrow IPC entries addressed by stage and key."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)

    def _paths(self, stage: str, key: str) -> tuple[Path, Path]:
        if not key.isalnum() or not stage.replace("_", "").isalnum():
            raise CacheError(f"invalid cache address {stage}/{key}")
        d = self.root / stage / key[:2]
        return d / f"{key}{ENTRY_SUFFIX}", d / f"{key}.json"

    def has(self, stage: str, key: str) -> bool:
        data, side = self._paths(stage, key)
        return data.is_file() and side.is_file()

    def get(self, stage: str, key: str) -> pa.Table | None:
        """The stored table, or None if absent or damaged (a damaged entry is removed)."""
        data, side = self._paths(stage, key)
        try:
            meta = json.loads(side.read_text(encoding="utf-8"))
            blob = data.read_bytes()
        except (OSError, ValueError):
            return None
        if (
            not isinstance(meta, dict)
            or meta.get("format") != ENTRY_FORMAT
            or meta.get("size") != len(blob)
            or meta.get("sha256") != hashlib.sha256(blob).hexdigest()
        ):
            self.discard(stage, key)
            return None
        try:
            table = ipc.open_file(pa.py_buffer(blob)).read_all()
        except (OSError, pa.ArrowException):
            self.discard(stage, key)
            return None
        try:
            os.utime(side)  # last use, for gc
        except OSError:
            pass
        return table

    def put(self, stage: str, key: str, table: pa.Table) -> None:
        """Store ``table`` under (stage, key): the data file first, then its sidecar."""
        data, side = self._paths(stage, key)
        sink = pa.BufferOutputStream()
        with ipc.new_file(sink, table.schema, options=_IPC_OPTIONS) as writer:
            writer.write_table(table)
        blob = sink.getvalue()
        # no fsync: a torn entry fails its digest check and is recomputed
        atomic_write_bytes(data, blob, durable=False)
        meta = {
            "size": blob.size,
            "sha256": hashlib.sha256(blob).hexdigest(),
            "stage": stage,
            "format": ENTRY_FORMAT,
        }
        atomic_write_bytes(side, json.dumps(meta, sort_keys=True).encode(), durable=False)

    def discard(self, stage: str, key: str) -> None:
        data, side = self._paths(stage, key)
        for p in (data, side, *(data.with_suffix(s) for s in _LEGACY_SUFFIXES)):
            p.unlink(missing_ok=True)

    def entries(self) -> Iterable[tuple[str, str, Path]]:
        """(stage, key, sidecar path) of every entry."""
        if not self.root.is_dir():
            return
        for stage_dir in sorted(p for p in self.root.iterdir() if p.is_dir()):
            for side in sorted(stage_dir.glob("*/*.json")):
                yield stage_dir.name, side.stem, side

    def stats(self) -> CacheStats:
        entries: dict[str, int] = {}
        sizes: dict[str, int] = {}
        for stage, _key, side in self.entries():
            data = side.with_suffix(ENTRY_SUFFIX)
            if not data.is_file():
                data = next((d for s in _LEGACY_SUFFIXES if (d := side.with_suffix(s)).is_file()), data)
            entries[stage] = entries.get(stage, 0) + 1
            try:
                sizes[stage] = sizes.get(stage, 0) + data.stat().st_size + side.stat().st_size
            except OSError:
                pass
        return CacheStats(entries, sizes)

    def gc(self, live: set[str], keep_days: float = 0.0, now: float | None = None) -> int:
        """Remove entries whose key is not in ``live`` and unused for ``keep_days``.

        Returns the number of entries removed. Orphan temp files are removed too.
        """
        now = time.time() if now is None else now
        removed = 0
        for stage, key, side in list(self.entries()):
            if key in live:
                continue
            try:
                age_days = (now - side.stat().st_mtime) / 86400.0
            except OSError:
                continue
            if age_days >= keep_days:
                self.discard(stage, key)
                removed += 1
        if self.root.is_dir():
            for tmp in self.root.glob("*/*/.*.tmp"):
                tmp.unlink(missing_ok=True)
        return removed
