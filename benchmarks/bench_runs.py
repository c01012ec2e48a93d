"""``ttpipe run`` as a user runs it, ours and a baseline checkout side by side, on one core.

    python -m benchmarks.bench_runs [--baseline DIR] [--workdir DIR] [--repeat 3]
                                    [--cohorts short,long]

Cohorts (simulated once with ``ttpipe simulate``, reused from ``--workdir``):

* ``short``: ``--participants 25 --sprints 4 --duration 4`` (100 trials of 4 s, 48,000 frames);
* ``long``: ``--participants 10 --sprints 2 --duration 60`` (20 trials of 60 s, 144,000 frames).

For each cohort and each variant (ours with the default tables; ours with ``--tables
landmarks``, the tables the baseline writes; the baseline, a checkout given by ``--baseline``
run with ``PYTHONPATH=DIR``), in alternation so that all share the machine's load:

* **cold**: ``ttpipe run COHORT --out FRESH --jobs 1 -q`` in a fresh process; marker frames/s
  as the run reports them (frames / its ``time:``), and the process's CPU time;
* **all-hit**: the same command again (every stage cached, nothing to write): the wall time of
  the whole process, interpreter start and imports included, and its CPU time.

Best of ``--repeat`` (the least disturbed run on a shared machine) and the median are printed,
with our cold run's split into stage computation (the manifest's per-stage seconds) and the
rest (reading the cache, building and writing the tables, bookkeeping).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COHORTS = {
    "short": ("--participants", "25", "--sprints", "4", "--duration", "4"),
    "long": ("--participants", "10", "--sprints", "2", "--duration", "60"),
}


def _ttpipe(args: list[str], pythonpath: Path) -> tuple[float, float, str]:
    """Run ``ttpipe ARGS`` (the package found on ``pythonpath``): (wall s, CPU s, stderr)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(pythonpath)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", *args], env=env, cwd=pythonpath,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode not in (0, 1):
        raise RuntimeError(f"ttpipe {' '.join(args)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
    return wall, cpu, proc.stderr


def _reported(stderr: str) -> tuple[int, float]:
    frames = int(re.search(r"marker frames: ([\d,]+)", stderr).group(1).replace(",", ""))
    seconds = float(re.search(r"time: ([\d.]+) s", stderr).group(1))
    return frames, seconds


def ensure_cohort(workdir: Path, name: str) -> Path:
    folder = workdir / f"cohort-{name}"
    done = folder / "done.json"
    if done.is_file():
        return folder
    shutil.rmtree(folder, ignore_errors=True)
    _ttpipe(["simulate", str(folder), *COHORTS[name]], ROOT)
    done.write_text(json.dumps({"args": COHORTS[name]}))
    return folder


def _stage_seconds(out: Path) -> float:
    """Seconds of stage computation (the manifest's misses) of the newest run in ``out``."""
    import pyarrow.parquet as pq

    manifest = sorted((out / "runs").glob("*.parquet"))[-1]
    m = pq.read_table(manifest, columns=["status", "seconds"]).to_pydict()
    return sum(s for s, st in zip(m["seconds"], m["status"], strict=True) if st == "miss")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, help="a checkout of the code to compare with (e.g. main)")
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "ttpipe-bench-runs")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--cohorts", default="short,long")
    args = parser.parse_args(argv)
    workdir = args.workdir.resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    variants: list[tuple[str, Path, list[str]]] = [("ours", ROOT, []), ("ours+landmarks", ROOT, ["--tables", "landmarks"])]
    if args.baseline:
        variants.append(("baseline", args.baseline.resolve(), []))
    for name in args.cohorts.split(","):
        cohort = ensure_cohort(workdir, name)
        results: dict[str, dict[str, list[float]]] = {v: {"fps": [], "cold_cpu": [], "hit_wall": [], "hit_cpu": []}
                                                      for v, _, _ in variants}
        split = None
        for _ in range(args.repeat):
            for label, path, extra in variants:
                out = workdir / f"out-{name}-{label}"
                shutil.rmtree(out, ignore_errors=True)
                cmd = ["run", str(cohort), "--out", str(out), "--jobs", "1", "-q", *extra]
                _, cpu, err = _ttpipe(cmd, path)
                frames, seconds = _reported(err)
                results[label]["fps"].append(frames / seconds)
                results[label]["cold_cpu"].append(cpu)
                if label == "ours":
                    split = (_stage_seconds(out), seconds)
                wall, cpu, err = _ttpipe(cmd, path)
                results[label]["hit_wall"].append(wall)
                results[label]["hit_cpu"].append(cpu)
        print(f"\ncohort {name} ({frames:,} marker frames; {cohort})")
        print(f"{'variant':<16} {'cold frames/s':>14} {'(median)':>10} {'cold CPU s':>11} "
              f"{'all-hit wall s':>15} {'(median)':>9} {'all-hit CPU s':>14}")
        for label, r in results.items():
            print(f"{label:<16} {max(r['fps']):>14,.0f} {statistics.median(r['fps']):>10,.0f} "
                  f"{min(r['cold_cpu']):>11.2f} {min(r['hit_wall']):>15.2f} {statistics.median(r['hit_wall']):>9.2f} "
                  f"{min(r['hit_cpu']):>14.2f}")
        if args.baseline:
            b, o = results["baseline"], results["ours"]
            print(f"ours / baseline: cold frames/s {max(o['fps']) / max(b['fps']):.2f}x, cold CPU "
                  f"{min(b['cold_cpu']) / min(o['cold_cpu']):.2f}x less, all-hit wall "
                  f"{min(b['hit_wall']) / min(o['hit_wall']):.2f}x less")
        if split is not None:
            stages, seconds = split
            print(f"ours, last cold run: {seconds:.2f} s = stage computation {stages:.2f} s "
                  f"+ the rest {seconds - stages:.2f} s (cache reads and writes, tables, bookkeeping)")
    print(f"\nload average at the end: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
