"""Output tables: Arrow schemas from ``schemas/tables/*.json``, validation, atomic Parquet I/O.

Every table the pipeline writes has one schema file in ``schemas/tables/<name>.json`` (the one
place where columns, types, units and meanings are defined). :func:`conform` checks a table
against it (missing or extra columns, types, nulls) and casts it to the exact schema, so that
every partition of a dataset has the same schema and DuckDB/pandas read them as one.

Files are written atomically: to a temporary file in the same folder, then renamed over the
target, so a reader (or a killed process) never sees half a file. Against power loss, single
files are fsynced before the rename (``durable=True``); the per-trial tables of a run are not,
one at a time: the runner calls :func:`sync_filesystem` (one ``syncfs``) before it saves the
run state that lists them, so the state never names a file that is not on disk.

Examples
--------
>>> import pyarrow as pa
>>> schema = load_schema("sync")
>>> "offset_s" in schema.names
True
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import re
import tempfile
import unicodedata
from collections.abc import Iterator, Mapping
from functools import cache
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.errors import CacheError, TtpipeError, UnsafeNameError

__all__ = [
    "ID_COLUMNS",
    "TableSchemaError",
    "atomic_file",
    "atomic_write_bytes",
    "atomic_write_table",
    "dictionary_column",
    "sync_filesystem",
    "parquet_options",
    "conform",
    "load_schema",
    "read_table",
    "safe_component",
    "schema_dir",
    "schema_names",
    "table_spec",
]

#: Columns that start every trial-level table.
ID_COLUMNS = ("participant", "session", "trial", "sprint", "side")

_TYPES: dict[str, pa.DataType] = {
    "string": pa.string(),
    "bool": pa.bool_(),
    "int8": pa.int8(),
    "int16": pa.int16(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float64": pa.float64(),
    "list<string>": pa.list_(pa.string()),
}


class TableSchemaError(TtpipeError):
    """A table does not match its schema in ``schemas/tables``."""

    def __init__(self, table: str, problem: str) -> None:
        self.table = table
        self.problem = problem
        super().__init__(f"table {table}: {problem}")


def schema_dir() -> Path:
    """The ``schemas/`` folder: in a source checkout, or packaged as ``pipeline/_schemas``."""
    here = Path(__file__).resolve()
    for candidate in (here.parents[2] / "schemas", here.parents[1] / "_schemas"):
        if (candidate / "tables").is_dir():
            return candidate
    raise TtpipeError("schemas/ not found beside the package (broken installation)")


@cache
def table_spec(name: str) -> dict[str, Any]:
    """The parsed JSON specification of table ``name``."""
    if not re.fullmatch(r"[a-z_]+", name):
        raise TableSchemaError(name, "invalid table name")
    path = schema_dir() / "tables" / f"{name}.json"
    try:
        spec = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TableSchemaError(name, f"no schema file {path}") from None
    for f in spec["fields"]:
        if f["type"] not in _TYPES:
            raise TableSchemaError(name, f"column {f['name']}: unknown type {f['type']!r}")
    return spec


def schema_names() -> list[str]:
    """Names of every table that has a schema file."""
    return sorted(p.stem for p in (schema_dir() / "tables").glob("*.json"))


@cache
def load_schema(name: str) -> pa.Schema:
    """The Arrow schema of table ``name`` (field descriptions and units as field metadata)."""
    spec = table_spec(name)
    fields = []
    for f in spec["fields"]:
        meta = {"description": f.get("description", "")}
        if f.get("unit"):
            meta["unit"] = f["unit"]
        fields.append(pa.field(f["name"], _TYPES[f["type"]], f.get("nullable", True), meta))
    return pa.schema(fields)


def conform(table: pa.Table, name: str) -> pa.Table:
    """Validate ``table`` against schema ``name`` and cast it to exactly that schema.

    Columns are reordered to the schema's order. A ``string`` column given dictionary-encoded
    stays so (:func:`atomic_write_table` writes it as a plain string column). Raises :class:`TableSchemaError` for a
    missing or unexpected column, an impossible cast, or nulls in a non-nullable column.
    Schema-level metadata of ``table`` is kept.
    """
    schema = load_schema(name)
    missing = [f.name for f in schema if f.name not in table.column_names]
    extra = [c for c in table.column_names if c not in schema.names]
    if missing:
        raise TableSchemaError(name, f"missing column(s) {', '.join(missing)}")
    if extra:
        raise TableSchemaError(name, f"unexpected column(s) {', '.join(extra)}")
    cols = []
    fields = []
    for f in schema:
        col = table.column(f.name)
        kept_dictionary = (
            pa.types.is_string(f.type)
            and pa.types.is_dictionary(col.type)
            and pa.types.is_string(col.type.value_type)
        )
        if kept_dictionary:
            # dictionary-encoded strings stay so (written as strings; see atomic_write_table)
            f = f.with_type(col.type)
        elif not col.type.equals(f.type):
            try:
                col = col.cast(f.type, safe=True)
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError) as exc:
                raise TableSchemaError(name, f"column {f.name}: cannot cast {col.type} to {f.type} ({exc})") from None
        if not f.nullable and col.null_count:
            raise TableSchemaError(name, f"column {f.name}: {col.null_count} null(s) in a non-nullable column")
        cols.append(col)
        fields.append(f)
    out = pa.Table.from_arrays(cols, schema=pa.schema(fields, metadata=schema.metadata))
    if table.schema.metadata:
        out = out.replace_schema_metadata(table.schema.metadata)
    return out


_UNSAFE = re.compile(r"[\x00-\x1f\x7f/\\:*?\"<>|]")
_WINDOWS_DEVICES = re.compile(r"(CON|PRN|AUX|NUL|COM[0-9]|LPT[0-9])(\..*)?", re.IGNORECASE)


def safe_component(value: str, what: str = "id", file: str = "<metadata>") -> str:
    """Validate an identifier that will become a path component (partition value, file name).

    Refuses (with :class:`UnsafeNameError`) empty names, ``.``/``..``, path separators, NUL and
    control characters, characters and device names (CON, NUL, COM1...) Windows forbids,
    leading dots or dashes, and names over 128 characters; the value is NFC-normalised. Identifiers are never silently rewritten, so two
    different participants cannot collide on one folder.

    >>> safe_component("P01")
    'P01'
    """
    s = unicodedata.normalize("NFC", str(value))
    problem = None
    if not s.strip():
        problem = "is empty"
    elif s in (".", "..") or s.startswith((".", "-")):
        problem = "must not start with '.' or '-'"
    elif _UNSAFE.search(s):
        problem = "contains a path separator, control character or reserved character"
    elif _WINDOWS_DEVICES.fullmatch(s):
        problem = "is a reserved device name on Windows"
    elif len(s) > 128:
        problem = "is longer than 128 characters"
    elif s != s.strip():
        problem = "has leading or trailing spaces"
    if problem:
        raise UnsafeNameError(file, what, f"{what} {value!r} {problem}; it cannot become a path")
    return s


def _umask_mode() -> int:
    """File mode a plain ``open()`` would give (mkstemp alone gives 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike[str], durable: bool = True) -> Iterator[BinaryIO]:
    """A binary file handle whose content appears at ``path`` only when the block succeeds.

    Writes go to a hidden temporary file in the same folder (mode as ``open`` would give,
    not mkstemp's 0600), which is renamed over ``path`` at the end and removed on any error.
    With ``durable`` the data are fsynced before the rename, so a power cut leaves either the
    old or the new file, never a torn one.

    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "x.bin"
    >>> with atomic_file(p) as fh:
    ...     _ = fh.write(b"abc")
    >>> p.read_bytes()
    b'abc'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            if durable:
                os.fsync(fh.fileno())
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def sync_filesystem(path: str | os.PathLike[str]) -> None:
    """Flush every written file of the filesystem holding ``path`` to disk (a durability barrier).

    ``syncfs(2)`` on Linux (that filesystem only); ``os.sync()`` elsewhere. One barrier costs
    about what one ``fsync`` does, instead of one per file.
    """
    global _SYNCFS
    if _SYNCFS is None:
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            _SYNCFS = libc.syncfs if hasattr(libc, "syncfs") else False
        except (OSError, AttributeError):
            _SYNCFS = False
    if _SYNCFS:
        fd = os.open(path, os.O_RDONLY)
        try:
            if _SYNCFS(fd) == 0:
                return
        finally:
            os.close(fd)
    os.sync()


_SYNCFS: Any = None


def atomic_write_bytes(
    path: str | os.PathLike[str], data: bytes | memoryview | pa.Buffer, durable: bool = True
) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_file`). Cache entries pass
    ``durable=False``: they are verified against their digest on every read."""
    with atomic_file(path, durable) as fh:
        fh.write(data)


