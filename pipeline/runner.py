"""The runner: the stage graph, the cache, the executors and every write to ``OUT/``.

Stages (``pipeline.stages``) are pure functions; this module alone reads inputs, looks results
up in the cache, schedules trials on an executor and writes the output tables. Per trial::

    load ─┬─ sync ───────────────────────┐
          └─ landmarks ── frames ── angles ┴─ phases ── phase_stats, trial_profiles

then, over the cohort: ``participant_stats``, ``profiles`` (with the representative cycle)
and ``cohort_stats``.

Every stage result is cached under a key made of the stage's name and version, its parameters
and its inputs' keys (the MCAP content digest for ``load``). A re-run on unchanged inputs
recomputes nothing and rewrites nothing. ``OUT/`` mirrors the inputs of the last run: the
tables of a trial that is no longer among the inputs are removed.

Output layout (hive-partitioned Parquet)::

    OUT/<table>/participant=<id>/<session>_<trial>.parquet     per-trial tables
    OUT/<table>/participant=<id>/<table>.parquet              per-participant tables
    OUT/cohort_stats/cohort_stats.parquet                     the cohort (Table 2)
    OUT/runs/run-<utc>-<pid>.parquet                          run manifest
    OUT/.ttpipe/state.json, OUT/.ttpipe/lock                  run state and lock
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import sys
import time
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pyarrow as pa

from pipeline import __version__
from pipeline.cache import Cache, DigestMemo, canonical, file_digest, stage_key
from pipeline.config import Config
from pipeline.errors import ConfigError, LockError, TtpipeError
from pipeline.executors import make_executor
from pipeline.io.tables import atomic_write_bytes, atomic_write_table, conform, sync_filesystem

__all__ = ["RunSummary", "StageRecord", "TrialOutcome", "discover", "run"]

#: Seconds between saves of OUT/.ttpipe/state.json during a run.
STATE_SAVE_INTERVAL_S = 5.0

#: Exit codes of ``ttpipe run``.
EXIT_OK, EXIT_PARTIAL, EXIT_USAGE, EXIT_LOCKED = 0, 1, 2, 3

PER_TRIAL_TABLES = ("angles", "landmarks", "sync", "cycles", "phase_stats", "profiles")
PER_PARTICIPANT_TABLES = ("participant_stats",)
COHORT_TABLES = ("cohort_stats",)


# ------------------------------------------------------------------------------ records
@dataclass
class StageRecord:
    """What happened to one stage of one trial."""

    stage: str
    status: str  # hit | miss | failed | skipped
    seconds: float = 0.0
    key: str = ""
    reason: str = ""


@dataclass
class TrialOutcome:
    """Result of processing one trial (returned by workers; small and picklable)."""

    source: str
    status: str  # ok | partial | failed | unchanged
    ids: dict[str, Any] = field(default_factory=dict)
    keys: dict[str, str] = field(default_factory=dict)
    outputs: dict[str, str] = field(default_factory=dict)
    records: list[StageRecord] = field(default_factory=list)
    n_frames: int = 0
    error: str = ""
    notes: list[str] = field(default_factory=list)


@dataclass
class RunSummary:
    """What a run did; ``exit_code`` is what ``ttpipe run`` returns."""

    trials: int = 0
    ok: int = 0
    partial: int = 0
    failed: int = 0
    unchanged: int = 0
    removed: int = 0
    frames: int = 0
    hits: int = 0
    misses: int = 0
    seconds: float = 0.0
    failures: list[tuple[str, str]] = field(default_factory=list)
    manifest: str = ""
    outcomes: list[TrialOutcome] = field(default_factory=list)
    cohort_error: str = ""

    @property
    def exit_code(self) -> int:
        return EXIT_PARTIAL if (self.failed or self.cohort_error) else EXIT_OK

    def format(self) -> str:
        lines = [
            f"trials: {self.trials} ({self.ok} ok, {self.partial} partial, {self.failed} failed, "
            f"{self.unchanged} unchanged, {self.removed} removed)",
            f"marker frames: {self.frames:,}",
            f"stages: {self.hits} cache hits, {self.misses} computed",
            f"time: {self.seconds:.2f} s",
        ]
        if self.manifest:
            lines.append(f"manifest: {self.manifest}")
        for o in self.outcomes:
            if o.status == "partial" or (o.notes and o.status != "failed"):
                lines.append(f"{o.status.upper()} {o.source}: {'; '.join(o.notes)}")
        for source, err in self.failures:  # messages name their file already
            lines.append(f"FAILED {err}" if err.startswith(source) else f"FAILED {source}: {err}")
        return "\n".join(lines)


# ------------------------------------------------------------------------------ inputs
def discover(inputs: Sequence[str | os.PathLike[str]]) -> list[Path]:
    """MCAP files named, or found recursively in the folders named; sorted, unique."""
    found: set[Path] = set()
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found.update(q.resolve() for q in p.rglob("*.mcap") if q.is_file())
        elif p.is_file():
            found.add(p.resolve())
        else:
            raise ConfigError("INPUT", f"{p}: no such file or folder")
    return sorted(found)


# ------------------------------------------------------------------------------ lock
@contextlib.contextmanager
def output_lock(out: Path, wait: bool = True) -> Iterator[None]:
    """Exclusive lock on ``OUT`` for the duration of a run (``flock``; released on crash)."""
    d = out / ".ttpipe"
    d.mkdir(parents=True, exist_ok=True)
    path = d / "lock"
    fh = open(path, "a+")
    try:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.seek(0)
            holder = fh.read().strip()
            if not wait:
                raise LockError(out, holder) from None
            print(f"ttpipe: {out} is locked by another run ({holder}); waiting...", file=sys.stderr)
            fcntl.flock(fh, fcntl.LOCK_EX)
        fh.seek(0)
        fh.truncate()
        fh.write(f"pid {os.getpid()} since {datetime.now(UTC).isoformat(timespec='seconds')}")
        fh.flush()
        yield
    finally:
        with contextlib.suppress(OSError):
            fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


# ------------------------------------------------------------------------------ state
class RunState:
    """``OUT/.ttpipe/state.json``: per input file, its keys, ids and output files."""

    def __init__(self, out: Path) -> None:
        self.path = out / ".ttpipe" / "state.json"
        self.trials: dict[str, dict[str, Any]] = {}
        self.participants: dict[str, str] = {}
        self.cohort_key = ""
        if self.path.is_file():
            try:
                data = json.loads(self.path.read_text(encoding="utf-8"))
                self.trials = dict(data.get("trials", {}))
                self.participants = dict(data.get("participants", {}))
                self.cohort_key = str(data.get("cohort_key", ""))
            except (OSError, ValueError, AttributeError):
                self.trials, self.participants, self.cohort_key = {}, {}, ""

    def save(self) -> None:
        """Write the state (fsynced), after a durability barrier for the files it lists:
        trial tables are written without a per-file fsync, so a power cut can only lose
        files the saved state does not name yet (they are swept or rewritten next run)."""
        if self.path.parent.parent.is_dir():
            sync_filesystem(self.path.parent.parent)
        blob = json.dumps(
            {
                "version": 1,
                "trials": self.trials,
                "participants": self.participants,
                "cohort_key": self.cohort_key,
            },
            sort_keys=True,
            indent=1,
        ).encode()
        atomic_write_bytes(self.path, blob)


# ------------------------------------------------------------------------------ per trial
@dataclass(frozen=True)
class TrialTask:
    """Everything a worker needs for one trial (picklable)."""

    source: str
    digest: str
    config: Config
    cache_dir: str
    out_dir: str
    mapping: dict[str, Any] | None = None


def trial_keys(digest: str, config: Config, mapping: dict[str, Any] | None) -> dict[str, str]:
    """Cache keys of every per-trial stage, from the input digest and the parameters alone."""
    from pipeline.stages import STAGE_VERSIONS as V

    run = config.params("run")
    k: dict[str, str] = {}
    k["load"] = stage_key("load", V["load"], {"strict": run.strict, "mapping": mapping}, [digest])
    k["info"] = k["load"]  # the trial record, cached so that all-hit runs never open the MCAP
    k["sync"] = stage_key("sync", V["sync"], config.params("sync"), [k["load"]])
    k["landmarks"] = stage_key("landmarks", V["landmarks"], config.params("landmarks"), [k["load"]])
    k["frames"] = stage_key("frames", V["frames"], config.params("frames"), [k["landmarks"]])
    k["angles"] = stage_key("angles", V["angles"], config.params("angles"), [k["frames"], k["landmarks"]])
    # a baseline recording named in [phases] enters by its content digest
    from pipeline.stages.phases import baseline_digest

    bd = baseline_digest(config.params("phases"))
    k["phases"] = stage_key("phases", V["phases"], config.params("phases"),
                            [k["sync"], k["angles"], *([bd] if bd else [])])
    k["trial_stats"] = stage_key("trial_stats", V["stats"], config.params("stats"), [k["phases"], k["angles"]])
    k["outputs"] = stage_key("outputs", __version__, {}, [k["sync"], k["landmarks"], k["trial_stats"]])
    return k


def provenance(stage_params: dict[str, Any], keys: dict[str, str], digest: str, source: str) -> dict[str, str]:
    """Key-value metadata stored in every output file."""
    return {
        "ttpipe": json.dumps(
            {
                "version": __version__,
                "parameters": canonical(stage_params),
                "input_sha256": digest,
                "input_name": Path(source).name,
                "keys": keys,
            },
            sort_keys=True,
        )
    }


def _digest_or_none(path: str) -> str | None:
    """SHA-256 of an input file, or None if it cannot be read (the runner then reports it)."""
    try:
        return file_digest(path)
    except OSError:
        return None


def process_trial(task: TrialTask) -> TrialOutcome:
    """Run every per-trial stage of one trial (cache-aware) and write its output tables.

    Never raises for a bad input: the outcome carries the failure and its reason.
    """
    from pipeline.trial_pipeline import TrialPipeline

    outcome = TrialOutcome(task.source, "failed")
    try:
        TrialPipeline(task, outcome).execute()
    except TtpipeError as exc:
        outcome.status = "failed"
        outcome.error = str(exc)
    except Exception as exc:  # one trial never stops the cohort
        outcome.status = "failed"
        tb = traceback.extract_tb(exc.__traceback__)[-1]
        outcome.error = (
            f"internal error {type(exc).__name__}: {exc} (at {Path(tb.filename).name}:{tb.lineno}); "
            "please report it"
        )
    if outcome.status == "failed" and not any(r.status == "failed" for r in outcome.records):
        outcome.records.append(StageRecord("(trial)", "failed", 0.0, "", outcome.error))
    return outcome


# ------------------------------------------------------------------------------ run
def _remove_outputs(out: Path, outputs: dict[str, str]) -> None:
    for rel in outputs.values():
        p = (out / rel).resolve()
        if out.resolve() in p.parents:
            p.unlink(missing_ok=True)
            with contextlib.suppress(OSError):
                p.parent.rmdir()  # empty partition folder


def _remove_stale_temp_files(out: Path) -> None:
    """Temp files of a killed run (``.name.xxxx.tmp``) under OUT; the cache is left alone
    (it may be shared with another output and is cleaned by ``ttpipe cache gc``)."""
    cache = out / ".cache"
    for tmp in out.rglob(".*.tmp"):
        if cache not in tmp.parents and tmp.is_file():
            tmp.unlink(missing_ok=True)


def _sweep_unreferenced(out: Path, state: RunState) -> None:
    """Remove per-trial table files the state does not list (left by a run killed between two
    state saves whose input then disappeared): OUT holds exactly the state's trials."""
    referenced = {rel for t in state.trials.values() for rel in t.get("outputs", {}).values()}
    for table in PER_TRIAL_TABLES:
        root = out / table
        if not root.is_dir():
            continue
        for f in root.glob("participant=*/*.parquet"):
            if f.relative_to(out).as_posix() not in referenced:
                f.unlink(missing_ok=True)
        for d in root.glob("participant=*"):
            with contextlib.suppress(OSError):
                d.rmdir()


