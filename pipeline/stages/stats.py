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

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from pipeline.errors import ShapeError
from pipeline.lazy import lazy_module

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow.compute as pc
else:  # imported on first use: reading the parameters (config) needs neither
    pd = lazy_module("pandas")
    pc = lazy_module("pyarrow.compute")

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


def _chunk_list(col: pa.ChunkedArray | pa.Array) -> list[pa.Array]:
    return list(col.chunks) if isinstance(col, pa.ChunkedArray) else [col]


def _bits(buf: pa.Buffer, offset: int, n: int) -> np.ndarray:
    """(n,) bool of an Arrow bitmap (LSB first) from bit ``offset``."""
    bits = np.unpackbits(np.frombuffer(buf, dtype=np.uint8), bitorder="little")
    return bits[offset:offset + n].view(bool)


def _valid_np(arr: pa.Array) -> np.ndarray | None:
    """(n,) validity of one Arrow array, None when it has no null."""
    if arr.null_count == 0:
        return None
    buf = arr.buffers()[0]
    if buf is None:  # e.g. the null type: everything is null
        return np.zeros(len(arr), dtype=bool)
    return _bits(buf, arr.offset, len(arr))


def _bool_np(col: pa.ChunkedArray | pa.Array, null: bool = False) -> np.ndarray:
    """(n,) bool of a boolean column, nulls as ``null`` (read from the bitmaps)."""
    out = []
    for c in _chunk_list(col):
        v = _bits(c.buffers()[1], c.offset, len(c)) if len(c) else np.zeros(0, dtype=bool)
        valid = _valid_np(c)
        if valid is not None:
            v = (v | ~valid) if null else (v & valid)
        out.append(v)
    return out[0] if len(out) == 1 else np.concatenate(out) if out else np.zeros(0, dtype=bool)


def _bool_array(x: np.ndarray) -> pa.Array:
    """Arrow boolean array (no nulls) of a numpy bool array, packed with numpy."""
    x = np.ascontiguousarray(x, dtype=bool)
    return pa.Array.from_buffers(pa.bool_(), x.size,
                                 [None, pa.py_buffer(np.packbits(x, bitorder="little"))])


