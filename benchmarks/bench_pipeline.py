"""Throughput of the whole pipeline on one core: per stage, end to end, warm re-run, memory.

    python -m benchmarks.bench_pipeline [--frames 1000000] [--duration 60] [--workdir DIR]
                                        [--profile 25]

Simulates (once; reused from ``--workdir`` when present) a cohort of at least ``--frames``
marker frames made of ``--duration``-second trials, then runs ``ttpipe run`` logic with
``jobs=1`` in a fresh subprocess and prints:

* the marker frames/s of each stage of the cold run, from the run manifest's per-stage
  seconds (``OUT/runs/*.parquet``), of the cohort reduction (timed by wrapping
  participant statistics, representative cycles and cohort table in the subprocess) and of the rest (output tables,
  executor, bookkeeping);
* the cold end-to-end marker frames/s (target >= 250,000 on one core);
* the warm re-run time as a fraction of the cold run (target <= 2 %);
* the peak resident memory of the cold run (``ru_maxrss`` of the subprocess);
* with ``--profile N``: a third, cProfile'd cold run and its top N functions by own time
  and by cumulative time (pipeline code only for the latter).

Times are those of :func:`pipeline.runner.run` (the configuration is loaded before, as
``ttpipe run`` does); the process wall time including interpreter start is printed beside.

The helpers here (:func:`ensure_cohort`, :func:`run_child`) are shared with
:mod:`benchmarks.cohort`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULT_TAG = "BENCH_RESULT "
TARGET_FPS = 250_000


# ------------------------------------------------------------------------------ cohort
def _simulate_part(out_dir: str, names: list[str], sprints: int, seed: int, duration_s: float) -> int:
    """Simulate the trials of some participants; returns their marker frame count."""
    from pipeline.simulate import simulate_cohort

    frames = 0

    def count(_mcap: Path, _truth: Path, sim: Any) -> None:
        nonlocal frames
        frames += sim.trial.markers.n_frames

    simulate_cohort(out_dir, participants=names, sprints=sprints, seed=seed,
                    duration_s=duration_s, progress=count)
    return frames


def ensure_cohort(
    workdir: Path, participants: int, sprints: int, duration_s: float, seed: int = 0,
    jobs: int | None = None,
) -> tuple[Path, int, int]:
    """The simulated cohort under ``workdir`` (made once, in parallel; reused if complete).

    Returns (folder, number of trials, number of marker frames).
    """
    name = f"cohort-p{participants}-s{sprints}-d{duration_s:g}-seed{seed}"
    folder = workdir / name
    done = folder / "cohort.json"
    if done.is_file():
        info = json.loads(done.read_text(encoding="utf-8"))
        if len(list(folder.rglob("*.mcap"))) == info["trials"]:
            return folder, int(info["trials"]), int(info["frames"])
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    names = [f"P{i:02d}" for i in range(1, participants + 1)]
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(names)))
    chunks = [names[i::jobs] for i in range(jobs)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
        frames = sum(pool.map(_simulate_part, [str(folder)] * jobs, chunks, [sprints] * jobs,
                              [seed] * jobs, [duration_s] * jobs))
    trials = participants * sprints
    done.write_text(json.dumps({"trials": trials, "frames": frames}), encoding="utf-8")
    print(f"simulated {trials} trials ({frames:,} marker frames) into {folder} "
          f"in {time.perf_counter() - t0:.0f} s", flush=True)
    return folder, trials, frames


# ------------------------------------------------------------------------------ child run
def _child(spec: dict[str, Any]) -> None:
    """Run the pipeline once (in this fresh process) and print one JSON result line."""
    import resource

    from pipeline import graph, runner
    from pipeline.config import Config

    config = Config.load(spec.get("config"))
    kwargs = dict(
        jobs=spec.get("jobs", 1), executor=spec.get("executor", "local"),
        dask_workers=spec.get("dask_workers"), cache_dir=spec.get("cache_dir"),
    )
    # instrumentation: time the reductions (participant statistics, representative cycles,
    # cohort table: the runner and the partition writer call them through the module)
    import pipeline.cohort

    reduce_seconds = [0.0]

    def timed(fn: Any) -> Any:
        def wrapper(*a: Any, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                reduce_seconds[0] += time.perf_counter() - t0
        return wrapper

    for name in ("_participant_stats", "_marked_profiles", "cohort_table"):
        setattr(pipeline.cohort, name, timed(getattr(pipeline.cohort, name)))
    profiler = None
    if spec.get("profile"):
        import cProfile

        profiler = cProfile.Profile()
        profiler.enable()
    summary = runner.run(spec["inputs"], spec["out"], config, **kwargs)
    if profiler is not None:
        profiler.disable()
        _print_profile(profiler, int(spec["profile"]))
    import pyarrow.parquet as pq

    m = pq.read_table(summary.manifest, columns=["stage", "status", "seconds"]).to_pydict()
    stages: dict[str, float] = {}
    for stage, status, sec in zip(m["stage"], m["status"], m["seconds"], strict=True):
        if status == "miss":
            stages[stage] = stages.get(stage, 0.0) + sec
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = {
        "seconds": summary.seconds, "frames": summary.frames, "trials": summary.trials,
        "ok": summary.ok, "failed": summary.failed, "unchanged": summary.unchanged,
        "hits": summary.hits, "misses": summary.misses, "stages": stages,
        "reduce_seconds": reduce_seconds[0],
        "versions": {st.name: graph.stage_version(st.name) for st in graph.STAGES},
        "failures": summary.failures[:3],
        "maxrss_self_kib": me.ru_maxrss, "maxrss_children_kib": kids.ru_maxrss,
    }
    print(RESULT_TAG + json.dumps(result), flush=True)


def _print_profile(profiler: Any, top: int) -> None:
    import io
    import pstats

    for order, restrict in (("tottime", ()), ("cumulative", ("pipeline/",))):
        buf = io.StringIO()
        st = pstats.Stats(profiler, stream=buf)
        st.strip_dirs() if not restrict else None
        st.sort_stats(order).print_stats(*restrict, top)
        text = buf.getvalue()
        start = text.find("   ncalls")
        print(f"--- cProfile: top {top} by {order}" + (" (pipeline code)" if restrict else ""))
        print(text[start:].rstrip() if start >= 0 else text.rstrip())


def run_child(spec: dict[str, Any], *, echo: bool = False) -> dict[str, Any]:
    """Run :func:`_child` in a fresh interpreter; return its result plus its wall time."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks.bench_pipeline", "--child", json.dumps(spec)],
        cwd=ROOT, capture_output=True, text=True, check=False,
    )
    wall = time.perf_counter() - t0
    lines = proc.stdout.splitlines()
    found = [ln for ln in lines if ln.startswith(RESULT_TAG)]
    if proc.returncode != 0 or not found:
        sys.stderr.write(proc.stdout[-4000:] + proc.stderr[-4000:])
        raise SystemExit(f"benchmark run failed (exit {proc.returncode}): {spec}")
    if echo:
        print("\n".join(ln for ln in lines if not ln.startswith(RESULT_TAG)))
    result = json.loads(found[-1][len(RESULT_TAG):])
    result["wall"] = wall
    if result["failed"]:
        print(f"WARNING: {result['failed']} trial(s) failed: {result['failures']}")
    return result


