"""Cohort reductions over the per-trial tables: participant statistics, representative cycles,
and the inter-participant statistics of the paper's Table 2.

Called by the runner after every trial is done. Work is per participant (memory holds one
participant's phase statistics and profiles at a time) and incremental: a participant whose
trials' output keys did not change is not recomputed, and nothing of theirs is rewritten.
The cohort table is recomputed from the (small) per-participant tables whenever any
participant changed. Tables are written without a per-file fsync: the runner's state save
that follows (which records the participants and the cohort as done) is the durability
barrier (see :func:`pipeline.io.tables.sync_filesystem`).
"""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from pipeline import __version__
from pipeline.cache import stage_key
from pipeline.config import Config
from pipeline.errors import CacheError
from pipeline.io.tables import atomic_write_table, conform

if TYPE_CHECKING:
    from pipeline.runner import RunState

__all__ = ["reduce_cohort"]


#: String columns holding a few distinct values (ids and labels) of the per-trial tables and
#: of participant_stats: read dictionary-encoded, so that no string is made per row and the
#: statistics code the values from the dictionaries.
_TRIAL_LABELS = ("session", "trial", "side", "phase", "method", "angle")
_PARTICIPANT_LABELS = ("phase", "method", "angle", "statistic")


#: The phase_stats columns participant_stats uses (the others are not read).
_PARTICIPANT_INPUTS = ("phase", "method", "angle", "included", "min_deg", "mean_deg", "max_deg",
                       "range_deg")


def _read(
    path: Path, labels: tuple[str, ...] = _TRIAL_LABELS, columns: tuple[str, ...] | None = None
) -> pa.Table:
    """One output table (Parquet; only ``columns`` if given) with its ``labels`` columns
    dictionary-encoded, read on this thread (a reduction is one task among others); damaged
    files raise :class:`CacheError`."""
    try:
        try:
            pf = pq.ParquetFile(path, read_dictionary=list(labels))
        except KeyError:  # a label column is absent: the others as they come
            names = set(pq.read_schema(path).names)
            pf = pq.ParquetFile(path, read_dictionary=[c for c in labels if c in names])
        with pf:  # closed before the file may be replaced
            if columns is not None:
                have = set(pf.schema_arrow.names)
                return pf.read(columns=[c for c in columns if c in have], use_threads=False)
            return pf.read(use_threads=False)
    except (OSError, pa.ArrowException) as exc:
        raise CacheError(f"{path}: unreadable Parquet ({exc})") from None


def _with_participant(table: pa.Table, participant: str) -> pa.Table:
    """``table`` with a first ``participant`` column (dictionary-encoded: one value)."""
    if "participant" in table.column_names:
        table = table.drop(["participant"])
    n = table.num_rows
    zeros = _ZEROS[0]
    if zeros.size < n:  # a larger one; arrays made from the old one keep it alive
        zeros = _ZEROS[0] = np.zeros(max(n, 2 * zeros.size), dtype=np.int32)
    indices = pa.Array.from_buffers(pa.int32(), n, [None, pa.py_buffer(zeros[:n])], null_count=0)
    col = pa.DictionaryArray.from_arrays(indices, pa.array([participant], pa.string()))
    return table.add_column(0, "participant", col)


#: Zeros shared by the (immutable) participant index arrays, never written.
_ZEROS = [np.zeros(1 << 16, dtype=np.int32)]


def _meta(config: Config, inputs: list[str]) -> dict[str, str]:
    import json

    from pipeline.cache import canonical

    return {
        "ttpipe": json.dumps(
            {"version": __version__, "parameters": canonical(config.params("stats")), "inputs": inputs},
            sort_keys=True,
        )
    }


