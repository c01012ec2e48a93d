"""Statistics stage: per-phase angle statistics, participant and cohort means, profiles.

Two levels, so that the runner maps the first over trials and reduces with the second:

Trial level (one trial's angles labelled by :func:`pipeline.stages.phases.label_angles`; the
returned tables have **no** id columns: the runner prepends participant, session, trial,
sprint, side):

- :func:`phase_stats`: min, mean, max, range of each angle per cycle, phase and method
  (the ``phase_stats`` table, long format);
- :func:`profiles`: each included phase time-normalised on 101 points (0..100 %), one row
  per cycle, phase, method and angle with the 101 values in one list column.

Cohort level (the concatenated per-trial tables, with their id columns):

- :func:`participant_stats`: per participant, the mean of each statistic over the included
  cycles of all the participant's trials (``participant_stats``);
- :func:`cohort_stats`: mean and SD (ddof=1, the sample SD; null with one participant) across
  participants (``cohort_stats``) = Table 2 of Chénier et al.;
- :func:`mark_representative`: per participant the most repeatable cycle (see
  :func:`most_repeatable`), flagged in the ``profiles`` table (Fig. 4).

The relational steps are ``pyarrow`` group-bys; each function's docstring gives the same
step as DuckDB SQL over the output tables. (Running that SQL in DuckDB costs 4-12x more per
call, its fixed cost per query: ``python -m benchmarks.bench_stats``.)

NaN handling: a missing angle (NaN or null) is skipped within a phase; ``n_frames`` counts
the frames that have the angle. A phase whose angle is entirely missing gives null
statistics and ``n_frames = 0`` (such phases are normally already excluded by the phases
stage, ``max_missing_fraction``). Participant means skip missing values and ``n_cycles``
counts the cycles that contributed; likewise ``n_participants``.

Angles are in degrees; times in seconds on the marker clock.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa

from pipeline.errors import ShapeError
from pipeline.lazy import lazy_module

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow.compute as pc
else:  # on first use: reading the parameters (config) needs neither
    pc = lazy_module("pyarrow.compute")

__all__ = [
    "ANGLES",
    "METHODS",
    "PARAMETER_DOCS",
    "PHASES",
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
#: Phase and method names, in report order (other values sort after them, alphabetically).
PHASES = ("push", "recovery")
METHODS = ("yxy", "tt")
_REPORT_ORDER = {"phase": PHASES, "method": METHODS, "angle": ANGLES, "statistic": STATISTICS}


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


# --------------------------------------------------------------------------------------------
# Table helpers
# --------------------------------------------------------------------------------------------


def _is_dataframe(x: object) -> bool:
    """Whether ``x`` is a pandas DataFrame (without importing pandas to find out)."""
    pandas = sys.modules.get("pandas")
    return pandas is not None and isinstance(x, pandas.DataFrame)


def _sorted_codes(col: pa.ChunkedArray) -> np.ndarray:
    """Integer code of each value of ``col`` in the sorted distinct values; -1 for null."""
    levels = pc.unique(col).drop_null()
    levels = levels.take(pc.sort_indices(levels))
    return pc.index_in(col, value_set=levels).fill_null(-1).to_numpy(zero_copy_only=False)


def _table(table: pa.Table | pd.DataFrame, needed: Sequence[str], what: str) -> pa.Table:
    """``table`` as Arrow (pandas NaN -> null), checked to have the ``needed`` columns."""
    if _is_dataframe(table):
        table = pa.Table.from_pandas(table, preserve_index=False)
    have = set(table.schema.names)
    missing = [c for c in needed if c not in have]
    if missing:
        raise ShapeError(f"{what}: missing column(s) {', '.join(missing)}")
    return table


def _missing_as_null(col: pa.ChunkedArray) -> pa.Array:
    """A float column as float64 with NaN turned into null (a missing value, which the
    aggregates skip)."""
    return pa.array(col.to_numpy(zero_copy_only=False), pa.float64(), from_pandas=True)


def _as(col: pa.ChunkedArray | pa.Array, type_: pa.DataType) -> pa.ChunkedArray | pa.Array:
    """``col`` cast to ``type_`` (as it is when it already has that type)."""
    return col if col.type == type_ else col.cast(type_)


def _sort_key(key: str, value: Any) -> tuple:
    """Sort key of one value of column ``key``: phase, method, angle and statistic in report
    order (push before recovery, yxy before tt, ...; other values after them, alphabetically)."""
    levels = _REPORT_ORDER.get(key, ())
    return (levels.index(value), "") if value in levels else (len(levels), value)


def _report_order(table: pa.Table, keys: Sequence[str]) -> tuple[np.ndarray, dict[str, list]]:
    """Row numbers of a small (aggregated) table sorted by ``keys`` (:func:`_sort_key`),
    without the rows that miss a key; and the ``keys`` columns as lists (of all rows)."""
    cols = table.select(list(keys)).to_pydict()
    ranks = []  # per key, the rank of each row's value among the key's distinct values
    for k in keys:
        distinct = sorted({v for v in cols[k] if v is not None}, key=lambda v, k=k: _sort_key(k, v))
        rank = {v: i for i, v in enumerate(distinct)}
        ranks.append(np.array([rank.get(v, -1) for v in cols[k]], dtype=np.int64))
    order = np.lexsort(ranks[::-1]) if ranks else np.arange(table.num_rows)
    labelled = np.all([r[order] >= 0 for r in ranks], axis=0) if ranks else np.ones(order.size, bool)
    return order[labelled], cols


def _in_report_order(rows: list[dict[str, Any]], keys: Sequence[str]) -> list[dict[str, Any]]:
    """``rows`` (dictionaries, no missing key) sorted by ``keys`` (:func:`_sort_key`)."""
    return sorted(rows, key=lambda r: tuple(_sort_key(k, r[k]) for k in keys))


def _long(table: pa.Table, rows: np.ndarray, labels: dict[str, list], name: str,
          values: dict[str, dict[str, str]]) -> dict[str, pa.Array]:
    """Wide to long: for each of the ``rows`` of ``table``, one row per entry of ``values``
    (in that order), named in column ``name``; ``values[entry]`` maps each output column to
    the column of ``table`` holding it for that entry. ``labels``: columns of ``table`` (as
    lists) repeated on the entries' rows."""
    per = len(values)
    order = rows.tolist()
    out: dict[str, pa.Array] = {k: pa.array([v[i] for i in order for _ in range(per)])
                                for k, v in labels.items()}
    out[name] = pa.array(list(values) * rows.size, pa.string())
    for column in next(iter(values.values())):
        stacked = np.column_stack([table[v[column]].to_numpy(zero_copy_only=False)[rows]
                                   for v in values.values()]).reshape(-1)
        out[column] = pa.array(stacked, from_pandas=True)  # NaN (a null aggregate) -> null
    return out


