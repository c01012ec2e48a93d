"""Cohort-scale figures of ``ttpipe run``: cores, cache, incremental runs, memory, Dask.

    python -m benchmarks.cohort --participants 50 --sprints 4 --duration 60 [--workdir DIR]
                                [--jobs N] [--dask-workers 2] [--min-frames 5000000 --scale]

Simulates the cohort once into ``--workdir`` (in parallel; reused when present), links its
files into an input folder, and runs the pipeline in fresh subprocesses (each cold run on a
fresh OUT and cache). Prints one line per figure:

* cold run end to end, marker frames/s, with 1 worker (inline) and with ``--jobs`` workers
  (default: all cores), and the parallel speed-up (targets >= 250,000 frames/s per core,
  speed-up >= 1.7 with 2 workers);
* warm re-run (nothing changed) as a fraction of the cold run with ``--jobs`` workers
  (target <= 2 %);
* one trial changed (re-simulated with another seed, same path) as a fraction of that cold
  run (target <= 3 %);
* peak resident memory: the largest ``ru_maxrss`` of a run's main process and of its worker
  processes (target < 1 GiB);
* the same cold run on a Dask ``LocalCluster`` of ``--dask-workers`` workers, as a ratio to
  the local process pool with as many workers (target <= 1.3).

The cohort should hold at least ``--min-frames`` marker frames (default 5 million); when it
does not, the script says so, and ``--scale`` lengthens the trials to reach it.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.bench_pipeline import ensure_cohort, fresh, mib, run_child, same_code

TARGETS = {"fps_per_core": 250_000, "speedup_2": 1.7, "warm": 0.02, "changed": 0.03,
           "memory_mib": 1024.0, "dask": 1.3}


def link_tree(src: Path, dst: Path) -> Path:
    """``dst`` mirrors the MCAP files of ``src`` as hard links (copies if linking fails)."""
    fresh(dst)
    for f in sorted(src.rglob("*.mcap")):
        target = dst / f.relative_to(src)
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.link(f, target)
        except OSError:
            shutil.copy2(f, target)
    return dst


def change_one_trial(inputs: Path, seed: int, duration_s: float) -> Path:
    """Replace the first trial's file with a re-simulation of it under another seed."""
    from pipeline.io import write_trial
    from pipeline.simulate import simulate_trial

    path = sorted(inputs.rglob("*.mcap"))[0]
    participant, sprint = path.stem.split("_sprint")
    sim = simulate_trial(participant, int(sprint), "right" if int(sprint) % 2 else "left",
                         seed + 1000, duration_s)
    tmp = path.with_name(f".{path.name}.new")
    write_trial(tmp, sim.trial)
    os.replace(tmp, path)  # a new inode: the hard-linked original is untouched
    return path