def _codes(col: pa.ChunkedArray | pa.Array, levels: Sequence[str] = ()) -> tuple[np.ndarray, list]:
    """Rank codes (int64, -1 for null) of a column and the labels in rank order.

    Strings rank as ``levels`` first (in that order), then the others sorted; numbers rank
    by value (integers: ``value - min`` when the range is small, the labels then being every
    integer of the range). The report order of :func:`_sort` without pandas. Dictionary
    columns are coded from their dictionaries (no hashing of the rows); plain string columns
    are compared with ``levels`` first and hashed only when other values occur.
    """
    typ = col.type
    vtype = typ.value_type if pa.types.is_dictionary(typ) else typ
    if pa.types.is_string(vtype) or pa.types.is_large_string(vtype):
        return _str_codes(_chunk_list(col), levels)
    if pa.types.is_dictionary(typ):
        col = col.cast(vtype)
    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    n = len(col)
    if pa.types.is_integer(col.type):
        # values straight from the data buffer (nulls: whatever is there, masked below)
        dt = np.dtype(col.type.to_pandas_dtype())
        v = (np.frombuffer(col.buffers()[1], dtype=dt, count=n, offset=col.offset * dt.itemsize)
             if n else np.zeros(0, dt))
        valid = _valid_np(col)
        vv = v if valid is None else v[valid]
        if vv.size == 0:
            return np.full(n, -1, dtype=np.int64), []
        lo, hi = int(vv.min()), int(vv.max())
        if hi - lo <= 4 * n + 16:  # small integer range: codes = value - min
            labels: list = list(range(lo, hi + 1))
            return _spread(vv.astype(np.int64) - lo, valid, n), labels
        uniq, inv = np.unique(vv, return_inverse=True)
        return _spread(inv, valid, n), uniq.tolist()
    v = col.to_numpy(zero_copy_only=False)
    valid = None if col.null_count == 0 else ~np.asarray(
        col.is_null().to_numpy(zero_copy_only=False), dtype=bool)
    if v.dtype.kind == "f":
        nan = np.isnan(v)
        if nan.any():
            valid = ~nan if valid is None else valid & ~nan
    vv = v if valid is None else v[valid]
    if v.dtype.kind == "f" and vv.size > 4096:
        # few distinct values (e.g. profile percents): the distinct values of a prefix, then
        # a check that every value is among them (exact; else the full sort below)
        guess = np.unique(vv[:4096])
        m = guess.size
        if vv.size % m == 0 and bool((vv.reshape(-1, m) == guess).all()):  # guess repeated
            return _spread(np.tile(np.arange(m), vv.size // m), valid, n), guess.tolist()
        j = np.minimum(np.searchsorted(guess, vv), m - 1)
        if np.array_equal(guess[j], vv):
            return _spread(j, valid, n), guess.tolist()
    uniq, inv = np.unique(vv, return_inverse=True)
    return _spread(inv, valid, n), uniq.tolist()


def _spread(codes: np.ndarray, valid: np.ndarray | None, n: int) -> np.ndarray:
    """int64 codes of all ``n`` rows from those of the valid rows (-1 elsewhere)."""
    if valid is None:
        return np.asarray(codes, dtype=np.int64)
    out = np.full(n, -1, dtype=np.int64)
    out[valid] = codes
    return out


def _str_codes(chunks: list[pa.Array], levels: Sequence[str]) -> tuple[np.ndarray, list]:
    """:func:`_codes` of string (or dictionary-of-string) chunks."""
    sizes = [len(c) for c in chunks]
    n = int(sum(sizes))
    # per chunk: (values, int64 index of each row into them (-1 for null), run lengths when
    # the indices are per run of equal rows rather than per row)
    parts: list[tuple[list, np.ndarray, np.ndarray | None]] = []
    for c in chunks:
        if pa.types.is_dictionary(c.type):
            names = c.dictionary.to_pylist()
            ind = c.indices
            if len(names) == 1 and ind.null_count == 0:  # one value (an id column): one run
                parts.append((names, np.zeros(1 if len(c) else 0, dtype=np.int64),
                              np.array([len(c)] if len(c) else [], dtype=np.int64)))
                continue
            # indices as stored (int8..int64; -1 for null), used as they are below
            parts.append((names, (ind.fill_null(-1) if ind.null_count else ind)
                          .to_numpy(zero_copy_only=False), None))
        elif len(c) <= 64:  # small (e.g. a cycles table): in Python
            seen: dict = {}
            idx = np.array([seen.setdefault(x, len(seen)) if x is not None else -1
                            for x in c.to_pylist()], dtype=np.int64)
            parts.append((list(seen), idx, None))
        else:
            runs = _run_indices(c)
            if runs is None:
                hit = _level_indices(c, levels)
                if hit is not None:
                    runs = (list(levels), hit, None)
                else:
                    enc = c.dictionary_encode()
                    ind = enc.indices
                    runs = (enc.dictionary.to_pylist(),
                            np.asarray((ind.fill_null(-1) if ind.null_count else ind)
                                       .to_numpy(zero_copy_only=False), dtype=np.int64), None)
            parts.append(runs)
    present: set = set()
    for names, idx, _ in parts:
        if names:
            if len(names) == 1:
                used = [bool((idx >= 0).any())]
            else:
                used = (np.bincount(idx[idx >= 0] if idx.size and idx.min() < 0 else idx,
                                    minlength=len(names)) > 0).tolist()
            present.update(x for x, u in zip(names, used, strict=True) if u and x is not None)
    order = [x for x in levels if x in present] + sorted(present - set(levels))
    pos = {x: i for i, x in enumerate(order)}
    codes = np.empty(n, dtype=np.int64)
    at = 0
    for (names, idx, lengths), size in zip(parts, sizes, strict=True):
        rank = np.array([pos.get(x, -1) if x is not None else -1 for x in names] + [-1],
                        dtype=np.int64)
        # idx -1 (null) picks the trailing -1
        if lengths is None:
            rank.take(idx, out=codes[at:at + size])
        else:
            codes[at:at + size] = np.repeat(rank.take(idx), lengths)
        at += size
    return codes, order


def _run_indices(arr: pa.Array) -> tuple[list, np.ndarray, np.ndarray] | None:
    """(distinct values, index of each run into them (-1 for null), run lengths) of a plain
    string array made of long runs of equal values (labels in time order), from its run
    boundaries; None when the runs are short (the caller then compares or hashes)."""
    n = len(arr)
    change = _bool_np(pc.not_equal(arr.slice(1), arr.slice(0, n - 1)))  # null: not a change...
    valid = _valid_np(arr)
    if valid is not None:  # ... but null <-> value is
        change |= valid[1:] != valid[:-1]
    starts = np.flatnonzero(change) + 1
    if starts.size > n // 16 + 8:
        return None
    starts = np.concatenate(([0], starts))
    seen: dict = {}
    run = np.array([seen.setdefault(x, len(seen)) if x is not None else -1
                    for x in arr.take(pa.array(starts)).to_pylist()], dtype=np.int64)
    return list(seen), run, np.diff(np.append(starts, n))


def _level_indices(arr: pa.Array, levels: Sequence[str]) -> np.ndarray | None:
    """Indices into ``levels`` of a plain string array (-1 for null), or None when some value
    is not among ``levels`` (the caller then hashes the column)."""
    if not levels or len(levels) > 4 or len(arr) == 0:
        return None
    idx = np.full(len(arr), -1, dtype=np.int64)
    found = 0
    for j, lev in enumerate(levels):
        hit = _bool_np(pc.equal(arr, pa.scalar(lev, arr.type)))
        idx[hit] = j
        found += int(np.count_nonzero(hit))
        if found + arr.null_count == len(arr):
            return idx
    return None


def _py_codes(values: Sequence, levels: Sequence[str] = ()) -> tuple[np.ndarray, list]:
    """:func:`_codes` of a short Python list of strings (None for null)."""
    present = {x for x in values if x is not None}
    order = [x for x in levels if x in present] + sorted(present - set(levels))
    pos = {x: i for i, x in enumerate(order)}
    return np.array([pos[x] if x is not None else -1 for x in values], dtype=np.int64), order


def _groups(codes: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows sorted by the code tuples (lexicographic, stable) and their segments.

    Returns ``(order, starts, first)``: ``order`` sorts the rows, ``starts`` are the
    segment starts in sorted order, ``first`` the sorted-order index of each segment's
    first row (= ``starts``) mapped back to original row numbers (``order[starts]``).
    The codes (all >= 0) are combined into one integer key when their ranges allow, so that
    one stable argsort (fast on the nearly sorted keys of the pipeline's tables) replaces
    the lexsort; the order is the same.
    """
    n = codes[0].shape[0] if codes else 0
    if n == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, e
    key = _radix_key(codes)
    if key is None:
        order = np.lexsort(tuple(reversed([np.asarray(c) for c in codes])))
        change = np.zeros(n, dtype=bool)
        change[0] = True
        for c in codes:
            cs = c[order]
            change[1:] |= cs[1:] != cs[:-1]
        starts = np.flatnonzero(change)
        return order, starts, order[starts]
    if bool(np.all(key[1:] >= key[:-1])):  # already in order (rows of the pipeline's tables)
        order, sk = np.arange(n), key
    else:
        order = np.argsort(key, kind="stable")
        sk = key[order]
    starts = np.flatnonzero(np.concatenate(([True], sk[1:] != sk[:-1])))
    return order, starts, order[starts]


def _radix_key(codes: Sequence[np.ndarray]) -> np.ndarray | None:
    """One int64 key ordering rows like the code tuples (codes >= 0), or None on overflow."""
    sizes = [int(c.max()) + 1 for c in codes]
    if math.prod(sizes) >= 2**62:
        return None
    key = np.asarray(codes[0], dtype=np.int64)
    for c, size in zip(codes[1:], sizes[1:], strict=True):
        key = key * size + c
    return key


def _str_take(labels: Sequence[str], idx: np.ndarray) -> pa.Array:
    """String array ``labels[idx]`` built in Arrow (no Python list per row)."""
    return pa.array(list(labels), pa.string()).take(pa.array(np.asarray(idx, dtype=np.int64)))


def _f64(x: np.ndarray) -> pa.Array:
    """float64 Arrow array with NaN as null (what ``pa.Table.from_pandas`` wrote before)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    nan = np.isnan(x)
    if not nan.any():
        return pa.array(x, pa.float64())
    valid = pa.py_buffer(np.packbits(~nan, bitorder="little"))
    return pa.Array.from_buffers(pa.float64(), x.size, [valid, pa.py_buffer(x)],
                                 null_count=int(np.count_nonzero(nan)))


def _str_pattern(
    labels: Sequence[str], codes: np.ndarray | Sequence[int], inner: int | np.ndarray = 1,
    outer: int = 1,
) -> pa.Array:
    """String array ``np.tile(np.repeat(labels[codes], inner), outer)`` built from buffers.

    ``inner`` is one count or one per code. The bytes of one period are joined once and
    repeated, so the cost does not grow with the number of rows per label.
    """
    enc = [str(s).encode() for s in labels]
    codes = np.asarray(codes, dtype=np.int64)
    reps = np.broadcast_to(np.asarray(inner, dtype=np.int64), codes.shape)
    blen = np.array([len(b) for b in enc] or [0], dtype=np.int64)
    period = b"".join([enc[c] * r for c, r in zip(codes.tolist(), reps.tolist(), strict=True)])
    total = len(period) * int(outer)
    if total >= 2**31 - 1:
        return _str_take(labels, np.tile(np.repeat(codes, reps), outer))
    per = np.repeat(blen[codes].astype(np.int32), reps)
    m, k = per.size, int(outer)
    off = np.empty(m * k + 1, dtype=np.int32)
    off[0] = 0
    if m and k:
        steps = np.arange(k, dtype=np.int32)[:, None] * np.int32(len(period))
        np.add(np.cumsum(per, dtype=np.int32)[None, :], steps, out=off[1:].reshape(k, m))
    return pa.StringArray.from_buffers(m * k, pa.py_buffer(off), pa.py_buffer(period * k))


#: Long arrays of repeated patterns (label columns, percents, nulls, False), by pattern: a
#: table's column is a zero-copy slice of one (Arrow arrays are immutable).
_PREFIXES: dict[tuple, pa.Array] = {}


def _prefix(key: tuple, n: int, build: Callable[[int], pa.Array], period: int = 1) -> pa.Array:
    """The first ``n`` elements of the periodic array ``build(m)`` (``m`` periods of
    ``period`` elements, ``m * period >= n``), built once for a larger ``m`` and sliced."""
    arr = _PREFIXES.get(key)
    if arr is None or len(arr) < n:
        m = max(-(-n // max(period, 1)), 2 * (len(arr) // max(period, 1) if arr is not None else 0), 1)
        if len(_PREFIXES) >= 64:
            _PREFIXES.clear()
        arr = _PREFIXES[key] = build(m)
    return arr.slice(0, n)


def _str_tiled(labels: Sequence[str], codes: Sequence[int], inner: int, outer: int) -> pa.Array:
    """:func:`_str_pattern` of one pattern (``codes``, each ``inner`` times) repeated ``outer``
    times, as a slice of a cached longer array."""
    labels, codes = tuple(labels), tuple(int(c) for c in codes)
    period = len(codes) * int(inner)
    return _prefix(("str", labels, codes, int(inner)), period * int(outer),
                   lambda m: _str_pattern(labels, codes, inner, m), period)


def _nulls(n: int, type_: pa.DataType) -> pa.Array:
    """``pa.nulls(n, type_)`` as a slice of a cached longer one."""
    return _prefix(("nulls", str(type_)), n, lambda m: pa.nulls(m, type_))


def _seg_stats(v: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, ...]:
    """NaN-aware (min, mean, max, count) of sorted values over segments starting at ``starts``."""
    ok = ~np.isnan(v)
    if ok.all():  # the same sums and extremes, without the masking
        cnt = np.diff(np.append(starts, v.size))
        tot = np.add.reduceat(v, starts)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)
        return np.fmin.reduceat(v, starts), mean, np.fmax.reduceat(v, starts), cnt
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
    cols = [cyc.column(c).to_pylist() for c in ("cycle", "phase", "duration_s", "included")]
    return _lookup_of(*cols)


def _lookup_of(cycle: list, phase: Sequence, duration: list, included: list
               ) -> dict[tuple[int, str], tuple[float, bool]]:
    out: dict[tuple[int, str], tuple[float, bool]] = {}
    for c, p, d, i in zip(cycle, phase, duration, included, strict=True):
        if c is not None and p is not None:
            out.setdefault((int(c), p), (d, i))
    return out


def _angle_values(tab: pa.Table) -> list[np.ndarray]:
    """The ``<angle>_deg`` columns as float64 arrays (null -> NaN), in :data:`ANGLES` order."""
    return [_float_np(tab.column(f"{a}_deg")) for a in ANGLES]


def _float_np(col: pa.ChunkedArray | pa.Array) -> np.ndarray:
    """A float column as a float64 array, null -> NaN (from the buffers: no copy for one
    float64 chunk without null)."""
    out = []
    for c in _chunk_list(col):
        if not pa.types.is_float64(c.type) or len(c) == 0:
            out.append(np.asarray(c.to_numpy(zero_copy_only=False), np.float64))
            continue
        x = np.frombuffer(c.buffers()[1], dtype=np.float64, count=len(c), offset=c.offset * 8)
        valid = _valid_np(c)
        out.append(x if valid is None else np.where(valid, x, np.nan))
    if len(out) == 1:
        return out[0]
    return np.concatenate(out) if out else np.zeros(0)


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
    Pure numpy over the whole trial: the rows are grouped by (cycle, phase, method) and
    reduced per contiguous segment (``np.*.reduceat``). When every group is one run of
    consecutive rows (the pipeline's tables: methods in blocks, frames in time order) the
    runs are reduced in place, without sorting; the segments, hence the sums, are the same.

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
    cols = _phase_stats_arrays(tab, _cycle_lookup(cyc), _codes(tab.column("method"), METHODS),
                               _angle_values(tab))
    return pa.Table.from_arrays([cols[f.name] for f in _PHASE_STATS_SCHEMA], schema=_PHASE_STATS_SCHEMA)


def _phase_stats_arrays(
    tab: pa.Table,
    lookup: dict[tuple[int, str], tuple[float, bool]],
    method: tuple[np.ndarray, list],
    vals: list[np.ndarray],
    labels: tuple[tuple[np.ndarray, list], tuple[np.ndarray, list]] | None = None,
) -> dict[str, pa.Array]:
    """The columns of :func:`phase_stats` given the (cycle, phase) lookup of the cycles
    table, the method codes and the angle arrays of ``tab`` (and the codes of its cycle and
    phase columns when known, see :func:`_label_codes`)."""
    (cyc_code, cyc_lab), (ph_code, ph_lab) = labels or (
        _codes(tab.column("cycle")), _codes(tab.column("phase"), PHASES))
    me_code, me_lab = method
    rows = np.flatnonzero((cyc_code >= 0) & (ph_code >= 0) & (me_code >= 0))
    nph, nme = max(len(ph_lab), 1), max(len(me_lab), 1)
    key = (cyc_code[rows] * nph + ph_code[rows]) * nme + me_code[rows]
    src, starts, perm, gkey = _key_segments(key)
    src = rows[src]
    g_me = gkey % nme
    g_ph = (gkey // nme) % nph
    g_cyc = (np.array(cyc_lab, dtype=np.int64)[gkey // (nme * nph)] if gkey.size
             else np.zeros(0, np.int64))
    meta = [lookup.get((c, ph_lab[p])) for c, p in zip(g_cyc.tolist(), g_ph.tolist(), strict=True)]
    keep = np.array([m is not None for m in meta], dtype=bool)
    sel = perm[keep]
    ng = int(keep.sum())
    na = len(ANGLES)
    stats = np.empty((4, ng, na))
    counts = np.empty((ng, na), dtype=np.int64)
    for k in range(na):
        lo, mean, hi, cnt = _seg_stats(vals[k][src], starts) if starts.size else (np.zeros(0),) * 4
        stats[0, :, k], stats[1, :, k], stats[2, :, k] = lo[sel], mean[sel], hi[sel]
        counts[:, k] = cnt[sel]
    stats[3] = stats[2] - stats[0]
    dur = np.array([m[0] for m in meta if m is not None], dtype=np.float64)
    inc = np.array([bool(m[1]) for m in meta if m is not None], dtype=bool)
    rep = np.repeat
    return {
        "cycle": pa.array(rep(g_cyc[keep].astype(np.int32), na), pa.int32()),
        "phase": _str_pattern(ph_lab, g_ph[keep], na),
        "method": _str_pattern(me_lab, g_me[keep], na),
        "angle": _str_tiled(ANGLES, range(na), 1, ng),
        "min_deg": _f64(stats[0].ravel()),
        "mean_deg": _f64(stats[1].ravel()),
        "max_deg": _f64(stats[2].ravel()),
        "range_deg": _f64(stats[3].ravel()),
        "n_frames": pa.array(counts.ravel().astype(np.int32), pa.int32()),
        "duration_s": _f64(rep(dur, na)),
        "included": _bool_array(rep(inc, na)),
    }


def _label_codes(
    tab: pa.Table, ph: object
) -> tuple[tuple[np.ndarray, list], tuple[np.ndarray, list]] | None:
    """The :func:`_codes` of the ``cycle`` and ``phase`` columns of ``tab`` when they are the
    labels :func:`pipeline.stages.phases.label_angles` wrote (so no string is parsed): from
    the arrays it kept for the table, else recomputed from the phases ``ph`` and checked
    equal to the columns; None otherwise."""
    from pipeline.stages.phases import PUSH, assign_phases, labels_of, phase_labels

    n = tab.num_rows
    known = labels_of(tab)
    if known is not None:
        code, cyc = known
    else:
        col_ph, col_cy = tab.column("phase"), tab.column("cycle")
        if not (pa.types.is_string(col_ph.type) and pa.types.is_int32(col_cy.type)):
            return None
        t = np.asarray(tab.column("time_s").to_numpy(zero_copy_only=False), np.float64)
        push = np.array([p == PUSH for p in ph.phase], dtype=bool)  # type: ignore[attr-defined]
        code, cyc = assign_phases(t, ph.start_s[push], ph.end_s[push])  # type: ignore[attr-defined]
        if not phase_labels(code).equals(col_ph.combine_chunks()):
            return None
        cy = col_cy.combine_chunks()
        have = _valid_np(cy)
        if not (bool(cyc.min(initial=0) >= 0) if have is None else np.array_equal(have, cyc >= 0)):
            return None
        got = np.frombuffer(cy.buffers()[1], np.int32, count=n, offset=cy.offset * 4) if n else cyc
        if not np.array_equal(np.where(cyc >= 0, got, -1), cyc):
            return None
    present = np.bincount(code, minlength=3)
    ph_lab = [x for x, c in zip(PHASES, present[1:3].tolist(), strict=True) if c]
    rank = np.array([-1] + [ph_lab.index(x) if x in ph_lab else -1 for x in PHASES], dtype=np.int64)
    ph_code = rank[code]
    if present[0] == n:
        return (np.full(n, -1, dtype=np.int64), []), (ph_code, ph_lab)
    lo = int(np.where(cyc >= 0, cyc, np.iinfo(np.int32).max).min())
    hi = int(cyc.max())
    if hi - lo > 4 * n + 16:
        return None
    cyc_code = np.where(cyc >= 0, cyc.astype(np.int64) - lo, -1)
    return (cyc_code, list(range(lo, hi + 1))), (ph_code, ph_lab)


def _key_segments(key: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Segments of equal ``key`` (int64 >= 0) for ``reduceat``, groups in ascending key order.

    Returns ``(src, starts, perm, gkey)``: reduce ``values[src]`` at ``starts``, then
    ``[perm]`` puts the segment results in ascending key order; ``gkey`` are the keys in that
    order. The segments hold the rows of each key in their original order, as a stable sort
    would: when each key is one run of consecutive rows, ``src`` is the identity and
    ``perm`` sorts the runs; otherwise the rows are stably sorted.
    """
    n = key.shape[0]
    if n == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, e, e
    starts = np.flatnonzero(np.concatenate(([True], key[1:] != key[:-1])))
    run_key = key[starts]
    perm = np.argsort(run_key, kind="stable")
    gkey = run_key[perm]
    if gkey.size < 2 or bool(np.all(gkey[1:] > gkey[:-1])):
        return np.arange(n), starts, perm, gkey
    order = np.argsort(key, kind="stable")
    sk = key[order]
    starts = np.flatnonzero(np.concatenate(([True], sk[1:] != sk[:-1])))
    return order, starts, np.arange(starts.size), sk[starts]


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
    # the included rows (codes of all rows: the same order, without filtering the table)
    valid = _bool_np(tab.column("included"))
    names = ("participant", "phase", "method", "angle")
    coded = [_codes(tab.column(c), _LEVELS.get(c, ())) for c in names]
    for c, _ in coded:
        valid &= c >= 0
    rows = np.flatnonzero(valid)
    keys = [c[rows] for c, _ in coded]
    order, starts, first = _groups(keys)
    ng, ns = starts.size, len(STATISTICS)
    value = np.empty((ng, ns))
    count = np.empty((ng, ns), dtype=np.int64)
    src = rows[order]
    for k, st in enumerate(STATISTICS):
        if ng:
            _, value[:, k], _, count[:, k] = _seg_stats(_float_np(tab.column(f"{st}_deg"))[src], starts)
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
    cols = _profiles_arrays(tab, _profile_phases(cyc, included_only), n_points, max_gap_s,
                            _codes(tab.column("method"), METHODS), _angle_values(tab))
    return pa.Table.from_arrays([cols[f.name] for f in _PROFILE_SCHEMA], schema=_PROFILE_SCHEMA)


#: The phases a profile is made of, in output order: cycle numbers, phase codes and their
#: labels, start and end times (s).
_ProfilePhases = tuple[np.ndarray, np.ndarray, list, np.ndarray, np.ndarray]


def _profile_phases(cyc: pa.Table, included_only: bool) -> _ProfilePhases:
    """The phases of a cycles table to profile, sorted by cycle, then phase (push first)."""
    inc = np.flatnonzero(_bool_np(cyc.column("included"))) if included_only else None
    cols = {c: cyc.column(c) if inc is None else cyc.column(c).take(inc)
            for c in ("cycle", "phase", "start_s", "end_s")}
    c_cyc, _ = _codes(cols["cycle"])
    c_ph, c_ph_lab = _codes(cols["phase"], PHASES)
    corder = np.lexsort((c_ph, c_cyc))  # stable: by cycle, then phase (push first)
    return (
        np.asarray(cols["cycle"].to_numpy(zero_copy_only=False))[corder],
        c_ph[corder],
        c_ph_lab,
        np.asarray(cols["start_s"].to_numpy(zero_copy_only=False), np.float64)[corder],
        np.asarray(cols["end_s"].to_numpy(zero_copy_only=False), np.float64)[corder],
    )


def _profile_phases_of(ph: object, included_only: bool) -> _ProfilePhases:
    """:func:`_profile_phases` of a :class:`pipeline.stages.phases.Phases` (the rows of its
    ``cycles_table()``, without building it)."""
    rows = np.flatnonzero(ph.included) if included_only else np.arange(len(ph.phase))  # type: ignore[attr-defined]
    cycle = ph.cycle[rows]  # type: ignore[attr-defined]
    c_ph, c_ph_lab = _py_codes([ph.phase[i] for i in rows.tolist()], PHASES)  # type: ignore[attr-defined]
    corder = np.lexsort((c_ph, cycle))
    return (cycle[corder], c_ph[corder], c_ph_lab, ph.start_s[rows][corder],  # type: ignore[attr-defined]
            ph.end_s[rows][corder])  # type: ignore[attr-defined]


def _profiles_arrays(
    tab: pa.Table,
    phases_: _ProfilePhases,
    n_points: int,
    max_gap_s: float,
    method: tuple[np.ndarray, list],
    vals_all: list[np.ndarray],
) -> dict[str, pa.Array]:
    """The columns of :func:`profiles` given the phases to profile, the method codes and the
    angle arrays of ``tab``."""
    cycle_no, phase_code, c_ph_lab, start, end = phases_
    pct = np.linspace(0.0, 100.0, int(n_points))
    dur = end - start
    targets = (start[:, None] + dur[:, None] * pct[None, :] / 100.0).ravel()
    nc, npt, na = start.size, pct.size, len(ANGLES)
    me_code, me_lab = method
    t_all = np.asarray(tab.column("time_s").to_numpy(zero_copy_only=False), np.float64)
    present = np.flatnonzero(np.bincount(me_code[me_code >= 0], minlength=len(me_lab)))
    out = np.empty((nc, present.size, na, npt))
    grid: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None] | None = None
    for mi, m in enumerate(present.tolist()):
        sel: np.ndarray | slice = np.flatnonzero(me_code == m)
        if sel[-1] - sel[0] + 1 == sel.size:  # one block of rows: views, no gathers
            sel = slice(int(sel[0]), int(sel[-1]) + 1)
        t = t_all[sel]
        if t.size > 1 and not np.all(t[1:] >= t[:-1]):
            o = np.argsort(t, kind="stable")
            sel = (np.arange(sel.start, sel.stop) if isinstance(sel, slice) else sel)[o]
            t = t_all[sel]
        tfin = np.isfinite(t)
        for k in range(na):
            v = vals_all[k][sel]
            ok = tfin & np.isfinite(v)
            if grid is None or not (np.array_equal(grid[0], ok) and np.array_equal(grid[1], t)):
                # the frames with the angle and the targets they cannot bridge: shared by
                # the angles (and usually the methods) with the same missing frames
                tt = t if ok.all() else t[ok]
                grid = (ok, t, tt, _gap_mask(tt, targets, max_gap_s) if tt.size else None)
            _, _, tt, bad = grid
            if bad is None:
                out[:, mi, k, :] = np.nan
                continue
            res = np.interp(targets, tt, v if tt.size == v.size else v[ok])
            res[bad] = np.nan
            out[:, mi, k, :] = res.reshape(nc, npt)
    nm = present.size
    per = nm * na * npt
    return {
        "cycle": pa.array(np.repeat(cycle_no.astype(np.int32), per), pa.int32()),
        "phase": _str_pattern(c_ph_lab, phase_code, per),
        "method": _str_tiled([me_lab[m] for m in present.tolist()], range(nm), na * npt, nc),
        "angle": _str_tiled(ANGLES, range(na), npt, nc * nm),
        "percent": _prefix(("percent", int(n_points)), nc * nm * na * npt,
                           lambda m: _f64(np.tile(pct, m)), npt),
        "value_deg": _f64(out.ravel()),
        "representative": _prefix(("false",), nc * per, lambda m: _bool_array(np.zeros(m, dtype=bool))),
    }


def _gap_mask(tt: np.ndarray, x: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Targets ``x`` that :func:`profiles` sets to NaN given the sorted finite sample times
    ``tt`` (non-empty): outside ``[tt[0], tt[-1]]``, or strictly between two consecutive
    samples more than ``max_gap_s`` apart (a target on a sample is kept).

    Only the few wide gaps are searched (the same comparisons as locating every target
    between its two samples, whose gap is ``tt[j] - tt[j - 1]``).
    """
    wide = np.flatnonzero((tt[1:] - tt[:-1]) > max_gap_s)
    with np.errstate(invalid="ignore"):
        bad = (x < tt[0]) | (x > tt[-1]) | np.isnan(x)
        if wide.size:
            lo, hi = tt[wide], tt[wide + 1]
            g = np.searchsorted(lo, x, side="right") - 1  # the last wide gap starting <= x
            gc = np.maximum(g, 0)
            bad |= (g >= 0) & (x > lo[gc]) & (x < hi[gc])
    return bad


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


def _has_nan_value(col: pa.ChunkedArray) -> bool:
    """Whether a float column holds a NaN that is not null (read from the buffers)."""
    for c in col.chunks:
        if len(c) == 0:
            continue
        dt = np.dtype(c.type.to_pandas_dtype())
        x = np.frombuffer(c.buffers()[1], dtype=dt, count=len(c), offset=c.offset * dt.itemsize)
        nan = np.isnan(x)
        valid = _valid_np(c)
        if (nan & valid).any() if valid is not None else nan.any():
            return True
    return False


def _representative_rows(
    rows: np.ndarray,
    kc: list[np.ndarray],
    ph: np.ndarray,
    nph: int,
    col: np.ndarray,
    values: np.ndarray,
    ncol: int,
) -> np.ndarray | None:
    """The rows (of one participant, ascending) of the most repeatable cycle, None without a
    candidate: cycles by the key codes ``kc``, candidates with two phases or more, one
    (cycle, ``col``) matrix of ``values`` (the first finite value of each cell)."""
    n = rows.size
    # the participant's rows are usually one block (a table per participant): views
    sel: np.ndarray | slice = (slice(int(rows[0]), int(rows[0]) + n)
                               if n and rows[-1] - rows[0] + 1 == n else rows)
    order, starts, _ = _groups([c[sel] for c in kc]) if kc else (
        np.arange(n), np.zeros(1, np.int64), None)
    nseg = starts.size
    seg = np.repeat(np.arange(nseg), np.diff(np.append(starts, n)))
    cyc_of = np.empty(n, dtype=np.int64)
    cyc_of[order] = seg
    # candidates: cycles with at least two distinct phases
    has = np.bincount(cyc_of * nph + ph[sel], minlength=nseg * nph).reshape(nseg, nph) > 0
    cand = np.flatnonzero(has.sum(axis=1) >= 2)
    if cand.size == 0:
        return None
    slot = np.full(nseg, -1, dtype=np.int64)
    slot[cand] = np.arange(cand.size)
    r = slot[cyc_of]
    wide = np.full((cand.size, ncol), np.nan)
    # "first" value of each cell: write in reverse so that the first row wins (a NaN never
    # overwrites: cells start NaN and only finite values are written)
    use = np.flatnonzero((r >= 0) & ~np.isnan(values[sel]))[::-1]
    wide.reshape(-1)[r[use] * ncol + col[sel][use]] = values[sel][use]
    best = cand[most_repeatable(wide)]
    return rows[cyc_of == best] if isinstance(sel, np.ndarray) else np.flatnonzero(cyc_of == best) + sel.start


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
    good = part >= 0
    for c in [*kc, *col_parts]:
        good &= c >= 0
    values = _float_np(tab.column("value_deg"))
    ncol = int(np.prod(sizes)) if n else 0
    nph = max(len(ph_lab), 1)
    # the rows of each participant, in their original order
    grows = np.flatnonzero(good)
    gpart = part[grows]
    if gpart.size and not np.all(gpart[1:] >= gpart[:-1]):
        o = np.argsort(gpart, kind="stable")
        grows, gpart = grows[o], gpart[o]
    bounds = np.flatnonzero(np.concatenate(([True], gpart[1:] != gpart[:-1], [True])))
    for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
        best = _representative_rows(grows[a:b], kc, ph, nph, col, values, ncol)
        if best is not None:
            flag[best] = True
    if is_df:
        df = profiles_all.copy()
        df["representative"] = flag
        return pa.Table.from_pandas(df, preserve_index=False)
    for i, f in enumerate(tab.schema):  # NaN -> null, as the pandas round trip did before
        if pa.types.is_floating(f.type) and _has_nan_value(tab.column(i)):
            tab = tab.set_column(i, f, _f64(tab.column(i).combine_chunks().to_numpy(zero_copy_only=False)))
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
        The trial's :class:`pipeline.stages.phases.Phases` (its rows, i.e. its
        ``cycles_table()``, are used; any object with a ``cycles_table()`` method will do).
    params
        Profile settings.

    Notes
    -----
    The two tables share the method codes and angle arrays of the labelled angles, and a
    :class:`Phases` is read directly rather than through its Arrow ``cycles_table()``.
    """
    from pipeline.stages.phases import Phases

    params = params or StatsParams()
    tab = _tbl(labelled_angles)
    _require(tab, ["time_s", "method", "phase", "cycle", *(f"{a}_deg" for a in ANGLES)], "angles")
    if isinstance(phases, Phases):
        lookup = _lookup_of(phases.cycle.tolist(), phases.phase,
                            (phases.end_s - phases.start_s).tolist(), phases.included.tolist())
        prof = _profile_phases_of(phases, params.profiles_included_only)
    else:
        cycles = _tbl(phases.cycles_table())  # type: ignore[attr-defined]
        _require(cycles, ["cycle", "phase", "start_s", "end_s", "duration_s", "included"], "cycles")
        lookup = _cycle_lookup(cycles)
        prof = _profile_phases(cycles, params.profiles_included_only)
    method = _codes(tab.column("method"), METHODS)  # shared by both tables
    vals = _angle_values(tab)
    labels = _label_codes(tab, phases) if isinstance(phases, Phases) else None
    st = _phase_stats_arrays(tab, lookup, method, vals, labels)
    pr = _profiles_arrays(tab, prof, params.n_points, params.max_gap_s, method, vals)
    n_st, n_pr = len(st["cycle"]), len(pr["cycle"])
    st["kind"] = _str_tiled(("stat",), [0], 1, n_st)
    pr["kind"] = _str_tiled(("profile",), [0], 1, n_pr)
    cols = [
        pa.chunked_array([st[f.name] if f.name in st else _nulls(n_st, f.type),
                          pr[f.name] if f.name in pr else _nulls(n_pr, f.type)], type=f.type)
        for f in _TRIAL_STATS_SCHEMA
    ]
    return pa.Table.from_arrays(cols, schema=_TRIAL_STATS_SCHEMA)


def _split(table: pa.Table, kind: str, schema: pa.Schema) -> pa.Table:
    """The rows of one ``kind`` with ``schema``'s columns; a slice when they are contiguous
    (as :func:`trial_stats_table` writes them), else a filter."""
    rows = np.flatnonzero(_bool_np(pc.equal(table.column("kind"), kind)))
    if rows.size == 0:
        sel = table.slice(0, 0)
    elif rows[-1] - rows[0] + 1 == rows.size:
        sel = table.slice(int(rows[0]), int(rows.size))
    else:
        sel = table.take(rows)
    cols = {}
    for f in schema:
        c = sel.column(f.name)
        cols[f.name] = c if c.type.equals(f.type) else c.cast(f.type)
    return pa.table(cols, schema=schema)


def phase_stats_from_trial_stats(table: pa.Table) -> pa.Table:
    """The :func:`phase_stats` part of a :func:`trial_stats_table` (no id columns)."""
    return _split(table, "stat", _PHASE_STATS_SCHEMA)


def profiles_from_trial_stats(table: pa.Table) -> pa.Table:
    """The :func:`profiles` part of a :func:`trial_stats_table` (no id columns)."""
    return _split(table, "profile", _PROFILE_SCHEMA)
