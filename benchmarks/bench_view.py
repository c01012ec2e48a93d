"""Benchmark: ``ttpipe view``'s scene encoding against the Foxglove SDK's message classes.

``pipeline.view.messages.scene_updates`` encodes each primitive once per trial with the SDK
and patches the positions per block with NumPy; the baseline, ``_scene_updates_sdk``, builds
every sphere, label and line as SDK message objects and encodes them (what a writer logging
``foxglove.SceneUpdate`` objects does). Both give the same decoded messages
(``tests/test_view.py``). Measured side by side in one run on simulated trials of a 9 m
sprint (``--duration`` unset, ~6 s at 120 Hz) and of 60 s, then ``write_view`` end to end.
With ``--rss``, the peak RSS of ``ttpipe view`` on a 60 s and a 600 s trial (fresh
processes, stages cached first), to show that the messages stream.

Run ``python -m benchmarks.bench_view [--repeat 3] [--workdir DIR] [--rss]``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pipeline.config import Config
from pipeline.simulate import simulate_cohort
from pipeline.view import trial_results, write_view
from pipeline.view.geometry import geometry
from pipeline.view.messages import _scene_updates_sdk, scene_updates
from pipeline.view.writer import BLOCK_FRAMES


def trial(workdir: Path, duration: float | None) -> Path:
    """One simulated right-side trial under ``workdir`` (made once, then reused)."""
    folder = workdir / f"view-{'sprint' if duration is None else f'{duration:g}s'}"
    found = sorted(folder.rglob("*.mcap"))
    if found:
        return found[0]
    return simulate_cohort(folder, participants=1, sprints=1, seed=0, duration_s=duration)[0]


def scene_all(build, g) -> int:
    n = 0
    for a in range(0, g.n_frames, BLOCK_FRAMES):
        n += len(build(g, a, min(a + BLOCK_FRAMES, g.n_frames)))
    return n


def sdk_encoded(g, a: int, b: int) -> list[bytes]:
    return [m.encode() for _, m in _scene_updates_sdk(g, a, b)]


def best(f, repeat: int) -> tuple[float, float]:
    """Best wall and CPU seconds of ``repeat`` calls."""
    wall = cpu = float("inf")
    for _ in range(repeat):
        w, c = time.perf_counter(), time.process_time()
        f()
        wall, cpu = min(wall, time.perf_counter() - w), min(cpu, time.process_time() - c)
    return wall, cpu


_RSS = (
    "import resource, sys; from pipeline.cli import main; code = main(sys.argv[1:]); "
    "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss); sys.exit(code)"
)


def peak_rss_mb(path: Path, out: Path) -> tuple[float, float]:
    """Peak RSS (MiB) and wall seconds of ``ttpipe view`` in a fresh process (warm cache)."""
    args = [sys.executable, "-c", _RSS, "view", str(path), "--out", str(out)]
    subprocess.run(args, check=True, capture_output=True)  # computes and caches the stages
    t0 = time.perf_counter()
    done = subprocess.run(args, check=True, capture_output=True, text=True)
    return int(done.stdout.strip().splitlines()[-1]) / 1024, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="timing repeats (best kept)")
    parser.add_argument("--workdir", type=Path, default=Path(tempfile.gettempdir()) / "ttpipe-bench")
    parser.add_argument("--rss", action="store_true", help="also the peak RSS of ttpipe view, 60 s and 600 s")
    args = parser.parse_args(argv)
    workdir = args.workdir.resolve()
    config = Config.load()
    for duration in (None, 60.0):
        path = trial(workdir, duration)
        res = trial_results(path, config, workdir / "view-cache")
        g = geometry(res)
        w_fast, c_fast = best(lambda g=g: scene_all(scene_updates, g), args.repeat)
        w_sdk, c_sdk = best(lambda g=g: scene_all(sdk_encoded, g), args.repeat)
        out = workdir / "view-out" / f"{path.stem}.view.mcap"
        w_all, c_all = best(lambda res=res, out=out: write_view(res, out), args.repeat)
        name = "sprint" if duration is None else f"{duration:g} s"
        print(
            f"{name} ({g.n_frames} frames, {len(g.marker_labels)} markers): scene encoding "
            f"{g.n_frames / c_fast:,.0f} frames/s CPU ({c_fast:.3f} s), SDK message classes "
            f"{g.n_frames / c_sdk:,.0f} frames/s ({c_sdk:.3f} s): ratio {c_sdk / c_fast:.1f}x CPU, "
            f"{w_sdk / w_fast:.1f}x wall; write_view {w_all:.2f} s wall, {c_all:.2f} s CPU"
        )
    if args.rss:
        for duration in (60.0, 600.0):
            rss, wall = peak_rss_mb(trial(workdir, duration), workdir / "view-rss")
            print(f"ttpipe view, {duration:g} s trial (stages cached): peak RSS {rss:.0f} MiB, "
                  f"{wall:.1f} s wall (imports included)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
