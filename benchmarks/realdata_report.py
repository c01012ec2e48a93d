"""Figures of the real lab recordings through the stages (issue 7), side by side with the
independent references of ``tests/test_realdata_pipeline.py``.

Run from the repository root: ``python -m benchmarks.realdata_report [--data DIR]``
(default ``../shared/data/kineticstoolkit``). Prints

* basketball sprint: per landmark the fraction of frames observed / reconstructed /
  interpolated / missing, and the cluster-reconstruction error against the hidden marker
  (hold-out on every other 1 s block), all frames and moving frames;
* basketball sprint: the mapping error the runner raises;
* racing trial: max |stage - independent| per angle and method, the internal-rotation
  ranges (YXY θ3 vs TT θ1 + θ3), the humerus-definition fallback count and its steps;
* SmartWheel CSV: push count, first/last boundaries, agreement with the threshold loop.

The reference code lives in the test module (imported here, not duplicated).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from tests import test_realdata_pipeline as ref

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "kineticstoolkit"


def _basket(data: Path, tmp: Path) -> None:
    from pipeline.errors import MappingError
    from pipeline.ingest import ingest_trial
    from pipeline.io import read_trial
    from pipeline.mapping import MarkerMapping

    out = tmp / "b.mcap"
    ingest_trial(data / ref.BASKET, out, mapping=ref.EXAMPLES / "basketball_sprint.toml",
                 smartwheel_left=data / ref.WHEEL_CSV)
    trial = read_trial(out)
    lm = ref.basket_landmarks(trial)
    print(f"== {ref.BASKET} (left, {lm.n_frames} frames at {trial.markers.rate_hz:g} Hz)")
    print(f"{'landmark':<20} observed reconstr. interp.  missing  recovered")
    for name, f in lm.fractions().items():
        rec = f["observed"] + f["reconstructed"] + f["interpolated"]
        print(f"{name:<20} {f['observed']:8.1%} {f['reconstructed']:8.1%} "
              f"{f['interpolated']:8.1%} {f['missing']:8.1%} {rec:9.1%}")
    h = ref.holdout_reconstruction(trial)
    err, t = h["error_mm"], h["time_s"]
    moving = t > ref.BASKET_MOVING_S

    def stats(e: np.ndarray) -> str:
        return (f"median {np.median(e):.2f} mm, RMS {np.sqrt(np.mean(e**2)):.2f} mm, "
                f"p95 {np.percentile(e, 95):.2f} mm, max {e.max():.2f} mm")

    print(f"lateral_epicondyle from cluster ArmL, hold-out ({int(h['hidden'])} frames hidden, "
          f"{err.size} reconstructed):")
    print(f"  all frames:            {stats(err)}")
    print(f"  moving (t > {ref.BASKET_MOVING_S} s, {int(moving.sum())}): {stats(err[moving])}")
    ms = trial.markers
    d = np.linalg.norm(np.stack([ms.get(m) for m in ref.ARM_CLUSTER], axis=1)
                       - ms.get(ref.LE_LABEL)[:, None], axis=2)
    print("  marker-to-ArmL-marker distance spread (soft tissue), std mm: "
          + ", ".join(f"{v:.2f}" for v in np.nanstd(d, axis=0) * 1e3))
    mapping = MarkerMapping.from_dict(trial.info.mapping, trial.source)
    try:
        mapping.check(ms.labels, ref.BASKET)
    except MappingError as exc:
        print(f"mapping check: MappingError: {exc}")


def _racing(data: Path, tmp: Path) -> None:
    from pipeline.ingest import ingest_trial
    from pipeline.io import read_trial
    from pipeline.mapping import MarkerMapping
    from pipeline.stages import angles, frames, landmarks

    out = tmp / "r.mcap"
    ingest_trial(data / ref.RACING, out, mapping=ref.EXAMPLES / "racing_full.toml")
    trial = read_trial(out)
    mapping = MarkerMapping.from_dict(trial.info.mapping, trial.source)
    lm = landmarks.run(trial, mapping)
    fr = frames.run(lm, mapping.trunk, trial.info.inter_acromial_distance_m)
    table = angles.run(fr, lm)
    r = ref.reference_angles(data / ref.RACING, trial.info.inter_acromial_distance_m)
    print(f"\n== {ref.RACING} (right, trunk 'wheelchair', {lm.n_frames} frames, "
          f"{int(r.all_observed.sum())} with every landmark observed)")
    names = ("plane", "elevation", "internal rotation")
    for method, expected in (("yxy", r.yxy), ("tt", r.tt)):
        got = ref.angle_block(table, method)
        diff = np.abs(ref._wrap(got - expected))[r.all_observed].max(axis=0)
        print(f"{method}: max |stage - independent| "
              + ", ".join(f"{n} {v:.1e} deg" for n, v in zip(names, diff, strict=True)))
    for method in ("yxy", "tt"):
        g = ref.angle_block(table, method)
        print(f"{method}: plane {g[:, 0].min():.1f}..{g[:, 0].max():.1f}, elevation "
              f"{g[:, 1].min():.1f}..{g[:, 1].max():.1f}, internal rotation "
              f"{g[:, 2].min():.1f}..{g[:, 2].max():.1f} deg (range {np.ptp(g[:, 2]):.1f} deg)")
    switches = np.flatnonzero(np.diff(fr.fallback.astype(np.int8)) != 0)
    line = (f"humerus fallback (epicondyles; elbow flexion < 20 deg): {int(fr.fallback.sum())} "
            f"frames, {switches.size} switches")
    if switches.size:
        steps = np.abs(np.diff(ref.angle_block(table, "yxy")[:, 2]))[switches]
        line += f", |YXY IR step| at a switch {steps.min():.1f}..{steps.max():.1f} deg"
    print(line)
    for thr in (35.0, 90.0):
        mixed = ref.reference_angles(data / ref.RACING, trial.info.inter_acromial_distance_m,
                                     fallback_below_deg=thr)
        print(f"fallback_below_deg {thr:g} (reference): {int(mixed.fallback.sum())} epicondyle "
              f"frames, internal rotation range yxy "
              f"{np.ptp(np.unwrap(mixed.yxy[:, 2], period=360.0)):.1f} deg, tt "
              f"{np.ptp(np.unwrap(mixed.tt[:, 2], period=360.0)):.1f} deg")


def _smartwheel(data: Path) -> None:
    from pipeline.io.smartwheel import read_smartwheel
    from pipeline.stages.phases import detect_pushes

    w = read_smartwheel(data / ref.WHEEL_CSV, "left")
    t_wheel = w.device_time_ns / 1e9
    p = detect_pushes(t_wheel, w.forces, w.moments)
    t, f, _ = ref.read_smartwheel_csv(data / ref.WHEEL_CSV)
    loop = np.array(ref.threshold_pushes(t, f))
    print(f"\n== {ref.WHEEL_CSV} ({w.n_samples} samples at {w.rate_hz:g} Hz)")
    print(f"pushes: {len(p)} (threshold loop: {len(loop)}); first {p.start_s[0]:.3f}-"
          f"{p.end_s[0]:.3f} s, last {p.start_s[-1]:.3f}-{p.end_s[-1]:.3f} s; "
          f"braking (mean Mz < 0): {int(p.braking.sum())}")
    if len(loop) == len(p):
        d = max(np.abs(p.start_s - loop[:, 0]).max(), np.abs(p.end_s - loop[:, 1]).max())
        print(f"max |boundary - loop| {d:.1e} s")
    m = (t > 3.1) & (t < 3.3)
    print(f"transient at 3.1-3.3 s: peak |F| {f[m].max():.1f} N (below the 25 N peak: no push)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the recordings' folder")
    args = parser.parse_args(argv)
    if not args.data.is_dir():
        print(f"real recordings not found at {args.data}")
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        _basket(args.data, Path(tmp))
        _racing(args.data, Path(tmp))
    _smartwheel(args.data)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
