"""Hand-written numeric kernels against the library routine they stand for, side by side.

Run: ``.venv/bin/python -m benchmarks.bench_kernels [--repeat 30]``.

A hand-written kernel stays in ``pipeline/`` only where it is at least 3x faster than the
library routine at the trial sizes users record: a 4 s sprint (480 marker frames at 120 Hz,
960 SmartWheel samples at 240 Hz) and a 60 s trial (7200 / 14400). For each pair this prints
the median time of both in the same run, the ratio, the verdict (keep: >= 3x at both sizes),
and the largest difference between their results on the same input.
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
    b = obs - obs.mean(axis=0)
    h = np.einsum("ki,kjn->nij", a, b)  # (N, 3, 3) cross-covariance
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)))
    vt[:, 2, :] *= d[:, None]
    r = vt.transpose(0, 2, 1) @ u.transpose(0, 2, 1)  # (N, 3, 3)
    return r.transpose(2, 1, 0)


def cubic_spline_scipy(x: np.ndarray, y: np.ndarray, at: np.ndarray) -> np.ndarray:
    from scipy.interpolate import CubicSpline

    return CubicSpline(x, y.T, bc_type="not-a-knot")(at).T


def locate_numpy(xs: np.ndarray, q: np.ndarray) -> np.ndarray:
    return np.clip(np.searchsorted(xs, q, side="right") - 1, 0, xs.shape[0] - 2)


def interp_numpy(x_new: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(x_new, x, y[:, c], left=np.nan, right=np.nan)
                            for c in range(y.shape[1])])


def moving_mean_scipy(y: np.ndarray, window: int) -> np.ndarray:
    from scipy.ndimage import uniform_filter1d

    ok = np.isfinite(y)
    w = 2 * (max(int(window), 1) // 2) + 1
    total = uniform_filter1d(np.where(ok, y, 0.0), w, mode="constant")
    count = uniform_filter1d(ok.astype(np.float64), w, mode="constant")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0.5 / w, total / count, np.nan)


# ---- benchmark --------------------------------------------------------------------------------


def _cases(n: int, rng: np.random.Generator) -> list[tuple[str, Callable[[], object], Callable[[], object]]]:
    from pipeline import signal
    from pipeline.kinematics.rigid import fit_rigid_cm
    from pipeline.stages.landmarks import _spline_at
    from pipeline.stages.sync import _xcorr

    t = np.arange(n) / 120.0
    # a 4-marker cluster rotating about a moving axis, 1 mm noise, every marker seen
    ref = np.array([[0.0, 0.0, 0.0], [0.12, 0.0, 0.01], [0.0, 0.09, 0.02], [0.05, 0.04, 0.1]])
    ang = 0.8 * np.sin(2 * np.pi * 0.7 * t)
    c, s = np.cos(ang), np.sin(ang)
    rot = np.zeros((n, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    obs = (np.einsum("nij,kj->kin", rot, ref) + rng.normal(0, 1e-3, (4, 3, n))
           + np.array([1.0, 0.5, 0.8])[None, :, None])
    # a landmark trajectory with gaps of up to 10 frames (landmarks' spline interpolation)
    xyz = np.stack([np.sin(t), np.cos(2 * t), t]) + rng.normal(0, 1e-4, (3, n))
    gap = np.zeros(n, bool)
    for g in rng.choice(n - 20, max(n // 60, 1), replace=False):
        gap[g + 5 : g + 5 + rng.integers(1, 10)] = True
    knots = np.flatnonzero(~gap).astype(np.float64)
    at = np.flatnonzero(gap).astype(np.float64)
    # a wheel clock (240 Hz, jitter) and marker-frame queries (sync's resampling)
    tw = np.cumsum(np.full(2 * n, 1 / 240.0) + rng.normal(0, 2e-5, 2 * n))
    yw = np.column_stack([np.sin(tw), np.cos(tw), tw])
    q = np.sort(rng.uniform(tw[0], tw[-1], n))
    sig = np.sin(2 * np.pi * 1.1 * t) + rng.normal(0, 0.1, n)
    sig[rng.random(n) < 0.02] = np.nan
    lagged = np.roll(sig, 7)
    steps = rng.integers(4_160_000, 4_175_000, 2 * n).astype(np.int64)  # wheel clock steps, ns
    res = rng.standard_t(3, 2 * n)
    return [
        ("rigid fit: fit_rigid_cm vs Kabsch SVD", lambda: fit_rigid_cm(ref, obs)[0],
         lambda: kabsch_svd(ref, obs)),
        ("landmark spline: _spline_at vs CubicSpline", lambda: _spline_at(knots, xyz[:, ~gap], at),
         lambda: cubic_spline_scipy(knots, xyz[:, ~gap], at)),
        ("locate vs searchsorted", lambda: signal.locate(tw, q)[0], lambda: locate_numpy(tw, q)),
        ("interp_linear vs numpy.interp (3 columns)", lambda: signal.interp_linear(q, tw, yw),
         lambda: interp_numpy(q, tw, yw)),
        ("moving_mean vs ndimage.uniform_filter1d", lambda: signal.moving_mean(sig, 61),
         lambda: moving_mean_scipy(sig, 61)),
        ("median_int vs numpy.median", lambda: signal.median_int(steps.copy()),
         lambda: np.median(steps)),
        ("median_inplace vs numpy.median", lambda: signal.median_inplace(res.copy()),
         lambda: np.median(res)),
        ("sync._xcorr vs signal.masked_xcorr (FFT)", lambda: _xcorr(sig, lagged, -60, 60, 16)[1],
         lambda: signal.masked_xcorr(sig, lagged, -60, 60, 16)[1]),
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
