"""Portability: the run lock and the crash-safety paths without the POSIX-only calls.

Windows has no ``fcntl`` and no ``os.sync``; macOS and Windows have no ``syncfs``. Each test
here runs ``ttpipe`` code in a fresh interpreter (``sys.executable``, not a fork) in which
those are made unavailable before anything is imported: ``fcntl`` (and ``termios``,
``resource``) cannot be imported, ``os.sync`` is gone and the C library's ``syncfs`` is
reported missing. Then:

* every module on the path of ``ttpipe run`` imports, and a run completes, with the lock
  through ``filelock``'s portable fallback and the durability barrier fsyncing each written
  file;
* a second run on a locked output refuses (``--no-wait``: :class:`LockError`);
* a run killed (``os._exit``, no cleanup: as a power cut leaves the process) just after a
  rename of the first partition, of the state and of the cohort table leaves no half-written
  table, and a re-run (also without the POSIX calls) completes with the tables of a clean run.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.conftest import ROOT
from tests.test_crash_safety import assert_no_partial_file_visible, copy_cohort, env, tables_of

#: Prelude of every child: the POSIX-only calls made unavailable, then the spies.
NO_POSIX = """
import os, sys, json
for name in ("fcntl", "termios", "resource"):
    sys.modules[name] = None          # `import fcntl` raises ImportError, as on Windows
if hasattr(os, "sync"):
    del os.sync                       # Windows has no os.sync
import pipeline.io.tables as tables
tables._SYNCFS = False                # no syncfs(2): macOS, Windows
fsynced = []
_fsync = os.fsync
def fsync(fd):
    fsynced.append(fd)
    return _fsync(fd)
os.fsync = fsync
"""


def _child(code: str, timeout: float = 180.0) -> dict:
    """Run ``NO_POSIX + code`` in a fresh interpreter; ``code`` prints one JSON line last."""
    proc = subprocess.run([sys.executable, "-c", NO_POSIX + textwrap.dedent(code)], env=env(), cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)
    assert proc.returncode in (0, 9), proc.stderr[-3000:]
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    return {"rc": proc.returncode, **(json.loads(lines[-1]) if lines else {})}


def _run_code(inputs: Path, out: Path, kill_after: str = "", nth: int = 0) -> str:
    """Child code: one ``runner.run`` (killed with os._exit just after the ``nth`` rename whose
    destination contains ``kill_after``, if given)."""
    return f"""
    kill_after, nth, seen = {kill_after!r}, {nth}, [0]
    _replace = os.replace
    def replace(src, dst, *a, **k):
        _replace(src, dst, *a, **k)
        if kill_after and kill_after in str(dst):
            seen[0] += 1
            if seen[0] > nth:
                os._exit(9)           # no cleanup at all
    os.replace = replace
    import warnings
    warnings.simplefilter("ignore")
    from pipeline import runner
    import filelock
    summary = runner.run([{str(inputs)!r}], {str(out)!r}, jobs=1)
    print(json.dumps({{"exit": summary.exit_code, "ok": summary.ok, "unchanged": summary.unchanged,
                      "fsyncs": len(fsynced), "lock": filelock.FileLock.__name__,
                      "fcntl": "fcntl" in sys.modules and sys.modules["fcntl"] is not None}}))
    """


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    root = tmp_path_factory.mktemp("portable")
    inputs = copy_cohort(root / "in")
    clean = root / "clean"
    result = _child(_run_code(inputs, clean))
    return root, inputs, clean, result


def test_a_run_without_posix_calls_completes(cohort):
    _, _, clean, result = cohort
    assert result["rc"] == 0 and result["exit"] == 0 and result["ok"] == 4, result
    assert not result["fcntl"]  # nothing on the path of a run needed fcntl
    assert result["lock"] != "UnixFileLock"  # filelock's portable fallback held the lock
    # the barrier without syncfs: an fsync per partition file written (5 tables and the
    # participant statistics, 2 participants) and per folder, then the state and the cohort
    assert result["fsyncs"] >= 12
    assert tables_of(clean)  # the tables are there, and read


def test_the_lock_without_posix_calls(cohort, tmp_path):
    _, inputs, _, _ = cohort
    out = tmp_path / "out"
    code = f"""
    from pipeline import runner
    from pipeline.errors import LockError
    with runner.output_lock({str(out)!r}):
        try:
            runner.run([{str(inputs)!r}], {str(out)!r}, jobs=1, wait=False)
            refused = ""
        except LockError as exc:
            refused = str(exc)
    # released: the next run takes it
    summary = runner.run([{str(inputs)!r}], {str(out)!r}, jobs=1, wait=False)
    print(json.dumps({{"refused": refused, "exit": summary.exit_code}}))
    """
    result = _child(code)
    assert "locked by another ttpipe run (held by pid" in result["refused"], result
    assert result["exit"] == 0


@pytest.mark.parametrize(("where", "nth"), [("participant=P01", 0), ("state.json", 0), ("cohort_stats", 0)])
def test_killed_without_posix_calls_then_rerun(cohort, tmp_path, where, nth):
    _, inputs, clean, _ = cohort
    out = tmp_path / "out"
    killed = _child(_run_code(inputs, out, kill_after=where, nth=nth))
    assert killed["rc"] == 9, killed  # it died at that rename
    assert_no_partial_file_visible(out)
    again = _child(_run_code(inputs, out))  # must not wait for the dead run's lock
    assert again["rc"] == 0 and again["exit"] == 0, again
    reference = tables_of(clean)
    got = tables_of(out)
    assert sorted(got) == sorted(reference)
    import pandas as pd

    for rel, df in reference.items():
        pd.testing.assert_frame_equal(got[rel], df, check_exact=True, obj=rel)
