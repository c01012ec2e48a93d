"""``ttpipe query OUT "SQL"``: read-only DuckDB SQL over a run's output tables."""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", help="output directory of `ttpipe run`")
    parser.add_argument(
        "sql",
        metavar="SQL",
        help="one SELECT statement; views: angles, cycles, phase_stats, participant_stats, "
        "cohort_stats, profiles, landmarks, sync, runs (those present)",
    )
    dest = parser.add_mutually_exclusive_group()
    dest.add_argument("--csv", metavar="FILE", help="write the result as CSV instead of printing")
    dest.add_argument("--parquet", metavar="FILE", help="write the result as Parquet")
    parser.add_argument(
        "--max-rows", type=int, default=50, metavar="N", help="rows printed (default 50)"
    )


def run(args: argparse.Namespace) -> int:
    import io

    import pyarrow.csv as pacsv

    from pipeline.io.tables import atomic_write_bytes, atomic_write_table
    from pipeline.query import format_table, query

    table = query(args.out, args.sql)
    if args.csv:
        buf = io.BytesIO()
        pacsv.write_csv(table, buf)
        atomic_write_bytes(args.csv, buf.getvalue())
        print(f"wrote {table.num_rows} rows to {args.csv}", file=sys.stderr)
    elif args.parquet:
        atomic_write_table(args.parquet, table)
        print(f"wrote {table.num_rows} rows to {args.parquet}", file=sys.stderr)
    else:
        print(format_table(table, args.max_rows))
    return 0
