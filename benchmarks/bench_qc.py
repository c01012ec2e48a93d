"""Cost of the qc stage beside the other per-trial stages, on simulated 4 s and 60 s trials.

    python -m benchmarks.bench_qc [--trials 4] [--repeat 7] [--no-run]

For each duration, ``--trials`` simulated trials (right and left alternating, default noise and
occlusion) are written as MCAP files; each stage is then run on them as the runner does
(load, sync, landmarks, frames, angles, phases, trial statistics, qc with the sync summary and
the phases) ``--repeat`` times, interleaved, and the smallest CPU time (``time.process_time``)
of each stage per trial is kept. Printed: ms per trial of every stage, their sum, qc's own
time and the time of its two tables (output rows and cache codec), and qc as a fraction of the
sum of the other stages. Then (unless ``--no-run``) a cold ``pipeline.runner.run`` of the same
trials (``jobs=1``, fresh output folder, as ``ttpipe run``, qc included) beside qc with its
tables, as a share of the run's CPU time per trial. CPU time, min of repeats, side by
side in one process: robust to the other jobs of a shared machine, which inflate wall times.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pipeline.io import read_trial, write_trial
from pipeline.mapping import MarkerMapping
from pipeline.simulate import simulate_trial
from pipeline.stages import angles, frames, landmarks, load, phases, qc, stats, sync


def _cpu(fn: Callable[[], Any]) -> tuple[float, Any]:
    t0 = time.process_time()
    out = fn()
    return time.process_time() - t0, out


def _one_pass(path: Path) -> dict[str, float]:
    """CPU seconds of every stage on one trial (one pass, as the runner chains them)."""
    t: dict[str, float] = {}
    t["load"], trial = _cpu(lambda: load.run(path))
    mapping = MarkerMapping.from_dict(trial.info.mapping, trial.source)
    t["sync"], sy = _cpu(lambda: sync.run(trial, mapping))
    t["landmarks"], lm = _cpu(lambda: landmarks.run(trial, mapping))
    iad = trial.info.inter_acromial_distance_m
    t["frames"], fr = _cpu(lambda: frames.run(lm, mapping.trunk, iad))
    t["angles"], an = _cpu(lambda: angles.run(fr, lm))
    t["phases"], ph = _cpu(lambda: phases.run_from_angles(sy, trial.info.side, an))
    labelled = phases.label_angles(an, ph)
    t["trial_stats"], _ = _cpu(lambda: stats.trial_stats_table(labelled, ph))
    summary = sy.summary_table()
    t["qc"], res = _cpu(lambda: qc.run(trial, mapping, lm, fr, sync=summary, phases=ph))
    t["qc tables"], _ = _cpu(lambda: (res.table(), res.to_table()))
    if res.status().status == "fail":
        raise SystemExit(f"{path}: a clean simulated trial failed qc: {res.status().reason}")
    return t


def _run_cpu_per_trial(tmp: Path, paths: list[Path], repeat: int) -> float:
    """Smallest CPU time (ms per trial) of a cold ``runner.run`` of ``paths``, in-process."""
    import shutil

    from pipeline import runner
    from pipeline.config import Config

    src = tmp / "inputs"
    shutil.rmtree(src, ignore_errors=True)
    src.mkdir()
    for p in paths:
        shutil.copy(p, src / p.name)
    config = Config.load()
    best = float("inf")
    for _ in range(repeat):
        out = tmp / "out"
        shutil.rmtree(out, ignore_errors=True)
        c0 = time.process_time()
        runner.run([str(src)], str(out), config, jobs=1, progress=False)
        best = min(best, time.process_time() - c0)
    return best / len(paths) * 1e3


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=4)
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--no-run", action="store_true", help="skip the cold runner.run comparison")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        for duration in (4.0, 60.0):
            paths = []
            for k in range(args.trials):
                side = "right" if k % 2 == 0 else "left"
                sim = simulate_trial(f"P{k + 1:02d}", k + 1, side, seed=0, duration_s=duration)
                p = Path(tmp) / f"d{duration:g}_{k}.mcap"
                write_trial(p, sim.trial)
                paths.append(p)
            n_frames = sum(read_trial(p).markers.n_frames for p in paths) / len(paths)
            best: dict[str, list[float]] = {}
            for _ in range(args.repeat):
                for i, p in enumerate(paths):
                    for stage, sec in _one_pass(p).items():
                        row = best.setdefault(stage, [float("inf")] * len(paths))
                        row[i] = min(row[i], sec)
            per_trial = {s: sum(v) / len(v) * 1e3 for s, v in best.items()}
            others = sum(v for s, v in per_trial.items() if not s.startswith("qc"))
            print(f"{duration:g} s trials ({n_frames:.0f} marker frames, {len(paths)} trials, "
                  f"min CPU of {args.repeat} repeats, ms per trial):")
            for s, v in per_trial.items():
                print(f"  {s:12s} {v:8.2f}")
            q, qt = per_trial["qc"], per_trial["qc tables"]
            print(f"  sum of the other stages {others:8.2f}")
            print(f"  qc / other stages: {q / others:.1%} (stage), {(q + qt) / others:.1%} "
                  "(with its tables)")
            if not args.no_run:
                run_ms = _run_cpu_per_trial(Path(tmp), paths, max(args.repeat // 2, 2))
                print(f"  cold runner.run (jobs=1, qc included): {run_ms:8.2f} ms per trial; qc with its "
                      f"tables {(q + qt) / run_ms:.1%} of it")


if __name__ == "__main__":
    main()