def verdict(ok: bool) -> str:
    return "met" if ok else "NOT met"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--participants", type=int, default=50)
    parser.add_argument("--sprints", type=int, default=4)
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per trial (default 60)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "ttpipe-bench",
                        help="cohort (reused when present) and run folders")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="workers of the parallel runs (default: all cores)")
    parser.add_argument("--dask-workers", type=int, default=2)
    parser.add_argument("--min-frames", type=int, default=5_000_000)
    parser.add_argument("--scale", action="store_true", help="lengthen trials to reach --min-frames")
    parser.add_argument("--keep", action="store_true", help="keep the run folders")
    args = parser.parse_args(argv)
    t_start = time.perf_counter()

    duration = args.duration
    planned = args.participants * args.sprints * duration * 120.0
    if planned < args.min_frames:
        print(f"NOTE: --participants {args.participants} --sprints {args.sprints} --duration "
              f"{duration:g} gives ~{planned:,.0f} < {args.min_frames:,} marker frames"
              + ("; scaling the trial duration" if args.scale else " (use --scale to lengthen trials)"))
        if args.scale:
            duration = math.ceil(args.min_frames / (args.participants * args.sprints * 120.0))
    workdir = args.workdir.resolve()
    cohort, n_trials, n_frames = ensure_cohort(workdir, args.participants, args.sprints, duration, args.seed)
    print(f"cohort: {args.participants} participants x {args.sprints} sprints x {duration:g} s = "
          f"{n_trials} trials, {n_frames:,} marker frames")
    runs = workdir / "cohort_runs"
    inputs = link_tree(cohort, runs / "inputs")
    src = [str(inputs)]
    n = max(1, args.jobs)

    cold1 = run_child({"inputs": src, "out": str(fresh(runs / "out1")), "jobs": 1})
    print(f"  cold, 1 worker : {cold1['seconds']:.1f} s (cohort reduction {cold1['reduce_seconds']:.1f} s)", flush=True)
    out_n = fresh(runs / "outN")
    cold_n = run_child({"inputs": src, "out": str(out_n), "jobs": n})
    print(f"  cold, {n} workers: {cold_n['seconds']:.1f} s (cohort reduction {cold_n['reduce_seconds']:.1f} s)", flush=True)
    warm = run_child({"inputs": src, "out": str(out_n), "jobs": n})
    changed_path = change_one_trial(inputs, args.seed, duration)
    changed = run_child({"inputs": src, "out": str(out_n), "jobs": n})
    print(f"  warm {warm['seconds']:.2f} s; one trial changed ({changed_path.name}) {changed['seconds']:.2f} s", flush=True)
    link_tree(cohort, inputs)  # back to the original inputs for the Dask run
    dw = max(1, args.dask_workers)
    local_dw = cold_n if dw == n else run_child(
        {"inputs": src, "out": str(fresh(runs / "outL")), "jobs": dw})
    dask = run_child({"inputs": src, "out": str(fresh(runs / "outD")), "executor": "dask",
                      "dask_workers": dw})
    print(f"  dask, {dw} workers: {dask['seconds']:.1f} s", flush=True)

    if not same_code(cold1, cold_n, warm, changed, dask, local_dw):
        return 1
    frames = cold1["frames"]
    assert cold_n["frames"] == frames == dask["frames"], (cold1, cold_n, dask)
    assert warm["misses"] == 0 and warm["unchanged"] == n_trials, warm
    fps1, fps_n = frames / cold1["seconds"], frames / cold_n["seconds"]
    speedup = cold1["seconds"] / cold_n["seconds"]
    warm_f, changed_f = warm["seconds"] / cold_n["seconds"], changed["seconds"] / cold_n["seconds"]
    all_runs = {"cold 1": cold1, f"cold {n}": cold_n, "warm": warm, "changed": changed, "dask": dask}
    if local_dw is not cold_n:
        all_runs[f"cold {dw}"] = local_dw
    main_mib = max(mib(r["maxrss_self_kib"]) for r in all_runs.values())
    worker_mib = max(mib(r["maxrss_children_kib"]) for r in all_runs.values())
    peak = max(main_mib, worker_mib)
    dask_ratio = dask["seconds"] / local_dw["seconds"]
    failed = sum(r["failed"] for r in all_runs.values())

    print(f"machine: {os.cpu_count()} cores; cohort {n_trials} trials, {frames:,} marker frames"
          + ("" if frames >= args.min_frames else f" (< {args.min_frames:,})"))
    print(f"cold, 1 worker      : {fps1:>10,.0f} marker frames/s ({cold1['seconds']:.1f} s)  "
          f"target >= {TARGETS['fps_per_core']:,}/core: {verdict(fps1 >= TARGETS['fps_per_core'])}")
    print(f"cold, {n} workers     : {fps_n:>10,.0f} marker frames/s ({cold_n['seconds']:.1f} s), "
          f"{fps_n / n:,.0f} per core")
    print(f"parallel speed-up   : {speedup:.2f}x with {n} workers  "
          f"target >= {TARGETS['speedup_2']} with 2: {verdict(speedup >= TARGETS['speedup_2'])}")
    print(f"warm re-run         : {100 * warm_f:.2f} % of cold ({warm['seconds']:.3f} s)  "
          f"target <= 2 %: {verdict(warm_f <= TARGETS['warm'])}")
    print(f"one trial changed   : {100 * changed_f:.2f} % of cold ({changed['seconds']:.2f} s)  "
          f"target <= 3 %: {verdict(changed_f <= TARGETS['changed'])}")
    print(f"peak resident memory: {peak:.0f} MiB (main process {main_mib:.0f} MiB, "
          f"largest worker {worker_mib:.0f} MiB)  target < 1 GiB: {verdict(peak < TARGETS['memory_mib'])}")
    print(f"dask / local        : {dask_ratio:.2f} ({dw} workers: dask {dask['seconds']:.1f} s, "
          f"local {local_dw['seconds']:.1f} s)  target <= {TARGETS['dask']}: "
          f"{verdict(dask_ratio <= TARGETS['dask'])}")
    print(f"failed trials: {failed}; total benchmark time {time.perf_counter() - t_start:.0f} s")
    if not args.keep:
        shutil.rmtree(runs, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
