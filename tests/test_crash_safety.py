"""Crash safety: ``ttpipe run`` killed with SIGKILL at many points, then re-run.

Two ways of killing:

* deterministic: the run goes on in a forked child (the ``ttpipe run -j1`` code path) whose
  ``os.replace`` is wrapped (every file the pipeline writes, cache entries, output tables,
  state, manifest, goes through an atomic temp-file + ``os.replace``); the child SIGKILLs
  itself just before or just after the k-th rename, chosen from a trace of a clean run
  (before and after the first cache entry, the first partition file, mid-partition, the
  state file, the second partition, the participant statistics, the cohort table, the
  manifest);
* from outside: ``sys.executable -m pipeline.cli run`` is SIGKILLed as soon as the first
  cache entry, the first output table or the state file appears (also with ``-j 2``,
  killing the whole process group).

After each crash: every visible ``*.parquet`` under OUT opens, and every other file is hidden
(a leftover temp file ``.<name>.<random>.tmp`` or ``.ttpipe/``, ``.cache/``). Then a re-run
completes and every output table equals a clean run's (decoded and sorted; the manifests
differ by design). Damaged cache entries (a flipped byte, a truncated file, bytes of another
entry) are detected and recomputed, with the same final tables.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq
import pytest

from pipeline import runner
from pipeline.cache import Cache, payload_of
from tests.conftest import FIXTURES, ROOT

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals")

#: Datasets compared with a clean run (``runs`` differs by design).
COMPARED = ("angles", "landmarks", "sync", "cycles", "phase_stats", "profiles",
            "participant_stats", "cohort_stats")


# ------------------------------------------------------------------------------ helpers
def copy_cohort(dst: Path) -> Path:
    """The committed fixture cohort (4 trials, 2 participants), without the truth files."""
    shutil.copytree(FIXTURES / "sim", dst, ignore=shutil.ignore_patterns("*.truth.parquet"))
    return dst


def env(**extra: str) -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT) + os.pathsep + e.get("PYTHONPATH", "")
    e.update(extra)
    return e


def trace_renames(inputs: Path, out: Path) -> list[Path]:
    """Destinations of every ``os.replace`` of a clean run, in order."""
    real, seen = os.replace, []

    def spy(src, dst, *args, **kwargs):
        seen.append(Path(dst))
        return real(src, dst, *args, **kwargs)

    os.replace = spy
    try:
        rerun(inputs, out)
    finally:
        os.replace = real
    return seen


def run_killed(inputs: Path, out: Path, mode: str, k: int, timeout: float = 60.0) -> int:
    """Run the pipeline in a forked child that SIGKILLs itself just before (``kill-before``)
    or just after (``kill-after``) its k-th ``os.replace``; returns the child's wait status.

    A fork, not a fresh interpreter: the same code path as ``ttpipe run -j1`` without paying
    the imports again for each crash point.
    """
    pid = os.fork()
    if pid == 0:  # child
        try:
            real, count = os.replace, [0]

            def hook(src, dst, *args, **kwargs):
                count[0] += 1
                if count[0] == k and mode == "kill-before":
                    os.kill(os.getpid(), signal.SIGKILL)
                real(src, dst, *args, **kwargs)
                if count[0] == k and mode == "kill-after":
                    os.kill(os.getpid(), signal.SIGKILL)

            os.replace = hook
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                runner.run([inputs], out, jobs=1)
        finally:
            os._exit(0)
    t0 = time.monotonic()
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return status
        if time.monotonic() - t0 > timeout:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            raise AssertionError("the crashed run hung")
        time.sleep(0.005)


def tables_of(out: Path) -> dict[str, pd.DataFrame]:
    """Every compared output file, decoded, rows sorted, keyed by its path under OUT."""
    found = {}
    for name in COMPARED:
        for p in sorted((out / name).rglob("*.parquet")):
            rel = p.relative_to(out)
            if any(part.startswith(".") for part in rel.parts):
                continue
            table = pq.read_table(p)
            df = table.to_pandas()
            # rows sorted by every column but the lists (profiles' values_deg: not sortable)
            keys = [f.name for f in table.schema if not pa.types.is_list(f.type)]
            df = df.sort_values(keys, kind="stable").reset_index(drop=True)
            found[rel.as_posix()] = df
    return found


def assert_same_tables(out: Path, reference: dict[str, pd.DataFrame]) -> None:
    got = tables_of(out)
    assert sorted(got) == sorted(reference)
    for rel, df in reference.items():
        pd.testing.assert_frame_equal(got[rel], df, check_exact=True, obj=rel)


def assert_no_partial_file_visible(out: Path) -> list[Path]:
    """Every visible file under OUT is a Parquet file that opens; returns the hidden temp
    files found (leftovers of the interrupted atomic writes)."""
    temps = []
    for p in out.rglob("*"):
        if not p.is_file():
            continue
        rel = p.relative_to(out)
        if rel.parts[0] in (".ttpipe", ".cache"):
            continue
        if p.name.startswith("."):
            assert p.name.endswith(".tmp"), rel
            temps.append(p)
            continue
        assert p.suffix == ".parquet", rel
        pq.read_table(p)  # raises on a half-written file
    # the run state, if any, is valid JSON
    state = out / ".ttpipe" / "state.json"
    if state.exists():
        json.loads(state.read_text())
    return temps


def rerun(inputs: Path, out: Path) -> runner.RunSummary:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        summary = runner.run([inputs], out, jobs=1)
    assert summary.exit_code == 0, summary.format()
    return summary


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    """Inputs, a clean run's OUT and its tables, and the rename trace of a clean run."""
    root = tmp_path_factory.mktemp("crash")
    inputs = copy_cohort(root / "in")
    clean = root / "clean"
    rerun(inputs, clean)
    reference = tables_of(clean)
    trace = trace_renames(inputs, root / "traced")
    return root, inputs, reference, trace


