"""Compare two ``ttpipe run`` output folders table by table, through DuckDB.

    python -m benchmarks.compare_outputs A B [--tol 1e-9] [--tables angles,cycles,...]

For each output table present in either folder (``runs`` excepted: manifests differ by
design), both are read as one dataset each with DuckDB (``read_parquet`` over every file,
hive partitions as columns), rows ordered by every non-float column and then every float
column, and compared: the same columns and types, the same number of rows, non-float values
equal, float values (and lists of floats) equal to ``--tol`` (absolute; NaN equal to NaN).
It prints one line per
table and exits 1 if any differs, naming the first differing column and row. Layouts (how
many files, which partitions) are not compared: only what a reader of the tables sees.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.query import TABLES as _QUERYABLE

#: Every output table but the run manifests (whose rows are timings and ids of one run).
TABLES = tuple(t for t in _QUERYABLE if t != "runs")


def _files(root: Path, table: str) -> list[str]:
    return sorted(str(p) for p in (root / table).rglob("*.parquet")
                  if not any(part.startswith(".") for part in p.relative_to(root).parts))


def _read(con, files: list[str]):  # -> pyarrow.Table
    lst = ", ".join("'" + f.replace("'", "''") + "'" for f in files)
    rel = con.sql(f"SELECT * FROM read_parquet([{lst}], hive_partitioning = true, "
                  "hive_types_autocast = false, union_by_name = true)")
    floats = [c for c, t in zip(rel.columns, rel.types, strict=True) if str(t) in ("DOUBLE", "FLOAT")]
    others = [c for c in rel.columns if c not in floats]
    order = ", ".join(f'"{c}"' for c in [*others, *floats])
    return (rel.order(order) if order else rel).to_arrow_table()


def compare_table(a: Path, b: Path, table: str, tol: float) -> tuple[str | None, int]:
    """(None if ``table`` is the same in both folders, else what differs; its rows in ``a``)."""
    problem, rows, _ = compare_table_diff(a, b, table, tol)
    return problem, rows


def compare_table_diff(a: Path, b: Path, table: str, tol: float) -> tuple[str | None, int, float]:
    """:func:`compare_table` and the largest absolute difference of the table's float values
    (0 if it has none; NaN pairs count as equal)."""
    import duckdb

    fa, fb = _files(a, table), _files(b, table)
    if not fa and not fb:
        return None, 0, 0.0
    if not fa or not fb:
        return f"present only in {a if fa else b}", 0, float("nan")
    con = duckdb.connect()
    ta, tb = _read(con, fa), _read(con, fb)
    return _differ(ta, tb, tol), ta.num_rows, _max_float_diff(ta, tb)


def _max_float_diff(ta, tb) -> float:  # (pyarrow.Table, pyarrow.Table)
    import numpy as np
    import pyarrow as pa

    if ta.column_names != tb.column_names or ta.num_rows != tb.num_rows:
        return float("nan")
    worst = 0.0
    for name in ta.column_names:
        x, y = ta.column(name).combine_chunks(), tb.column(name).combine_chunks()
        while _is_list(x.type):
            if len(x.flatten()) != len(y.flatten()):
                return float("nan")
            x, y = x.flatten(), y.flatten()
        if not pa.types.is_floating(x.type):
            continue
        u = x.to_numpy(zero_copy_only=False).astype(np.float64)
        v = y.to_numpy(zero_copy_only=False).astype(np.float64)
        both = np.isfinite(u) & np.isfinite(v)
        if both.any():
            worst = max(worst, float(np.abs(u[both] - v[both]).max()))
    return worst


def _is_list(t) -> bool:  # (pyarrow.DataType)
    import pyarrow as pa

    return pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t)


def _differ(ta, tb, tol: float) -> str | None:  # (pyarrow.Table, pyarrow.Table)
    import numpy as np
    import pyarrow as pa
    import pyarrow.compute as pc

    if ta.column_names != tb.column_names:
        return f"columns differ: {ta.column_names} vs {tb.column_names}"
    if ta.num_rows != tb.num_rows:
        return f"{ta.num_rows} rows vs {tb.num_rows}"
    for name in ta.column_names:
        x, y = ta.column(name), tb.column(name)
        if x.type != y.type:
            return f"column {name}: type {x.type} vs {y.type}"
        if _is_list(x.type) and pa.types.is_floating(x.type.value_type):
            # a list of floats (profiles' values_deg): the same lengths, values to tol
            x, y = x.combine_chunks(), y.combine_chunks()
            lx, ly = pc.list_value_length(x), pc.list_value_length(y)
            if not lx.equals(ly) or not x.is_null().equals(y.is_null()):
                return f"column {name}: list lengths or nulls differ"
            x, y = x.flatten(), y.flatten()
        if pa.types.is_floating(x.type):
            u = x.to_numpy(zero_copy_only=False).astype(np.float64)
            v = y.to_numpy(zero_copy_only=False).astype(np.float64)
            bad = ~((np.isnan(u) & np.isnan(v)) | (np.abs(u - v) <= tol))
            if bad.any():
                i = int(np.argmax(bad))
                return f"column {name}: {int(bad.sum())} value(s) differ by > {tol:g} (row {i}: {u[i]!r} vs {v[i]!r})"
        elif not x.equals(y):
            xs, ys = x.to_pylist(), y.to_pylist()
            i = next(k for k, (p, q) in enumerate(zip(xs, ys, strict=True)) if p != q)
            return f"column {name}: row {i}: {xs[i]!r} vs {ys[i]!r}"
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=Path)
    parser.add_argument("b", type=Path)
    parser.add_argument("--tol", type=float, default=1e-9, help="absolute tolerance of float columns")
    parser.add_argument("--tables", default=",".join(TABLES), help="comma-separated tables to compare")
    args = parser.parse_args(argv)
    differ = 0
    for table in args.tables.split(","):
        problem, n, worst = compare_table_diff(args.a, args.b, table, args.tol)
        rows = f" ({n:,} rows, max |diff| {worst:.2e})" if n else ""
        print(f"{table:<18} {'same' + rows if problem is None else 'DIFFERS: ' + problem}")
        differ += problem is not None
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
