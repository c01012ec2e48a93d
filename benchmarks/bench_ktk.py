"""The real racing trial x20: ``ttpipe run`` against the Kinetics Toolkit workflow, one run.

Run: ``.venv/bin/python -m benchmarks.bench_ktk [--trials 20]`` (needs the optional
benchmark dependency: ``pip install -e ".[bench]"``, i.e. kineticstoolkit; skipped with a
message when it is absent, as when ``../shared/data/kineticstoolkit`` is missing).

ttpipe side: ``kinematics_racing_full.c3d`` (700 frames at 70 Hz, the arm and forearm
clusters of ``examples/racing_full.toml``) ingested ``--trials`` times with ``ttpipe ingest``
(one manifest, distinct trial ids), then ``ttpipe run --jobs 1`` over them, cold (no
cache): the time it reports ("inside the run": read, every stage, output tables, cache) and
the wall time of the whole process.

Kinetics Toolkit side, the same trials in the same benchmark run, as its tutorials do it:
``ktk.read_c3d``, ``kinematics.create_cluster`` / ``track_cluster`` for the two clusters
(calibrated on the trial itself, as the mapping does), the wheelchair and humerus frames
with ``geometry.create_frames``, ``get_local_coordinates`` and ``get_angles(..., "YXY")``.
Its import is not timed (nor is ttpipe's inside the run).

Prints both times and the ratio (target: ttpipe >= 30x faster).
"""

from __future__ import annotations

import argparse
import csv
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "kineticstoolkit"
C3D = DATA / "kinematics_racing_full.c3d"
MAPPING = ROOT / "examples" / "racing_full.toml"
TTPIPE = Path(sys.executable).with_name("ttpipe")


def ktk_angles(ktk: object, path: Path, labels: dict[str, str], iad_m: float = 0.38) -> np.ndarray:
    """(N, 3) YXY angles (deg) of the right humerus in the wheelchair frame, Kinetics Toolkit."""
    markers = ktk.read_c3d(str(path))["Points"]  # type: ignore[attr-defined]
    km, geo = ktk.kinematics, ktk.geometry  # type: ignore[attr-defined]
    arm = km.create_cluster(markers, names=["ArmR1", "ArmR2", "ArmR3", labels["lateral_epicondyle"],
                                            labels["medial_epicondyle"]])
    forearm = km.create_cluster(markers, names=["ForearmR1", "ForearmR2", "ForearmR3",
                                                labels["ulnar_styloid"]])
    for cluster in (arm, forearm):  # the rigidified cluster points replace the observed ones
        markers = markers.merge(km.track_cluster(markers, cluster), overwrite=True, on_conflict="mute")
    p = {k: markers.data[v] for k, v in labels.items()}
    rear = 0.5 * (p["wheelchair_rear_right"] + p["wheelchair_rear_left"])
    # wheelchair: z to the right rear wheel, x forward (towards the front marker), y up
    chair = geo.create_frames(origin=rear, z=p["wheelchair_rear_right"] - p["wheelchair_rear_left"],
                              xz=p["wheelchair_front"] - rear)
    gh = p["acromion"] - 0.17 * iad_m * chair[:, :, 1]  # Rab et al.: down the chair's y axis
    elbow = 0.5 * (p["lateral_epicondyle"] + p["medial_epicondyle"])
    # humerus (ISB, forearm option): y elbow -> GH, x along the forearm, z = x × y
    humerus = geo.create_frames(origin=gh, y=gh - elbow, xy=p["ulnar_styloid"] - elbow)
    relative = geo.get_local_coordinates(humerus, chair)
    return geo.get_angles(relative, "YXY", degrees=True)


def _racing_labels() -> dict[str, str]:
    import tomllib

    return dict(tomllib.loads(MAPPING.read_text(encoding="utf-8"))["landmarks"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20)
    args = ap.parse_args(argv)
    try:
        import kineticstoolkit as ktk
    except ImportError:
        print("skipped: kineticstoolkit is not installed (pip install -e '.[bench]')")
        return 0
    if not C3D.is_file():
        print(f"skipped: {C3D} is absent (the shared lab recordings)")
        return 0
    n = args.trials
    with tempfile.TemporaryDirectory(prefix="bench_ktk_") as tmp:
        tmp_path = Path(tmp)
        manifest = tmp_path / "trials.csv"
        with manifest.open("w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["c3d", "mapping", "participant", "trial"])
            for i in range(n):
                w.writerow([str(C3D), str(MAPPING), "R01", f"T{i + 1:02d}"])
        subprocess.run([str(TTPIPE), "ingest", "--manifest", str(manifest), "--out-dir",
                        str(tmp_path / "mcap")], check=True, capture_output=True)
        t0 = time.perf_counter()
        run = subprocess.run([str(TTPIPE), "run", str(tmp_path / "mcap"), "--out", str(tmp_path / "out"),
                              "--jobs", "1", "--quiet"], check=True, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        summary = run.stdout + run.stderr
        inside = float(re.search(r"^time: ([0-9.]+) s", summary, re.M).group(1))  # type: ignore[union-attr]
        labels = _racing_labels()
        ktk_angles(ktk, C3D, labels)  # warm-up (first-call costs of numpy/ezc3d paths)
        t0 = time.perf_counter()
        for _ in range(n):
            yxy = ktk_angles(ktk, C3D, labels)
        t_ktk = time.perf_counter() - t0
    frames = yxy.shape[0]
    print(f"racing trial: {frames} frames, x{n} trials")
    print(f"ttpipe run --jobs 1, inside the run : {inside:7.3f} s  ({inside / n * 1e3:6.1f} ms per trial)")
    print(f"ttpipe run, whole process (wall)    : {wall:7.3f} s")
    print(f"Kinetics Toolkit workflow           : {t_ktk:7.3f} s  ({t_ktk / n * 1e3:6.1f} ms per trial)")
    print(f"ratio Kinetics Toolkit / ttpipe      : {t_ktk / inside:6.1f} x inside the run, "
          f"{t_ktk / wall:.1f} x whole process (target >= 30 x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
