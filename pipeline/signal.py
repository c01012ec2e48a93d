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
    "interp_linear",
    "masked_xcorr",
    "moving_mean",
    "parabolic_peak",
    "robust_line",
    "runs",
]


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
    rounding).
    """
    xq = np.asarray(x_new, dtype=np.float64)
    xs = np.asarray(x, dtype=np.float64)
    ys = np.asarray(y, dtype=np.float64)
    if xs.ndim != 1 or ys.shape[0] != xs.shape[0] or ys.ndim not in (1, 2):
        raise ShapeError(f"x must be (S,) and y (S,) or (S, C); got {xs.shape} and {ys.shape}")
    flat = ys.ndim == 1
    y2 = ys[:, None] if flat else ys
    out = np.full((xq.shape[0], y2.shape[1]), np.nan)
    if xs.shape[0] == 0:
        return out[:, 0] if flat else out
    inside = (xq >= xs[0]) & (xq <= xs[-1])
    if xs.shape[0] == 1:
        out[inside] = y2[0]
        return out[:, 0] if flat else out
    q = xq[inside]
    j = np.clip(np.searchsorted(xs, q, side="right") - 1, 0, xs.shape[0] - 2)
    x0, x1 = xs[j], xs[j + 1]
    w = ((q - x0) / (x1 - x0))[:, None]
    y0, y1 = y2[j], y2[j + 1]
    # never multiply a NaN by a zero weight: pick the exact sample at the nodes
    val = np.where(w == 0.0, y0, np.where(w == 1.0, y1, y0 + w * (y1 - y0)))
    out[inside] = val
    return out[:, 0] if flat else out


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
    half = max(int(window), 1) // 2
    ok = np.isfinite(a)
    c_val = np.concatenate([[0.0], np.cumsum(np.where(ok, a, 0.0))])
    c_cnt = np.concatenate([[0], np.cumsum(ok)])
    idx = np.arange(a.shape[0])
    lo = np.clip(idx - half, 0, a.shape[0])
    hi = np.clip(idx + half + 1, 0, a.shape[0])
    cnt = c_cnt[hi] - c_cnt[lo]
    total = c_val[hi] - c_val[lo]
    return np.where(cnt > 0, total / np.maximum(cnt, 1), np.nan)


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


def robust_line(
    x: np.ndarray, y: np.ndarray, fit_slope: bool = True, outlier_mad: float = 5.0
) -> tuple[float, float, float, float]:
    """Robust line ``y ≈ slope * x + intercept``.

    The slope is fitted by least squares on centred data, refitted once without the points
    beyond ``outlier_mad`` scaled MADs; the intercept is the median residual (robust to the
    one-sided delays of a transport latency). With ``fit_slope=False`` the slope is 1.

    Returns
    -------
    slope, intercept, scale, slope_se
        ``scale`` is the scaled MAD of the final residuals (units of y); ``slope_se`` the
        standard error of the slope from that scale (0 when the slope is not fitted).
    """
    xs = np.asarray(x, dtype=np.float64)
    ys = np.asarray(y, dtype=np.float64)
    ok = np.isfinite(xs) & np.isfinite(ys)
    xs, ys = xs[ok], ys[ok]
    if xs.shape[0] < 2:
        raise ShapeError("robust_line needs at least two finite points")
    x0, y0 = xs[0], ys[0]  # centre on the first point for precision (large absolute times)
    dx, dy = xs - x0, ys - y0
    keep = np.ones(dx.shape[0], dtype=bool)
    slope = 1.0
    for _ in range(2):
        if fit_slope:
            mx, my = dx[keep].mean(), dy[keep].mean()
            sxx = np.sum((dx[keep] - mx) ** 2)
            slope = float(np.sum((dx[keep] - mx) * (dy[keep] - my)) / sxx) if sxx > 0 else 1.0
        res = dy - slope * dx
        med = np.median(res[keep])
        scale = 1.4826 * np.median(np.abs(res[keep] - med))
        new_keep = np.abs(res - med) <= outlier_mad * max(scale, 1e-12)
        if new_keep.sum() < 2 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    res = dy - slope * dx
    med = float(np.median(res[keep]))
    scale = float(1.4826 * np.median(np.abs(res[keep] - med)))
    intercept = float(y0 + med - slope * x0)
    slope_se = 0.0
    if fit_slope:
        sxx = float(np.sum((dx[keep] - dx[keep].mean()) ** 2))
        slope_se = scale / math.sqrt(sxx) if sxx > 0 else math.inf
    return slope, intercept, scale, slope_se


def runs(mask: np.ndarray) -> np.ndarray:
    """Run labels of the True stretches of a boolean mask: (N,) int64, -1 where False.

    >>> runs(np.array([True, True, False, True])).tolist()
    [0, 0, -1, 1]
    """
    m = np.asarray(mask, dtype=bool)
    start = m & ~np.concatenate([[False], m[:-1]])
    label = np.cumsum(start) - 1
    return np.where(m, label, -1).astype(np.int64)
