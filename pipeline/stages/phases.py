"""Phases stage: contacts on the pushrim, classified; pushes and recoveries on marker frames.

A *contact* starts when the total pushrim force ``|F|`` rises above ``start_threshold_n``
and ends when it falls below ``end_threshold_n`` (hysteresis); contacts separated by less
than ``min_phase_s`` are merged, and a contact must peak at ``min_peak_force_n`` or more
(the values of Kinetics Toolkit's SmartWheel tutorial; every default is in
:class:`PhaseParams` and printed by ``ttpipe config``). ``criterion="moment"`` uses ``|Mz|``
and the ``*_nm`` thresholds instead. Boundaries are found at the native wheel rate, with the
threshold crossing located between samples by linear interpolation, on the marker clock (the
sync stage's ``time_s``). Contacts cut by the start or the end of the wheel recording are
dropped.

Each contact is then classified (:data:`KINDS`), in this order:

- ``tap``: shorter than ``min_phase_s``, or shorter than ``tap_max_duration_s`` with a peak
  ``|F|`` below ``tap_max_force_n`` (a synchronisation tap, a touch): too short and light to
  propel the chair, whatever its Mz;
- ``push``: mean Mz above ``propulsive_mz_nm`` (propulsive);
- ``braking``: mean Mz below ``-propulsive_mz_nm``;
- ``other``: the rest, mean Mz within ``±propulsive_mz_nm`` (a hand resting on or holding
  the rim: it neither propels nor brakes), or NaN.

Only pushes are numbered, from 1 in each sprint (trial), so ``exclude_first_pushes`` counts
the athlete's propulsive pushes whatever touched the rim before. Cycle ``n`` is push ``n``
followed by recovery ``n``, from the end of push ``n`` to the start of push ``n + 1``. The
recovery after the last push ends at the next contact (a braking stop, say) or at the end of
the recording (the wheel's or the markers', whichever ends first): it is a row of cycle ``n``
excluded as ``incomplete recovery`` (the push itself counts). Contacts that are not pushes are rows of their own (phase ``"contact"``, no
cycle), never included. A marker frame belongs to a push or a complete recovery if its time
is in ``[start_s, end_s)``; frames of contacts, before the first push and after the end of
the last push have no phase.

Exclusions (each recorded in ``excluded_reason``; several are joined with ``"; "``):

- cycles ``n <= exclude_first_pushes``: transitional (Chénier et al., pushes 1 and 2);
- every contact that is not a push (the reason names its kind);
- a recovery during which a contact that is not a push occurs (``interrupted``), and the
  recovery after the last push (``incomplete recovery``);
- phases overlapping a saturated stretch of the wheel (``max_constant_s``);
- phases not entirely inside the marker recording, or containing no marker frame;
- phases whose fraction of frames with missing angles exceeds ``max_missing_fraction``
  (more than a fifth of the phase's frames without angles makes its min/max unreliable).

Offsets: with ``offset_removal="recovery"`` the offsets of the six channels (a + b sin θ +
c cos θ of the wheel angle, Chénier et al. 2017, :mod:`pipeline.offsets`) are fitted on the
samples outside every contact and removed, then the contacts re-detected and the fit redone,
``offset_iterations`` times or until the contacts no longer change. The first contacts come
from the ``|Mz|`` criterion on the raw signals, because force offsets of a few newtons can
keep ``|F|`` above the thresholds all through the recoveries (on the real
``pushrimkinetics_offsets_propulsion.csv`` a fit seeded with ``|F|`` diverges); samples
within :data:`RECOVERY_MARGIN_S` of a contact are left out. With ``"baseline"`` a model
fitted on a baseline recording (the wheel turned by hand, nobody touching the rim) is
passed in: :func:`trial_baseline` gives the trial's own (stored by ``ttpipe ingest``) or the
one ``baseline`` names.

The stage needs no angle: :func:`run` works from the sync stage's result alone (the angles
only add the missing-angle exclusion, :func:`run_from_angles`).

Examples
--------
>>> import numpy as np
>>> t = np.arange(0, 3, 1 / 240)
>>> f = np.where((t > 1.0) & (t < 1.5), 60.0 * np.sin(np.pi * (t - 1.0) / 0.5), 0.0)
>>> forces = np.column_stack([f, np.zeros_like(t), np.zeros_like(t)])
>>> moments = np.column_stack([np.zeros_like(t), np.zeros_like(t), f * 0.25])
>>> p = detect_pushes(t, forces, moments)
>>> len(p), round(float(p.start_s[0]), 3), p.kind.tolist()
(1, 1.013, ['push'])
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np
import pyarrow as pa

from pipeline.errors import ConfigError, ShapeError
from pipeline.offsets import OffsetModel, fit_offsets
from pipeline.signal import runs

__all__ = [
    "KINDS",
    "PARAMETER_DOCS",
    "PhaseParams",
    "Phases",
    "Pushes",
    "assign_phases",
    "baseline_digest",
    "build_phases",
    "classify_contacts",
    "cycles_schema",
    "detect_pushes",
    "fit_baseline",
    "label_angles",
    "phase_labels",
    "missing_from_angles",
    "read_baseline",
    "run",
    "run_from_angles",
    "trial_baseline",
]

PUSH = "push"
RECOVERY = "recovery"
#: ``phase`` of the rows of contacts that are not pushes.
CONTACT = "contact"
#: Kinds of pushrim contact, as :func:`detect_pushes` classifies them (module docstring).
KINDS = ("push", "tap", "braking", "other")

# meaning and unit of every PhaseParams field; PARAMETER_DOCS appends the dataclass default
_DOCS: dict[str, str] = {
    "criterion": "signal that delimits contacts: 'force' (total force |F|) or 'moment' (|Mz|)",
    "start_threshold_n": "|F| above which a contact starts (N)",
    "end_threshold_n": "|F| below which a contact ends (N)",
    "min_peak_force_n": "smallest peak |F| of a contact (N); lower excursions are ignored",
    "start_threshold_nm": "|Mz| above which a contact starts, criterion 'moment' (N m)",
    "end_threshold_nm": "|Mz| below which a contact ends, criterion 'moment' (N m)",
    "min_peak_moment_nm": "smallest peak |Mz| of a contact, criterion 'moment' (N m)",
    "min_phase_s": "shortest push and shortest recovery (s): contacts separated by a shorter "
    "gap are merged, shorter contacts are taps",
    "propulsive_mz_nm": "a contact is a push when its mean Mz is above this, braking when below "
    "minus this, 'other' in between (a hand resting on the rim) (N m)",
    "tap_max_duration_s": "a contact shorter than this (s) whose peak |F| is below "
    "tap_max_force_n is a tap (e.g. a synchronisation tap), never a push",
    "tap_max_force_n": "peak |F| below which a contact shorter than tap_max_duration_s is a "
    "tap (N)",
    "exclude_first_pushes": "cycles (push + recovery) 1..k of each sprint excluded as "
    "transitional; pushes are counted, not contacts (count)",
    "max_missing_fraction": "largest fraction (0-1) of a phase's marker frames with missing "
    "angles before the phase is excluded",
    "offset_removal": "SmartWheel offset removal before thresholding: 'none', 'recovery' (fit "
    "outside the trial's contacts, iterated) or 'baseline' (a model fitted on a baseline "
    "recording: the trial's own from ttpipe ingest, else the file 'baseline' names)",
    "offset_iterations": "detect / fit-on-recoveries / re-detect rounds for offset_removal "
    "'recovery' (count)",
    "max_constant_s": "a stretch longer than this (s) where Fx, Fy, Fz and Mz all repeat the "
    "same value while |F| >= start_threshold_n is taken as SmartWheel saturation: phases "
    "overlapping it are excluded ('wheel saturated')",
    "baseline": "baseline recording for offset_removal 'baseline' when the trial carries none "
    "of its own: a SmartWheel export (CSV) or a trial MCAP (the wheel of the trial's side, "
    "else its only wheel), the wheel turned by hand with nobody touching the rim (path, "
    "relative to the working directory; its content digest is part of the cache key)",
}


@dataclass(frozen=True)
class PhaseParams:
    """Parameters of contact detection and classification (see :data:`PARAMETER_DOCS`)."""

    criterion: Literal["force", "moment"] = "force"
    start_threshold_n: float = 5.0
    end_threshold_n: float = 2.0
    min_peak_force_n: float = 25.0
    start_threshold_nm: float = 1.5
    end_threshold_nm: float = 0.5
    min_peak_moment_nm: float = 5.0
    min_phase_s: float = 0.1
    propulsive_mz_nm: float = 1.0
    tap_max_duration_s: float = 0.15
    tap_max_force_n: float = 60.0
    exclude_first_pushes: int = 2
    max_missing_fraction: float = 0.2
    offset_removal: Literal["none", "recovery", "baseline"] = "none"
    offset_iterations: int = 3
    max_constant_s: float = 0.1
    baseline: str | None = None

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
        for name in ("min_peak_force_n", "min_peak_moment_nm", "min_phase_s", "max_constant_s",
                     "propulsive_mz_nm", "tap_max_duration_s", "tap_max_force_n"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise bad(name, f"must be a finite number >= 0, got {v!r}")
        if not (0.0 <= self.max_missing_fraction <= 1.0):
            raise bad("max_missing_fraction", f"must be in [0, 1], got {self.max_missing_fraction}")
        if int(self.exclude_first_pushes) != self.exclude_first_pushes or self.exclude_first_pushes < 0:
            raise bad("exclude_first_pushes", f"must be an integer >= 0, got {self.exclude_first_pushes}")
        if int(self.offset_iterations) != self.offset_iterations or self.offset_iterations < 1:
            raise bad("offset_iterations", f"must be an integer >= 1, got {self.offset_iterations}")
        if self.baseline is not None and not (isinstance(self.baseline, str) and self.baseline.strip()):
            raise bad("baseline", f"must be a path or none, got {self.baseline!r}")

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


def _default_text(value: Any) -> str:
    return "none" if value is None else repr(value)


#: Documentation of every :class:`PhaseParams` field: meaning, unit and default (the default
#: taken from the dataclass, its one source).
PARAMETER_DOCS: dict[str, str] = {
    f.name: f"{_DOCS[f.name]}; default {_default_text(f.default)}" for f in fields(PhaseParams)
}


# --------------------------------------------------------------------------------------------
# Detection on the wheel samples
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Pushes:
    """Contacts detected on one wheel, pushes and the others, on the clock of the ``time_s``
    given (C contacts, P of them pushes).

    Attributes
    ----------
    start_s, end_s
        (C,) contact start and end (s), sub-sample (threshold crossing interpolated).
    start_index, end_index
        (C,) first sample of the contact and first sample after it (native wheel samples).
    peak_force_n
        (C,) peak total force |F| during the contact (N, after offset removal).
    mean_mz_nm
        (C,) mean propulsive moment Mz during the contact (N m, after offset removal).
    braking
        (C,) True for the braking contacts (``kind == "braking"``).
    offsets
        The offset model removed before detection, if any.
    forces, moments
        (S, 3) the signals detection used (offsets removed), N and N m.
    saturated
        (K, 2) [start_s, end_s] of stretches where the raw Fx, Fy, Fz and Mz stay exactly
        constant for more than ``max_constant_s`` at a force above the start threshold.
    recovery_peak_force_n, recovery_mean_mz_nm
        (P,) the same over the recovery after each push, from its end to the start of the
        next push (for the last push: of the next contact, or the last wheel sample)
        (N, N m), as :func:`build_phases` reports them; None when not computed (it then
        computes them from ``forces`` and ``moments``).
    kind
        (C,) str, one of :data:`KINDS` (module docstring); None: ``"braking"`` where
        ``braking``, else ``"push"`` (contacts classified elsewhere).
    end_of_record_s
        Time of the last wheel sample (s): where the recovery after the last push ends when
        no contact follows it; NaN when unknown (:func:`build_phases` then ends it at the
        last marker frame).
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
    kind: np.ndarray | None = None
    end_of_record_s: float = math.nan

    def __post_init__(self) -> None:
        if self.kind is None:
            kind = np.where(np.asarray(self.braking, dtype=bool), "braking", PUSH)
        else:
            kind = np.asarray(self.kind, dtype=str)
        if kind.shape != np.shape(self.start_s):
            raise ShapeError(f"Pushes.kind must have shape {np.shape(self.start_s)}, got {kind.shape}")
        object.__setattr__(self, "kind", kind)

    def __len__(self) -> int:
        return int(self.start_s.shape[0])

    @property
    def is_push(self) -> np.ndarray:
        """(C,) True for the (propulsive) pushes."""
        return self.kind == PUSH  # type: ignore[operator]

    @property
    def n_pushes(self) -> int:
        return int(np.count_nonzero(self.is_push))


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