def _refuse_duplicate_ids(out: Path, state: RunState, outcomes: dict[str, TrialOutcome]) -> None:
    """Two inputs claiming the same participant/session/trial: the first (by path) keeps its
    rows, the others fail naming it, and their rows are removed."""
    from pipeline.errors import MetadataError

    claims: dict[tuple[str, str, str], list[str]] = {}
    for src in sorted(state.trials):
        ids = state.trials[src].get("ids", {})
        claims.setdefault((ids.get("participant"), ids.get("session"), ids.get("trial")), []).append(src)
    for (p, ses, tri), sources in claims.items():
        for src in sources[1:]:
            err = MetadataError(
                src, "trial",
                f"participant {p!r}, session {ses!r}, trial {tri!r} are already those of {sources[0]}; "
                "give each recording its own ids",
            )
            _remove_outputs(out, state.trials.pop(src).get("outputs", {}))
            o = outcomes.get(src) or TrialOutcome(src, "failed")
            o.status, o.error = "failed", str(err)
            o.records.append(StageRecord("(trial)", "failed", 0.0, "", str(err)))
            outcomes[src] = o


def _write_manifest(out: Path, run_id: str, started: str, outcomes: list[TrialOutcome]) -> str:
    rows: dict[str, list[Any]] = {
        k: [] for k in ("run_id", "started_utc", "source", "participant", "session", "trial",
                        "trial_status", "stage", "status", "seconds", "cache_key", "reason")
    }
    for o in outcomes:
        recs = list(o.records) or [StageRecord("(trial)", o.status, 0.0, "", o.error)]
        if o.notes:
            recs.append(StageRecord("(notes)", o.status, 0.0, "", "; ".join(o.notes)))
        for r in recs:
            rows["run_id"].append(run_id)
            rows["started_utc"].append(started)
            rows["source"].append(o.source)
            rows["participant"].append(str(o.ids.get("participant", "")))
            rows["session"].append(str(o.ids.get("session", "")))
            rows["trial"].append(str(o.ids.get("trial", "")))
            rows["trial_status"].append(o.status)
            rows["stage"].append(r.stage)
            rows["status"].append(r.status)
            rows["seconds"].append(float(r.seconds))
            rows["cache_key"].append(r.key)
            rows["reason"].append(r.reason or (o.error if r.status == "failed" else ""))
    table = conform(pa.table(rows), "runs")
    path = out / "runs" / f"{run_id}.parquet"
    atomic_write_table(path, table)
    return str(path)