# --------------------------------------------------------------------------------------------
# Trial level
# --------------------------------------------------------------------------------------------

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

_LABELLED_COLUMNS = ("time_s", "method", "phase", "cycle", *(f"{a}_deg" for a in ANGLES))


def phase_stats(angles: pa.Table | pd.DataFrame, cycles: pa.Table | pd.DataFrame) -> pa.Table:
    """Min, mean, max and range of each angle per cycle, phase and method, for one trial.

    Parameters
    ----------
    angles
        One trial's angles table labelled by :func:`pipeline.stages.phases.label_angles`
        (columns time_s, method, phase, cycle, ``<angle>_deg``; id columns are ignored).
    cycles
        The trial's cycles table (:meth:`Phases.cycles_table`), one row per (cycle, phase):
        gives ``duration_s`` (s) and ``included`` of each phase.

    Returns
    -------
    pyarrow.Table
        ``cycle, phase, method, angle, min_deg, mean_deg, max_deg, range_deg, n_frames,
        duration_s, included`` (no id columns), one row per phase of ``cycles`` that has
        marker frames, method and angle, sorted by cycle, phase (push first), method, angle.

    Notes
    -----
    The same as, in DuckDB SQL over one trial's labelled ``angles`` (unpivoted to one row per
    frame, method and angle) and its ``cycles``::

        SELECT cycle, phase, method, angle,
               min(value_deg), avg(value_deg), max(value_deg),
               max(value_deg) - min(value_deg) AS range_deg, count(value_deg) AS n_frames,
               any_value(duration_s), any_value(included)
        FROM angles JOIN cycles USING (cycle, phase)
        GROUP BY cycle, phase, method, angle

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
    tab = _table(angles, _LABELLED_COLUMNS, "angles")
    cyc = _table(cycles, ["cycle", "phase", "duration_s", "included"], "cycles")
    keys = ["cycle", "phase", "method"]
    if cyc.num_rows == 0:  # no phase (e.g. no SmartWheel): nothing to reduce
        return _PHASE_STATS_SCHEMA.empty_table()
    frames = pa.table({**{k: tab[k] for k in keys},
                       **{a: _missing_as_null(tab[f"{a}_deg"]) for a in ANGLES}})
    per_phase = frames.group_by(keys, use_threads=False).aggregate(
        [(a, f) for a in ANGLES for f in ("min", "mean", "max", "count")])
    # inner join with the cycles table on (cycle, phase): its first row of each
    phase_rows: dict[tuple[Any, Any], int] = {}
    for i, key in enumerate(zip(*cyc.select(["cycle", "phase"]).to_pydict().values(), strict=True)):
        phase_rows.setdefault(key, i)
    groups, labels = _report_order(per_phase, keys)
    row = np.array([phase_rows.get((labels["cycle"][g], labels["phase"][g]), -1) for g in groups],
                   dtype=np.int64)
    groups, row = groups[row >= 0], row[row >= 0]
    out = _long(per_phase, groups, labels, "angle", {
        a: {"min_deg": f"{a}_min", "mean_deg": f"{a}_mean", "max_deg": f"{a}_max",
            "n_frames": f"{a}_count"} for a in ANGLES})
    out["range_deg"] = pc.subtract(out["max_deg"], out["min_deg"])
    per_angle = pa.array(np.repeat(row, len(ANGLES)))
    out["duration_s"] = cyc["duration_s"].take(per_angle)
    out["included"] = cyc["included"].take(per_angle)
    return pa.table({f.name: _as(out[f.name], f.type) for f in _PHASE_STATS_SCHEMA},
                    schema=_PHASE_STATS_SCHEMA)


_PROFILE_SCHEMA = pa.schema(
    [
        pa.field("cycle", pa.int32(), False),
        pa.field("phase", pa.string(), False),
        pa.field("method", pa.string(), False),
        pa.field("angle", pa.string(), False),
        pa.field("values_deg", pa.list_(pa.float64()), False),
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
    the neighbouring phases are used at the ends). It is missing (null) where the two frames
    around the instant are more than ``max_gap_s`` (s) apart, or outside the frames that
    have the angle.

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
        ``cycle, phase, method, angle, values_deg, representative`` (no id columns), one row
        per profiled phase, method and angle, sorted by cycle, phase, method, angle;
        ``values_deg`` is the list of the ``n_points`` values (element ``i`` at
        ``100 i / (n_points - 1)`` % of the phase), ``representative`` False here (see
        :func:`mark_representative`).
    """
    tab = _table(angles, ["time_s", "method", *(f"{a}_deg" for a in ANGLES)], "angles")
    cyc = _table(cycles, ["cycle", "phase", "start_s", "end_s", "included"], "cycles")
    rows = cyc.select(["cycle", "phase", "start_s", "end_s", "included"]).to_pylist()
    phases = _in_report_order([r for r in rows if r["cycle"] is not None and r["phase"] is not None
                               and (r["included"] or not included_only)], ["cycle", "phase"])
    if not phases:
        return _PROFILE_SCHEMA.empty_table()
    start = np.array([r["start_s"] for r in phases], dtype=np.float64)
    duration = np.array([r["end_s"] for r in phases], dtype=np.float64) - start
    percent = np.linspace(0.0, 100.0, int(n_points))
    at = start[:, None] + duration[:, None] * percent[None, :] / 100.0  # (phases, points)
    method = pc.dictionary_encode(tab["method"].combine_chunks())
    code = method.indices.to_numpy(zero_copy_only=False)  # (null: a masked value, never used)
    valid = method.indices.is_valid().to_numpy(zero_copy_only=False)
    names = method.dictionary.to_pylist()
    methods = sorted(names, key=lambda m: _sort_key("method", m))
    time_s = tab["time_s"].to_numpy(zero_copy_only=False).astype(np.float64)
    angle = [tab[f"{a}_deg"].to_numpy(zero_copy_only=False).astype(np.float64) for a in ANGLES]
    values = np.empty((start.size, len(methods), len(ANGLES), percent.size))
    for i, m in enumerate(methods):
        rows = np.flatnonzero((code == names.index(m)) & valid)
        rows = rows[np.argsort(time_s[rows], kind="stable")]  # frames in time order
        t = time_s[rows]
        unbridged: dict[bytes, np.ndarray] = {}  # by the frames that have a value
        for k in range(len(ANGLES)):
            v = angle[k][rows]
            ok = np.isfinite(t) & np.isfinite(v)
            if not ok.any():
                values[:, i, k] = np.nan
                continue
            gap = unbridged.get(ok.tobytes())
            if gap is None:
                gap = unbridged[ok.tobytes()] = _unbridged(t[ok], at, max_gap_s)
            values[:, i, k] = np.where(gap, np.nan, np.interp(at, t[ok], v[ok]))
    # one row per phase, method and angle, in that order
    n_methods, n_angles = len(methods), len(ANGLES)
    n_rows = len(phases) * n_methods * n_angles
    flat = pa.array(values.reshape(-1), pa.float64(), from_pandas=True)  # NaN -> null
    offsets = pa.array(np.arange(n_rows + 1, dtype=np.int32) * np.int32(percent.size))
    return pa.table(
        {
            "cycle": pa.array([r["cycle"] for r in phases for _ in range(n_methods * n_angles)],
                              pa.int32()),
            "phase": pa.array([r["phase"] for r in phases for _ in range(n_methods * n_angles)],
                              pa.string()),
            "method": pa.array([m for m in methods for _ in ANGLES] * start.size, pa.string()),
            "angle": pa.array(list(ANGLES) * (start.size * n_methods), pa.string()),
            "values_deg": pa.ListArray.from_arrays(offsets, flat),
            "representative": pa.array(np.zeros(n_rows, dtype=bool)),
        },
        schema=_PROFILE_SCHEMA,
    )


