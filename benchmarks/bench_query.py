"""A DuckDB ``GROUP BY`` over ``angles/`` of 1,000 trials: one file per participant vs one file.

    python -m benchmarks.bench_query [--copies 10] [--repeat 7] [--workdir DIR]

The rows are real pipeline output: the ``angles`` table of ``ttpipe run`` on the short cohort
of :mod:`benchmarks.bench_runs` (25 participants x 4 trials of 4 s; run once, reused), each
trial repeated ``--copies`` times under new trial ids (1,000 trials, 40 per participant).
They are written three ways, each with the pipeline's own Parquet writer
(:class:`pipeline.io.tables.ParquetStream`, the runner's settings):

* **partitions**: the layout of a run, ``angles/participant=<id>/angles.parquet`` (25 files);
* **one file**: every row in one file (the reference of the target: within 2x);
* **per trial**: one file per trial (1,000 files), the layout before partitions, for context.

The query (a participant's push/recovery statistics of included frames) runs ``--repeat``
times on each through ``read_parquet(..., hive_partitioning = true)``; the best time of each is
printed with the ratios. DuckDB runs on one thread (``SET threads = 1``): steadier on a shared
machine, and the layout, not the parallelism, is what is compared.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

QUERY = """
SELECT participant, phase, method, count(*) AS frames, avg(internal_rotation_deg) AS mean_ir_deg,
       min(elevation_deg) AS min_elev_deg, max(elevation_deg) AS max_elev_deg
FROM read_parquet({files}, hive_partitioning = true, hive_types_autocast = false)
WHERE included GROUP BY ALL ORDER BY ALL
"""


def _layouts(source: Path, root: Path, copies: int) -> dict[str, str]:
    """Write the three layouts under ``root``; returns each one's read_parquet file glob."""
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    from pipeline.io.tables import ParquetStream, dictionary_column

    shutil.rmtree(root, ignore_errors=True)
    one = ParquetStream(root / "one" / "angles.parquet", durable=False)
    n = 0
    for f in sorted((source / "angles").glob("participant=*/angles.parquet")):
        participant = f.parent.name.split("=", 1)[1]
        table = pq.read_table(f, read_dictionary=["session", "trial", "side"])
        part = ParquetStream(root / "partitions" / "angles" / f.parent.name / "angles.parquet", durable=False)
        trials = pc.unique(table.column("trial").combine_chunks().dictionary_decode()).to_pylist()
        for k in range(copies):
            for trial in trials:
                rows = table.filter(pc.equal(table.column("trial").combine_chunks().dictionary_decode(), trial))
                tid = f"{trial}-copy{k}"
                rows = rows.set_column(rows.schema.get_field_index("trial"), "trial",
                                       dictionary_column(tid, rows.num_rows))
                part.write(rows)
                per = ParquetStream(root / "per_trial" / "angles" / f.parent.name / f"{tid}.parquet", durable=False)
                per.write(rows)
                per.close()
                one.write(rows.add_column(0, "participant", dictionary_column(participant, rows.num_rows)))
                n += 1
        part.close()
    one.close()
    print(f"{n} trials written three ways under {root}")
    return {
        "partitions": str(root / "partitions" / "angles" / "*" / "*.parquet"),
        "one file": str(root / "one" / "angles.parquet"),
        "per trial": str(root / "per_trial" / "angles" / "*" / "*.parquet"),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--copies", type=int, default=10, help="times each of the 100 trials is repeated")
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "ttpipe-bench-runs")
    args = parser.parse_args(argv)

    import duckdb

    from benchmarks.bench_runs import ROOT, _ttpipe, ensure_cohort

    workdir = args.workdir.resolve()
    cohort = ensure_cohort(workdir, "short")
    source = workdir / "out-query-source"
    if not (source / "cohort_stats" / "cohort_stats.parquet").is_file():
        _ttpipe(["run", str(cohort), "--out", str(source), "--jobs", "1", "-q"], ROOT)
    globs = _layouts(source, workdir / "query-layouts", args.copies)
    best: dict[str, float] = {}
    results = {}
    for _ in range(args.repeat):
        for name, glob in globs.items():
            # a fresh connection per query: no cached file metadata from the previous repeat
            con = duckdb.connect()
            con.execute("SET threads = 1")
            t0 = time.perf_counter()
            rows = con.sql(QUERY.format(files=f"'{glob}'")).fetchall()
            dt = time.perf_counter() - t0
            best[name] = min(best.get(name, dt), dt)
            results[name] = rows

    def close(x: object, y: object) -> bool:  # sums in another order differ in the last bits
        if isinstance(x, float) and isinstance(y, float):
            return (math.isnan(x) and math.isnan(y)) or math.isclose(x, y, rel_tol=1e-12, abs_tol=1e-9)
        return x == y

    def same(a: list[tuple], b: list[tuple]) -> bool:
        return len(a) == len(b) and all(all(close(x, y) for x, y in zip(r, q, strict=True))
                                        for r, q in zip(a, b, strict=True))

    assert same(results["partitions"], results["one file"]) and same(results["per trial"], results["one file"]), \
        "the layouts disagree"
    files = {name: len(list(Path(g).parent.parent.glob("*/*.parquet"))) if "*" in g else 1
             for name, g in globs.items()}
    print(f"{'layout':<12} {'files':>6} {'best s':>9} {'/ one file':>11}")
    for name, t in best.items():
        print(f"{name:<12} {files[name]:>6} {t:>9.4f} {t / best['one file']:>10.2f}x")
    print(f"({len(results['one file'])} result rows; DuckDB {duckdb.__version__}, one thread)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