def same_code(*results: dict[str, Any]) -> bool:
    """False (with a message) if the stage code changed between runs (a shared work tree)."""
    if all(r["versions"] == results[0]["versions"] for r in results):
        return True
    print("ERROR: the stage code changed between the runs (stage versions differ), so the "
          "cache keys changed too; re-run the benchmark on a quiet work tree")
    return False


def fresh(path: Path) -> Path:
    """An empty folder at ``path`` (removed first if present)."""
    shutil.rmtree(path, ignore_errors=True)
    path.mkdir(parents=True)
    return path


def mib(kib: int) -> float:
    return kib / 1024.0


# ------------------------------------------------------------------------------ main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000, help="at least this many marker frames (default 1e6)")
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per simulated trial (default 60)")
    parser.add_argument("--sprints", type=int, default=4, help="trials per participant (default 4)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "ttpipe-bench",
                        help="cohort and run folders (cohort reused when present)")
    parser.add_argument("--profile", type=int, default=0, metavar="N",
                        help="also run a cProfile'd cold run and print its top N functions")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child(json.loads(args.child))
        return 0

    per_trial = args.duration * 120.0
    trials = max(1, math.ceil(args.frames / per_trial))
    participants = max(1, math.ceil(trials / args.sprints))
    workdir = args.workdir.resolve()
    cohort, n_trials, n_frames = ensure_cohort(workdir, participants, args.sprints, args.duration, args.seed)
    print(f"cohort: {n_trials} trials x {args.duration:g} s = {n_frames:,} marker frames ({cohort})")
    if n_frames < args.frames:
        print(f"NOTE: {n_frames:,} < {args.frames:,} frames requested")

    out = fresh(workdir / "bench_pipeline" / "out")
    cold = run_child({"inputs": [str(cohort)], "out": str(out), "jobs": 1})
    warm = run_child({"inputs": [str(cohort)], "out": str(out), "jobs": 1})
    if not same_code(cold, warm):
        return 1
    assert warm["misses"] == 0 and warm["unchanged"] == n_trials, warm
    frames = cold["frames"]
    print(f"cold run, jobs=1: {cold['seconds']:.1f} s for {frames:,} frames, "
          f"{cold['misses']} stages computed, {cold['failed']} failed")
    staged = 0.0
    for stage in ("load", "sync", "landmarks", "frames", "angles", "phases", "trial_stats"):
        sec = cold["stages"].get(stage, 0.0)
        staged += sec
        print(f"  stage {stage:<12} {sec:8.2f} s  {frames / sec if sec else math.inf:>12,.0f} frames/s")
    red = cold["reduce_seconds"]
    other = cold["seconds"] - staged - red
    print(f"  cohort reduction   {red:8.2f} s  {frames / red if red else math.inf:>12,.0f} frames/s"
          "  (participant stats, representative cycles, cohort stats)")
    print(f"  rest               {other:8.2f} s  {frames / other if other > 0 else math.inf:>12,.0f} frames/s"
          "  (output tables, executor, bookkeeping)")
    fps = frames / cold["seconds"]
    print(f"end to end, 1 core: {fps:,.0f} marker frames/s  (target >= {TARGET_FPS:,}: "
          f"{'met' if fps >= TARGET_FPS else 'NOT met'})")
    frac = warm["seconds"] / cold["seconds"]
    print(f"warm re-run: {warm['seconds']:.3f} s = {100 * frac:.2f} % of cold  (target <= 2 %: "
          f"{'met' if frac <= 0.02 else 'NOT met'}); process wall {warm['wall']:.2f} s "
          f"= {100 * warm['wall'] / cold['wall']:.2f} % of cold's {cold['wall']:.1f} s")
    print(f"peak resident memory, cold run: {mib(cold['maxrss_self_kib']):.0f} MiB")
    if args.profile:
        pout = fresh(workdir / "bench_pipeline" / "profiled")
        prof = run_child({"inputs": [str(cohort)], "out": str(pout), "jobs": 1, "profile": args.profile},
                         echo=True)
        print(f"profiled cold run: {prof['seconds']:.1f} s (profiler overhead included)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