def run(
    inputs: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    config: Config | None = None,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    jobs: int | None = None,
    executor: str = "local",
    scheduler: str | None = None,
    dask_workers: int | None = None,
    mapping: dict[str, Any] | None = None,
    wait: bool = True,
    rehash: bool = False,
    progress: bool = False,
) -> RunSummary:
    """Process MCAP recordings into the output tables under ``out``.

    Parameters
    ----------
    inputs
        MCAP files and/or folders (searched recursively).
    out
        Output folder (created). It mirrors ``inputs``: tables of trials no longer among the
        inputs are removed.
    config
        Effective configuration (defaults if None).
    cache_dir
        Stage cache (default ``OUT/.cache``).
    jobs, executor, scheduler, dask_workers
        Where trials run: ``local`` process pool of ``jobs`` workers (1 = inline), or ``dask``.
    mapping
        Marker mapping (JSON-compatible dict) overriding each file's.
    wait
        If another run holds the output lock: wait (True) or raise :class:`LockError`.
    rehash
        Re-read every input to compute its digest instead of trusting size/mtime.
    progress
        Show a progress bar on stderr.

    Returns
    -------
    RunSummary
    """
    t0 = time.perf_counter()
    config = config or Config.load()
    if mapping is None and config.params("run").mapping:
        from pipeline.mapping import MarkerMapping

        mapping = MarkerMapping.from_toml(config.params("run").mapping).to_dict()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cache_root = Path(cache_dir) if cache_dir else out / ".cache"
    files = discover(inputs)
    started = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    run_id = f"run-{started}-{os.getpid()}"
    summary = RunSummary(trials=len(files))
    with output_lock(out, wait=wait):
        _remove_stale_temp_files(out)
        state = RunState(out)
        memo = DigestMemo(cache_root / "digests.json", rehash=rehash)
        tasks: list[TrialTask] = []
        outcomes: dict[str, TrialOutcome] = {}

        def open_executor(n_items: int) -> Any:
            # locally: inline for one item, never more workers than items (each costs a start-up)
            if executor == "local":
                return make_executor("local", min(jobs or os.cpu_count() or 1, n_items))
            return make_executor(executor, jobs, scheduler, dask_workers)

        ex = None
        unknown = memo.unknown(files)
        parallel = executor != "local" or (jobs or os.cpu_count() or 1) > 1
        if parallel and len(unknown) > 1:
            # new or changed inputs are hashed on the run's workers (a cold run of a cohort
            # would otherwise read every file once in this process before any work starts);
            # the same executor then runs the trials
            ex = open_executor(len(unknown))
            try:
                for i, sha in ex.map_unordered(_digest_or_none, [u[0] for u in unknown]):
                    if sha is not None:
                        memo.remember(unknown[i][1], unknown[i][2], sha)
            except BaseException:
                ex.close()
                raise
        for f in files:
            src = str(f)
            try:
                digest = memo.digest(f)
            except OSError as exc:
                outcomes[src] = TrialOutcome(src, "failed", error=f"{src}: cannot read ({exc.strerror})")
                continue
            keys = trial_keys(digest, config, mapping)
            prev = state.trials.get(src)
            if (
                prev is not None
                and prev.get("keys", {}).get("outputs") == keys["outputs"]
                and all((out / rel).is_file() for rel in prev.get("outputs", {}).values())
            ):
                outcomes[src] = TrialOutcome(
                    src, "unchanged", ids=prev.get("ids", {}), keys=keys,
                    outputs=prev.get("outputs", {}), n_frames=int(prev.get("n_frames", 0)),
                    records=[StageRecord(s, "hit", 0.0, keys[s], "unchanged") for s in keys if s != "outputs"],
                )
                continue
            tasks.append(TrialTask(src, digest, config, str(cache_root), str(out), mapping))
        memo.save()

        # removed inputs: their rows leave every table
        current = {str(f) for f in files}
        for src in sorted(set(state.trials) - current):
            _remove_outputs(out, state.trials[src].get("outputs", {}))
            del state.trials[src]
            summary.removed += 1

        last_save = time.monotonic()
        bar = None
        if progress and tasks:
            from tqdm import tqdm

            bar = tqdm(total=len(tasks), unit="trial", file=sys.stderr, desc="ttpipe run")
        if ex is not None and not tasks:
            ex.close()
            ex = None
        elif ex is None and tasks:
            ex = open_executor(len(tasks))
        try:
            if ex is not None:
                for i, outcome in ex.map_unordered(process_trial, tasks):
                    outcomes[tasks[i].source] = outcome
                    src = tasks[i].source
                    if outcome.status in ("ok", "partial"):
                        old = state.trials.get(src, {}).get("outputs", {})
                        stale = {k: v for k, v in old.items() if v not in outcome.outputs.values()}
                        _remove_outputs(out, stale)
                        state.trials[src] = {
                            "digest": tasks[i].digest,
                            "keys": outcome.keys,
                            "ids": outcome.ids,
                            "outputs": outcome.outputs,
                            "n_frames": outcome.n_frames,
                            "status": outcome.status,
                        }
                    else:
                        # a trial that now fails must not leave its old rows behind
                        old = state.trials.pop(src, None)
                        if old:
                            _remove_outputs(out, old.get("outputs", {}))
                    # the state is saved every few seconds, not per trial (its JSON grows
                    # with the cohort); files written since the last save are swept below
                    # or overwritten by the re-run after a crash
                    if time.monotonic() - last_save > STATE_SAVE_INTERVAL_S:
                        state.save()
                        last_save = time.monotonic()
                    if bar is not None:
                        bar.update(1)
        except BaseException:
            if ex is not None:
                ex.close()
            raise
        finally:
            if bar is not None:
                bar.close()

        _refuse_duplicate_ids(out, state, outcomes)
        state.save()
        _sweep_unreferenced(out, state)
        ordered = [outcomes[str(f)] for f in files]
        from pipeline.cohort import reduce_cohort

        cohort_key = stage_key(
            "cohort", __version__, config.params("stats"),
            sorted(s["keys"]["outputs"] for s in state.trials.values() if "keys" in s),
        )
        if cohort_key != state.cohort_key or not (out / "cohort_stats" / "cohort_stats.parquet").is_file():
            t_c = time.perf_counter()
            try:
                reduce_cohort(out, config, state, ex.map_unordered if ex is not None else None)
            except Exception as exc:
                summary.cohort_error = f"cohort statistics failed: {type(exc).__name__}: {exc}"
                ordered.append(
                    TrialOutcome(
                        "(cohort)", "failed", error=summary.cohort_error,
                        records=[StageRecord("cohort", "failed", time.perf_counter() - t_c, cohort_key,
                                             summary.cohort_error)],
                    )
                )
            else:
                state.cohort_key = cohort_key
                state.save()
        if ex is not None:
            ex.close()
        summary.manifest = _write_manifest(out, run_id, started, ordered)

    for o in ordered:
        if o.source == "(cohort)":
            summary.failures.append((o.source, o.error))
            continue
        summary.outcomes.append(o)
        summary.frames += o.n_frames
        if o.status == "failed":
            summary.failed += 1
            summary.failures.append((o.source, o.error))
        elif o.status == "partial":
            summary.partial += 1
        elif o.status == "unchanged":
            summary.unchanged += 1
        else:
            summary.ok += 1
        for r in o.records:
            if r.status == "hit":
                summary.hits += 1
            elif r.status == "miss":
                summary.misses += 1
    summary.seconds = time.perf_counter() - t0
    return summary


