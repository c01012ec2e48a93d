"""Benchmark: ``tt_angles`` against the SciPy path, measured side by side in one run.

SciPy path: ``Rotation.from_matrix(R).as_euler("YXY")`` + ISB branch conversion + θ1 + θ3.
Run ``python -m benchmarks.bench_angles [--n 1000000] [--repeat 3]``; prints frames/s of
both, their ratio (best of ``repeat``) and the max |difference| away from gimbal lock.
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.kinematics.angles import tt_angles, wrap_deg, yxy_to_isb_branch


def scipy_tt(R: np.ndarray) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        e = yxy_to_isb_branch(Rotation.from_matrix(R).as_euler("YXY", degrees=True))
    return np.column_stack([e[:, 0], -e[:, 1], wrap_deg(e[:, 0] + e[:, 2])])


def best_time(f, R: np.ndarray, repeat: int) -> tuple[float, np.ndarray]:
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f(R)
        best = min(best, time.perf_counter() - t0)
    return best, out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--n", type=int, default=1_000_000, help="number of rotations")
    parser.add_argument("--repeat", type=int, default=3, help="timing repeats (best kept)")
    args = parser.parse_args(argv)
    R = Rotation.random(args.n, random_state=0).as_matrix()
    t_ours, ours = best_time(tt_angles, R, args.repeat)
    t_scipy, ref = best_time(scipy_tt, R, args.repeat)
    away = (ref[:, 1] > 0.1) & (ref[:, 1] < 179.9)
    diff = np.abs((ours[away] - ref[away] + 180.0) % 360.0 - 180.0)
    print(
        f"n={args.n}: tt_angles {args.n / t_ours:,.0f} frames/s; "
        f"SciPy as_euler+branch+sum {args.n / t_scipy:,.0f} frames/s; "
        f"ratio {t_scipy / t_ours:.1f}x; max |diff| {diff.max():.2e} deg "
        f"({away.sum()} rotations away from gimbal lock)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
