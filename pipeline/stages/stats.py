"""Statistics stage: per-phase angle statistics, participant and cohort means, profiles.

Two levels, so that the runner maps the first over trials and reduces with the second:

Trial level (one trial's labelled angles, see :func:`pipeline.stages.phases.label_angles`;
the returned tables have **no** id columns: the runner prepends participant, session, trial,
sprint, side):

- :func:`phase_stats`: min, mean, max, range of each angle per cycle, phase and method
  (the ``phase_stats`` table, long format);
- :func:`profiles`: each included phase time-normalised on 101 points (0..100 %).

Cohort level (the concatenated per-trial tables, with their id columns):

- :func:`participant_stats`: per participant, the mean of each statistic over the included
  cycles of all the participant's trials (``participant_stats``);
- :func:`cohort_stats`: mean and SD (ddof=1, the sample SD; NaN with one participant) across
  participants (``cohort_stats``) = Table 2 of Chénier et al.;
- :func:`mark_representative`: per participant the most repeatable cycle (see
  :func:`most_repeatable`), flagged in the ``profiles`` table (Fig. 4).

NaN handling: statistics are NaN-aware within a phase (frames without angles are skipped;
``n_frames`` counts the frames that have the angle). A phase whose angle is entirely NaN gives
NaN statistics and ``n_frames = 0``; such phases are normally already excluded by the phases
stage (``max_missing_fraction``). Participant means skip NaN values and ``n_cycles`` counts the
cycles that contributed.

Angles are in degrees; times in seconds on the marker clock.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pyarrow as pa

from pipeline.errors import ShapeError

__all__ = [
    "ANGLES",
    "PARAMETER_DOCS",
    "STATISTICS",
    "StatsParams",
    "cohort_stats",
    "mark_representative",
    "most_repeatable",
    "participant_stats",
    "phase_stats",
    "phase_stats_from_trial_stats",
    "profiles",
    "profiles_from_trial_stats",
    "trial_stats_table",
]

#: Angle names (columns ``<angle>_deg`` of the angles table), in report order.
ANGLES = ("plane_of_elevation", "elevation", "internal_rotation")
#: Statistic names, in report order.
STATISTICS = ("min", "mean", "max", "range")
PHASES = ("push", "recovery")
METHODS = ("yxy", "tt")


#: Documentation of every :class:`StatsParams` field: meaning, unit and default.
PARAMETER_DOCS: dict[str, str] = {
    "n_points": "points of each time-normalised phase profile, 0..100 % (count); default 101",
    "max_gap_s": "largest gap between frames with angles that a profile interpolates across "
    "(s); default 0.1",
    "profiles_included_only": "profile only the included phases (bool); default True",
}


@dataclass(frozen=True)
class StatsParams:
    """Parameters of the statistics stage (see :data:`PARAMETER_DOCS`)."""

    n_points: int = 101
    max_gap_s: float = 0.1
    profiles_included_only: bool = True

    def __post_init__(self) -> None:
        from pipeline.errors import ConfigError

        if int(self.n_points) != self.n_points or self.n_points < 2:
            raise ConfigError("stats.n_points", f"must be an integer >= 2, got {self.n_points!r}")
        if not (self.max_gap_s > 0 and np.isfinite(self.max_gap_s)):
            raise ConfigError("stats.max_gap_s", f"must be a positive number, got {self.max_gap_s!r}")


def _df(table: pa.Table | pd.DataFrame) -> pd.DataFrame:
    if isinstance(table, pd.DataFrame):
        return table
    return table.to_pandas()


def _tbl(table: pa.Table | pd.DataFrame) -> pa.Table:
    if isinstance(table, pa.Table):
        return table
    return pa.Table.from_pandas(table, preserve_index=False)


def _require(df: pd.DataFrame | pa.Table, cols: Sequence[str], what: str) -> None:
    have = df.column_names if isinstance(df, pa.Table) else df.columns
    missing = [c for c in cols if c not in have]
    if missing:
        raise ShapeError(f"{what}: missing column(s) {', '.join(missing)}")


def _order(df: pd.DataFrame, col: str, levels: Sequence[str]) -> pd.Series:
    extra = sorted(set(df[col].dropna().unique()) - set(levels))
    return pd.Categorical(df[col], categories=[*levels, *extra], ordered=True)


_LEVELS: dict[str, Sequence[str]] = {
    "phase": PHASES, "method": METHODS, "angle": ANGLES, "statistic": STATISTICS,
}


def _codes(col: pa.ChunkedArray | pa.Array, levels: Sequence[str] = ()) -> tuple[np.ndarray, list]:
    """Rank codes (int64, -1 for null) of a column and the labels in rank order.

    Strings rank as ``levels`` first (in that order), then the others sorted; numbers rank
    by value. The report order of :func:`_sort` without pandas.
    """
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    if pa.types.is_dictionary(col.type):
        col = col.cast(col.type.value_type)
    if not (pa.types.is_string(col.type) or pa.types.is_large_string(col.type)):
        v = col.to_numpy(zero_copy_only=False)
        valid = (np.ones(v.shape[0], dtype=bool) if col.null_count == 0
                 else ~np.asarray(col.is_null().to_numpy(zero_copy_only=False), dtype=bool))
        if v.dtype.kind == "f":
            valid &= ~np.isnan(v)
        codes = np.full(v.shape[0], -1, dtype=np.int64)
        if v.dtype.kind in "iu" and valid.any():
            lo, hi = int(v[valid].min()), int(v[valid].max())
            if hi - lo <= 4 * v.shape[0] + 16:  # small integer range: codes = value - min
                codes[valid] = v[valid].astype(np.int64) - lo
                return codes, list(range(lo, hi + 1))
        uniq, inv = np.unique(v[valid], return_inverse=True)
        codes[valid] = inv
        return codes, uniq.tolist()
    enc = col.dictionary_encode()
    names = enc.dictionary.to_pylist()
    order = [x for x in levels if x in set(names)] + sorted(set(names) - set(levels))
    rank = np.array([order.index(x) for x in names], dtype=np.int64)
    idx = np.asarray(enc.indices.fill_null(-1).to_numpy(zero_copy_only=False), dtype=np.int64)
    return (np.where(idx >= 0, rank[np.maximum(idx, 0)], -1) if rank.size else idx), order


def _groups(codes: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows sorted by the code tuples (lexicographic, stable) and their segments.

    Returns ``(order, starts, first)``: ``order`` sorts the rows, ``starts`` are the
    segment starts in sorted order, ``first`` the sorted-order index of each segment's
    first row (= ``starts``) mapped back to original row numbers (``order[starts]``).
    """
    n = codes[0].shape[0] if codes else 0
    if n == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, e
    order = np.lexsort(tuple(reversed([np.asarray(c) for c in codes])))
    change = np.zeros(n, dtype=bool)
    change[0] = True
    for c in codes:
        cs = c[order]
        change[1:] |= cs[1:] != cs[:-1]
    starts = np.flatnonzero(change)
    return order, starts, order[starts]