def parquet_options(table: pa.Table, compression: str = "zstd") -> dict[str, Any]:
    """Writer options: dictionary-encode only non-float columns (noisy float64 never repeats,
    and trying costs more than the compression), zstd at level 1 (fast, ~the size of level 3
    on measurement data)."""
    opts: dict[str, Any] = {
        "compression": compression,
        "use_dictionary": [f.name for f in table.schema if not pa.types.is_floating(f.type)],
    }
    if compression == "zstd":
        opts["compression_level"] = 1
    return opts


def atomic_write_table(
    path: str | os.PathLike[str],
    table: pa.Table,
    metadata: Mapping[str, str] | None = None,
    compression: str = "zstd",
    durable: bool = True,
) -> int:
    """Write ``table`` as Parquet atomically (renamed into place; fsynced first if ``durable``);
    returns its size in bytes.

    ``metadata`` entries are added to the file's key-value metadata (e.g. provenance JSON).
    String columns may be given dictionary-encoded (``dictionary<string>``, e.g. a trial id
    repeated on every row): they are written as Parquet dictionary pages directly, without
    hashing every value, and declared as plain ``string`` in the file's Arrow schema, so every
    reader sees exactly the file a plain string column would give.
    """
    merged = dict(table.schema.metadata or {})
    if metadata:
        merged.update({k.encode(): v.encode() for k, v in metadata.items()})
    declared = pa.schema(
        [
            f.with_type(pa.string())
            if pa.types.is_dictionary(f.type) and pa.types.is_string(f.type.value_type)
            else f
            for f in table.schema
        ],
        metadata=merged or None,
    )
    sink = pa.BufferOutputStream()
    if declared.equals(table.schema, check_metadata=False):
        pq.write_table(table.replace_schema_metadata(merged or None), sink, **parquet_options(table, compression))
    else:
        # the Arrow schema readers restore types from is the declared one (as pyarrow would
        # store it for plain string columns); the pages are the dictionary columns' own
        opts = parquet_options(table, compression)
        with pq.ParquetWriter(sink, table.schema, store_schema=False, **opts) as writer:
            writer.write_table(table)
            kv = {k.decode(): v.decode() for k, v in merged.items()}
            kv["ARROW:schema"] = base64.b64encode(declared.serialize().to_pybytes()).decode()
            writer.add_key_value_metadata(kv)
    blob = sink.getvalue()
    atomic_write_bytes(path, blob, durable)
    return blob.size


def dictionary_column(value: str, n: int) -> pa.DictionaryArray:
    """``value`` repeated ``n`` times as a dictionary array (one dictionary entry, no copies).

    >>> dictionary_column("P01", 3).to_pylist()
    ['P01', 'P01', 'P01']
    """
    return pa.DictionaryArray.from_arrays(pa.array(np.zeros(n, dtype=np.int32)), pa.array([value], pa.string()))


def read_table(path: str | os.PathLike[str]) -> pa.Table:
    """Read one Parquet file; damaged files raise :class:`CacheError` naming the file."""
    try:
        return pq.read_table(path)
    except (OSError, pa.ArrowException) as exc:
        raise CacheError(f"{path}: unreadable Parquet ({exc})") from None
