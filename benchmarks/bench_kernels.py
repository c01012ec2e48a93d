"""Hand-written numeric kernels against the library routine they stand for, side by side.

Run: ``.venv/bin/python -m benchmarks.bench_kernels [--repeat 30]``.

A hand-written kernel stays in ``pipeline/`` only where it is at least 3x faster than the
library routine at the trial sizes users record: a 4 s sprint (480 marker frames at 120 Hz,
960 SmartWheel samples at 240 Hz) and a 60 s trial (7200 / 14400). For each pair this prints
the median time of both in the same run, the ratio, the verdict (keep: >= 3x at both sizes),
and the largest difference between their results on the same input.

The kernel that stays: the QCP rigid fit (``kinematics.rigid``). The first version of this
benchmark (commit "benchmarks: bench_kernels", figures in ``benchmarks/README.md``) also
measured the landmark spline, ``locate``, ``interp_linear``, ``moving_mean``, the two
medians and sync's lag-limited cross-correlation against CubicSpline, searchsorted,
numpy.interp, uniform_filter1d, numpy.median and the FFT correlation: none was 3x faster at
both sizes, so the pipeline now calls those library routines.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

SIZES = {"4 s": 480, "60 s": 7200}


def _median_s(fn: Callable[[], object], repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _max_diff(a: object, b: object) -> float:
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    both = np.isfinite(x) & np.isfinite(y)
    if not np.array_equal(np.isfinite(x), np.isfinite(y)):
        return float("inf")
    return float(np.abs(x[both] - y[both]).max()) if both.any() else 0.0


# ---- the library routines, written as a user of the library would --------------------------


def kabsch_svd(ref: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Transposed rotations (3, 3, N) of the best fit of ``ref`` (K, 3) onto every frame of
    ``obs`` (K, 3, N) with every marker seen: Kabsch by batched ``numpy.linalg.svd``."""
    a = ref - ref.mean(axis=0)
    b = np.ascontiguousarray((obs - obs.mean(axis=0)).transpose(2, 0, 1))  # (N, K, 3)
    h = a.T @ b  # (N, 3, 3) cross-covariance
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)))
    vt[:, 2, :] *= d[:, None]
    r = vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)  # (N, 3, 3)
    return r.transpose(2, 1, 0)


# ---- benchmark --------------------------------------------------------------------------------


def _cases(n: int, rng: np.random.Generator) -> list[tuple[str, Callable[[], object], Callable[[], object]]]:
    from pipeline.kinematics.rigid import fit_rigid_cm

    t = np.arange(n) / 120.0
    # a 4-marker cluster rotating about a moving axis, 1 mm noise, every marker seen
    ref = np.array([[0.0, 0.0, 0.0], [0.12, 0.0, 0.01], [0.0, 0.09, 0.02], [0.05, 0.04, 0.1]])
    ang = 0.8 * np.sin(2 * np.pi * 0.7 * t)
    c, s = np.cos(ang), np.sin(ang)
    rot = np.zeros((n, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    obs = (np.einsum("nij,kj->kin", rot, ref) + rng.normal(0, 1e-3, (4, 3, n))
           + np.array([1.0, 0.5, 0.8])[None, :, None])
    return [
        ("rigid fit: fit_rigid_cm vs Kabsch SVD", lambda: fit_rigid_cm(ref, obs)[0],
         lambda: kabsch_svd(ref, obs)),
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=30)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    results: dict[str, list[tuple[str, float, float, float]]] = {}
    for size, n in SIZES.items():
        for name, ours, lib in _cases(n, rng):
            t_ours, t_lib = _median_s(ours, args.repeat), _median_s(lib, args.repeat)
            results.setdefault(name, []).append((size, t_ours, t_lib, _max_diff(ours(), lib())))
    print(f"{'kernel':46s} {'size':>5s} {'ours ms':>9s} {'library ms':>11s} {'ratio':>6s}  max |diff|")
    for name, rows in results.items():
        for size, t_ours, t_lib, diff in rows:
            print(f"{name:46s} {size:>5s} {t_ours * 1e3:9.3f} {t_lib * 1e3:11.3f} {t_lib / t_ours:6.2f}  {diff:.2e}")
        keep = all(t_lib / t_ours >= 3 for _, t_ours, t_lib, _ in rows)
        print(f"{'':46s} -> {'keep (>= 3x at both sizes)' if keep else 'use the library'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
