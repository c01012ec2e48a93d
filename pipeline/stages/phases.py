"""Phases stage: pushes and recoveries from the SmartWheel forces, mapped to marker frames.

A *push* starts when the total pushrim force ``|F|`` rises above ``start_threshold_n``
(5 N) and ends when it falls below ``end_threshold_n`` (2 N) (hysteresis); pushes separated
by less than ``min_phase_s`` (0.1 s) are merged, pushes shorter than that are dropped, and a
push must peak at ``min_peak_force_n`` (25 N) or more (the values of Kinetics Toolkit's
SmartWheel tutorial). ``criterion="moment"`` uses ``|Mz|`` and the ``*_nm`` thresholds instead.
Boundaries are found at the native wheel rate, with the threshold crossing located between
samples by linear interpolation, on the marker clock (the sync stage's ``time_s``).

Pushes are numbered from 1 in each sprint (trial). Cycle ``n`` is push ``n`` followed by
recovery ``n``, from the end of push ``n`` to the start of push ``n + 1``; the recovery after
the last push is incomplete and is not a cycle. A marker frame belongs to a phase if its time
is in ``[start_s, end_s)``.

Exclusions (each recorded in ``excluded_reason``; several are joined with ``"; "``):

- cycles ``n <= exclude_first_pushes`` (2): transitional (Chénier et al., pushes 1 and 2);
- braking pushes (mean Mz < 0 N m) and their recovery, when ``exclude_braking`` (default);
- phases not entirely inside the marker recording, or containing no marker frame;
- phases whose fraction of frames with missing angles exceeds ``max_missing_fraction``
  (0.2: more than a fifth of the phase's frames without angles makes its min/max unreliable).

Offsets: with ``offset_removal="recovery"`` the offsets of the six channels (a + b sin θ +
c cos θ of the wheel angle, Chénier et al. 2017, :mod:`pipeline.offsets`) are fitted on the
recovery samples and removed, then the pushes re-detected and the fit redone on the new
recoveries, ``offset_iterations`` times or until the pushes no longer change. The first
recoveries come from the ``|Mz|`` criterion on the raw signals, because force offsets of a few
newtons can keep ``|F|`` above the thresholds all through the recoveries (on the real
``pushrimkinetics_offsets_propulsion.csv`` a fit seeded with ``|F|`` diverges); samples within
:data:`RECOVERY_MARGIN_S` of a push are left out. With ``"baseline"`` a model fitted on a
baseline recording (the wheel turned by hand) is passed in.

Examples
--------
>>> import numpy as np
>>> t = np.arange(0, 3, 1 / 240)
>>> f = np.where((t > 1.0) & (t < 1.5), 60.0 * np.sin(np.pi * (t - 1.0) / 0.5), 0.0)
>>> forces = np.column_stack([f, np.zeros_like(t), np.zeros_like(t)])
>>> moments = np.column_stack([np.zeros_like(t), np.zeros_like(t), f * 0.25])
>>> p = detect_pushes(t, forces, moments)
>>> len(p), round(float(p.start_s[0]), 3), bool(p.braking[0])
(1, 1.013, False)
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from pipeline.errors import ConfigError, ShapeError
from pipeline.offsets import OffsetModel, fit_offsets
from pipeline.signal import runs

__all__ = [
    "PARAMETER_DOCS",
    "PhaseParams",
    "Phases",
    "Pushes",
    "assign_phases",
    "build_phases",
    "cycles_schema",
    "detect_pushes",
    "label_angles",
    "phase_labels",
    "missing_from_angles",
    "run",
    "run_from_angles",
]

PUSH = "push"
RECOVERY = "recovery"

#: Documentation of every :class:`PhaseParams` field: meaning, unit and default.
PARAMETER_DOCS: dict[str, str] = {
    "criterion": "signal that delimits pushes: 'force' (total force |F|) or 'moment' (|Mz|); "
    "default 'force'",
    "start_threshold_n": "|F| above which a push starts (N); default 5.0",
    "end_threshold_n": "|F| below which a push ends (N); default 2.0",
    "min_peak_force_n": "smallest peak |F| of a push (N); default 25.0",
    "start_threshold_nm": "|Mz| above which a push starts, criterion 'moment' (N m); default 1.5",
    "end_threshold_nm": "|Mz| below which a push ends, criterion 'moment' (N m); default 0.5",
    "min_peak_moment_nm": "smallest peak |Mz| of a push, criterion 'moment' (N m); default 5.0",
    "min_phase_s": "shortest push and shortest recovery (s): shorter pushes are dropped, pushes "
    "separated by a shorter recovery are merged; default 0.1",
    "exclude_first_pushes": "cycles (push + recovery) 1..k of each sprint excluded as "
    "transitional (count); default 2",
    "exclude_braking": "exclude pushes with negative mean Mz (braking) and their recovery "
    "(bool); default True",
    "max_missing_fraction": "largest fraction (0-1) of a phase's marker frames with missing "
    "angles before the phase is excluded; default 0.2",
    "offset_removal": "SmartWheel offset removal before thresholding: 'none', 'recovery' (fit "
    "on the trial's recoveries, iterated) or 'baseline' (a model fitted on a baseline "
    "recording); default 'none'",
    "offset_iterations": "detect / fit-on-recoveries / re-detect rounds for offset_removal "
    "'recovery' (count); default 3",
    "max_constant_s": "a stretch longer than this (s) where Fx, Fy, Fz and Mz all repeat the "
    "same value while |F| >= start_threshold_n is taken as SmartWheel saturation: phases "
    "overlapping it are excluded ('wheel saturated'); default 0.1",
}


@dataclass(frozen=True)
class PhaseParams:
    """Parameters of push/recovery detection (see :data:`PARAMETER_DOCS` for each field)."""

    criterion: Literal["force", "moment"] = "force"
    start_threshold_n: float = 5.0
    end_threshold_n: float = 2.0
    min_peak_force_n: float = 25.0
    start_threshold_nm: float = 1.5
    end_threshold_nm: float = 0.5
    min_peak_moment_nm: float = 5.0
    min_phase_s: float = 0.1
    exclude_first_pushes: int = 2
    exclude_braking: bool = True
    max_missing_fraction: float = 0.2
    offset_removal: Literal["none", "recovery", "baseline"] = "none"
    offset_iterations: int = 3
    max_constant_s: float = 0.1

    def __post_init__(self) -> None:
        def bad(name: str, problem: str) -> ConfigError:
            return ConfigError(f"phases.{name}", problem)

        if self.criterion not in ("force", "moment"):
            raise bad("criterion", f"must be 'force' or 'moment', got {self.criterion!r}")
        if self.offset_removal not in ("none", "recovery", "baseline"):
            raise bad(
                "offset_removal",
                f"must be 'none', 'recovery' or 'baseline', got {self.offset_removal!r}",
            )
        for lo, hi in (
            ("end_threshold_n", "start_threshold_n"),
            ("end_threshold_nm", "start_threshold_nm"),
        ):
            a, b = getattr(self, lo), getattr(self, hi)
            if not (math.isfinite(a) and math.isfinite(b) and 0 <= a <= b):
                raise bad(lo, f"must satisfy 0 <= {lo} ({a}) <= {hi} ({b})")
        for name in ("min_peak_force_n", "min_peak_moment_nm", "min_phase_s", "max_constant_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise bad(name, f"must be a finite number >= 0, got {v!r}")
        if not (0.0 <= self.max_missing_fraction <= 1.0):
            raise bad("max_missing_fraction", f"must be in [0, 1], got {self.max_missing_fraction}")
        if int(self.exclude_first_pushes) != self.exclude_first_pushes or self.exclude_first_pushes < 0:
            raise bad("exclude_first_pushes", f"must be an integer >= 0, got {self.exclude_first_pushes}")
        if int(self.offset_iterations) != self.offset_iterations or self.offset_iterations < 1:
            raise bad("offset_iterations", f"must be an integer >= 1, got {self.offset_iterations}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-serialisable)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PhaseParams:
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        known = {f.name for f in fields(cls)}
        extra = sorted(set(d) - known)
        if extra:
            raise ConfigError(f"phases.{extra[0]}", "unknown parameter")
        return cls(**d)


# --------------------------------------------------------------------------------------------
# Detection on the wheel samples
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Pushes:
    """Pushes detected on one wheel, on the clock of the ``time_s`` given.

    Attributes
    ----------
    start_s, end_s
        (P,) push start and end (s), sub-sample (threshold crossing interpolated).
    start_index, end_index
        (P,) first sample of the push and first sample after it (native wheel samples).
    peak_force_n
        (P,) peak total force |F| during the push (N, after offset removal).
    mean_mz_nm
        (P,) mean propulsive moment Mz during the push (N m, after offset removal).
    braking
        (P,) True where ``mean_mz_nm < 0``.
    offsets
        The offset model removed before detection, if any.
    forces, moments
        (S, 3) the signals detection used (offsets removed), N and N m.
    saturated
        (K, 2) [start_s, end_s] of stretches where the raw Fx, Fy, Fz and Mz stay exactly
        constant for more than ``max_constant_s`` at a force above the start threshold.
    recovery_peak_force_n, recovery_mean_mz_nm
        (P - 1,) the same over each recovery, from the end of a push to the start of the next
        (N, N m), as :func:`build_phases` reports them; None when not computed (it then
        computes them from ``forces`` and ``moments``).
    """

    start_s: np.ndarray
    end_s: np.ndarray
    start_index: np.ndarray
    end_index: np.ndarray
    peak_force_n: np.ndarray
    mean_mz_nm: np.ndarray
    braking: np.ndarray
    offsets: OffsetModel | None = None
    forces: np.ndarray | None = field(default=None, repr=False)
    moments: np.ndarray | None = field(default=None, repr=False)
    saturated: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    recovery_peak_force_n: np.ndarray | None = field(default=None, repr=False)
    recovery_mean_mz_nm: np.ndarray | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return int(self.start_s.shape[0])


def _hysteresis(signal: np.ndarray, hi: float, lo: float) -> np.ndarray:
    """(S,) bool state: on above ``hi``, off below ``lo``, held in between; NaN switches off."""
    n = signal.shape[0]
    code = np.full(n, -1, dtype=np.int8)
    with np.errstate(invalid="ignore"):
        code[signal > hi] = 1
        code[(signal < lo) | ~np.isfinite(signal)] = 0
    idx_type = np.int32 if n < 2**31 else np.int64
    idx = np.where(code >= 0, np.arange(n, dtype=idx_type), idx_type(-1))
    np.maximum.accumulate(idx, out=idx)
    return np.where(idx >= 0, code[np.maximum(idx, 0)] == 1, False)


def _norm3(v: np.ndarray) -> np.ndarray:
    """(S,) row norms of an (S, 3) array: ``sqrt((x**2 + y**2) + z**2)``, the very sums of
    ``np.sqrt(np.sum(v**2, axis=1))`` (same order) without numpy's slow 3-wide reduction."""
    with np.errstate(invalid="ignore"):
        return np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2 + v[:, 2] ** 2)