def _str_take(labels: Sequence[str], idx: np.ndarray) -> pa.Array:
    """String array ``labels[idx]`` built in Arrow (no Python list per row)."""
    return pa.array(list(labels), pa.string()).take(pa.array(np.asarray(idx, dtype=np.int64)))


def _f64(x: np.ndarray) -> pa.Array:
    """float64 Arrow array with NaN as null (what ``pa.Table.from_pandas`` wrote before)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    nan = np.isnan(x)
    return pa.array(x, pa.float64(), mask=nan) if nan.any() else pa.array(x, pa.float64())


def _seg_stats(v: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, ...]:
    """NaN-aware (min, mean, max, count) of sorted values over segments starting at ``starts``."""
    ok = ~np.isnan(v)
    cnt = np.add.reduceat(ok.astype(np.int64), starts)
    tot = np.add.reduceat(np.where(ok, v, 0.0), starts)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)
        lo = np.fmin.reduceat(v, starts)
        hi = np.fmax.reduceat(v, starts)
    return lo, mean, hi, cnt


_PHASE_STATS_SCHEMA = pa.schema(
    [
        pa.field("cycle", pa.int32(), False),
        pa.field("phase", pa.string(), False),
        pa.field("method", pa.string(), False),
        pa.field("angle", pa.string(), False),
        pa.field("min_deg", pa.float64()),
        pa.field("mean_deg", pa.float64()),
        pa.field("max_deg", pa.float64()),
        pa.field("range_deg", pa.float64()),
        pa.field("n_frames", pa.int32(), False),
        pa.field("duration_s", pa.float64(), False),
        pa.field("included", pa.bool_(), False),
    ]
)


def _cycle_lookup(cyc: pa.Table) -> dict[tuple[int, str], tuple[float, bool]]:
    """(cycle, phase) -> (duration_s, included) of a cycles table (the first row wins)."""
    out: dict[tuple[int, str], tuple[float, bool]] = {}
    cols = [cyc.column(c).to_pylist() for c in ("cycle", "phase", "duration_s", "included")]
    for c, p, d, i in zip(*cols, strict=True):
        if c is not None and p is not None:
            out.setdefault((int(c), p), (d, i))
    return out


def phase_stats(angles: pa.Table | pd.DataFrame, cycles: pa.Table | pd.DataFrame) -> pa.Table:
    """Min, mean, max and range of each angle per cycle, phase and method, for one trial.

    Parameters
    ----------
    angles
        One trial's angles table labelled by :func:`pipeline.stages.phases.label_angles`
        (columns time_s, method, phase, cycle, ``<angle>_deg``; id columns are ignored).
    cycles
        The trial's cycles table (:meth:`Phases.cycles_table`): gives ``duration_s`` (s) and
        ``included`` of each phase.

    Returns
    -------
    pyarrow.Table
        ``cycle, phase, method, angle, min_deg, mean_deg, max_deg, range_deg, n_frames,
        duration_s, included`` (no id columns), one row per phase of ``cycles`` that has
        marker frames, method and angle, sorted by cycle, phase (push first), method, angle.

    Notes
    -----
    Pure numpy over the whole trial: the rows are sorted once by (cycle, phase, method) and
    reduced per contiguous segment (``np.*.reduceat``).

    Examples
    --------
    >>> import numpy as np, pyarrow as pa
    >>> t = np.arange(0, 1, 0.01)
    >>> a = pa.table({"time_s": t, "method": ["tt"] * 100, "phase": ["push"] * 100,
    ...               "cycle": [1] * 100, "plane_of_elevation_deg": 10 * np.sin(2 * np.pi * t),
    ...               "elevation_deg": t, "internal_rotation_deg": t})
    >>> c = pa.table({"cycle": [1], "phase": ["push"], "duration_s": [1.0], "included": [True]})
    >>> s = phase_stats(a, c).to_pandas()
    >>> s.loc[s.angle == "plane_of_elevation", ["min_deg", "max_deg"]].round(6).values.tolist()
    [[-10.0, 10.0]]
    """
    tab = _tbl(angles)
    _require(tab, ["time_s", "method", "phase", "cycle", *(f"{a}_deg" for a in ANGLES)], "angles")
    cyc = _tbl(cycles)
    _require(cyc, ["cycle", "phase", "duration_s", "included"], "cycles")
    cyc_code, cyc_lab = _codes(tab.column("cycle"))
    ph_code, ph_lab = _codes(tab.column("phase"), PHASES)
    me_code, me_lab = _codes(tab.column("method"), METHODS)
    rows = np.flatnonzero((cyc_code >= 0) & (ph_code >= 0) & (me_code >= 0))
    keys = [cyc_code[rows], ph_code[rows], me_code[rows]]
    order, starts, first = _groups(keys)
    lookup = _cycle_lookup(cyc)
    g_cyc = np.array(cyc_lab, dtype=np.int64)[keys[0][first]] if starts.size else np.zeros(0, np.int64)
    g_ph, g_me = keys[1][first], keys[2][first]
    meta = [lookup.get((int(c), ph_lab[p])) for c, p in zip(g_cyc.tolist(), g_ph.tolist(), strict=True)]
    keep = np.array([m is not None for m in meta], dtype=bool)
    ng = int(keep.sum())
    na = len(ANGLES)
    stats = np.empty((4, ng, na))
    counts = np.empty((ng, na), dtype=np.int64)
    src = rows[order]
    for k, angle in enumerate(ANGLES):
        v = np.asarray(tab.column(f"{angle}_deg").to_numpy(zero_copy_only=False), dtype=np.float64)[src]
        lo, mean, hi, cnt = _seg_stats(v, starts) if starts.size else (np.zeros(0),) * 4
        stats[0, :, k], stats[1, :, k], stats[2, :, k] = lo[keep], mean[keep], hi[keep]
        counts[:, k] = cnt[keep]
    stats[3] = stats[2] - stats[0]
    dur = np.array([m[0] for m in meta if m is not None], dtype=np.float64)
    inc = np.array([bool(m[1]) for m in meta if m is not None], dtype=bool)
    rep = np.repeat
    cols = {
        "cycle": pa.array(rep(g_cyc[keep], na).astype(np.int32), pa.int32()),
        "phase": _str_take(ph_lab, rep(g_ph[keep], na)),
        "method": _str_take(me_lab, rep(g_me[keep], na)),
        "angle": _str_take(ANGLES, np.tile(np.arange(na), ng)),
        "min_deg": _f64(stats[0].ravel()),
        "mean_deg": _f64(stats[1].ravel()),
        "max_deg": _f64(stats[2].ravel()),
        "range_deg": _f64(stats[3].ravel()),
        "n_frames": pa.array(counts.ravel().astype(np.int32), pa.int32()),
        "duration_s": _f64(rep(dur, na)),
        "included": pa.array(rep(inc, na), pa.bool_()),
    }
    return pa.table(cols, schema=_PHASE_STATS_SCHEMA)


def _sort(df: pd.DataFrame, keys: Sequence[str]) -> pd.DataFrame:
    levels = {"phase": PHASES, "method": METHODS, "angle": ANGLES, "statistic": STATISTICS}
    tmp = df.copy()
    sort_cols = []
    for k in keys:
        if k in levels:
            tmp[f"__{k}"] = _order(tmp, k, levels[k])
            sort_cols.append(f"__{k}")
        else:
            sort_cols.append(k)
    tmp = tmp.sort_values(sort_cols, kind="stable")
    return tmp.drop(columns=[c for c in tmp.columns if c.startswith("__")]).reset_index(drop=True)


_PARTICIPANT_SCHEMA = pa.schema(
    [
        pa.field("participant", pa.string(), False),
        pa.field("phase", pa.string(), False),
        pa.field("method", pa.string(), False),
        pa.field("angle", pa.string(), False),
        pa.field("statistic", pa.string(), False),
        pa.field("value_deg", pa.float64()),
        pa.field("n_cycles", pa.int32(), False),
    ]
)


def participant_stats(phase_stats_all: pa.Table | pd.DataFrame) -> pa.Table:
    """Per participant, phase, method, angle and statistic: the mean over included cycles.

    Parameters
    ----------
    phase_stats_all
        Concatenated ``phase_stats`` tables of any number of trials, with a ``participant``
        column. Rows with ``included`` false are ignored; NaN values are skipped.

    Returns
    -------
    pyarrow.Table
        ``participant, phase, method, angle, statistic (min|mean|max|range), value_deg,
        n_cycles`` (the cycles, over all the participant's trials, that contributed).
    """
    tab = _tbl(phase_stats_all)
    _require(tab, ["participant", "phase", "method", "angle", "included",
                   *(f"{s}_deg" for s in STATISTICS)], "phase_stats")
    inc = np.asarray(tab.column("included").fill_null(False).to_numpy(zero_copy_only=False), bool)
    tab = tab.filter(pa.array(inc))
    names = ("participant", "phase", "method", "angle")
    coded = [_codes(tab.column(c), _LEVELS.get(c, ())) for c in names]
    valid = np.all([c >= 0 for c, _ in coded], axis=0) if tab.num_rows else np.zeros(0, bool)
    rows = np.flatnonzero(valid)
    keys = [c[rows] for c, _ in coded]
    order, starts, first = _groups(keys)
    ng, ns = starts.size, len(STATISTICS)
    value = np.empty((ng, ns))
    count = np.empty((ng, ns), dtype=np.int64)
    for k, st in enumerate(STATISTICS):
        v = np.asarray(tab.column(f"{st}_deg").to_numpy(zero_copy_only=False), np.float64)
        if ng:
            _, value[:, k], _, count[:, k] = _seg_stats(v[rows][order], starts)
    cols: dict[str, pa.Array] = {
        n: _str_take(lab, np.repeat(keys[i][first], ns)) for i, (n, (_, lab)) in
        enumerate(zip(names, coded, strict=True))
    }
    cols["statistic"] = _str_take(STATISTICS, np.tile(np.arange(ns), ng))
    cols["value_deg"] = _f64(value.ravel())
    cols["n_cycles"] = pa.array(count.ravel().astype(np.int32), pa.int32())
    return pa.table(cols, schema=_PARTICIPANT_SCHEMA)


_COHORT_SCHEMA = pa.schema(
    [
        pa.field("phase", pa.string(), False),
        pa.field("angle", pa.string(), False),
        pa.field("method", pa.string(), False),
        pa.field("statistic", pa.string(), False),
        pa.field("mean_deg", pa.float64()),
        pa.field("sd_deg", pa.float64()),
        pa.field("n_participants", pa.int32(), False),
    ]
)


def cohort_stats(participant_stats_table: pa.Table | pd.DataFrame) -> pa.Table:
    """Inter-participant mean and SD of each participant statistic (the paper's Table 2).

    ``sd_deg`` is the sample standard deviation (ddof=1), NaN when fewer than two participants
    have a value; participants with a NaN value (no included cycle) are left out and
    ``n_participants`` counts the others.
    """
    tab = _tbl(participant_stats_table)
    _require(tab, ["participant", "phase", "method", "angle", "statistic", "value_deg"],
             "participant_stats")
    names = ("phase", "angle", "method", "statistic")
    coded = [_codes(tab.column(c), _LEVELS[c]) for c in names]
    valid = np.all([c >= 0 for c, _ in coded], axis=0) if tab.num_rows else np.zeros(0, bool)
    rows = np.flatnonzero(valid)
    keys = [c[rows] for c, _ in coded]
    order, starts, first = _groups(keys)
    v = np.asarray(tab.column("value_deg").to_numpy(zero_copy_only=False), np.float64)[rows][order]
    if starts.size:
        _, mean, _, cnt = _seg_stats(v, starts)
        seg = np.repeat(np.arange(starts.size), np.diff(np.append(starts, v.size)))
        ok = ~np.isnan(v)
        dev = np.where(ok, v - mean[seg], 0.0)
        ss = np.add.reduceat(dev * dev, starts)
        with np.errstate(invalid="ignore", divide="ignore"):
            sd = np.where(cnt > 1, np.sqrt(ss / np.maximum(cnt - 1, 1)), np.nan)
    else:
        mean = sd = np.zeros(0)
        cnt = np.zeros(0, np.int64)
    cols: dict[str, pa.Array] = {
        n: _str_take(lab, keys[i][first]) for i, (n, (_, lab)) in
        enumerate(zip(names, coded, strict=True))
    }
    cols["mean_deg"] = _f64(mean)
    cols["sd_deg"] = _f64(sd)
    cols["n_participants"] = pa.array(cnt.astype(np.int32), pa.int32())
    return pa.table(cols, schema=_COHORT_SCHEMA)


_PROFILE_SCHEMA = pa.schema(
    [
        pa.field("cycle", pa.int32(), False),
        pa.field("phase", pa.string(), False),
        pa.field("method", pa.string(), False),
        pa.field("angle", pa.string(), False),
        pa.field("percent", pa.float64(), False),
        pa.field("value_deg", pa.float64()),
        pa.field("representative", pa.bool_(), False),
    ]
)


def profiles(
    angles: pa.Table | pd.DataFrame,
    cycles: pa.Table | pd.DataFrame,
    n_points: int = 101,
    max_gap_s: float = 0.1,
    included_only: bool = True,
) -> pa.Table:
    """Time-normalised profile of each phase: each angle at ``n_points`` instants 0..100 %.

    The value at ``p`` % of a phase is the angle at ``start_s + p / 100 * duration_s``,
    linearly interpolated between the trial's marker frames that have the angle (frames of
    the neighbouring phases are used at the ends). It is NaN where the two frames around the
    instant are more than ``max_gap_s`` (s) apart, or outside the frames that have the angle.

    Parameters
    ----------
    angles
        One trial's angles table (time_s, method, ``<angle>_deg``; labels not needed).
    cycles
        The trial's cycles table (cycle, phase, start_s, end_s, included).
    n_points
        Points per phase (101: every percent).
    max_gap_s
        Largest gap between valid frames bridged by interpolation (s).
    included_only
        Profile only the included phases (default).

    Returns
    -------
    pyarrow.Table
        ``cycle, phase, method, angle, percent, value_deg, representative`` (False here; see
        :func:`mark_representative`), no id columns, sorted by cycle, phase, method, angle,
        percent.
    """
    tab = _tbl(angles)
    _require(tab, ["time_s", "method", *(f"{a}_deg" for a in ANGLES)], "angles")
    cyc = _tbl(cycles)
    _require(cyc, ["cycle", "phase", "start_s", "end_s", "included"], "cycles")
    if included_only:
        cyc = cyc.filter(cyc.column("included").fill_null(False))
    c_cyc, c_cyc_lab = _codes(cyc.column("cycle"))
    c_ph, c_ph_lab = _codes(cyc.column("phase"), PHASES)
    corder = np.lexsort((c_ph, c_cyc))  # stable: by cycle, then phase (push first)
    cycle_no = np.asarray(cyc.column("cycle").to_numpy(zero_copy_only=False))[corder]
    phase_code = c_ph[corder]
    pct = np.linspace(0.0, 100.0, int(n_points))
    start = np.asarray(cyc.column("start_s").to_numpy(zero_copy_only=False), np.float64)[corder]
    dur = np.asarray(cyc.column("end_s").to_numpy(zero_copy_only=False), np.float64)[corder] - start
    targets = (start[:, None] + dur[:, None] * pct[None, :] / 100.0).ravel()
    nc, npt, na = start.size, pct.size, len(ANGLES)
    me_code, me_lab = _codes(tab.column("method"), METHODS)
    t_all = np.asarray(tab.column("time_s").to_numpy(zero_copy_only=False), np.float64)
    vals_all = [np.asarray(tab.column(f"{a}_deg").to_numpy(zero_copy_only=False), np.float64)
                for a in ANGLES]
    present = np.flatnonzero(np.bincount(me_code[me_code >= 0], minlength=len(me_lab)))
    out = np.empty((nc, present.size, na, npt))
    for mi, m in enumerate(present.tolist()):
        sel = np.flatnonzero(me_code == m)
        t = t_all[sel]
        if t.size > 1 and not np.all(t[1:] >= t[:-1]):
            o = np.argsort(t, kind="stable")
            sel, t = sel[o], t[o]
        near: tuple[np.ndarray, np.ndarray] | None = None  # (valid mask, insertion points)
        for k in range(na):
            v = vals_all[k][sel]
            ok = np.isfinite(t) & np.isfinite(v)
            if near is None or not np.array_equal(near[0], ok):
                near = (ok, np.searchsorted(t[ok], targets, side="left"))
            out[:, mi, k, :] = _interp_with_gaps(t, v, targets, max_gap_s, near).reshape(nc, npt)
    nm = present.size
    per = nm * na * npt
    cols = {
        "cycle": pa.array(np.repeat(cycle_no, per).astype(np.int32), pa.int32()),
        "phase": _str_take(c_ph_lab, np.repeat(phase_code, per)),
        "method": _str_take([me_lab[m] for m in present.tolist()],
                            np.tile(np.repeat(np.arange(nm), na * npt), nc)),
        "angle": _str_take(ANGLES, np.tile(np.repeat(np.arange(na), npt), nc * nm)),
        "percent": _f64(np.tile(pct, nc * nm * na)),
        "value_deg": _f64(out.ravel()),
        "representative": pa.array(np.zeros(nc * per, dtype=bool), pa.bool_()),
    }
    return pa.table(cols, schema=_PROFILE_SCHEMA)


def _interp_with_gaps(
    t: np.ndarray,
    v: np.ndarray,
    x: np.ndarray,
    max_gap_s: float,
    near: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """``np.interp`` of the finite samples, NaN across gaps > ``max_gap_s`` and outside;
    ``near`` = (finite mask, ``searchsorted(t[mask], x)``) when already known."""
    ok = near[0] if near is not None else np.isfinite(t) & np.isfinite(v)
    tt, vv = (t, v) if ok.all() else (t[ok], v[ok])
    if tt.size == 0:
        return np.full(x.shape, np.nan)
    out = np.interp(x, tt, vv)
    # tt[j-1] < x <= tt[j]
    j = near[1] if near is not None else np.searchsorted(tt, x, side="left")
    hi = np.minimum(j, tt.size - 1)
    exact = (j < tt.size) & (tt[hi] == x)
    lo = np.clip(j - 1, 0, tt.size - 1)
    gap = tt[hi] - tt[lo]
    bad = ((j == 0) | (j >= tt.size) | (gap > max_gap_s)) & ~exact
    out[bad] = np.nan
    return out


def most_repeatable(profiles_matrix: np.ndarray) -> int:
    """Index of the most repeatable of K cycles (rows of a (K, D) matrix).

    Repeatedly drop the cycle farthest from the mean of the others (RMS over the D values,
    NaN-aware) until one is left; it is the one returned. Ties (always the case with two
    left) drop the cycle farther from the mean of the last set of three or more cycles,
    then the later one. A cycle
    whose values are all NaN is dropped first.

    >>> import numpy as np
    >>> x = np.array([[0.0, 1.0], [0.1, 1.1], [5.0, 9.0], [0.05, 1.02]])
    >>> most_repeatable(x)
    3
    """
    x = np.asarray(profiles_matrix, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] == 0:
        raise ShapeError(f"profiles_matrix must be (K, D) with K >= 1, got {x.shape}")
    if x.shape[0] > 2 and np.isfinite(x).all(axis=0).any():
        return _most_repeatable_split(x)
    return _most_repeatable_general(x)


def _most_repeatable_general(x: np.ndarray) -> int:
    """The rule of :func:`most_repeatable`, step by step over the whole (K, D) matrix (the
    reference implementation; O(K D) per dropped cycle)."""
    k = x.shape[0]
    finite = np.isfinite(x)
    x0 = np.where(finite, x, 0.0)
    alive = np.ones(k, dtype=bool)
    wider = alive.copy()  # the last set of more than two cycles, for tie-breaks
    while alive.sum() > 1:
        s = (x0 * alive[:, None]).sum(axis=0)
        c = (finite * alive[:, None]).sum(axis=0)
        live = np.flatnonzero(alive)  # distances of the cycles still in play only
        d = np.full(k, -np.inf)
        d[live] = _rms_to(x[live], finite[live], s, c, subtract_self=True)
        worst = _ties_of_max(d)
        if worst.size > 1:
            sw = (x0 * wider[:, None]).sum(axis=0)
            cw = (finite * wider[:, None]).sum(axis=0)
            dw = _rms_to(x, finite, sw, cw, subtract_self=False)[worst]
            worst = worst[_ties_of_max(dw)]
        if alive.sum() > 2:
            wider = alive.copy()
        alive[worst[-1]] = False
    return int(np.flatnonzero(alive)[0])


def _most_repeatable_split(x: np.ndarray) -> int:
    """:func:`most_repeatable` with the columns that have no NaN handled through a Gram matrix.

    For a column finite in every cycle, the distance of cycle i to the mean of the n - 1
    others is (n x_i - s) / (n - 1); summed over those columns |n x_i - s|^2 = n^2 G_ii -
    2 n r_i + T, with G = X X^T, r_i = sum_j G_ij and T = sum_i r_i over the alive cycles, so
    each drop updates r in O(K). The few columns with NaN (gaps at a phase's edge) keep the
    NaN-aware step-by-step terms. Columns are centred first (distances do not change),
    which keeps the cancellation small. Same rule and tie-breaks as the general path.
    """
    k = x.shape[0]
    finite = np.isfinite(x)
    full = finite.all(axis=0)
    nf = int(full.sum())
    xc = x[:, full] - x[:, full].mean(axis=0)
    g = xc @ xc.T
    diag = np.diag(g).copy()
    fn = finite[:, ~full]
    xn = np.where(fn, x[:, ~full], 0.0)

    def partial_terms(rows: np.ndarray, s: np.ndarray, c: np.ndarray, self_: bool):
        """Squared-deviation sums and counts of the NaN columns for ``rows``."""
        num = s[None, :] - xn[rows] if self_ else np.broadcast_to(s, (rows.size, s.size))
        den = c[None, :] - fn[rows] if self_ else np.broadcast_to(c, (rows.size, c.size))
        with np.errstate(invalid="ignore", divide="ignore"):
            ok = fn[rows] & (den > 0)
            ref = np.where(ok, num / np.where(den > 0, den, 1), 0.0)
        sq = np.where(ok, (xn[rows] - ref) ** 2, 0.0).sum(axis=1)
        return sq, ok.sum(axis=1)

    alive = np.ones(k, dtype=bool)
    wider = alive.copy()
    r = g.sum(axis=1)  # row sums over the alive cycles
    rw = r.copy()  # ... over the ``wider`` set
    while True:
        n = int(alive.sum())
        if n <= 1:
            break
        live = np.flatnonzero(alive)
        t = r[alive].sum()
        sq_full = np.maximum(n * n * diag[live] - 2.0 * n * r[live] + t, 0.0) / (n - 1) ** 2
        sq_nan, cnt_nan = partial_terms(live, xn[alive].sum(axis=0), fn[alive].sum(axis=0), True)
        d = np.full(k, -np.inf)
        d[live] = np.sqrt((sq_full + sq_nan) / (nf + cnt_nan))
        worst = _ties_of_max(d)
        if worst.size > 1:
            m = int(wider.sum())
            tw = rw[wider].sum()
            sqw_full = np.maximum(diag[worst] - 2.0 * rw[worst] / m + tw / (m * m), 0.0)
            sqw_nan, cw_nan = partial_terms(
                worst, xn[wider].sum(axis=0), fn[wider].sum(axis=0), False
            )
            dw = np.sqrt((sqw_full + sqw_nan) / (nf + cw_nan))
            worst = worst[_ties_of_max(dw)]
        if n > 2:
            wider = alive.copy()
            rw = r.copy()
        drop = int(worst[-1])
        alive[drop] = False
        r = r - g[:, drop]
    return int(np.flatnonzero(alive)[0])


def _ties_of_max(d: np.ndarray) -> np.ndarray:
    """Indices of the values equal to the maximum up to rounding (relative 1e-9); two cycles
    left are equally far from each other but the computed distances may differ in the last
    bits. Infinite maxima compare exactly."""
    top = d.max()
    if np.isfinite(top):
        return np.flatnonzero(d >= top - 1e-9 * abs(top))
    return np.flatnonzero(d == top)


def _rms_to(
    x: np.ndarray, finite: np.ndarray, s: np.ndarray, c: np.ndarray, subtract_self: bool
) -> np.ndarray:
    """RMS distance of each row of ``x`` to a mean profile given as column sums ``s`` and
    counts ``c`` (of the rows alive), excluding the row itself when ``subtract_self``; rows
    with no comparable value get +inf."""
    x0 = np.where(finite, x, 0.0)
    num = s[None, :] - x0 if subtract_self else np.broadcast_to(s, x.shape)
    den = c[None, :] - finite if subtract_self else np.broadcast_to(c, x.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        ref = num / den
        ok = finite & (den > 0)
        sq = np.where(ok, (x0 - np.where(ok, ref, 0.0)) ** 2, 0.0)
        cnt = ok.sum(axis=1)
        return np.where(cnt > 0, np.sqrt(sq.sum(axis=1) / np.maximum(cnt, 1)), np.inf)


def mark_representative(
    profiles_all: pa.Table | pd.DataFrame,
    keys: Sequence[str] = ("session", "trial", "sprint", "cycle"),
) -> pa.Table:
    """Flag, per participant, the most repeatable cycle in the concatenated profiles.

    A cycle (identified by ``keys`` within a participant) is a candidate when it has both a
    push and a recovery profile; its vector is every value of every phase, method and angle
    (columns in sorted phase, method, angle, percent order). :func:`most_repeatable` picks
    one; its rows get ``representative = True``, all others False. Returns the table with the
    same columns.
    """
    is_df = isinstance(profiles_all, pd.DataFrame)
    tab = _tbl(profiles_all)
    keys = [k for k in keys if k in tab.column_names]
    _require(tab, ["participant", "phase", "method", "angle", "percent", "value_deg"], "profiles")
    n = tab.num_rows
    flag = np.zeros(n, dtype=bool)
    part, _ = _codes(tab.column("participant"))
    kc = [_codes(tab.column(k))[0] for k in keys]
    ph, ph_lab = _codes(tab.column("phase"))  # plain sorted order, as a pivot's columns
    col_parts = [ph] + [_codes(tab.column(c))[0] for c in ("method", "angle", "percent")]
    sizes = [int(c.max()) + 1 if c.size else 0 for c in col_parts]
    col = np.zeros(n, dtype=np.int64)
    for c, size in zip(col_parts, sizes, strict=True):
        col = col * size + c
    good = (part >= 0) & np.all([c >= 0 for c in [*kc, *col_parts]], axis=0) if n else flag
    values = np.asarray(tab.column("value_deg").to_numpy(zero_copy_only=False), np.float64)
    ncol = int(np.prod(sizes)) if n else 0
    for p in np.unique(part[good]).tolist():
        rows = np.flatnonzero(good & (part == p))
        order, starts, first = _groups([c[rows] for c in kc])
        seg = np.repeat(np.arange(starts.size), np.diff(np.append(starts, rows.size)))
        cyc_of = np.empty(rows.size, dtype=np.int64)
        cyc_of[order] = seg
        # candidates: cycles with at least two distinct phases
        nph = max(len(ph_lab), 1)
        pairs = np.unique(cyc_of * nph + ph[rows]) // nph
        nphase = np.bincount(pairs, minlength=starts.size)
        cand = np.flatnonzero(nphase >= 2)
        if cand.size == 0:
            continue
        slot = np.full(starts.size, -1, dtype=np.int64)
        slot[cand] = np.arange(cand.size)
        r = slot[cyc_of]
        use = r >= 0
        wide = np.full((cand.size, ncol), np.nan)
        # "first" value of each cell: write in reverse so that the first row wins
        rr, cc, vv = r[use][::-1], col[rows][use][::-1], values[rows][use][::-1]
        fin = ~np.isnan(vv)
        wide[rr[~fin], cc[~fin]] = vv[~fin]
        wide[rr[fin], cc[fin]] = vv[fin]
        best = cand[most_repeatable(wide)]
        flag[rows[cyc_of == best]] = True
    if is_df:
        df = profiles_all.copy()
        df["representative"] = flag
        return pa.Table.from_pandas(df, preserve_index=False)
    for i, f in enumerate(tab.schema):  # NaN -> null, as the pandas round trip did before
        if pa.types.is_floating(f.type):
            x = tab.column(i).to_numpy(zero_copy_only=False)
            if np.isnan(x).any():
                tab = tab.set_column(i, f, _f64(x))
    field_ = (tab.schema.field("representative") if "representative" in tab.column_names
              else pa.field("representative", pa.bool_(), False))
    arr = pa.array(flag, pa.bool_())
    if "representative" in tab.column_names:
        return tab.set_column(tab.column_names.index("representative"), field_, arr)
    return tab.append_column(field_, arr)


# --------------------------------------------------------------------------------------------
# One cached per-trial table holding both trial-level results
# --------------------------------------------------------------------------------------------

_TRIAL_STATS_SCHEMA = pa.schema(
    [pa.field("kind", pa.string(), False)]
    + [pa.field(f.name, f.type, True) for f in _PHASE_STATS_SCHEMA]
    + [pa.field(f.name, f.type, True) for f in _PROFILE_SCHEMA
       if f.name not in _PHASE_STATS_SCHEMA.names]
)


def trial_stats_table(
    labelled_angles: pa.Table, phases: object, params: StatsParams | None = None
) -> pa.Table:
    """Both trial-level results of one trial in one table (for the runner's cache).

    Rows with ``kind == "stat"`` are :func:`phase_stats`, rows with ``kind == "profile"`` are
    :func:`profiles`; columns are the union (null where a column does not apply). Split it
    with :func:`phase_stats_from_trial_stats` and :func:`profiles_from_trial_stats`.

    Parameters
    ----------
    labelled_angles
        The trial's angles labelled by :func:`pipeline.stages.phases.label_angles`.
    phases
        The trial's :class:`pipeline.stages.phases.Phases` (its ``cycles_table()`` is used).
    params
        Profile settings.
    """
    params = params or StatsParams()
    cycles = phases.cycles_table()  # type: ignore[attr-defined]
    st = phase_stats(labelled_angles, cycles)
    pr = profiles(labelled_angles, cycles, params.n_points, params.max_gap_s,
                  params.profiles_included_only)
    parts = []
    for kind, t in (("stat", st), ("profile", pr)):
        cols = {}
        for f in _TRIAL_STATS_SCHEMA:
            if f.name == "kind":
                cols[f.name] = pa.repeat(pa.scalar(kind, pa.string()), t.num_rows)
            elif f.name in t.column_names:
                cols[f.name] = t.column(f.name)
            else:
                cols[f.name] = pa.nulls(t.num_rows, f.type)
        parts.append(pa.table(cols, schema=_TRIAL_STATS_SCHEMA))
    return pa.concat_tables(parts)


def _split(table: pa.Table, kind: str, schema: pa.Schema) -> pa.Table:
    import pyarrow.compute as pc

    sel = table.filter(pc.equal(table.column("kind"), kind))
    return pa.table({f.name: sel.column(f.name).cast(f.type) for f in schema}, schema=schema)


def phase_stats_from_trial_stats(table: pa.Table) -> pa.Table:
    """The :func:`phase_stats` part of a :func:`trial_stats_table` (no id columns)."""
    return _split(table, "stat", _PHASE_STATS_SCHEMA)


def profiles_from_trial_stats(table: pa.Table) -> pa.Table:
    """The :func:`profiles` part of a :func:`trial_stats_table` (no id columns)."""
    return _split(table, "profile", _PROFILE_SCHEMA)