def _first(trace: list[Path], pred, nth: int = 0) -> int:
    """1-based index of the nth rename whose destination satisfies ``pred``."""
    hits = [i + 1 for i, p in enumerate(trace) if pred(p)]
    return hits[nth] if nth < len(hits) else 0


def crash_points(trace: list[Path]) -> list[tuple[str, str, int]]:
    def under(name):  # an output table (the cache has folders of the same names)
        return lambda p: name in p.parts and ".cache" not in p.parts

    def entry(p):
        return ".cache" in p.parts and p.suffix == ".entry"

    points = [
        ("first-cache-entry", "kill-before", _first(trace, entry)),
        ("after-first-cache-entry", "kill-after", _first(trace, entry)),
        ("first-output-table", "kill-before", _first(trace, under("angles"))),
        ("mid-partition-outputs", "kill-after", _first(trace, under("cycles"))),
        ("first-state-save", "kill-before", _first(trace, lambda p: p.name == "state.json")),
        ("second-partition-outputs", "kill-after", _first(trace, under("profiles"), 1)),
        ("participant-stats", "kill-before", _first(trace, under("participant_stats"))),
        ("second-participant-stats", "kill-after", _first(trace, under("participant_stats"), 1)),
        ("cohort-stats", "kill-before", _first(trace, under("cohort_stats"))),
        ("manifest", "kill-before", _first(trace, under("runs"))),
    ]
    return [(n, m, k) for n, m, k in points if k]


POINT_NAMES = ("first-cache-entry", "after-first-cache-entry", "first-output-table",
               "mid-partition-outputs", "first-state-save", "second-partition-outputs",
               "participant-stats", "second-participant-stats", "cohort-stats", "manifest")


# ------------------------------------------------------------------------------ tests
def test_trace_covers_every_kind_of_write(cohort):
    _, _, _, trace = cohort
    names = [n for n, _, _ in crash_points(trace)]
    assert tuple(names) == POINT_NAMES


@pytest.mark.parametrize("point", POINT_NAMES)
def test_sigkill_at_a_deterministic_point_then_rerun(cohort, tmp_path, point):
    root, inputs, reference, trace = cohort
    (name, mode, k), = [p for p in crash_points(trace) if p[0] == point]
    out = tmp_path / "out"
    status = run_killed(inputs, out, mode, k)
    assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL, status
    temps = assert_no_partial_file_visible(out)
    target = trace[k - 1]
    if mode == "kill-before" and target.parent.name != ".ttpipe" and ".cache" not in target.parts:
        assert temps  # the interrupted write left its (hidden) temp file, nothing else
    rerun(inputs, out)
    assert_same_tables(out, reference)
    # a second re-run has nothing to do
    again = rerun(inputs, out)
    assert again.unchanged == again.trials and again.misses == 0


def test_rerun_removes_the_temp_files_of_a_crashed_run(cohort, tmp_path):
    root, inputs, _, trace = cohort
    k = _first(trace, lambda p: "angles" in p.parts and ".cache" not in p.parts)
    out = tmp_path / "out"
    run_killed(inputs, out, "kill-before", k)
    assert assert_no_partial_file_visible(out)
    rerun(inputs, out)
    assert not assert_no_partial_file_visible(out)


def _wait_for(pred, proc: subprocess.Popen, timeout: float = 30.0) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        if proc.poll() is not None:
            return pred()
        time.sleep(0.002)
    return False


def _any(root: Path, pattern: str):
    return lambda: any(not p.name.startswith(".") for p in root.glob(pattern))


