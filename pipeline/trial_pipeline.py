"""One trial through every per-trial stage, with the cache, writing that trial's tables.

Used by :func:`pipeline.runner.process_trial` inside a worker. Each stage result is looked up
in the cache by its key (see :func:`pipeline.runner.trial_keys`); only on a miss is the stage
computed, and only then are its inputs materialised (so a warm run never opens the MCAP).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import pyarrow as pa

from pipeline.cache import Cache
from pipeline.errors import DataQualityError, TimestampError, TtpipeError
from pipeline.io.tables import (
    ID_COLUMNS,
    atomic_write_table,
    conform,
    dictionary_column,
    safe_component,
)
from pipeline.io.trial import TrialInfo
from pipeline.mapping import MarkerMapping

if TYPE_CHECKING:
    from pipeline.runner import TrialOutcome, TrialTask

T = TypeVar("T")
_MISSING = object()


def with_ids(table: pa.Table, ids: dict[str, Any]) -> pa.Table:
    """Prepend the trial id columns to a stage table (replacing any already there).

    The string ids are dictionary arrays of one entry: no per-row strings are built, and the
    Parquet writer stores them as one dictionary page (see ``atomic_write_table``)."""
    n = table.num_rows
    for name in ID_COLUMNS:
        if name in table.column_names:
            table = table.drop(name)
    cols = {
        c: pa.repeat(pa.scalar(ids[c], pa.int32()), n) if c == "sprint" else dictionary_column(str(ids[c]), n)
        for c in ID_COLUMNS
    }
    for i, name in enumerate(ID_COLUMNS):
        table = table.add_column(i, name, cols[name])
    return table


class TrialPipeline:
    """Lazy, cached evaluation of one trial's stage graph."""

    def __init__(self, task: TrialTask, outcome: TrialOutcome) -> None:
        from pipeline.runner import trial_keys

        self.task = task
        self.outcome = outcome
        self.cache = Cache(task.cache_dir)
        self.config = task.config
        self.keys = trial_keys(task.digest, task.config, task.mapping)
        outcome.keys = dict(self.keys)
        self._memo: dict[str, Any] = {}
        self._tables: dict[str, pa.Table] = {}  # each stage's table as cached (read or written)
        self._accounted = 0.0  # seconds of the stages timed so far (for exclusive timings)

    # -- cache plumbing ----------------------------------------------------------------
    def _cached(
        self,
        stage: str,
        compute: Callable[[], T],
        to_table: Callable[[T], pa.Table],
        from_table: Callable[[pa.Table], T],
    ) -> T:
        if stage in self._memo:
            return self._memo[stage]
        from pipeline.runner import StageRecord

        key = self.keys[stage]
        # stage seconds are exclusive: time spent computing an upstream stage on demand is
        # that stage's, not counted twice (self._accounted sums the stages already timed)
        before = self._accounted
        t0 = time.perf_counter()
        table = self.cache.get(stage, key)
        value: Any = _MISSING
        if table is not None:
            try:
                value = from_table(table)
            except (TtpipeError, ValueError, KeyError, TypeError, IndexError, pa.ArrowException):
                # an entry whose bytes match its sidecar but whose content is not this
                # stage's result (e.g. copied over): discard it and recompute
                self.cache.discard(stage, key)
                value = _MISSING
        if value is not _MISSING:
            self._tables[stage] = table
            self.outcome.records.append(StageRecord(stage, "hit", time.perf_counter() - t0, key))
            self._accounted = before + (time.perf_counter() - t0)
        else:
            try:
                value = compute()
            except Exception as exc:
                # the failure belongs to the innermost stage that failed (an upstream stage
                # computed on demand records its own); the callers above it only propagate
                if not any(r.status == "failed" for r in self.outcome.records):
                    self.outcome.records.append(
                        StageRecord(stage, "failed", time.perf_counter() - t0, key, str(exc))
                    )
                raise
            t1 = time.perf_counter()
            own = (t1 - t0) - (self._accounted - before)
            self._tables[stage] = to_table(value)
            self.cache.put(stage, key, self._tables[stage])
            self._accounted = before + (time.perf_counter() - t0)
            self.outcome.records.append(
                StageRecord(stage, "miss", own, key, "computed")
            )
        self._memo[stage] = value
        return value

    # -- stages ------------------------------------------------------------------------
    def trial(self):
        if "load" not in self._memo:
            from pipeline.runner import StageRecord
            from pipeline.stages import load

            t0 = time.perf_counter()
            try:
                trial = load.run(
                    self.task.source, strict=self.config.params("run").strict, mapping=self.task.mapping
                )
            except Exception as exc:
                self.outcome.records.append(
                    StageRecord("load", "failed", time.perf_counter() - t0, self.keys["load"], str(exc))
                )
                raise
            dt = time.perf_counter() - t0
            self._accounted += dt
            self.outcome.records.append(StageRecord("load", "miss", dt, self.keys["load"], "read"))
            self._memo["load"] = trial
            if trial.partial:
                self.outcome.status = "partial"
            self.outcome.notes.extend(trial.notes)
        return self._memo["load"]

    def info(self) -> tuple[TrialInfo, bool, list[str]]:
        """The trial record, whether the read was partial, and the reader's notes: cached
        under the load key, so a run whose stages all hit never opens the MCAP."""

        def compute() -> tuple[TrialInfo, bool, list[str]]:
            t = self.trial()
            return t.info, bool(t.partial), list(t.notes)

        def to_table(v: tuple[TrialInfo, bool, list[str]]) -> pa.Table:
            info, partial, notes = v
            return pa.table(
                {
                    "record": [json.dumps(info.to_record(), sort_keys=True)],
                    "partial": [partial],
                    "notes": [json.dumps(notes)],
                }
            )

        def from_table(t: pa.Table) -> tuple[TrialInfo, bool, list[str]]:
            row = t.to_pylist()[0]
            info = TrialInfo.from_record(json.loads(row["record"]), self.task.source)
            return info, bool(row["partial"]), list(json.loads(row["notes"]))

        value = self._cached("info", compute, to_table, from_table)
        _info, partial, notes = value
        if partial:
            self.outcome.status = "partial"
        for n in notes:
            if n not in self.outcome.notes:
                self.outcome.notes.append(n)
        return value

    def mapping(self) -> MarkerMapping:
        trial = self.trial()
        m = MarkerMapping.from_dict(trial.info.mapping, trial.source)
        m.check(trial.markers.labels, trial.source)
        return m

    def sync(self) -> Any:
        """The sync stage; a SmartWheel stream that cannot be used (implausible rate, clock
        jumping back) is dropped with a note instead of failing the trial: the angles stay,
        that wheel's phases are unavailable and the trial is marked partial."""
        from pipeline.stages import sync

        def compute() -> tuple[Any, list[str]]:
            trial, mapping = self.trial(), self.mapping()
            dropped: list[str] = []
            while True:
                try:
                    return sync.run(trial, mapping, self.config.params("sync")), dropped
                except (DataQualityError, TimestampError) as exc:
                    side = (exc.channel or "").removeprefix("/smartwheel/")
                    if side not in trial.wheels:
                        raise
                    dropped.append(f"SmartWheel {side} dropped: {exc}")
                    trial = replace(trial, wheels={s: w for s, w in trial.wheels.items() if s != side})

        def to_table(v: tuple[Any, list[str]]) -> pa.Table:
            result, dropped = v
            t = result.to_table()
            meta = dict(t.schema.metadata or {})
            meta[b"ttpipe.dropped_wheels"] = json.dumps(dropped).encode()
            return t.replace_schema_metadata(meta)

        def from_table(t: pa.Table) -> tuple[Any, list[str]]:
            raw = (t.schema.metadata or {}).get(b"ttpipe.dropped_wheels", b"[]")
            return sync.SyncResult.from_table(t), list(json.loads(raw))

        result, dropped = self._cached("sync", compute, to_table, from_table)
        for note in dropped:
            if note not in self.outcome.notes:
                self.outcome.notes.append(note)
        return result

    def landmarks(self):
        from pipeline.stages import landmarks

        return self._cached(
            "landmarks",
            lambda: landmarks.run(self.trial(), self.mapping(), self.config.params("landmarks")),
            lambda v: v.to_table(),
            landmarks.Landmarks.from_table,
        )

    def frames(self):
        from pipeline.stages import frames

        def compute():
            info = self.info()[0]
            trunk = MarkerMapping.from_dict(info.mapping, self.task.source).trunk
            return frames.run(
                self.landmarks(),
                trunk,
                info.inter_acromial_distance_m,
                self.config.params("frames"),
            )

        return self._cached("frames", compute, lambda v: v.to_table(), frames.Frames.from_table)

    def angles(self) -> pa.Table:
        from pipeline.stages import angles

        return self._cached(
            "angles",
            lambda: angles.run(self.frames(), self.landmarks(), self.config.params("angles")),
            lambda v: v,
            lambda t: t,
        )

    def phases(self):
        from pipeline.stages import phases

        def compute():
            info = self.info()[0]
            params = self.config.params("phases")
            baseline = phases.trial_baseline(info.extra, info.side, params, self.task.source)
            return phases.run_from_angles(self.sync(), info.side, self.angles(), params, baseline=baseline)

        return self._cached("phases", compute, lambda v: v.to_table(), phases.Phases.from_table)

    def labelled_angles(self) -> pa.Table:
        """The angles table with phase, cycle and included (cheap; computed once per run)."""
        if "labelled" not in self._memo:
            from pipeline.stages import phases

            self._memo["labelled"] = phases.label_angles(self.angles(), self.phases())
        return self._memo["labelled"]

    def trial_stats(self) -> pa.Table:
        from pipeline.stages import stats

        def compute() -> pa.Table:
            return stats.trial_stats_table(
                self.labelled_angles(), self.phases(), self.config.params("stats")
            )

        return self._cached("trial_stats", compute, lambda v: v, lambda t: t)

    # -- outputs -------------------------------------------------------------------------
    def ids(self) -> dict[str, Any]:
        info, src = self.info()[0], self.task.source
        return {
            "participant": safe_component(info.participant, "participant", src),
            "session": safe_component(info.session, "session", src),
            "trial": safe_component(info.trial, "trial", src),
            "sprint": int(info.sprint),
            "side": info.side,
        }

    def execute(self) -> None:
        from pipeline.runner import provenance
        from pipeline.stages import stats

        out = Path(self.task.out_dir)
        ids = self.ids()
        self.outcome.ids = ids
        self.outcome.status = "partial" if self.info()[1] else "ok"
        lm = self.landmarks()
        sync_result = self.sync()
        ph = self.phases()
        labelled = self.labelled_angles()
        tstats = self.trial_stats()
        self.outcome.n_frames = int(lm.positions.shape[0])
        if any(n.startswith("SmartWheel ") for n in self.outcome.notes):
            self.outcome.status = "partial"
        if ph.unavailable_reason:
            self.outcome.notes.append(f"phases unavailable: {ph.unavailable_reason}")
        saturated = sorted(
            {part.strip() for r in ph.excluded_reason if r for part in r.split(";") if "saturated" in part}
        )
        for r in saturated:
            self.outcome.notes.append(f"SmartWheel {ph.side}: {r}; phases overlapping it excluded")

        tables = {
            "angles": labelled,
            "landmarks": self._tables["landmarks"],  # = lm.to_table(), built once
            "sync": sync_result.summary_table(),
            "cycles": ph.cycles_table(),
            "phase_stats": stats.phase_stats_from_trial_stats(tstats),
            "profiles": stats.profiles_from_trial_stats(tstats),
        }
        # the source path's digest keeps two recordings claiming the same ids apart on disk,
        # so the runner can refuse the duplicate without either overwriting the other
        tag = hashlib.sha256(self.task.source.encode()).hexdigest()[:8]
        stem = f"{ids['session']}_{ids['trial']}_{tag}"
        params = {s: self.config.params(s) for s in self.config.sections}
        meta = provenance(params, self.keys, self.task.digest, self.task.source)
        for name, table in tables.items():
            table = conform(with_ids(table, ids), name)
            rel = f"{name}/participant={ids['participant']}/{stem}.parquet"
            # not fsynced one by one: the runner's durability barrier (one syncfs) precedes
            # the state save that lists these files
            atomic_write_table(out / rel, table.drop(["participant"]), meta, durable=False)
            self.outcome.outputs[name] = rel