def reduce_participant(
    out: Path, participant: str, trials: list[dict[str, Any]], config: Config
) -> None:
    """participant_stats and the representative-cycle flag of one participant's profiles."""
    from pipeline.stages import stats

    ps_parts, prof_parts = [], []
    for t in trials:
        rel_ps = t["outputs"].get("phase_stats")
        rel_pr = t["outputs"].get("profiles")
        if rel_ps:
            ps_parts.append(_with_participant(_read(out / rel_ps, columns=_PARTICIPANT_INPUTS), participant))
        if rel_pr:
            prof_parts.append((rel_pr, _with_participant(_read(out / rel_pr), participant)))
    inputs = sorted(t["keys"]["outputs"] for t in trials)
    meta = _meta(config, inputs)
    if ps_parts:
        ps = pa.concat_tables([p.replace_schema_metadata(None) for p in ps_parts])
        pstats = conform(stats.participant_stats(ps), "participant_stats")
        atomic_write_table(
            out / "participant_stats" / f"participant={participant}" / "participant_stats.parquet",
            pstats.drop(["participant"]),
            meta,
            durable=False,
        )
    if prof_parts:
        allp = pa.concat_tables([t.replace_schema_metadata(None) for _, t in prof_parts])
        marked = stats.mark_representative(allp)
        offset = 0
        for rel, part in prof_parts:
            n = part.num_rows
            new = marked.slice(offset, n)
            offset += n
            same = pc.all(pc.equal(part.column("representative"), new.column("representative")))
            if n and not same.as_py():
                keep_meta = part.schema.metadata
                # label columns stay dictionary-encoded: atomic_write_table writes them as the
                # plain string columns they were read from (the same file)
                table = conform(new, "profiles").drop(["participant"])
                atomic_write_table(out / rel, table.replace_schema_metadata(keep_meta), durable=False)


def _participant_task(args: tuple[str, str, list[dict[str, Any]], Config]) -> str:
    """Executor task: one participant's reduction (top level, so it pickles)."""
    out, p, trials, config = args
    reduce_participant(Path(out), p, trials, config)
    return p


def reduce_cohort(
    out: Path,
    config: Config,
    state: RunState,
    map_unordered: Callable[[Callable[[Any], Any], list[Any]], Iterator[tuple[int, Any]]] | None = None,
) -> None:
    """Recompute what the changed participants and the cohort need; drop departed ones.

    ``map_unordered`` (an executor's) runs the independent participant reductions in
    parallel; without it they run here, one after the other.
    """
    from pipeline.stages import STAGE_VERSIONS, stats

    by_p: dict[str, list[dict[str, Any]]] = {}
    for t in state.trials.values():
        p = t.get("ids", {}).get("participant")
        if p is not None and t.get("outputs"):
            by_p.setdefault(p, []).append(t)
    todo: list[tuple[str, list[dict[str, Any]], str]] = []
    for p, trials in sorted(by_p.items()):
        trials.sort(key=lambda t: (t["ids"]["session"], t["ids"]["trial"]))
        key = stage_key(
            "participant", STAGE_VERSIONS["stats"], config.params("stats"),
            sorted(t["keys"]["outputs"] for t in trials),
        )
        target = out / "participant_stats" / f"participant={p}" / "participant_stats.parquet"
        if state.participants.get(p) == key and target.is_file():
            continue
        todo.append((p, trials, key))
    tasks = [(str(out), p, trials, config) for p, trials, _ in todo]
    if map_unordered is not None and len(tasks) > 1:
        for _ in map_unordered(_participant_task, tasks):
            pass
    else:
        for task in tasks:
            _participant_task(task)
    for p, _, key in todo:
        state.participants[p] = key
    for p in sorted(set(state.participants) - set(by_p)):
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(out / "participant_stats" / f"participant={p}")
        del state.participants[p]

    parts = []
    for p in sorted(by_p):
        f = out / "participant_stats" / f"participant={p}" / "participant_stats.parquet"
        if f.is_file():
            parts.append(_with_participant(_read(f, _PARTICIPANT_LABELS).replace_schema_metadata(None), p))
    if parts:
        cohort = stats.cohort_stats(pa.concat_tables(parts))
    else:
        cohort = stats.cohort_stats(
            pa.table({c: pa.array([], t) for c, t in (
                ("participant", pa.string()), ("phase", pa.string()), ("method", pa.string()),
                ("angle", pa.string()), ("statistic", pa.string()), ("value_deg", pa.float64()),
            )})
        )
    inputs = sorted(state.participants.values())
    atomic_write_table(
        out / "cohort_stats" / "cohort_stats.parquet", conform(cohort, "cohort_stats"), _meta(config, inputs),
        durable=False,
    )