def _mean_prefix(values: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Cumulative sum of the finite ``values`` from 0 and, if some are not finite, the
    cumulative count of the finite ones (None: all finite), for :func:`_interval_mean`."""
    finite = np.isfinite(values)
    if finite.all():
        return np.concatenate([[0.0], np.cumsum(values)]), None
    return (np.concatenate([[0.0], np.cumsum(np.where(finite, values, 0.0))]),
            np.concatenate([[0], np.cumsum(finite)]))


def _interval_mean(
    values: np.ndarray, starts: np.ndarray, ends: np.ndarray,
    prefix: tuple[np.ndarray, np.ndarray | None] | None = None,
) -> np.ndarray:
    """Mean of ``values`` over each ``[start, end)`` sample range, NaN-aware (differences of
    one cumulative sum over the whole signal, so a range's mean does not depend on the
    others; ``prefix``: :func:`_mean_prefix` of ``values`` when already computed); empty or
    all-NaN ranges give NaN."""
    if starts.size == 0:
        return np.zeros(0)
    csum, ccnt = _mean_prefix(values) if prefix is None else prefix
    cnt = ends - starts if ccnt is None else ccnt[ends] - ccnt[starts]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, (csum[ends] - csum[starts]) / np.maximum(cnt, 1), np.nan)


def _detect_once(
    t: np.ndarray,
    forces: np.ndarray,
    moments: np.ndarray,
    params: PhaseParams,
    total: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(start_s, end_s, start_index, end_index, peak) of the contacts on signals already
    corrected (``total``: ``|forces|`` when already computed), of any duration; ``peak`` is
    that of the criterion's signal (|F| or |Mz|)."""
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
    # contacts cut by the start or the end of the recording are incomplete: dropped
    keep = (si > 0) & (ei < sig.shape[0])
    si, ei = si[keep], ei[keep]
    if si.size == 0:
        e = np.zeros(0)
        return e, e, si.astype(np.int64), ei.astype(np.int64), e
    ts = _crossing(t, sig, si, hi)
    te = _crossing(t, sig, ei, lo)
    # merge contacts separated by a gap shorter than min_phase_s
    new_group = np.concatenate([[True], (ts[1:] - te[:-1]) >= params.min_phase_s])
    first = np.flatnonzero(new_group)
    last = np.concatenate([first[1:] - 1, [si.size - 1]])
    ts, si = ts[first], si[first]
    te, ei = te[last], ei[last]
    # drop the excursions that do not peak high enough (short contacts stay: taps)
    peak = _interval_max(sig, si, ei)
    ok = np.nan_to_num(peak, nan=-np.inf) >= min_peak
    return ts[ok], te[ok], si[ok].astype(np.int64), ei[ok].astype(np.int64), peak[ok]


#: Samples within this margin (s) of a contact are left out of the offset fit on recoveries.
RECOVERY_MARGIN_S = 0.05


def _recovery_mask(n: int, si: np.ndarray, ei: np.ndarray, pad: int) -> np.ndarray:
    """(n,) True outside every contact widened by ``pad`` samples on each side."""
    return ~_inside_mask(n, np.maximum(si - pad, 0), np.minimum(ei + pad, n))


def _inside_mask(n: int, si: np.ndarray, ei: np.ndarray) -> np.ndarray:
    inside = np.zeros(n + 1, dtype=np.int64)
    np.add.at(inside, si, 1)
    np.add.at(inside, ei, -1)
    return np.cumsum(inside)[:n] > 0


def classify_contacts(
    duration_s: np.ndarray, peak_force_n: np.ndarray, mean_mz_nm: np.ndarray,
    params: PhaseParams | None = None,
) -> np.ndarray:
    """(C,) kind of each contact (:data:`KINDS`) from its duration (s), peak |F| (N) and mean
    Mz (N m), by the rules of the module docstring (NaN Mz: ``"other"``)."""
    params = params or PhaseParams()
    dur = np.asarray(duration_s, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        tap = (dur < params.min_phase_s) | (
            (dur < params.tap_max_duration_s) & (np.asarray(peak_force_n) < params.tap_max_force_n))
        mz = np.asarray(mean_mz_nm, dtype=np.float64)
        kind = np.where(mz > params.propulsive_mz_nm, PUSH,
                        np.where(mz < -params.propulsive_mz_nm, "braking", "other"))
    return np.where(tap, "tap", kind)


def _recovery_samples(kind: np.ndarray, si: np.ndarray, ei: np.ndarray, n: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(push contact indices, recovery first samples, recovery end samples) of the recovery
    after each push: from its end to the start of the next push, the last one to the start
    of the next contact or the end of the samples ``n``."""
    pi = np.flatnonzero(kind == PUSH)
    if pi.size == 0:
        e = np.zeros(0, np.int64)
        return pi, e, e
    after_last = int(pi[-1]) + 1
    last_end = si[after_last] if after_last < si.size else n
    return pi, ei[pi], np.append(si[pi[1:]], last_end).astype(np.int64)


def detect_pushes(
    time_s: np.ndarray,
    forces: np.ndarray,
    moments: np.ndarray,
    params: PhaseParams | None = None,
    *,
    angle_rad: np.ndarray | None = None,
    baseline: OffsetModel | None = None,
) -> Pushes:
    """Detect and classify the pushrim contacts of one wheel (module docstring).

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
        Sorted, non-overlapping contacts with their ``kind``; ``is_push`` selects the pushes.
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
    if params.criterion != "force":  # the detection peaks are those of |Mz|
        peak = _interval_max(total, si, ei)
    mz_prefix = _mean_prefix(mc[:, 2])  # one cumulative sum for contacts and recoveries
    mean_mz = _interval_mean(mc[:, 2], si, ei, mz_prefix)
    kind = classify_contacts(te - ts, peak, mean_mz, params)
    _, rs, re_ = _recovery_samples(kind, si, ei, n)
    rec_peak = _interval_max(total, rs, re_)
    rec_mz = _interval_mean(mc[:, 2], rs, re_, mz_prefix)
    raw_total = total if params.offset_removal == "none" else _norm3(f)
    return Pushes(ts, te, si, ei, peak, mean_mz, kind == "braking", model, fc, mc,
                  _saturated_stretches(t, f, m, raw_total, params), rec_peak, rec_mz, kind,
                  float(t[-1]) if n else math.nan)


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
            pa.field("cycle", pa.int32()),
            pa.field("phase", pa.string(), False),
            pa.field("kind", pa.string(), False),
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
    """Pushes, recoveries and the other contacts of one trial side, and the marker-frame
    labels.

    Attributes
    ----------
    side
        The wheel (= recorded) side.
    marker_time_s
        (N,) marker frame times (s, marker clock from the first frame).
    cycle, phase
        (R,) int32 cycle number (from 1; 0 for a contact that is not a push: no cycle) and
        ``"push"``/``"recovery"``/``"contact"`` of each row, in time order (push 1,
        recovery 1, push 2, ..., the other contacts where they occur).
    start_s, end_s
        (R,) phase boundaries (s, marker clock).
    peak_force_n, mean_mz_nm
        (R,) peak |F| (N) and mean Mz (N m) over the phase's wheel samples.
    braking
        (R,) True for the braking contacts (always False for pushes and recoveries).
    excluded_reason
        (R,) why each phase is excluded, ``None`` when included.
    reason
        Why there are no phases at all (e.g. no wheel on that side), else ``None``.
    params
        The parameters used.
    kind
        (R,) ``"push"``, ``"recovery"`` or the contact's kind (``"tap"``, ``"braking"``,
        ``"other"``, :data:`KINDS`); empty: each row's ``phase`` (rows without contacts).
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
    kind: tuple[str, ...] = ()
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
        if not self.kind:
            if CONTACT in self.phase:
                raise ShapeError("Phases.kind must name the kind of every 'contact' row")
            set_(self, "kind", self.phase)
        set_(self, "kind", tuple(self.kind))
        r = self.cycle.shape[0]
        for name in ("start_s", "end_s", "peak_force_n", "mean_mz_nm", "braking"):
            if getattr(self, name).shape != (r,):
                raise ShapeError(f"Phases.{name} must have shape ({r},)")
        if len(self.phase) != r or len(self.excluded_reason) != r or len(self.kind) != r:
            raise ShapeError("Phases.phase, kind and excluded_reason must have one entry per row")
        is_push = np.array([p == PUSH for p in self.phase], dtype=bool)
        push_rows = np.flatnonzero(is_push)
        code, cyc, k = _assign(self.marker_time_s, self.start_s[push_rows], self.end_s[push_rows])
        names = np.array([None, PUSH, RECOVERY], dtype=object)
        frame_phase = names[code]
        # included flag of each (cycle, phase) of the cycle rows: push n has key 2n-2,
        # recovery n key 2n-1 (the contacts without cycle are never included)
        included_rows = np.array([x is None for x in self.excluded_reason], dtype=bool)
        lookup = np.zeros(2 * max(len(push_rows), 1) + 1, dtype=bool)
        numbered = np.flatnonzero(self.cycle > 0)
        row_key = 2 * (self.cycle[numbered].astype(np.int64) - 1) + np.where(is_push[numbered], 0, 1)
        lookup[row_key] = included_rows[numbered]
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

    def excluding(self, reasons: Sequence[str | None]) -> Phases:
        """These phases with more reasons to exclude rows (one entry per row, None: none
        more), appended to a row's reasons after ``"; "``; the rows stay as they are."""
        if len(reasons) != len(self.excluded_reason):
            raise ShapeError("Phases.excluding needs one reason (or None) per row")
        merged = tuple(
            old if new is None else (new if old is None else f"{old}; {new}")
            for old, new in zip(self.excluded_reason, reasons, strict=True)
        )
        return replace(self, excluded_reason=merged)

    def cycles_table(self) -> pa.Table:
        """The ``cycles`` table, one row per phase or contact (cycle null for the contacts
        that are not pushes), without the id columns (the runner prepends participant,
        session, trial, sprint, side)."""
        return pa.table(
            {
                "cycle": pa.array(self.cycle, pa.int32(), mask=self.cycle <= 0),
                "phase": pa.array(list(self.phase), pa.string()),
                "kind": pa.array(list(self.kind), pa.string()),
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
        """The minimal cache form: one row per marker frame with its ``time_s`` only; the
        phase rows, side, reason and parameters in the schema metadata ``ttpipe.phases``
        (JSON). The per-frame labels are derived from those (:meth:`from_table`)."""
        rows = {
            "cycle": self.cycle.tolist(),
            "phase": list(self.phase),
            "start_s": self.start_s.tolist(),
            "end_s": self.end_s.tolist(),
            "peak_force_n": self.peak_force_n.tolist(),
            "mean_mz_nm": self.mean_mz_nm.tolist(),
            "braking": self.braking.tolist(),
            "excluded_reason": list(self.excluded_reason),
            "kind": list(self.kind),
        }
        meta = {"side": self.side, "reason": self.reason, "params": self.params.to_dict(), "rows": rows}
        table = pa.table({"time_s": pa.array(self.marker_time_s, pa.float64())})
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
            kind=tuple(rows["kind"]),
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


def _contact_reason(kind: str, dur: float, peak: float, mz: float, params: PhaseParams) -> str:
    """Why a contact of ``kind`` (not a push) is not one, from its duration (s), peak |F|
    (N) and mean Mz (N m)."""
    pz = params.propulsive_mz_nm
    if kind == "tap":
        if dur < params.min_phase_s:
            return f"tap, not a push: {dur:.3f} s < min_phase_s {params.min_phase_s} s"
        return (f"tap, not a push: {dur:.3f} s < tap_max_duration_s {params.tap_max_duration_s} s "
                f"and peak {peak:.1f} N < tap_max_force_n {params.tap_max_force_n} N")
    if kind == "braking":
        return f"braking, not a push: mean Mz {mz:.2f} N m < -propulsive_mz_nm ({-pz} N m)"
    if not math.isfinite(mz):
        return "other, not a push: mean Mz unknown (no finite Mz sample)"
    return (f"other, not a push: mean Mz {mz:.2f} N m within ±propulsive_mz_nm ({pz} N m), "
            "neither propelling nor braking (e.g. a hand resting on the rim)")


def build_phases(
    pushes: Pushes,
    marker_time_s: np.ndarray,
    side: str,
    params: PhaseParams | None = None,
    angles_missing: np.ndarray | None = None,
) -> Phases:
    """Turn detected contacts into phase rows with exclusions, labelled on the marker frames.

    Rows in time order: each push ``n`` followed by its recovery ``n`` (cycle ``n``), and a
    row for each contact that is not a push (phase ``"contact"``, cycle 0: none). See the
    module docstring for the recoveries and the exclusions.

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
    kind_c = np.asarray(pushes.kind)
    n_contacts = len(pushes)
    is_push_c = kind_c == PUSH
    pi = np.flatnonzero(is_push_c)
    p = pi.size
    # row layout: one row per contact, plus the recovery row right after each push
    per = np.where(is_push_c, 2, 1)
    first_row = np.cumsum(per) - per
    r = int(per.sum())
    push_rows = first_row[pi]
    rec_rows = push_rows + 1
    contact_rows = first_row[~is_push_c]
    start = np.empty(r)
    end = np.empty(r)
    peak = np.full(r, np.nan)
    mz = np.full(r, np.nan)
    cycle = np.zeros(r, dtype=np.int32)
    start[first_row] = pushes.start_s
    end[first_row] = pushes.end_s
    peak[first_row] = pushes.peak_force_n
    mz[first_row] = pushes.mean_mz_nm
    numbers = np.arange(1, p + 1, dtype=np.int32)
    cycle[push_rows] = numbers
    cycle[rec_rows] = numbers
    # recovery n: from the end of push n to the start of push n + 1; the last one to the next
    # contact or the end of the recording (the wheel's or the markers', whichever is first)
    follows = int(pi[-1]) + 1 if p else n_contacts
    if follows < n_contacts:
        last_end = float(pushes.start_s[follows])
    else:
        ends = [x for x in (pushes.end_of_record_s, mt[-1] if mt.size else math.nan) if math.isfinite(x)]
        last_end = float(max(min(ends), pushes.end_s[pi[-1]])) if p and ends else math.nan
    if p:
        start[rec_rows] = pushes.end_s[pi]
        end[rec_rows] = np.append(pushes.start_s[pi[1:]], last_end)
    known = (pushes.recovery_peak_force_n, pushes.recovery_mean_mz_nm)
    if p and all(k is not None and np.shape(k) == (p,) for k in known):
        peak[rec_rows], mz[rec_rows] = known  # computed by detect_pushes (same signals)
    elif p and pushes.forces is not None and pushes.moments is not None:
        forces = np.asarray(pushes.forces)
        _, rs, re_ = _recovery_samples(kind_c, pushes.start_index, pushes.end_index, forces.shape[0])
        peak[rec_rows] = _interval_max(_norm3(forces), rs, re_)
        mz[rec_rows] = _interval_mean(np.asarray(pushes.moments)[:, 2], rs, re_)
    # phase and kind of each row (few rows: Python lists)
    phase = [PUSH, RECOVERY] * p if p == n_contacts else [CONTACT] * r
    kind = list(phase)
    if p != n_contacts:
        for i in push_rows.tolist():
            phase[i] = kind[i] = PUSH
            phase[i + 1] = kind[i + 1] = RECOVERY
        for i, k_ in zip(contact_rows.tolist(), kind_c[~is_push_c].tolist(), strict=True):
            kind[i] = k_
    braking = np.zeros(r, dtype=bool)
    braking[contact_rows] = kind_c[~is_push_c] == "braking"
    nfr, frac = _missing_fraction(mt, missing, start, end)
    t_lo = mt[0] if mt.size else np.inf
    t_hi = mt[-1] if mt.size else -np.inf
    # the end bound is the last frame plus the median frame step (>= 0 for frames in order),
    # needed only when some phase ends after the last frame
    if mt.size > 1 and end.size and not (np.nanmax(end) <= mt[-1] and bool(np.all(mt[1:] >= mt[:-1]))):
        t_hi = mt[-1] + np.median(np.diff(mt))
    # what interrupts each recovery: the contacts strictly between push n and push n + 1
    interrupts: dict[int, list[int]] = {}
    if p != n_contacts:
        for j in np.flatnonzero(np.diff(pi) > 1).tolist():
            interrupts[j] = list(range(int(pi[j]) + 1, int(pi[j + 1])))
    sat = pushes.saturated
    k = int(params.exclude_first_pushes)
    is_contact = cycle == 0
    # the conditions of every row at once; strings are built only for the excluded rows
    transitional = ~is_contact & (cycle <= k)
    if sat.shape[0]:
        overlap = (sat[:, 0][None, :] < end[:, None]) & (sat[:, 1][None, :] > start[:, None])
        saturated = overlap.any(axis=1)
    else:
        saturated = np.zeros(r, dtype=bool)
    with np.errstate(invalid="ignore"):
        outside = (start < t_lo) | (end > t_hi)
        too_missing = ~outside & (nfr > 0) & (frac > params.max_missing_fraction)
    no_frame = ~outside & (nfr == 0)
    last_rec = rec_rows[-1] if p else -1
    interrupted_rows = {int(rec_rows[j]): js for j, js in interrupts.items()}
    flagged = is_contact | transitional | saturated | outside | no_frame | too_missing
    reasons: list[str | None] = [None] * r
    contact_of_row = np.full(r, -1, dtype=np.int64)
    contact_of_row[first_row] = np.arange(n_contacts)
    flagged[[*interrupted_rows, *([last_rec] if p else [])]] = True
    for i in np.flatnonzero(flagged).tolist():
        if is_contact[i]:
            c = int(contact_of_row[i])
            reasons[i] = _contact_reason(kind[i], float(pushes.end_s[c] - pushes.start_s[c]),
                                         float(peak[i]), float(mz[i]), params)
            continue
        why: list[str] = []
        if transitional[i]:
            why.append(f"transitional: among the first {k} pushes (exclude_first_pushes)")
        if i == last_rec:
            nxt = (f"the {kind_c[follows]} contact at {pushes.start_s[follows]:.3f} s"
                   if follows < n_contacts else "the end of the recording")
            why.append(f"incomplete recovery: no push follows, it ends at {nxt}")
        elif i in interrupted_rows:
            hits = ", ".join(f"{kind_c[c]} at {pushes.start_s[c]:.3f}-{pushes.end_s[c]:.3f} s"
                             for c in interrupted_rows[i])
            why.append(f"interrupted: contact(s) during the recovery ({hits})")
        if saturated[i]:
            j = int(np.flatnonzero(overlap[i])[0])
            why.append(
                f"wheel saturated: forces constant from {sat[j, 0]:.3f} s to {sat[j, 1]:.3f} s "
                f"(> max_constant_s {params.max_constant_s} s)"
            )
        if outside[i]:
            why.append("not entirely inside the marker recording")
        elif no_frame[i]:
            why.append("no marker frame in the phase")
        elif too_missing[i]:
            why.append(
                f"missing angles: {frac[i]:.0%} of {int(nfr[i])} frames > max_missing_fraction "
                f"{params.max_missing_fraction:.0%}"
            )
        reasons[i] = "; ".join(why) if why else None
    return Phases(side, mt, cycle, tuple(phase), start, end, peak, mz, braking,
                  tuple(reasons), None, params, tuple(kind))


def run(
    sync: Any,
    side: str,
    marker_time_s: np.ndarray | None = None,
    angles_missing: np.ndarray | None = None,
    params: PhaseParams | None = None,
    *,
    baseline: OffsetModel | None = None,
) -> Phases:
    """Phases of one trial side from the sync stage's result (no angle needed).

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
        (N,) bool or fraction of missing angles per marker frame (see :func:`build_phases`);
        None (a trial without angles): no missing-angle exclusion.
    params
        Detection parameters.
    baseline
        Offset model for ``offset_removal="baseline"`` (:func:`trial_baseline`).

    Returns
    -------
    Phases
        With no rows and a ``reason`` when the side has no wheel, or when
        ``offset_removal="baseline"`` and no baseline is given (no exception).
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
    if params.offset_removal == "baseline" and baseline is None:
        return Phases.unavailable(
            side, mt, f"offset_removal 'baseline' but no baseline recording for the {side} "
            f"SmartWheel: ingest one with the trial ({BASELINE_KEY.format(side=side)}) or name "
            "one in [phases] baseline", params)
    pushes = detect_pushes(
        wheel.time_s, wheel.forces, wheel.moments, params, angle_rad=wheel.angle_rad, baseline=baseline
    )
    return build_phases(pushes, mt, side, params, angles_missing)


#: Trial metadata key (``TrialInfo.extra``) of the baseline offset model of a side's
#: SmartWheel, written by ``ttpipe ingest`` (:meth:`pipeline.offsets.OffsetModel.to_json`).
BASELINE_KEY = "smartwheel_baseline_{side}"
#: Channels of a baseline model, in order: Fx Fy Fz (N), Mx My Mz (N m).
BASELINE_CHANNELS = 6


def fit_baseline(wheel: Any, source: str = "<baseline>") -> OffsetModel:
    """The offset model of a baseline recording's wheel stream (``angle_rad`` (S,) rad,
    ``forces`` and ``moments`` (S, 3), N and N m): every finite sample, the six channels.

    Raises
    ------
    DataQualityError
        Fewer than 3 samples with a finite angle and six finite channels (e.g. a binary
        SmartWheel file without calibration: no forces).
    """
    from pipeline.errors import DataQualityError

    values = np.concatenate([np.asarray(wheel.forces, dtype=np.float64),
                             np.asarray(wheel.moments, dtype=np.float64)], axis=1)
    model = fit_offsets(np.asarray(wheel.angle_rad, dtype=np.float64), values)
    if model.n_samples < 3:
        raise DataQualityError(source, "forces", f"a baseline recording needs forces, moments and "
                               f"angles: {model.n_samples} usable sample(s)")
    return model


@functools.lru_cache(maxsize=8)
def _baseline_file(path: str, size: int, mtime_ns: int, side: str) -> tuple[str, OffsetModel]:
    """(SHA-256, model) of a baseline file, memoised on its identity (path, size, mtime)."""
    from pipeline.errors import MissingChannelError
    from pipeline.io import read_trial
    from pipeline.io.smartwheel import read_smartwheel

    digest = _file_sha256(path)
    if path.lower().endswith(".mcap"):
        wheels = read_trial(path).wheels
        wheel = wheels.get(side) or (next(iter(wheels.values())) if len(wheels) == 1 else None)
        if wheel is None:
            raise MissingChannelError(path, f"/smartwheel/{side}")
    else:
        wheel = read_smartwheel(path, side)
    return digest, fit_baseline(wheel, path)


def _file_sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(1 << 20):
            h.update(block)
    return h.hexdigest()


def _baseline_identity(path: str) -> tuple[str, int, int]:
    from pipeline.errors import InputError

    try:
        st = os.stat(path)
    except OSError as exc:
        raise InputError(path, None, f"cannot read the baseline recording ({exc.strerror or exc})") from None
    return os.path.abspath(path), int(st.st_size), int(st.st_mtime_ns)


def read_baseline(path: str | os.PathLike[str], side: str = "right") -> tuple[str, OffsetModel]:
    """(content SHA-256, offset model) of a baseline recording: a SmartWheel export (any
    format :func:`pipeline.io.smartwheel.read_smartwheel` reads with forces) or a trial MCAP
    (the wheel of ``side``, else its only wheel). Memoised per process on the file's path,
    size and modification time.

    Raises
    ------
    InputError
        The file cannot be read, has no such wheel or no usable sample (subclasses say which).
    """
    return _baseline_file(*_baseline_identity(os.fspath(path)), side)


def baseline_digest(params: PhaseParams) -> str | None:
    """SHA-256 of the file ``params.baseline`` names when ``offset_removal="baseline"`` (for
    the phases cache key: the stage result depends on its content), else None.

    Raises
    ------
    ConfigError
        ``phases.baseline`` names a file that cannot be read.
    """
    from pipeline.errors import InputError

    if params.offset_removal != "baseline" or not params.baseline:
        return None
    try:
        return _baseline_sha256(*_baseline_identity(params.baseline))
    except (InputError, OSError) as exc:
        raise ConfigError("phases.baseline", str(exc)) from None


@functools.lru_cache(maxsize=8)
def _baseline_sha256(path: str, size: int, mtime_ns: int) -> str:
    return _file_sha256(path)


def trial_baseline(
    extra: Mapping[str, str], side: str, params: PhaseParams, source: str = "<trial>"
) -> OffsetModel | None:
    """The offset model ``offset_removal="baseline"`` uses for one trial side: the trial's own
    (``extra[BASELINE_KEY]``, stored by ``ttpipe ingest``), else that of the recording
    ``params.baseline`` names (:func:`read_baseline`); None when offset removal is not
    ``"baseline"`` or neither exists (:func:`run` then gives no phases, saying why).

    ``extra`` is the trial metadata (``TrialInfo.extra``); ``source`` the trial's file, for
    error messages.

    Raises
    ------
    MetadataError
        The trial's baseline record is not an offset model of the six channels.
    InputError
        The ``params.baseline`` file cannot be used (see :func:`read_baseline`).
    """
    if params.offset_removal != "baseline":
        return None
    key = BASELINE_KEY.format(side=side)
    raw = extra.get(key)
    if raw is not None:
        from pipeline.errors import MetadataError

        try:
            return OffsetModel.from_json(raw, channels=BASELINE_CHANNELS)
        except ValueError as exc:
            raise MetadataError(source, key, str(exc)) from None
    if params.baseline:
        return read_baseline(params.baseline, side)[1]
    return None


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
    and ``included`` (bool, of the phase's row) columns added (replaced if present).

    The rule of the frame labels, from the push rows of ``phases`` (or of its
    ``cycles_table()``): a row whose ``time_s`` is in ``[start, end)`` of push n is push n,
    in ``[end of push n, start of push n + 1)`` recovery n; before the first push and after
    the last one, no phase. The other contacts (taps, braking, ...) label no frame.
    """
    if isinstance(phases, Phases):  # the columns used, without building the cycles table
        phases = pa.table({"start_s": phases.start_s, "end_s": phases.end_s,
                           "phase": pa.array(list(phases.phase), pa.string()),
                           "cycle": pa.array(phases.cycle, pa.int32()), "included": phases.included})
    rows = phases.select(["phase", "cycle", "start_s", "end_s", "included"]).to_pydict()
    push = [i for i, p in enumerate(rows["phase"]) if p == PUSH]
    bounds = np.array([rows[k][i] for i in push for k in ("start_s", "end_s")], dtype=np.float64)
    if bounds.size > 1 and not bool(np.all(bounds[1:] >= bounds[:-1])):
        raise ShapeError("label_angles: the pushes must be in time order and not overlap")
    t = angles.column("time_s").to_numpy(zero_copy_only=False).astype(np.float64)
    k = np.searchsorted(bounds, t, side="right") - 1  # the last push start or end at or before t
    inside = (k >= 0) & (k < bounds.size - 1)  # NaN times sort last: outside
    code = np.where(inside, k % 2 + 1, 0)  # 1 push, 2 recovery
    cycle = k // 2 + 1
    # a frame's inclusion is that of its (cycle, phase) row: (cycles, push/recovery) lookup
    included = {(c, p): bool(i) for c, p, i in zip(rows["cycle"], rows["phase"], rows["included"],
                                                   strict=True)}
    lookup = np.array([[included.get((c, p), False) for p in (PUSH, RECOVERY)]
                       for c in range(1, len(push) + 1)] or [[False, False]], dtype=bool)
    inc = inside & lookup[np.clip(cycle - 1, 0, len(lookup) - 1), np.clip(code - 1, 0, 1)]
    have = set(angles.schema.names)
    out = angles.drop_columns([c for c in ("phase", "cycle", "included") if c in have])
    out = out.append_column("phase", phase_labels(code))
    out = out.append_column("cycle", pa.array(cycle, pa.int32(), mask=~inside))
    return out.append_column("included", pa.array(inc, pa.bool_()))


def phase_labels(code: np.ndarray) -> pa.Array:
    """String array of the phase names of codes 0 (no phase: null), 1 (push), 2 (recovery)."""
    code = np.asarray(code, dtype=np.int8).ravel()
    return pa.array([None, PUSH, RECOVERY], pa.string()).take(pa.array(code, mask=code == 0))
