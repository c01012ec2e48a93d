"""Small NaN-aware signal helpers (pure numpy): interpolation, moving mean, cross-correlation.

Everything is vectorised over whole signals; NaN marks a missing sample and never triggers a
RuntimeWarning.

Examples
--------
>>> import numpy as np
>>> interp_linear(np.array([0.5, 2.0, 5.0]), np.array([0.0, 1.0, 2.0]), np.array([0.0, 2.0, 4.0]))
array([ 1.,  4., nan])
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.errors import ShapeError

__all__ = [
    "interp_at",
    "interp_linear",
    "interp_with",
    "locate",
    "masked_xcorr",
    "median_inplace",
    "median_int",
    "moving_mean",
    "parabolic_peak",
    "robust_line",
    "runs",
]


def locate(xs: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``j = clip(searchsorted(xs, q, "right") - 1, 0, S - 2)``, exactly, with ``xs[j]`` and
    ``xs[j + 1]``, for ``q`` in ``[xs[0], xs[-1]]``.

    The interval is guessed from the mean spacing of ``xs`` ((S,) strictly increasing, S >= 2)
    and checked; a binary search only for the wrong guesses. About 3x faster than
    ``searchsorted`` on the nearly uniform device clocks met here.
    """
    s = xs.shape[0]
    first = float(xs[0])
    span = float(xs[-1]) - first
    if s < 3 or not span > 0:
        j = np.clip(np.searchsorted(xs, q, side="right") - 1, 0, s - 2)
        return j, xs[j], xs[j + 1]
    j = np.clip((q - first) * ((s - 1) / span), 0.0, s - 2).astype(np.int64)
    x0, x1 = xs[j], xs[j + 1]
    wrong = (x0 > q) | ((x1 <= q) & (j < s - 2))
    if wrong.any():
        k = np.flatnonzero(wrong)
        j[k] = jk = np.clip(np.searchsorted(xs, q[k], side="right") - 1, 0, s - 2)
        x0[k], x1[k] = xs[jk], xs[jk + 1]
    return j, x0, x1


def interp_at(
    x_new: np.ndarray, x: np.ndarray
) -> tuple[slice | np.ndarray, np.ndarray, np.ndarray]:
    """Where :func:`interp_linear` reads: ``(inside, j, w)``.

    ``x_new`` (N,) query abscissae, ``x`` (S >= 2,) strictly increasing. ``inside`` selects
    the queries within ``[x[0], x[-1]]`` (a slice when ``x_new`` is nondecreasing, else a
    mask); for those, in order, ``j`` is the interval and ``w`` the weight of ``y[j + 1]``.
    """
    inside: slice | np.ndarray
    if bool(np.all(x_new[1:] >= x_new[:-1])):
        inside = slice(
            int(np.searchsorted(x_new, x[0], side="left")),
            int(np.searchsorted(x_new, x[-1], side="right")),
        )
    else:
        inside = (x_new >= x[0]) & (x_new <= x[-1])
    q = x_new[inside]
    j, x0, x1 = locate(x, q)
    return inside, j, (q - x0) / (x1 - x0)


def interp_with(
    at: tuple[slice | np.ndarray, np.ndarray, np.ndarray], y: np.ndarray, n: int
) -> np.ndarray:
    """``interp_linear`` of ``y`` ((S,) or (S, C)) at the ``n`` queries located by
    :func:`interp_at`, bit for bit: NaN outside and next to a NaN sample that carries a
    non-zero weight."""
    inside, j, w = at
    y0, y1 = np.take(y, j, axis=0), np.take(y, j + 1, axis=0)
    val = y0 + (w if y.ndim == 1 else w[:, None]) * (y1 - y0)
    # never multiply a NaN by a zero weight: the exact sample at the nodes
    node = np.flatnonzero(w == 0.0)
    val[node] = y0[node]
    node = np.flatnonzero(w == 1.0)
    val[node] = y1[node]
    if val.shape[0] == n:
        return val
    out = np.empty((n,) + y.shape[1:])
    if isinstance(inside, slice):
        out[: inside.start] = np.nan
        out[inside] = val
        out[inside.stop :] = np.nan
    else:
        out.fill(np.nan)
        out[inside] = val
    return out