def explain(
    inputs: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    config: Config | None = None,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    mapping: dict[str, Any] | None = None,
) -> list[str]:
    """Per trial and stage: would it be a cache hit or a miss, and why. Computes nothing."""
    config = config or Config.load()
    out = Path(out)
    cache = Cache(Path(cache_dir) if cache_dir else out / ".cache")
    memo = DigestMemo(cache.root / "digests.json")
    state = RunState(out)
    lines: list[str] = []
    files = discover(inputs)
    for f in files:
        src = str(f)
        keys = trial_keys(memo.digest(f), config, mapping)
        prev = state.trials.get(src)
        prev_keys = (prev or {}).get("keys", {})
        lines.append(src)
        if prev is None:
            lines.append("  new trial (not in the last run)")
        elif prev.get("digest") != memo._data.get(str(f.resolve()), {}).get("sha256"):
            lines.append("  input file changed since the last run")
        for stage, key in keys.items():
            if stage in ("load", "info", "outputs"):
                continue
            if cache.has(stage, key):
                status, why = "hit", "cached"
            elif prev_keys.get(stage) and prev_keys[stage] != key:
                status, why = "miss", "parameters, code version or an upstream input changed"
            elif prev_keys.get(stage) == key:
                status, why = "miss", "cache entry missing (removed or cache moved)"
            else:
                status, why = "miss", "never computed"
            lines.append(f"  {stage:<12} {status:<5} {why}")
    for src in sorted(set(state.trials) - {str(f) for f in files}):
        lines.append(f"{src}\n  removed: its rows will leave every table")
    return lines