def _unbridged(t: np.ndarray, at: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Which instants ``at`` (any shape) a profile leaves missing, given the times ``t``
    (sorted, not empty) of the frames that have the angle: outside them, or strictly inside a
    gap between two of them wider than ``max_gap_s`` (an instant on a frame keeps its value)."""
    bad = np.isnan(at) | (at < t[0]) | (at > t[-1])
    if t.size > 1:
        j = np.minimum(np.maximum(np.searchsorted(t, at), 1), t.size - 1)  # t[j - 1] < at <= t[j]
        before, after = t[j - 1], t[j]
        bad |= (after - before > max_gap_s) & (at > before) & (at < after)
    return bad


# --------------------------------------------------------------------------------------------
# Participant and cohort level
# --------------------------------------------------------------------------------------------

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


def _labels(table: pa.Table, keys: Sequence[str]) -> dict[str, pa.ChunkedArray]:
    """The ``keys`` columns of ``table`` as plain (not dictionary-encoded) columns."""
    out = {}
    for k in keys:
        col = table[k]
        out[k] = col.cast(col.type.value_type) if pa.types.is_dictionary(col.type) else col
    return out


def participant_stats(phase_stats_all: pa.Table | pd.DataFrame) -> pa.Table:
    """Per participant, phase, method, angle and statistic: the mean over included cycles.

    Parameters
    ----------
    phase_stats_all
        Concatenated ``phase_stats`` tables of any number of trials, with a ``participant``
        column. Rows with ``included`` false are ignored; missing values are skipped.

    Returns
    -------
    pyarrow.Table
        ``participant, phase, method, angle, statistic (min|mean|max|range), value_deg,
        n_cycles`` (the cycles, over all the participant's trials, that contributed).

    Notes
    -----
    In DuckDB SQL over the ``phase_stats`` output (unpivoted: one row per statistic)::

        SELECT participant, phase, method, angle, statistic,
               avg(value_deg) AS value_deg, count(value_deg) AS n_cycles
        FROM phase_stats WHERE included
        GROUP BY participant, phase, method, angle, statistic
    """
    keys = ["participant", "phase", "method", "angle"]
    tab = _table(phase_stats_all, [*keys, "included", *(f"{s}_deg" for s in STATISTICS)],
                 "phase_stats")
    included = tab.filter(pc.fill_null(tab["included"], False))
    cycles = pa.table({**_labels(included, keys),
                       **{s: _missing_as_null(included[f"{s}_deg"]) for s in STATISTICS}})
    means = cycles.group_by(keys, use_threads=False).aggregate(
        [(s, f) for s in STATISTICS for f in ("mean", "count")])
    out = _long(means, *_report_order(means, keys), "statistic",
                {s: {"value_deg": f"{s}_mean", "n_cycles": f"{s}_count"} for s in STATISTICS})
    return pa.table({f.name: _as(out[f.name], f.type) for f in _PARTICIPANT_SCHEMA},
                    schema=_PARTICIPANT_SCHEMA)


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

    ``sd_deg`` is the sample standard deviation (ddof=1), null when fewer than two
    participants have a value; participants with a missing value (no included cycle) are
    left out and ``n_participants`` counts the others.

    Notes
    -----
    In DuckDB SQL over the ``participant_stats`` output::

        SELECT phase, angle, method, statistic, avg(value_deg) AS mean_deg,
               stddev_samp(value_deg) AS sd_deg, count(value_deg) AS n_participants
        FROM participant_stats GROUP BY phase, angle, method, statistic

    One Table 2 cell straight from the ``phase_stats`` output (the README's query) is
    these two ``GROUP BY`` nested.
    """
    keys = ["phase", "angle", "method", "statistic"]
    tab = _table(participant_stats_table, ["participant", *keys, "value_deg"], "participant_stats")
    values = pa.table({**_labels(tab, keys), "value_deg": _missing_as_null(tab["value_deg"])})
    cells = values.group_by(keys, use_threads=False).aggregate([
        ("value_deg", "mean"),
        ("value_deg", "stddev", pc.VarianceOptions(ddof=1)),
        ("value_deg", "count"),
    ]).rename_columns([*keys, "mean_deg", "sd_deg", "n_participants"])
    cells = cells.take(pa.array(_report_order(cells, keys)[0]))
    return pa.table({f.name: _as(cells[f.name], f.type) for f in _COHORT_SCHEMA}, schema=_COHORT_SCHEMA)


def mark_representative(
    profiles_all: pa.Table | pd.DataFrame,
    keys: Sequence[str] = ("session", "trial", "sprint", "cycle"),
) -> pa.Table:
    """Flag, per participant, the most repeatable cycle in the concatenated profiles.

    A cycle (identified by ``keys`` within a participant) is a candidate when it has both a
    push and a recovery profile; its vector is every value of every phase, method and angle
    (in sorted phase, method, angle order, each profile's points in order; the first value
    of a row repeated with the same labels wins). :func:`most_repeatable` picks one; its
    rows get ``representative = True``, all others False. Returns the table with the same
    columns (``representative`` added if absent).
    """
    tab = _table(profiles_all, ["participant", "phase", "method", "angle", "values_deg"], "profiles")
    keys = [k for k in keys if k in tab.schema.names]
    n = tab.num_rows
    lengths = pc.list_value_length(tab["values_deg"]).to_numpy(zero_copy_only=False) if n else []
    if n and not (np.all(lengths == lengths[0]) and tab["values_deg"].null_count == 0):
        raise ShapeError("profiles: every values_deg list must have the same number of points")
    n_points = int(lengths[0]) if n else 0
    values = (pc.list_flatten(tab["values_deg"]).to_numpy(zero_copy_only=False)
              .astype(np.float64).reshape(n, n_points))
    # integer codes of the labels, in sorted order (-1: missing; such rows are never picked)
    code = {k: _sorted_codes(c)
            for k, c in _labels(tab, ["participant", *keys, "phase", "method", "angle"]).items()}
    flag = np.zeros(n, dtype=bool)
    rows = np.flatnonzero(np.all([c >= 0 for c in code.values()], axis=0)) if n else np.zeros(0, int)
    if rows.size == 0:
        return _with_flag(profiles_all, tab, flag)

    def group(names: list[str]) -> np.ndarray:
        """Rank of each row's ``names`` labels among the distinct ones, in sorted order."""
        ranks = np.unique(np.column_stack([code[k][rows] for k in names]), axis=0, return_inverse=True)[1]
        return ranks.reshape(-1)

    cycle = group(["participant", *keys])
    column = group(["phase", "method", "angle"])
    n_columns = int(column.max()) + 1
    phase = code["phase"][rows]
    n_phases = int(phase.max()) + 1
    # candidates: the cycles with profiles of two phases or more
    candidate = np.bincount(np.unique(cycle * n_phases + phase) // n_phases) >= 2
    participant = code["participant"][rows]
    by_participant = np.argsort(participant, kind="stable")
    bounds = np.flatnonzero(np.diff(participant[by_participant], prepend=-1, append=-2))
    for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
        of_participant = by_participant[a:b]
        mine = of_participant[candidate[cycle[of_participant]]]
        if mine.size == 0:
            continue
        # one row per candidate cycle: its (phase, method, angle) profiles side by side
        cycles, slot = np.unique(cycle[mine], return_inverse=True)
        cells = np.full((cycles.size * n_columns, n_points), np.nan)
        order = mine[::-1]  # of rows repeating the same labels, the first is written last
        profile = values[rows[order]]
        cell = slot[::-1] * n_columns + column[order]
        r, c = np.nonzero(np.isfinite(profile))  # a missing value never overwrites
        cells[cell[r], c] = profile[r, c]
        best = cycles[most_repeatable(cells.reshape(cycles.size, -1))]
        flag[rows[mine[cycle[mine] == best]]] = True
    return _with_flag(profiles_all, tab, flag)


def _with_flag(profiles_all: pa.Table | pd.DataFrame, tab: pa.Table, flag: np.ndarray) -> pa.Table:
    """The profiles with their ``representative`` column set to ``flag`` (added if absent)."""
    if _is_dataframe(profiles_all):
        return pa.Table.from_pandas(profiles_all.assign(representative=flag), preserve_index=False)
    field_ = pa.field("representative", pa.bool_(), False)
    if "representative" in tab.schema.names:
        return tab.set_column(tab.schema.get_field_index("representative"), field_, pa.array(flag))
    return tab.append_column(field_, pa.array(flag))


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

    The loop works on the index array of the cycles still alive (and keeps a reference to
    the state of the last step with more than two cycles for the tie-breaks) instead of
    full-length masks and copies; every distance is computed with the same operations, in
    the same order, as before.
    """
    k = x.shape[0]
    finite = np.isfinite(x)
    full = finite.all(axis=0)
    nf = int(full.sum())
    xf = x[:, full]
    xc = xf - xf.mean(axis=0)
    g = xc @ xc.T
    diag = np.diag(g).copy()
    fn = finite[:, ~full]
    xn = np.where(fn, x[:, ~full], 0.0)
    has_nan = fn.shape[1] > 0

    def partial_terms(rows: np.ndarray, s: np.ndarray, c: np.ndarray, self_: bool):
        """Squared-deviation sums and counts of the NaN columns for ``rows``."""
        xr, fr = xn[rows], fn[rows]
        num = s[None, :] - xr if self_ else np.broadcast_to(s, (rows.size, s.size))
        den = c[None, :] - fr if self_ else np.broadcast_to(c, (rows.size, c.size))
        ok = fr & (den > 0)
        ref = np.where(ok, num / np.where(den > 0, den, 1), 0.0)
        sq = np.where(ok, (xr - ref) ** 2, 0.0).sum(axis=1)
        return sq, ok.sum(axis=1)

    live = np.arange(k)  # the cycles still alive, ascending
    r = g.sum(axis=1)  # row sums over the alive cycles
    wider, rw = live, r  # the alive set and its r at the last step with > 2 cycles
    c_alive = fn.sum(axis=0)  # finite counts of the NaN columns over the alive cycles
    zeros_f, zeros_i = np.zeros(k), np.zeros(k, dtype=np.int64)
    maximum, where, sqrt, concatenate = np.maximum, np.where, np.sqrt, np.concatenate
    with np.errstate(invalid="ignore", divide="ignore"):
        while live.size > 1:
            n = live.size
            rl = r[live]
            sq_full = maximum(n * n * diag[live] - 2.0 * n * rl + rl.sum(), 0.0) / (n - 1) ** 2
            if has_nan:
                # partial_terms(live, xn[live].sum(axis=0), c_alive, True) with the same
                # element operations: a row's own finite value leaves c - 1 > 0 others
                # exactly where c > 1, so the mask and divisor are per column (and the
                # reference is only used where ok: there, it is this quotient)
                xr, fr = xn[live], fn[live]
                ok = fr & (c_alive > 1)
                ref = (xr.sum(axis=0) - xr) / maximum(c_alive - 1, 1)
                d = sqrt((sq_full + where(ok, (xr - ref) ** 2, 0.0).sum(axis=1))
                         / (nf + ok.sum(axis=1)))
            else:
                d = sqrt((sq_full + zeros_f[:n]) / (nf + zeros_i[:n]))
            # _ties_of_max(d), inline
            top = float(d.max())
            w = ((d >= top - 1e-9 * abs(top)) if math.isfinite(top) else (d == top)).nonzero()[0]
            if w.size > 1:
                worst = live[w]
                m = int(wider.size)
                tw = rw[wider].sum()
                sqw_full = maximum(diag[worst] - 2.0 * rw[worst] / m + tw / (m * m), 0.0)
                if has_nan:
                    sqw_nan, cw_nan = partial_terms(
                        worst, xn[wider].sum(axis=0), fn[wider].sum(axis=0), False
                    )
                else:
                    sqw_nan, cw_nan = zeros_f[: worst.size], zeros_i[: worst.size]
                dw = sqrt((sqw_full + sqw_nan) / (nf + cw_nan))
                w = w[_ties_of_max(dw)]
            at = int(w[-1])
            drop = int(live[at])
            if n > 2:
                wider, rw = live, r
            live = concatenate((live[:at], live[at + 1:]))
            c_alive = c_alive - fn[drop]
            r = r - g[:, drop]
    return int(live[0])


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
    labelled_angles: pa.Table, phases: Any, params: StatsParams | None = None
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
        The trial's cycles table (:meth:`pipeline.stages.phases.Phases.cycles_table`), the
        :class:`~pipeline.stages.phases.Phases` itself (its rows are read directly), or any
        object with a ``cycles_table()`` method.
    params
        Profile settings.
    """
    from pipeline.stages.phases import Phases

    params = params or StatsParams()
    if isinstance(phases, Phases):  # the columns used, without building the whole cycles table
        cycles = pa.table({"cycle": pa.array(phases.cycle, pa.int32(), mask=phases.cycle <= 0),
                           "phase": pa.array(list(phases.phase), pa.string()),
                           "start_s": phases.start_s, "end_s": phases.end_s,
                           "duration_s": phases.end_s - phases.start_s,
                           "included": pa.array(phases.included)})
    elif isinstance(phases, pa.Table) or _is_dataframe(phases):
        cycles = phases
    else:
        cycles = phases.cycles_table()
    parts = {
        "stat": phase_stats(labelled_angles, cycles),
        "profile": profiles(labelled_angles, cycles, params.n_points, params.max_gap_s,
                            params.profiles_included_only),
    }
    both = pa.concat_tables(  # the columns of one part are null in the other's rows
        [part.add_column(0, "kind", pa.repeat(kind, part.num_rows)) for kind, part in parts.items()],
        promote_options="default")
    return pa.Table.from_arrays(both.select(_TRIAL_STATS_SCHEMA.names).columns, schema=_TRIAL_STATS_SCHEMA)


def _split(table: pa.Table, kind: str, schema: pa.Schema) -> pa.Table:
    """The rows of one ``kind`` with ``schema``'s columns."""
    rows = table.filter(pc.equal(table["kind"], kind)) if table.num_rows else table
    return pa.table({f.name: _as(rows[f.name], f.type) for f in schema}, schema=schema)


def phase_stats_from_trial_stats(table: pa.Table) -> pa.Table:
    """The :func:`phase_stats` part of a :func:`trial_stats_table` (no id columns)."""
    return _split(table, "stat", _PHASE_STATS_SCHEMA)


def profiles_from_trial_stats(table: pa.Table) -> pa.Table:
    """The :func:`profiles` part of a :func:`trial_stats_table` (no id columns)."""
    return _split(table, "profile", _PROFILE_SCHEMA)