def _crossing(t: np.ndarray, s: np.ndarray, i: np.ndarray, level: float) -> np.ndarray:
    """Time where ``s`` crosses ``level`` between samples ``i - 1`` and ``i`` (linear)."""
    out = t[i].astype(np.float64)
    ok = i > 0
    j = i[ok]
    s0, s1 = s[j - 1], s[j]
    t0, t1 = t[j - 1], t[j]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = (level - s0) / (s1 - s0)
    good = np.isfinite(frac)
    frac = np.clip(np.where(good, frac, 1.0), 0.0, 1.0)
    out[ok] = t0 + frac * (t1 - t0)
    return out


def _finite_counts(finite: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Number of finite samples in each ``[start, end)`` (``end - start`` when all are)."""
    if finite.all():
        return ends - starts
    ccnt = np.concatenate([[0], np.cumsum(finite)])
    return ccnt[ends] - ccnt[starts]


def _interval_max(values: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Max of ``values`` over each ``[start, end)`` sample range (any order, overlaps
    allowed), NaN-aware: empty or all-NaN ranges give NaN."""
    n = values.shape[0]
    if starts.size == 0:
        return np.zeros(0)
    finite = np.isfinite(values)
    cnt = _finite_counts(finite, starts, ends)
    arr = np.append(values if finite.all() else np.where(finite, values, -np.inf), -np.inf)
    idx = np.empty(2 * starts.size, dtype=np.int64)
    idx[0::2] = np.minimum(starts, n)
    idx[1::2] = np.minimum(ends, n)
    peak = np.maximum.reduceat(arr, idx)[0::2]
    peak[(cnt == 0) | ~np.isfinite(peak)] = np.nan
    return peak


def _interval_mean(values: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Mean of ``values`` over each ``[start, end)`` sample range, NaN-aware (differences of
    one cumulative sum over the whole signal, so a range's mean does not depend on the
    others); empty or all-NaN ranges give NaN."""
    if starts.size == 0:
        return np.zeros(0)
    finite = np.isfinite(values)
    cnt = _finite_counts(finite, starts, ends)
    csum = np.concatenate([[0.0], np.cumsum(values if finite.all() else np.where(finite, values, 0.0))])
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, (csum[ends] - csum[starts]) / np.maximum(cnt, 1), np.nan)


def _detect_once(
    t: np.ndarray,
    forces: np.ndarray,
    moments: np.ndarray,
    params: PhaseParams,
    total: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(start_s, end_s, start_index, end_index, peak) of the pushes on signals already
    corrected (``total``: ``|forces|`` when already computed); ``peak`` is that of the
    criterion's signal (|F| or |Mz|)."""
    if params.criterion == "force":
        sig = _norm3(forces) if total is None else total
        hi, lo, min_peak = params.start_threshold_n, params.end_threshold_n, params.min_peak_force_n
    else:
        sig = np.abs(moments[:, 2])
        hi, lo, min_peak = params.start_threshold_nm, params.end_threshold_nm, params.min_peak_moment_nm
    state = _hysteresis(sig, hi, lo)
    d = np.diff(state.astype(np.int8), prepend=np.int8(0), append=np.int8(0))
    si = np.flatnonzero(d == 1)
    ei = np.flatnonzero(d == -1)
    # pushes cut by the start or the end of the recording are incomplete: dropped
    keep = (si > 0) & (ei < sig.shape[0])
    si, ei = si[keep], ei[keep]
    if si.size == 0:
        e = np.zeros(0)
        return e, e, si.astype(np.int64), ei.astype(np.int64), e
    ts = _crossing(t, sig, si, hi)
    te = _crossing(t, sig, ei, lo)
    # merge pushes separated by a recovery shorter than min_phase_s
    new_group = np.concatenate([[True], (ts[1:] - te[:-1]) >= params.min_phase_s])
    first = np.flatnonzero(new_group)
    last = np.concatenate([first[1:] - 1, [si.size - 1]])
    ts, si = ts[first], si[first]
    te, ei = te[last], ei[last]
    # drop pushes shorter than min_phase_s, then pushes that do not peak high enough
    ok = (te - ts) >= params.min_phase_s
    ts, te, si, ei = ts[ok], te[ok], si[ok], ei[ok]
    peak = _interval_max(sig, si, ei)
    ok = np.nan_to_num(peak, nan=-np.inf) >= min_peak
    return ts[ok], te[ok], si[ok].astype(np.int64), ei[ok].astype(np.int64), peak[ok]


#: Samples within this margin (s) of a push are left out of the offset fit on recoveries.
RECOVERY_MARGIN_S = 0.05


def _recovery_mask(n: int, si: np.ndarray, ei: np.ndarray, pad: int) -> np.ndarray:
    """(n,) True outside every push widened by ``pad`` samples on each side."""
    return ~_inside_mask(n, np.maximum(si - pad, 0), np.minimum(ei + pad, n))


def _inside_mask(n: int, si: np.ndarray, ei: np.ndarray) -> np.ndarray:
    inside = np.zeros(n + 1, dtype=np.int64)
    np.add.at(inside, si, 1)
    np.add.at(inside, ei, -1)
    return np.cumsum(inside)[:n] > 0


def detect_pushes(
    time_s: np.ndarray,
    forces: np.ndarray,
    moments: np.ndarray,
    params: PhaseParams | None = None,
    *,
    angle_rad: np.ndarray | None = None,
    baseline: OffsetModel | None = None,
) -> Pushes:
    """Detect the pushes of one wheel.

    Parameters
    ----------
    time_s
        (S,) sample times (s), increasing (any clock; the sync stage gives the marker clock).
    forces
        (S, 3) Fx, Fy, Fz (N), wheel frame. NaN samples count as "not pushing".
    moments
        (S, 3) Mx, My, Mz (N m); Mz is the propulsive moment (positive forward).
    params
        Detection parameters; default :class:`PhaseParams()`.
    angle_rad
        (S,) wheel angle (rad); required when ``params.offset_removal`` is not ``"none"``.
    baseline
        Offset model of the 6 channels (Fx Fy Fz Mx My Mz) fitted on a baseline recording with
        :func:`pipeline.offsets.fit_offsets`; required for ``offset_removal="baseline"``.

    Returns
    -------
    Pushes
        Sorted, non-overlapping pushes.
    """
    params = params or PhaseParams()
    t = np.ascontiguousarray(time_s, dtype=np.float64)
    f = np.asarray(forces, dtype=np.float64)
    m = np.asarray(moments, dtype=np.float64)
    n = t.shape[0]
    if t.ndim != 1 or f.shape != (n, 3) or m.shape != (n, 3):
        raise ShapeError(
            f"time_s (S,), forces (S, 3), moments (S, 3) expected, got {t.shape}, {f.shape}, {m.shape}"
        )
    model: OffsetModel | None = None
    fc, mc = f, m  # the signals detection uses (offsets removed)
    if params.offset_removal != "none":
        raw = np.concatenate([f, m], axis=1)
        corrected = raw
        if angle_rad is None:
            raise ConfigError("phases.offset_removal", f"{params.offset_removal!r} needs the wheel angle")
        theta = np.asarray(angle_rad, dtype=np.float64)
        if theta.shape != (n,):
            raise ShapeError(f"angle_rad must have shape ({n},), got {theta.shape}")
        if params.offset_removal == "baseline":
            if baseline is None:
                raise ConfigError("phases.offset_removal", "'baseline' needs an offset model fitted on a baseline recording")
            model = baseline
            corrected = model.remove(theta, raw)
        else:
            # seed the recoveries with |Mz|, which force offsets barely touch (the force
            # offsets can keep |F| above the thresholds through the recoveries)
            seed = replace(params, criterion="moment")
            _, _, si, ei, _ = _detect_once(t, raw[:, :3], raw[:, 3:], seed)
            dt = float(np.median(np.diff(t))) if n > 1 else 1.0
            pad = int(math.ceil(RECOVERY_MARGIN_S / dt)) if dt > 0 else 0
            prev: tuple[np.ndarray, np.ndarray] | None = None
            for _ in range(int(params.offset_iterations)):
                model = fit_offsets(theta, raw, _recovery_mask(n, si, ei, pad))
                corrected = model.remove(theta, raw)
                _, _, si, ei, _ = _detect_once(t, corrected[:, :3], corrected[:, 3:], params)
                if prev is not None and np.array_equal(prev[0], si) and np.array_equal(prev[1], ei):
                    break
                prev = (si, ei)
        fc, mc = corrected[:, :3], corrected[:, 3:]
    total = _norm3(fc)
    ts, te, si, ei, peak = _detect_once(t, fc, mc, params, total)
    p = si.size
    rs, re_ = ei[:-1], si[1:]  # the recoveries between the pushes
    if params.criterion != "force":  # the detection peaks are those of |Mz|
        peak = _interval_max(total, si, ei)
    rec_peak = _interval_max(total, rs, re_)
    # one cumulative sum of Mz for the pushes and the recoveries
    mz = _interval_mean(mc[:, 2], np.concatenate([si, rs]), np.concatenate([ei, re_]))
    mean_mz, rec_mz = mz[:p], mz[p:]
    with np.errstate(invalid="ignore"):
        braking = mean_mz < 0
    raw_total = total if params.offset_removal == "none" else _norm3(f)
    return Pushes(ts, te, si, ei, peak, mean_mz, braking, model, fc, mc,
                  _saturated_stretches(t, f, m, raw_total, params), rec_peak, rec_mz)


def _saturated_stretches(
    t: np.ndarray, forces: np.ndarray, moments: np.ndarray, total: np.ndarray, params: PhaseParams
) -> np.ndarray:
    """(K, 2) [start_s, end_s] where the raw Fx, Fy, Fz and Mz repeat exactly (a clipped,
    saturated SmartWheel) for more than ``max_constant_s`` while |F| (``total``, of the raw
    forces) >= ``start_threshold_n``."""
    if t.shape[0] < 2:
        return np.zeros((0, 2))
    with np.errstate(invalid="ignore"):
        cand = total[1:] >= params.start_threshold_n
    for sig in (forces[:, 0], forces[:, 1], forces[:, 2], moments[:, 2]):
        if not cand.any():
            return np.zeros((0, 2))
        cand &= sig[1:] == sig[:-1]
    label = runs(cand)
    if label.max(initial=-1) < 0:
        return np.zeros((0, 2))
    idx = np.flatnonzero(label >= 0)
    lab = label[idx]
    first = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
    lo = idx[first]  # sample i where sig[i+1] == sig[i]: the stretch spans samples lo..hi+1
    hi = idx[np.r_[first[1:] - 1, idx.shape[0] - 1]] + 1
    out = np.stack([t[lo], t[hi]], axis=1)
    return out[(out[:, 1] - out[:, 0]) > params.max_constant_s]


# --------------------------------------------------------------------------------------------
# Phases on the marker frames
# --------------------------------------------------------------------------------------------


def cycles_schema() -> pa.Schema:
    """Arrow schema of :meth:`Phases.cycles_table` (the ``cycles`` table without id columns)."""
    return pa.schema(
        [
            pa.field("cycle", pa.int32(), False),
            pa.field("phase", pa.string(), False),
            pa.field("start_s", pa.float64(), False),
            pa.field("end_s", pa.float64(), False),
            pa.field("duration_s", pa.float64(), False),
            pa.field("peak_force_n", pa.float64()),
            pa.field("mean_mz_nm", pa.float64()),
            pa.field("braking", pa.bool_(), False),
            pa.field("included", pa.bool_(), False),
            pa.field("excluded_reason", pa.string()),
        ]
    )


def assign_phases(
    time_s: np.ndarray, start_s: np.ndarray, end_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Phase code and cycle of each time, given sorted disjoint pushes.

    Returns ``(code, cycle)``: code 0 = no phase, 1 = push, 2 = recovery; cycle from 1, -1 for
    none. A time in ``[start_n, end_n)`` is push n, in ``[end_n, start_{n+1})`` recovery n;
    times before the first push or after the end of the last one have no phase.
    """
    code, cycle, _ = _assign(time_s, start_s, end_s)
    return code, cycle


def _assign(
    time_s: np.ndarray, start_s: np.ndarray, end_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`assign_phases` and the phase row of each time (push n is row 2n - 2, recovery n
    row 2n - 1, as :func:`build_phases` orders them; -1 for none)."""
    t = np.asarray(time_s, dtype=np.float64)
    p = start_s.shape[0]
    if p == 0:
        return (np.zeros(t.shape, dtype=np.int8), np.full(t.shape, -1, dtype=np.int32),
                np.full(t.shape, -1, dtype=np.int64))
    bounds = np.empty(2 * p)
    bounds[0::2] = start_s
    bounds[1::2] = end_s
    # k: index of the last bound <= t (-1 before the first) = the phase row
    k = _last_bound(t, bounds)
    valid = (k >= 0) & (k < 2 * p - 1) & np.isfinite(t)
    code = np.where(valid, (k & 1) + 1, 0).astype(np.int8)
    cycle = np.where(valid, (k >> 1) + 1, -1).astype(np.int32)
    return code, cycle, np.where(valid, k, -1)


def _last_bound(t: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """``np.searchsorted(bounds, t, side="right") - 1``: the index of the last bound <= each
    time. When the times come in a few ascending blocks (one per method, frames in order)
    the few bounds are located in each block instead of every time among the bounds; the
    counts are the same."""
    k = None
    if t.ndim == 1 and t.size > 1 and bool(np.all(bounds[1:] >= bounds[:-1])):
        with np.errstate(invalid="ignore"):
            down = np.flatnonzero(~(t[1:] >= t[:-1])) + 1  # block starts (NaN: ends a block)
        if down.size <= 16 and not np.isnan(t[down]).any() and not np.isnan(t[0]):
            edges = [0, *down.tolist(), t.size]
            ks = np.arange(-1, bounds.size, dtype=np.int64)
            parts = []
            for a, b in zip(edges[:-1], edges[1:], strict=True):
                blk = t[a:b]
                if np.isnan(blk[-1]):  # NaN inside a block: the general way
                    break
                pos = np.searchsorted(blk, bounds, side="left")
                parts.append(np.repeat(ks, np.diff(pos, prepend=0, append=b - a)))
            else:
                k = parts[0] if len(parts) == 1 else np.concatenate(parts)
    if k is None:
        k = np.searchsorted(bounds, t, side="right") - 1
    return k


@dataclass(frozen=True, eq=False)
class Phases:
    """Pushes and recoveries of one trial side, and their marker-frame labels.

    Attributes
    ----------
    side
        The wheel (= recorded) side.
    marker_time_s
        (N,) marker frame times (s, marker clock from the first frame).
    cycle, phase
        (R,) int32 cycle number (from 1) and ``"push"``/``"recovery"`` of each phase row, in
        time order (push 1, recovery 1, push 2, ...).
    start_s, end_s
        (R,) phase boundaries (s, marker clock).
    peak_force_n, mean_mz_nm
        (R,) peak |F| (N) and mean Mz (N m) over the phase's wheel samples.
    braking
        (R,) True for pushes with negative mean Mz (always False for recoveries).
    excluded_reason
        (R,) why each phase is excluded, ``None`` when included.
    reason
        Why there are no phases at all (e.g. no wheel on that side), else ``None``.
    params
        The parameters used.
    frame_phase, frame_cycle, frame_included
        (N,) per marker frame: phase name or ``None``; cycle or -1; included (False outside
        phases). Derived from the rows.
    """

    side: str
    marker_time_s: np.ndarray
    cycle: np.ndarray
    phase: tuple[str, ...]
    start_s: np.ndarray
    end_s: np.ndarray
    peak_force_n: np.ndarray
    mean_mz_nm: np.ndarray
    braking: np.ndarray
    excluded_reason: tuple[str | None, ...]
    reason: str | None = None
    params: PhaseParams = field(default_factory=PhaseParams)
    frame_phase: np.ndarray = field(init=False, repr=False)
    frame_cycle: np.ndarray = field(init=False, repr=False)
    frame_included: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "marker_time_s", np.ascontiguousarray(self.marker_time_s, dtype=np.float64))
        set_(self, "cycle", np.ascontiguousarray(self.cycle, dtype=np.int32))
        for name in ("start_s", "end_s", "peak_force_n", "mean_mz_nm"):
            set_(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.float64))
        set_(self, "braking", np.ascontiguousarray(self.braking, dtype=bool))
        set_(self, "phase", tuple(self.phase))
        set_(self, "excluded_reason", tuple(self.excluded_reason))
        r = self.cycle.shape[0]
        for name in ("start_s", "end_s", "peak_force_n", "mean_mz_nm", "braking"):
            if getattr(self, name).shape != (r,):
                raise ShapeError(f"Phases.{name} must have shape ({r},)")
        if len(self.phase) != r or len(self.excluded_reason) != r:
            raise ShapeError("Phases.phase and excluded_reason must have one entry per row")
        is_push = np.array([p == PUSH for p in self.phase], dtype=bool)
        push_rows = np.flatnonzero(is_push)
        code, cyc, k = _assign(self.marker_time_s, self.start_s[push_rows], self.end_s[push_rows])
        names = np.array([None, PUSH, RECOVERY], dtype=object)
        frame_phase = names[code]
        # included flag of each (cycle, phase): rows are push n at 2n-2, recovery n at 2n-1
        included_rows = np.array([x is None for x in self.excluded_reason], dtype=bool)
        lookup = np.zeros(2 * max(len(push_rows), 1) + 1, dtype=bool)
        row_key = 2 * (self.cycle.astype(np.int64) - 1) + np.where(is_push, 0, 1)
        lookup[row_key] = included_rows
        # the key 2 (cycle - 1) + (phase is recovery) of a frame is its phase row k
        frame_included = np.where(code > 0, lookup[np.clip(k, 0, lookup.shape[0] - 1)], False)
        set_(self, "frame_phase", frame_phase)
        set_(self, "_frame_code", code)  # 0 / 1 / 2 per frame, for to_table
        set_(self, "frame_cycle", cyc)
        set_(self, "frame_included", frame_included)

    # ---- convenience --------------------------------------------------------------------
    @property
    def available(self) -> bool:
        """True when phases could be computed (a wheel exists for the side)."""
        return self.reason is None

    @property
    def unavailable_reason(self) -> str:
        """Why there are no phases, ``""`` when they are available."""
        return self.reason or ""

    @property
    def n_pushes(self) -> int:
        return int(sum(p == PUSH for p in self.phase))

    @property
    def included(self) -> np.ndarray:
        """(R,) bool: included phase rows."""
        return np.array([x is None for x in self.excluded_reason], dtype=bool)

    def cycles_table(self) -> pa.Table:
        """The ``cycles`` table, one row per phase, without the id columns (the runner
        prepends participant, session, trial, sprint, side)."""
        return pa.table(
            {
                "cycle": pa.array(self.cycle, pa.int32()),
                "phase": pa.array(list(self.phase), pa.string()),
                "start_s": pa.array(self.start_s, pa.float64()),
                "end_s": pa.array(self.end_s, pa.float64()),
                "duration_s": pa.array(self.end_s - self.start_s, pa.float64()),
                "peak_force_n": pa.array(self.peak_force_n, pa.float64()),
                "mean_mz_nm": pa.array(self.mean_mz_nm, pa.float64()),
                "braking": pa.array(self.braking, pa.bool_()),
                "included": pa.array(self.included, pa.bool_()),
                "excluded_reason": pa.array(list(self.excluded_reason), pa.string()),
            },
            schema=cycles_schema(),
        )

    # ---- Arrow round trip ---------------------------------------------------------------
    def to_table(self) -> pa.Table:
        """One row per marker frame (time_s, phase, cycle, included); the phase rows, side,
        reason and parameters in the schema metadata ``ttpipe.phases`` (JSON)."""
        rows = {
            "cycle": self.cycle.tolist(),
            "phase": list(self.phase),
            "start_s": self.start_s.tolist(),
            "end_s": self.end_s.tolist(),
            "peak_force_n": self.peak_force_n.tolist(),
            "mean_mz_nm": self.mean_mz_nm.tolist(),
            "braking": self.braking.tolist(),
            "excluded_reason": list(self.excluded_reason),
        }
        meta = {"side": self.side, "reason": self.reason, "params": self.params.to_dict(), "rows": rows}
        cyc = self.frame_cycle
        table = pa.table(
            {
                "time_s": pa.array(self.marker_time_s, pa.float64()),
                "phase": phase_labels(self._frame_code),  # type: ignore[attr-defined]
                "cycle": pa.array(cyc, pa.int32(), mask=cyc < 0),
                "included": pa.array(self.frame_included, pa.bool_()),
            }
        )
        # json keeps floats exactly (shortest repr round trip) and writes NaN as NaN
        return table.replace_schema_metadata({"ttpipe.phases": json.dumps(meta)})

    @classmethod
    def from_table(cls, table: pa.Table) -> Phases:
        """Inverse of :meth:`to_table` (bit-exact)."""
        raw = (table.schema.metadata or {}).get(b"ttpipe.phases")
        if raw is None:
            raise ShapeError("not a Phases table: schema metadata 'ttpipe.phases' is missing")
        meta = json.loads(raw)
        rows = meta["rows"]
        return cls(
            side=meta["side"],
            marker_time_s=table.column("time_s").to_numpy(),
            cycle=np.array(rows["cycle"], dtype=np.int32),
            phase=tuple(rows["phase"]),
            start_s=np.array(rows["start_s"], dtype=np.float64),
            end_s=np.array(rows["end_s"], dtype=np.float64),
            peak_force_n=np.array(rows["peak_force_n"], dtype=np.float64),
            mean_mz_nm=np.array(rows["mean_mz_nm"], dtype=np.float64),
            braking=np.array(rows["braking"], dtype=bool),
            excluded_reason=tuple(rows["excluded_reason"]),
            reason=meta["reason"],
            params=PhaseParams.from_dict(meta["params"]),
        )

    @classmethod
    def unavailable(
        cls, side: str, marker_time_s: np.ndarray, reason: str, params: PhaseParams | None = None
    ) -> Phases:
        """A Phases with no cycles, carrying why."""
        e = np.zeros(0)
        return cls(side, marker_time_s, np.zeros(0, np.int32), (), e, e, e, e,
                   np.zeros(0, bool), (), reason, params or PhaseParams())


def _missing_fraction(
    marker_time_s: np.ndarray, missing: np.ndarray | None, start_s: np.ndarray, end_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(n_frames, missing fraction) of each [start, end) phase (fraction NaN if no frame)."""
    lo = np.searchsorted(marker_time_s, start_s, side="left")
    hi = np.searchsorted(marker_time_s, end_s, side="left")
    nfr = hi - lo
    if missing is None:
        return nfr, np.zeros(nfr.shape)
    c = np.concatenate([[0.0], np.cumsum(missing)])
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(nfr > 0, (c[hi] - c[lo]) / np.maximum(nfr, 1), np.nan)
    return nfr, frac


def build_phases(
    pushes: Pushes,
    marker_time_s: np.ndarray,
    side: str,
    params: PhaseParams | None = None,
    angles_missing: np.ndarray | None = None,
) -> Phases:
    """Turn detected pushes into phase rows with exclusions, labelled on the marker frames.

    ``angles_missing`` is (N,) bool (frame without angles) or float (fraction of the frame's
    angles that are missing, 0-1). Recovery rows get their peak |F| and mean Mz from the
    signals kept in ``pushes`` (NaN if it has none).
    """
    params = params or PhaseParams()
    mt = np.ascontiguousarray(marker_time_s, dtype=np.float64)
    missing = None
    if angles_missing is not None:
        missing = np.asarray(angles_missing, dtype=np.float64)
        if missing.shape != mt.shape:
            raise ShapeError(f"angles_missing must have shape {mt.shape}, got {missing.shape}")
    p = len(pushes)
    r = max(2 * p - 1, 0)
    cycle = (np.arange(r) // 2 + 1).astype(np.int32)
    is_push = np.arange(r) % 2 == 0
    bounds = np.empty(2 * p)
    bounds[0::2] = pushes.start_s
    bounds[1::2] = pushes.end_s
    start = bounds[:r]
    end = bounds[1 : r + 1]
    peak = np.full(r, np.nan)
    mz = np.full(r, np.nan)
    peak[is_push] = pushes.peak_force_n
    mz[is_push] = pushes.mean_mz_nm
    known = (pushes.recovery_peak_force_n, pushes.recovery_mean_mz_nm)
    if r > 1 and all(k is not None and np.shape(k) == (p - 1,) for k in known):
        peak[~is_push], mz[~is_push] = known  # computed by detect_pushes (same signals)
    elif r > 1 and pushes.forces is not None and pushes.moments is not None:
        rs = pushes.end_index[:-1]
        re_ = pushes.start_index[1:]
        peak[~is_push] = _interval_max(_norm3(np.asarray(pushes.forces)), rs, re_)
        mz[~is_push] = _interval_mean(np.asarray(pushes.moments)[:, 2], rs, re_)
    braking = np.zeros(r, dtype=bool)
    braking[is_push] = pushes.braking
    cycle_braking = np.repeat(pushes.braking, 2)[:r]
    nfr, frac = _missing_fraction(mt, missing, start, end)
    t_lo = mt[0] if mt.size else np.inf
    t_hi = mt[-1] if mt.size else -np.inf
    # the end bound is the last frame plus the median frame step (>= 0 for frames in order),
    # needed only when some phase ends after the last frame
    if mt.size > 1 and end.size and not (end.max() <= mt[-1] and bool(np.all(mt[1:] >= mt[:-1]))):
        t_hi = mt[-1] + np.median(np.diff(mt))
    reasons: list[str | None] = []
    k = int(params.exclude_first_pushes)
    for i in range(r):
        why: list[str] = []
        if cycle[i] <= k:
            why.append(f"transitional: among the first {k} pushes (exclude_first_pushes)")
        if params.exclude_braking and cycle_braking[i]:
            why.append("braking: push with mean Mz < 0" if is_push[i] else "braking cycle: push with mean Mz < 0")
        sat = pushes.saturated
        if sat.shape[0] and np.any((sat[:, 0] < end[i]) & (sat[:, 1] > start[i])):
            j = int(np.flatnonzero((sat[:, 0] < end[i]) & (sat[:, 1] > start[i]))[0])
            why.append(
                f"wheel saturated: forces constant from {sat[j, 0]:.3f} s to {sat[j, 1]:.3f} s "
                f"(> max_constant_s {params.max_constant_s} s)"
            )
        if start[i] < t_lo or end[i] > t_hi:
            why.append("not entirely inside the marker recording")
        elif nfr[i] == 0:
            why.append("no marker frame in the phase")
        elif frac[i] > params.max_missing_fraction:
            why.append(
                f"missing angles: {frac[i]:.0%} of {int(nfr[i])} frames > max_missing_fraction "
                f"{params.max_missing_fraction:.0%}"
            )
        reasons.append("; ".join(why) if why else None)
    phase = tuple(PUSH if x else RECOVERY for x in is_push)
    return Phases(side, mt, cycle, phase, start, end, peak, mz, braking, tuple(reasons), None, params)


def run(
    sync: Any,
    side: str,
    marker_time_s: np.ndarray | None = None,
    angles_missing: np.ndarray | None = None,
    params: PhaseParams | None = None,
    *,
    baseline: OffsetModel | None = None,
) -> Phases:
    """Phases of one trial side from the sync stage's result.

    Parameters
    ----------
    sync
        :class:`pipeline.stages.sync.SyncResult` (``marker_time_s`` and ``wheels`` side ->
        WheelSync with ``time_s`` (S,) on the marker clock (s), ``forces``, ``moments``,
        ``angle_rad``).
    side
        The recorded side; its wheel delimits the phases.
    marker_time_s
        (N,) marker frame times (s); default ``sync.marker_time_s``.
    angles_missing
        (N,) bool or fraction of missing angles per marker frame (see :func:`build_phases`).
    params
        Detection parameters.
    baseline
        Offset model for ``offset_removal="baseline"``.

    Returns
    -------
    Phases
        With no rows and a ``reason`` when the side has no wheel (no exception).
    """
    params = params or PhaseParams()
    mt = np.asarray(sync.marker_time_s if marker_time_s is None else marker_time_s, dtype=np.float64)
    wheels = getattr(sync, "wheels", {}) or {}
    wheel = wheels.get(side)
    if wheel is None:
        have = ", ".join(sorted(wheels)) or "none"
        return Phases.unavailable(side, mt, f"no SmartWheel on the {side} side (wheels: {have})", params)
    if np.asarray(wheel.time_s).size == 0:
        return Phases.unavailable(side, mt, f"the {side} SmartWheel has no samples", params)
    pushes = detect_pushes(
        wheel.time_s, wheel.forces, wheel.moments, params, angle_rad=wheel.angle_rad, baseline=baseline
    )
    return build_phases(pushes, mt, side, params, angles_missing)


ANGLE_COLUMNS = ("plane_of_elevation_deg", "elevation_deg", "internal_rotation_deg")


def missing_from_angles(angles: pa.Table, marker_time_s: np.ndarray) -> np.ndarray:
    """(N,) fraction (0-1) of missing angle values of each marker frame.

    For each frame (matched on ``time_s``), the share of NaN/null among the angle columns
    (plane of elevation, elevation, internal rotation) of every method; frames absent from
    the table count as entirely missing.
    """
    mt = np.asarray(marker_time_s, dtype=np.float64)
    t = angles.column("time_s").to_numpy()
    cols = [c for c in ANGLE_COLUMNS if c in angles.column_names]
    if not cols or mt.size == 0:
        return np.ones(mt.shape)
    nan = np.zeros(t.shape)
    for c in cols:
        v = angles.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
        nan += ~np.isfinite(v)
    if mt.ndim == 1 and t.ndim == 1 and bool(np.all(mt[1:] > mt[:-1])):
        # frames strictly in order: each row belongs to the frame of its time, if any
        n = mt.size
        if t.size and t.size % n == 0 and bool((t.reshape(-1, n) == mt).all()):
            # the usual layout: one block of rows per method, each on every frame
            k = t.size // n
            return nan.reshape(k, n).sum(axis=0) / (k * len(cols))
        j = np.searchsorted(mt, t)
        hit = np.flatnonzero(mt[np.minimum(j, n - 1)] == t)
        jh = j[hit]
        per_frame_nan = np.bincount(jh, weights=nan[hit], minlength=n)
        per_frame_n = np.bincount(jh, minlength=n) * len(cols)
        frac = np.ones(mt.shape)
        found = per_frame_n > 0
        frac[found] = per_frame_nan[found] / per_frame_n[found]
        return frac
    uniq, inv = np.unique(t, return_inverse=True)
    if uniq.size == 0:
        return np.ones(mt.shape)
    per_time_nan = np.bincount(inv, weights=nan, minlength=uniq.size)
    per_time_n = np.bincount(inv, minlength=uniq.size) * len(cols)
    j = np.clip(np.searchsorted(uniq, mt), 0, uniq.size - 1)
    found = uniq[j] == mt
    frac = np.ones(mt.shape)
    frac[found] = per_time_nan[j[found]] / per_time_n[j[found]]
    return frac


def run_from_angles(
    sync: Any,
    side: str,
    angles: pa.Table,
    params: PhaseParams | None = None,
    *,
    baseline: OffsetModel | None = None,
) -> Phases:
    """:func:`run` with the missing-angle fractions taken from the angles table
    (:func:`missing_from_angles`) on the sync result's marker clock."""
    mt = np.asarray(sync.marker_time_s, dtype=np.float64)
    return run(sync, side, mt, missing_from_angles(angles, mt), params, baseline=baseline)


def label_angles(angles: pa.Table, phases: Phases | pa.Table) -> pa.Table:
    """The angles table with ``phase`` (string, null outside), ``cycle`` (int32, null outside)
    and ``included`` (bool) columns added (replaced if present).

    A row belongs to the phase row (of ``phases``, or of its ``cycles_table()``) with
    ``start_s <= time_s < end_s``, the same ``[start, end)`` rule as the frame labels; the
    phase rows are in time order and do not overlap (push 1, recovery 1, push 2, ...).
    """
    if isinstance(phases, Phases):  # its rows, without building the cycles table
        start, end = phases.start_s, phases.end_s
        rows = {"phase": pa.array(list(phases.phase), pa.string()),
                "cycle": pa.array(phases.cycle, pa.int32()), "included": pa.array(phases.included)}
    else:
        start, end = phases.column("start_s").to_numpy(), phases.column("end_s").to_numpy()
        rows = {k: phases.column(k) for k in ("phase", "cycle", "included")}
    if start.size > 1 and not bool(np.all(end[:-1] <= start[1:])):
        raise ShapeError("label_angles: the phase rows must be in time order and not overlap")
    t = angles.column("time_s").to_numpy(zero_copy_only=False).astype(np.float64)
    row = np.searchsorted(start, t, side="right") - 1  # the last phase starting at or before t
    inside = (row >= 0) & (t < end[np.maximum(row, 0)]) if start.size else np.zeros(t.shape, bool)
    which = pa.array(row, pa.int64(), mask=~inside)  # null: the frame is in no phase
    have = set(angles.schema.names)
    out = angles.drop_columns([c for c in ("phase", "cycle", "included") if c in have])
    out = out.append_column("phase", rows["phase"].take(which))
    out = out.append_column("cycle", rows["cycle"].take(which).cast(pa.int32()))
    return out.append_column("included", pc.fill_null(rows["included"].take(which), False))


def phase_labels(code: np.ndarray) -> pa.Array:
    """String array of the phase names of codes 0 (no phase: null), 1 (push), 2 (recovery)."""
    code = np.asarray(code, dtype=np.int8).ravel()
    return pa.array([None, PUSH, RECOVERY], pa.string()).take(pa.array(code, mask=code == 0))
