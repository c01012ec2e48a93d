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


def _require(df: pd.DataFrame, cols: Sequence[str], what: str) -> None:
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise ShapeError(f"{what}: missing column(s) {', '.join(missing)}")


def _order(df: pd.DataFrame, col: str, levels: Sequence[str]) -> pd.Series:
    extra = sorted(set(df[col].dropna().unique()) - set(levels))
    return pd.Categorical(df[col], categories=[*levels, *extra], ordered=True)


def _long_angles(df: pd.DataFrame) -> pd.DataFrame:
    """Labelled angles (phase rows only) melted to one row per frame, method and angle."""
    _require(df, ["time_s", "method", "phase", "cycle", *(f"{a}_deg" for a in ANGLES)], "angles")
    sel = df[df["phase"].notna() & df["cycle"].notna()]
    long = sel.melt(
        id_vars=["time_s", "method", "phase", "cycle"],
        value_vars=[f"{a}_deg" for a in ANGLES],
        var_name="angle",
        value_name="value",
    )
    long["angle"] = long["angle"].str.removesuffix("_deg")
    long["cycle"] = long["cycle"].astype("int64")
    long["value"] = long["value"].astype("float64")
    return long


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
    long = _long_angles(_df(angles))
    cyc = _df(cycles)
    _require(cyc, ["cycle", "phase", "duration_s", "included"], "cycles")
    g = long.groupby(["cycle", "phase", "method", "angle"], sort=False, observed=True)["value"]
    out = g.agg(min_deg="min", mean_deg="mean", max_deg="max", n_frames="count").reset_index()
    out["range_deg"] = out["max_deg"] - out["min_deg"]
    c = cyc[["cycle", "phase", "duration_s", "included"]].copy()
    c["cycle"] = c["cycle"].astype("int64")
    out = out.merge(c, on=["cycle", "phase"], how="inner")
    out = _sort(out, ["cycle", "phase", "method", "angle"])
    out = out[[f.name for f in _PHASE_STATS_SCHEMA]]
    return pa.Table.from_pandas(out, schema=_PHASE_STATS_SCHEMA, preserve_index=False)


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
    df = _df(phase_stats_all)
    _require(df, ["participant", "phase", "method", "angle", "included",
                  *(f"{s}_deg" for s in STATISTICS)], "phase_stats")
    df = df[df["included"].astype(bool)]
    long = df.melt(
        id_vars=["participant", "phase", "method", "angle"],
        value_vars=[f"{s}_deg" for s in STATISTICS],
        var_name="statistic",
        value_name="v",
    )
    long["statistic"] = long["statistic"].str.removesuffix("_deg")
    g = long.groupby(["participant", "phase", "method", "angle", "statistic"], observed=True)["v"]
    out = g.agg(value_deg="mean", n_cycles="count").reset_index()
    out = _sort(out, ["participant", "phase", "method", "angle", "statistic"])
    return pa.Table.from_pandas(out[_PARTICIPANT_SCHEMA.names], schema=_PARTICIPANT_SCHEMA,
                                preserve_index=False)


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
    df = _df(participant_stats_table)
    _require(df, ["participant", "phase", "method", "angle", "statistic", "value_deg"],
             "participant_stats")
    g = df.groupby(["phase", "angle", "method", "statistic"], observed=True)["value_deg"]
    out = g.agg(mean_deg="mean", sd_deg=lambda s: s.std(ddof=1), n_participants="count")
    out = _sort(out.reset_index(), ["phase", "angle", "method", "statistic"])
    return pa.Table.from_pandas(out[_COHORT_SCHEMA.names], schema=_COHORT_SCHEMA,
                                preserve_index=False)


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
        :func:`mark_representative`), no id columns.
    """
    df = _df(angles)
    _require(df, ["time_s", "method", *(f"{a}_deg" for a in ANGLES)], "angles")
    cyc = _df(cycles)
    _require(cyc, ["cycle", "phase", "start_s", "end_s", "included"], "cycles")
    if included_only:
        cyc = cyc[cyc["included"].astype(bool)]
    cyc = _sort(cyc, ["cycle", "phase"])
    pct = np.linspace(0.0, 100.0, int(n_points))
    start = cyc["start_s"].to_numpy(np.float64)
    dur = cyc["end_s"].to_numpy(np.float64) - start
    targets = (start[:, None] + dur[:, None] * pct[None, :] / 100.0).ravel()
    parts = []
    methods = [m for m in [*METHODS, *sorted(set(df["method"]) - set(METHODS))] if m in set(df["method"])]
    nc = len(cyc)
    for method in methods:
        sub = df[df["method"] == method].sort_values("time_s", kind="stable")
        t = sub["time_s"].to_numpy(np.float64)
        for angle in ANGLES:
            v = sub[f"{angle}_deg"].to_numpy(np.float64)
            vals = _interp_with_gaps(t, v, targets, max_gap_s)
            parts.append(
                pd.DataFrame(
                    {
                        "cycle": np.repeat(cyc["cycle"].to_numpy(np.int64), pct.size),
                        "phase": np.repeat(cyc["phase"].to_numpy(object), pct.size),
                        "method": method,
                        "angle": angle,
                        "percent": np.tile(pct, nc),
                        "value_deg": vals,
                    }
                )
            )
    if parts:
        out = pd.concat(parts, ignore_index=True)
    else:
        out = pd.DataFrame({c: [] for c in _PROFILE_SCHEMA.names if c != "representative"})
    out = _sort(out, ["cycle", "phase", "method", "angle", "percent"])
    out["representative"] = False
    return pa.Table.from_pandas(out[_PROFILE_SCHEMA.names], schema=_PROFILE_SCHEMA,
                                preserve_index=False)


def _interp_with_gaps(t: np.ndarray, v: np.ndarray, x: np.ndarray, max_gap_s: float) -> np.ndarray:
    ok = np.isfinite(t) & np.isfinite(v)
    tt, vv = t[ok], v[ok]
    if tt.size == 0:
        return np.full(x.shape, np.nan)
    out = np.interp(x, tt, vv)
    j = np.searchsorted(tt, x, side="left")  # tt[j-1] < x <= tt[j]
    exact = (j < tt.size) & (tt[np.minimum(j, tt.size - 1)] == x)
    lo = np.clip(j - 1, 0, tt.size - 1)
    hi = np.clip(j, 0, tt.size - 1)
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
    k = x.shape[0]
    finite = np.isfinite(x)
    x0 = np.where(finite, x, 0.0)
    alive = np.ones(k, dtype=bool)
    wider = alive.copy()  # the last set of more than two cycles, for tie-breaks
    while alive.sum() > 1:
        s = (x0 * alive[:, None]).sum(axis=0)
        c = (finite * alive[:, None]).sum(axis=0)
        d = _rms_to(x, finite, s, c, subtract_self=True)
        d = np.where(alive, d, -np.inf)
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
    push and a recovery profile; its vector is every value of every phase, method and angle.
    :func:`most_repeatable` picks one; its rows get ``representative = True``, all others
    False. Returns the table with the same columns.
    """
    df = _df(profiles_all).copy()
    keys = [k for k in keys if k in df.columns]
    _require(df, ["participant", "phase", "method", "angle", "percent", "value_deg"], "profiles")
    df["representative"] = False
    for _participant, sub in df.groupby("participant", sort=True):
        phases_per = sub.groupby(keys)["phase"].nunique()
        complete = phases_per[phases_per >= 2].index
        if len(complete) == 0:
            continue
        cand = sub.set_index(keys).loc[complete].reset_index()
        wide = cand.pivot_table(index=keys, columns=["phase", "method", "angle", "percent"],
                                values="value_deg", aggfunc="first", dropna=False)
        best = wide.index[most_repeatable(wide.to_numpy(np.float64))]
        best = best if isinstance(best, tuple) else (best,)
        hit = np.ones(len(sub), dtype=bool)
        for k, v in zip(keys, best, strict=True):
            hit &= (sub[k] == v).to_numpy()
        df.loc[sub.index[hit], "representative"] = True
    schema = profiles_all.schema if isinstance(profiles_all, pa.Table) else None
    return pa.Table.from_pandas(df, schema=schema, preserve_index=False)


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
                cols[f.name] = pa.array([kind] * t.num_rows, pa.string())
            elif f.name in t.column_names:
                cols[f.name] = t.column(f.name).cast(f.type)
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
