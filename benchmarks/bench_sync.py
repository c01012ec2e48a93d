"""Benchmark of the sync stage on simulated 4 s and 60 s trials (run: python -m benchmarks.bench_sync).

Prints the median time of ``sync.run`` (wheel-angle and recorder methods) beside the time of
one reference operation measured in the same run: a rigid fit (``fit_rigid``) of the
wheelchair cluster on every frame. Ratios, not absolute times, are comparable across machines.
"""

from __future__ import annotations

from benchmarks.timing import median_s
from pipeline.kinematics.rigid import fit_rigid, reference_from_frames
from pipeline.mapping import MarkerMapping
from pipeline.simulate import simulate_trial
from pipeline.stages import sync


def main() -> None:
    for duration in (4.0, 60.0):
        _one(duration)


def _one(duration: float) -> None:
    sim = simulate_trial("P01", 1, "right", seed=1, duration_s=duration)
    trial = sim.trial
    mapping = MarkerMapping.from_dict(trial.info.mapping)
    chair = next(c for c in mapping.clusters if "wheel_centre_right" in c.landmarks)
    obs = trial.markers.positions[:, [trial.markers.index(m) for m in chair.markers], :]
    ref = reference_from_frames(obs[:200])
    t_fit = median_s(lambda: fit_rigid(ref, obs))
    t_wa = median_s(lambda: sync.run(trial, mapping))
    t_rec = median_s(lambda: sync.run(trial, mapping, sync.SyncParams(method="recorder")))
    n = trial.markers.n_frames
    print(
        f"trial: {n} marker frames ({n / trial.markers.rate_hz:.0f} s), "
        f"{trial.wheels['right'].n_samples} wheel samples"
    )
    print(f"fit_rigid, chair cluster, all frames : {t_fit * 1e3:7.1f} ms  (reference, 1.00)")
    print(f"sync.run wheel-angle                 : {t_wa * 1e3:7.1f} ms  ({t_wa / t_fit:.2f} x)")
    print(f"sync.run recorder                    : {t_rec * 1e3:7.1f} ms  ({t_rec / t_fit:.2f} x)")


if __name__ == "__main__":
    main()
