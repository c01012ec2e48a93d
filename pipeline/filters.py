"""NaN-aware zero-lag Butterworth low-pass filter for marker and landmark trajectories.

A Butterworth low-pass of order ``order`` is designed as second-order sections
(:func:`scipy.signal.butter`) and applied forward and backward
(:func:`scipy.signal.sosfiltfilt`), which removes the phase lag; the effective order is
therefore ``2 * order`` and the gain at the cutoff is -6 dB instead of -3 dB.

Samples that are NaN (occlusions, gaps not interpolated) split a series into *finite runs*;
each run is filtered on its own, so NaN never leaks into the neighbouring samples. A run
not longer than the filter's padding (``3 * (2 * n_sections + 1)`` samples; for the
default 4th order: 15) cannot be filtered with ``sosfiltfilt``'s edge padding and is returned
**unfiltered** (its values are kept, not set to NaN).

Examples
--------
>>> import numpy as np
>>> t = np.arange(600) / 120.0
>>> x = np.sin(2 * np.pi * 1.0 * t)[:, None] + 0.0
>>> x[300:310] = np.nan
>>> y = lowpass(x, rate_hz=120.0, cutoff_hz=6.0)
>>> bool(np.isnan(y[300:310]).all()), bool(np.abs(y[50:250] - x[50:250]).max() < 0.01)
(True, True)
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import ConfigError
from pipeline.signal import run_bounds

__all__ = ["lowpass", "padding_samples"]


def _design(rate_hz: float, cutoff_hz: float, order: int) -> np.ndarray:
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError("rate_hz", f"must be a positive finite rate in Hz, got {rate_hz!r}")
    if not (np.isfinite(cutoff_hz) and 0 < cutoff_hz < rate_hz / 2):
        raise ConfigError(
            "lowpass_hz",
            f"must be between 0 and the Nyquist frequency {rate_hz / 2:g} Hz, got {cutoff_hz!r}",
        )
    if int(order) != order or order < 1:
        raise ConfigError("lowpass_order", f"must be a positive integer, got {order!r}")
    from scipy import signal  # imported when a filter is designed: slow to import

    return signal.butter(int(order), cutoff_hz, btype="low", fs=rate_hz, output="sos")


def padding_samples(order: int) -> int:
    """Padding ``sosfiltfilt`` uses by default for a Butterworth low-pass of ``order``.

    A finite run must be longer than this to be filtered.
    """
    n_sections = (int(order) + 1) // 2
    # butter's low-pass sections have no zero b2/a2 coefficients except a first-order one
    odd = int(order) % 2
    return 3 * (2 * n_sections + 1 - odd)


def lowpass(x: np.ndarray, rate_hz: float, cutoff_hz: float, order: int = 4) -> np.ndarray:
    """Zero-lag Butterworth low-pass along axis 0, filtering each finite run separately.

    Parameters
    ----------
    x
        (N, ...) samples (any unit) at ``rate_hz``; NaN marks missing samples. All trailing
        components of a sample (e.g. x, y, z of a landmark) are treated together: a sample is
        finite only if all of its components are.
    rate_hz
        Sampling rate (Hz).
    cutoff_hz
        Cutoff frequency (Hz) of the single-pass design, strictly below ``rate_hz / 2``.
    order
        Order of the single-pass design (the zero-lag filter's effective order is twice it).

    Returns
    -------
    Filtered copy of ``x``, float64, same shape; NaN where ``x`` had NaN (every component of
    a partially NaN sample is set to NaN). Runs of ``padding_samples(order)`` samples or
    fewer are left unfiltered.

    Raises
    ------
    ConfigError
        Cutoff outside (0, Nyquist) or bad order.
    """
    from scipy import signal

    sos = _design(float(rate_hz), float(cutoff_hz), order)
    arr = np.array(x, dtype=np.float64, copy=True)
    if arr.shape[0] == 0:
        return arr
    flat = arr.reshape(arr.shape[0], -1)
    finite = np.all(np.isfinite(flat), axis=1)
    flat[~finite] = np.nan
    pad = padding_samples(order)
    for start, stop in run_bounds(finite):
        if stop - start > pad:
            flat[start:stop] = signal.sosfiltfilt(sos, flat[start:stop], axis=0)
    return flat.reshape(arr.shape)