@pytest.mark.parametrize(
    ("when", "jobs"),
    [("cache-entry", "1"), ("state-file", "1"), ("output-table", "2")],
)
def test_external_sigkill_then_rerun(cohort, tmp_path, when, jobs):
    _, inputs, reference, _ = cohort
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "pipeline.cli", "run", str(inputs), "--out", str(out), "-j", jobs, "-q"]
    proc = subprocess.Popen(cmd, env=env(), cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    pred = {
        "cache-entry": _any(out, ".cache/*/*.entry"),
        "output-table": _any(out, "angles/*/*.parquet"),
        "state-file": lambda: (out / ".ttpipe" / "state.json").exists(),
    }[when]
    try:
        seen = _wait_for(pred, proc)
        killed = proc.poll() is None
        os.killpg(proc.pid, signal.SIGKILL)  # the runner and its workers, if any
    finally:
        proc.wait(timeout=30)
    assert seen, f"{when} never appeared"
    assert killed, "the run finished before it could be killed"
    assert_no_partial_file_visible(out)
    rerun(inputs, out)
    assert_same_tables(out, reference)


# ------------------------------------------------------------------------------ damaged cache
def _keys_by_source(clean_out: Path) -> dict[str, dict[str, str]]:
    state = json.loads((clean_out / ".ttpipe" / "state.json").read_text())
    return {Path(src).name: t["keys"] for src, t in state["trials"].items()}


def _damage(cache: Cache, damage: dict[tuple[str, str], str], keys: dict[str, dict[str, str]]) -> dict:
    """Damage entries as told ((file, stage) -> flip | truncate | swap); returns their
    original tables. ``swap`` copies another trial's (valid) entry file over this one."""
    names = sorted(keys)
    originals = {}
    for (name, stage), how in damage.items():
        data = cache.path(stage, keys[name][stage])
        blob = data.read_bytes()
        originals[(name, stage)] = ipc.open_file(payload_of(data)).read_all()  # Arrow IPC after the header
        if how == "flip":
            b = bytearray(blob)
            b[len(b) // 2] ^= 0xFF
            data.write_bytes(bytes(b))
        elif how == "truncate":
            data.write_bytes(blob[: len(blob) // 3])
        else:
            data.write_bytes(cache.path(stage, keys[names[0]][stage]).read_bytes())
    return originals


def _recomputed(summary: runner.RunSummary) -> dict[str, set[str]]:
    return {Path(o.source).name: {r.stage for r in o.records if r.status == "miss" and r.stage != "load"}
            for o in summary.outcomes}


def test_damaged_cache_entries_are_recomputed(cohort, tmp_path):
    root, inputs, reference, _ = cohort
    clean = root / "clean"
    cache_dir = tmp_path / "cache"
    shutil.copytree(clean / ".cache", cache_dir)
    cache = Cache(cache_dir)
    keys = _keys_by_source(clean)
    names = sorted(keys)
    damage = {  # (file, stage) -> how
        (names[0], "angles"): "flip",
        (names[1], "trial_stats"): "truncate",
        (names[2], "sync"): "swap",  # another trial's valid entry file: its digest binds its key
        (names[3], "phases"): "flip",
    }
    originals = _damage(cache, damage, keys)
    out = tmp_path / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        summary = runner.run([inputs], out, jobs=1, cache_dir=cache_dir)
    assert summary.exit_code == 0, summary.format()
    # exactly the damaged entries were recomputed
    assert _recomputed(summary) == {n: {s for (m, s) in damage if m == n} for n in names}
    assert_same_tables(out, reference)
    for (name, stage), table in originals.items():  # the entries were rewritten, verified
        got = cache.get(stage, keys[name][stage])
        assert got is not None and got.schema.equals(table.schema, check_metadata=True)
        pd.testing.assert_frame_equal(got.to_pandas(), table.to_pandas(), check_exact=True)


def test_a_damaged_entry_is_found_when_it_is_needed(cohort, tmp_path):
    # a default run needs no landmarks entry once angles are cached; asking for the landmarks
    # table reads it, finds it damaged and recomputes it (and nothing else)
    root, inputs, _, _ = cohort
    clean = root / "clean"
    cache_dir = tmp_path / "cache"
    shutil.copytree(clean / ".cache", cache_dir)
    cache = Cache(cache_dir)
    keys = _keys_by_source(clean)
    name = sorted(keys)[1]
    _damage(cache, {(name, "landmarks"): "truncate"}, keys)
    summary = runner.run([inputs], tmp_path / "out", jobs=1, cache_dir=cache_dir, tables=["landmarks"])
    assert summary.exit_code == 0, summary.format()
    assert _recomputed(summary) == {n: ({"landmarks"} if n == name else set()) for n in keys}


def test_wrong_table_under_a_valid_digest_is_recomputed(cohort, tmp_path):
    root, inputs, reference, _ = cohort
    clean = root / "clean"
    cache_dir = tmp_path / "cache"
    shutil.copytree(clean / ".cache", cache_dir)
    cache = Cache(cache_dir)
    keys = _keys_by_source(clean)
    name = sorted(keys)[0]
    # a frames table stored (validly) under a phases key and under a sync key: the phases
    # decoder and the sync table's builder refuse them, and both are recomputed
    frames = cache.get("frames", keys[name]["frames"])
    cache.put("phases", keys[name]["phases"], frames)
    cache.put("sync", keys[name]["sync"], frames)
    out = tmp_path / "out"
    summary = runner.run([inputs], out, jobs=1, cache_dir=cache_dir)
    assert summary.exit_code == 0, summary.format()
    assert _recomputed(summary)[name] == {"phases", "sync"}
    assert_same_tables(out, reference)
