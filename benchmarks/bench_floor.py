"""The I/O floor of a cold run: what reading the inputs and writing the tables cost alone.

    python -m benchmarks.bench_floor [--trials 40] [--duration 60] [--workdir DIR]

On the simulated cohort of :mod:`benchmarks.bench_pipeline` (first ``--trials`` trials), runs
the pipeline once (cold, one core) and then, in the same process, redoes only the
unavoidable I/O of that run on the same files, with the tables it produced held in memory:

* **digest**: SHA-256 of each input file (the content key of the cache);
* **read**: :func:`pipeline.io.mcap_read.read_trial` (read, decompress, CRC, decode);
* **outputs**: the run's output tables (``angles``, ``sync``, ``cycles``, ``phase_stats``,
  ``profiles``, ``participant_stats``: one file per participant each) written with the
  pipeline's own writer
  (:func:`pipeline.io.tables.atomic_write_table`, no fsync, as the runner does);
* **cache**: the trial's cache entries written with :meth:`pipeline.cache.Cache.put`.

It prints microseconds per marker frame of each, the floor as marker frames/s, and, beside it,
the cold run's stage computation (run manifest) and total. At the target of 250,000 marker
frames/s per core one frame may take 4.0 us in all, at the 60 s trials' target of 150,000
(``--target``) 6.7 us: the floor says how much of that the mandated inputs and outputs leave
to the computation. CPU time (``process_time``) is printed
beside wall time: on a shared machine it is the steadier figure.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from benchmarks.bench_pipeline import ensure_cohort, fresh

OUTPUTS = ("angles", "sync", "cycles", "phase_stats", "profiles", "participant_stats")


def _timed(fn: Callable[[], None]) -> tuple[float, float]:
    """(wall, cpu) seconds of one call."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=40, help="trials of the cohort to use (default 40)")
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per simulated trial")
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "ttpipe-bench")
    parser.add_argument("--repeat", type=int, default=3, help="repeats of each floor item (best kept)")
    parser.add_argument("--target", type=float, default=150_000.0,
                        help="marker frames/s per core to compare with (default 150,000: the 60 s trial target)")
    args = parser.parse_args(argv)

    import pyarrow.ipc as ipc
    import pyarrow.parquet as pq

    from pipeline import graph, runner
    from pipeline.cache import Cache, file_digest, payload_of
    from pipeline.config import Config
    from pipeline.io.mcap_read import read_trial
    from pipeline.io.tables import atomic_write_table

    # the cohort of `bench_pipeline --frames 1000000` (reused when present), first --trials
    participants = max(1, math.ceil(math.ceil(1_000_000 / (args.duration * 120.0)) / 4))
    cohort, _n, _f = ensure_cohort(args.workdir.resolve(), participants, 4, args.duration)
    files = sorted(cohort.rglob("*.mcap"))[: args.trials]
    work = fresh(args.workdir.resolve() / "bench_floor")
    inputs = work / "in"
    for f in files:
        (inputs / f.parent.name).mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, inputs / f.parent.name / f.name)

    out = work / "out"
    w0, c0 = time.perf_counter(), time.process_time()
    summary = runner.run([inputs], out, Config.load(None), jobs=1)
    cold_wall, cold_cpu = time.perf_counter() - w0, time.process_time() - c0
    if summary.failed:
        print(f"ERROR: {summary.failed} trial(s) failed: {summary.failures[:3]}")
        return 1
    frames = summary.frames
    stage_s = sum(r.seconds for o in summary.outcomes for r in o.records if r.status == "miss")

    # what the run wrote, held in memory
    tables = {name: [pq.read_table(p) for p in sorted((out / name).rglob("*.parquet"))] for name in OUTPUTS}
    entries = [
        (p.parent.name, p.stem, ipc.open_file(payload_of(p)).read_all())
        for p in sorted((out / ".cache").glob("*/*.entry"))
    ]
    sources = [str(p) for p in sorted(inputs.rglob("*.mcap"))]
    scratch = fresh(work / "scratch")

    def digest() -> None:
        for s in sources:
            file_digest(s)

    def read() -> None:
        for s in sources:
            read_trial(s)

    def write_outputs(only: str | None = None) -> None:
        for name, ts in tables.items():
            if only is None or name == only:
                for i, t in enumerate(ts):
                    atomic_write_table(scratch / name / f"{i}.parquet", t, durable=False)

    def write_cache(only: str | None = None) -> None:
        cache = Cache(scratch / "cache")
        for stage, key, t in entries:
            if only is None or stage == only:
                cache.put(stage, key, t, compress=graph.stage(stage).codec.compress)

    items = {"digest": digest, "read": read, "outputs": write_outputs, "cache": write_cache}
    parts = {  # each item's parts, printed under it
        "outputs": {f"  output {n}": (lambda n=n: write_outputs(n)) for n in OUTPUTS},
        "cache": {f"  cache {s}": (lambda s=s: write_cache(s)) for s in sorted({e[0] for e in entries})},
    }
    best: dict[str, tuple[float, float]] = {}
    for name, fn in items.items():
        runs = [_timed(fn) for _ in range(args.repeat)]
        best[name] = (min(r[0] for r in runs), min(r[1] for r in runs))

    detail = {
        item: {name: min(_timed(fn) for _ in range(args.repeat)) for name, fn in fns.items()}
        for item, fns in parts.items()
    }
    us = 1e6 / frames
    print(f"cohort: {len(sources)} trials, {frames:,} marker frames ({cohort})")
    print(f"{'item':<24} {'wall us/frame':>14} {'cpu us/frame':>13}")
    for name, (w, c) in best.items():
        print(f"{name:<24} {w * us:>14.2f} {c * us:>13.2f}")
        for part, (pw, pc) in detail.get(name, {}).items():
            print(f"{part:<24} {pw * us:>14.2f} {pc * us:>13.2f}")
    floor_w = sum(w for w, _ in best.values())
    floor_c = sum(c for _, c in best.values())
    print(f"{'floor (sum)':<24} {floor_w * us:>14.2f} {floor_c * us:>13.2f}   "
          f"= {frames / floor_w:,.0f} marker frames/s (wall)")
    budget = 1e6 / args.target
    print(f"target {args.target:,.0f} frames/s = {budget:.2f} us/frame: the floor uses "
          f"{100 * floor_c * us / budget:.0f} % (cpu), leaving {budget - floor_c * us:.2f} us/frame "
          "for every stage's computation")
    print(f"cold run: {cold_wall * us:.2f} us/frame wall ({cold_cpu * us:.2f} cpu) = "
          f"{frames / cold_wall:,.0f} frames/s; of which stage computation {stage_s * us:.2f} us/frame "
          "(manifest, includes the read)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