def interp_linear(x_new: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``y(x)`` at ``x_new``, NaN-aware.

    Parameters
    ----------
    x_new
        (N,) query abscissae (any order).
    x
        (S,) strictly increasing abscissae of the samples.
    y
        (S,) or (S, C) samples; NaN = missing.

    Returns
    -------
    (N,) or (N, C): NaN outside ``[x[0], x[-1]]`` and wherever a neighbour that carries a
    non-zero weight is NaN. Exact at the sample abscissae and on linear signals (up to
    rounding). To interpolate several series at the same queries, locate them once with
    :func:`interp_at` and apply :func:`interp_with` to each.
    """
    xq = np.asarray(x_new, dtype=np.float64)
    xs = np.asarray(x, dtype=np.float64)
    ys = np.asarray(y, dtype=np.float64)
    if xq.ndim != 1 or xs.ndim != 1 or ys.ndim not in (1, 2) or ys.shape[0] != xs.shape[0]:
        raise ShapeError(
            f"x_new must be (N,), x (S,) and y (S,) or (S, C); got {xq.shape}, {xs.shape} and {ys.shape}"
        )
    if xs.shape[0] >= 2:
        return interp_with(interp_at(xq, xs), ys, xq.shape[0])
    out = np.full((xq.shape[0],) + ys.shape[1:], np.nan)
    if xs.shape[0] == 1:  # one sample: defined at its abscissa only
        out[xq == xs[0]] = ys[0]
    return out


def moving_mean(y: np.ndarray, window: int) -> np.ndarray:
    """Centred NaN-aware moving mean over ``window`` samples (odd; NaN where no sample).

    Parameters
    ----------
    y
        (N,) signal, NaN = missing.
    window
        Window length in samples (made odd, at least 1).
    """
    a = np.asarray(y, dtype=np.float64)
    if a.ndim != 1:
        raise ShapeError(f"y must be (N,), got {a.shape}")
    n = a.shape[0]
    if n == 0:
        return np.empty(0)
    half = min(max(int(window), 1) // 2, n)
    ok = np.isfinite(a)
    c_val = np.empty(n + 1)
    c_val[0] = 0.0
    np.cumsum(np.where(ok, a, 0.0), out=c_val[1:])
    c_cnt = np.empty(n + 1, dtype=np.int64)
    c_cnt[0] = 0
    np.cumsum(ok, out=c_cnt[1:])

    def window_sums(c: np.ndarray) -> np.ndarray:
        # c[min(i + half + 1, n)] - c[max(i - half, 0)] for every i
        hi = np.empty(n, dtype=c.dtype)
        e = n - half  # the i with i + half + 1 <= n
        hi[:e] = c[half + 1 : half + 1 + e]
        hi[e:] = c[n]
        lo = np.empty(n, dtype=c.dtype)
        lo[:half] = c[0]
        lo[half:] = c[: n - half]
        return hi - lo

    cnt = window_sums(c_cnt)
    total = window_sums(c_val)
    return np.where(cnt > 0, total / np.maximum(cnt, 1), np.nan)


def _select(a: np.ndarray, r0: int, r1: int) -> None:
    """Partition ``a`` in place so that ``a[r0]`` and ``a[r1]`` (r0 <= r1) are those order
    statistics (always two distinct ranks: NumPy 2 selects one rank several times slower)."""
    n = a.shape[0]
    if r0 != r1:
        a.partition([r0, r1])
    elif n > 1:
        a.partition([r0 - 1, r0] if r0 > 0 else [0, 1])


def median_int(a: np.ndarray) -> float:
    """``np.median`` of a 1-D int64 array (same value): by counting when its values span a
    short range (sample intervals of a device clock), else by :func:`_median`."""
    lo, hi = int(a.min()), int(a.max())
    if hi - lo > 4096:
        return median_inplace(a.astype(np.float64))
    counts = np.cumsum(np.bincount(a - lo))
    n = a.shape[0]
    h = n // 2
    upper = lo + int(np.searchsorted(counts, h, side="right"))  # order statistic h
    if n % 2:
        return float(upper)
    lower = lo + int(np.searchsorted(counts, h - 1, side="right"))
    return (float(lower) + float(upper)) / 2.0


def median_inplace(a: np.ndarray) -> float:
    """``np.median`` of a finite 1-D array, the same value; reorders ``a``.

    Long arrays: the middle order statistics are selected among the values between two
    quantiles of an evenly spaced sample (one branch-free pass counts those below, one
    gathers those between; about 4 sample standard deviations of margin), and by a full
    partition only when that bracket misses them.
    """
    n = a.shape[0]
    h = n // 2
    if n < 2:
        return float(a[0])
    r0, r1 = (h, h) if n % 2 else (h - 1, h)
    if n >= 4096:
        sample = a[:: n // 1024].copy()
        m = sample.shape[0]
        k = int(2.0 * math.sqrt(m)) + 1
        i0, i1 = max(m // 2 - k, 0), min(m // 2 + k, m - 1)
        _select(sample, i0, i1)
        lo, hi = sample[i0], sample[i1]
        below = int(np.count_nonzero(a < lo))
        sub = np.take(a, np.flatnonzero((a >= lo) & (a <= hi)))
        if below <= r0 and r1 - below < sub.shape[0]:
            a, r0, r1 = sub, r0 - below, r1 - below
    _select(a, r0, r1)
    return float(a[r1]) if n % 2 else float((a[r0] + a[r1]) / 2.0)


def robust_line(
    x: np.ndarray, y: np.ndarray, fit_slope: bool = True, outlier_mad: float = 5.0
) -> tuple[float, float, float, float]:
    """Robust line ``y ≈ slope * x + intercept``.

    The slope is fitted by least squares on centred data, refitted once without the points
    beyond ``outlier_mad`` scaled MADs; the intercept is the median residual (robust to the
    one-sided delays of a transport latency). With ``fit_slope=False`` the slope is 1.
    Statistics of an unchanged set of kept points are reused, not recomputed.

    Returns
    -------
    slope, intercept, scale, slope_se
        ``scale`` is the scaled MAD of the final residuals (units of y); ``slope_se`` the
        standard error of the slope from that scale (0 when the slope is not fitted).
    """
    xs = np.asarray(x, dtype=np.float64)
    ys = np.asarray(y, dtype=np.float64)
    ok = np.isfinite(xs) & np.isfinite(ys)
    if not ok.all():
        xs, ys = xs[ok], ys[ok]
    if xs.ndim != 1 or xs.shape[0] < 2:
        raise ShapeError("robust_line needs at least two finite points")
    x0, y0 = xs[0], ys[0]  # centre on the first point for precision (large absolute times)
    dx, dy = xs - x0, ys - y0
    keep: np.ndarray | None = None  # None: every point
    slope = 1.0
    sxx = 0.0
    stale = False  # whether keep changed after the last statistics
    for _ in range(2):
        kdx = dx if keep is None else dx[keep]
        if fit_slope:
            kdy = dy if keep is None else dy[keep]
            mx, my = kdx.mean(), kdy.mean()
            cx = kdx - mx
            sxx = np.sum(cx**2)
            slope = float(np.sum(cx * (kdy - my)) / sxx) if sxx > 0 else 1.0
        res = dy - slope * dx
        kres = res.copy() if keep is None else res[keep]
        med = median_inplace(kres)
        scale = 1.4826 * median_inplace(np.abs(kres - med))
        stale = False
        new_keep = np.abs(res - med) <= outlier_mad * max(scale, 1e-12)
        same = bool(new_keep.all()) if keep is None else np.array_equal(new_keep, keep)
        if new_keep.sum() < 2 or same:
            break
        keep, stale = new_keep, True
    if stale:  # the last round changed the kept points: their statistics afresh
        kres = res[keep]
        med = median_inplace(kres)
        scale = 1.4826 * median_inplace(np.abs(kres - med))
        if fit_slope:
            kdx = dx[keep]
            sxx = np.sum((kdx - kdx.mean()) ** 2)
    intercept = float(y0 + med - slope * x0)
    slope_se = 0.0
    if fit_slope:
        slope_se = float(scale) / math.sqrt(float(sxx)) if sxx > 0 else math.inf
    return slope, intercept, float(scale), slope_se


def masked_xcorr(
    x: np.ndarray, y: np.ndarray, lag_min: int, lag_max: int, min_overlap: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """Normalised (Pearson) cross-correlation of two NaN-masked, uniformly sampled signals.

    ``r[k] = corr(x[i + k], y[i])`` over the indices where both are finite, for integer lags
    ``k`` in ``[lag_min, lag_max]``. If ``x(t) = y(t - k dt)``, the peak is at ``k``. Computed
    with FFTs (all the masked sums at once), so O((N + M) log(N + M)).

    Parameters
    ----------
    x, y
        (N,) and (M,) signals on the same sample spacing, NaN = missing.
    lag_min, lag_max
        Lag range (samples), inclusive.
    min_overlap
        Lags with fewer common finite samples give NaN.

    Returns
    -------
    lags : (L,) int64 lags.
    r : (L,) correlation in [-1, 1], NaN where undefined.
    """
    a = np.asarray(x, dtype=np.float64)
    b = np.asarray(y, dtype=np.float64)
    ma, mb = np.isfinite(a), np.isfinite(b)
    a0, b0 = np.where(ma, a, 0.0), np.where(mb, b, 0.0)
    size = 1 << int(np.ceil(np.log2(max(a.shape[0] + b.shape[0], 2))))
    fa = np.fft.rfft(np.stack([a0, a0 * a0, ma.astype(np.float64)]), size)
    fb = np.conj(np.fft.rfft(np.stack([b0, b0 * b0, mb.astype(np.float64)]), size))

    def corr(i: int, j: int) -> np.ndarray:
        return np.fft.irfft(fa[i] * fb[j], size)

    sxy, sx, sy = corr(0, 0), corr(0, 2), corr(2, 0)
    sxx, syy, n = corr(1, 2), corr(2, 1), np.rint(corr(2, 2))
    lags = np.arange(int(lag_min), int(lag_max) + 1, dtype=np.int64)
    valid = (lags > -b.shape[0]) & (lags < a.shape[0])
    idx = np.mod(lags, size)
    num = n[idx] * sxy[idx] - sx[idx] * sy[idx]
    vx = n[idx] * sxx[idx] - sx[idx] ** 2
    vy = n[idx] * syy[idx] - sy[idx] ** 2
    good = valid & (n[idx] >= min_overlap) & (vx > 0) & (vy > 0)
    r = np.full(lags.shape[0], np.nan)
    r[good] = num[good] / np.sqrt(vx[good] * vy[good])
    return lags, np.clip(r, -1.0, 1.0)


def parabolic_peak(values: np.ndarray, i: int) -> float:
    """Sub-sample offset in [-0.5, 0.5] of the extremum of a parabola through ``values[i-1:i+2]``.

    Returns 0 at the ends or when a neighbour is NaN or the three points are collinear.
    """
    if i <= 0 or i >= len(values) - 1:
        return 0.0
    ym, y0, yp = float(values[i - 1]), float(values[i]), float(values[i + 1])
    den = ym - 2.0 * y0 + yp
    if not np.isfinite(den) or den == 0.0:
        return 0.0
    return float(np.clip(0.5 * (ym - yp) / den, -0.5, 0.5))


def runs(mask: np.ndarray) -> np.ndarray:
    """Run labels of the True stretches of a boolean mask: (N,) int64, -1 where False.

    >>> runs(np.array([True, True, False, True])).tolist()
    [0, 0, -1, 1]
    """
    m = np.asarray(mask, dtype=bool)
    start = m & ~np.concatenate([[False], m[:-1]])
    label = np.cumsum(start) - 1
    return np.where(m, label, -1).astype(np.int64)
