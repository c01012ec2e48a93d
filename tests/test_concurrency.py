"""Concurrency: two ``ttpipe run`` on the same output folder at once.

The first run (A) is a real ``ttpipe run`` process paused *while it holds the lock* (a
wrapper around ``os.replace`` waits for a gate file at its first rename, the input-digest
memo, written under the lock), so the overlap is certain rather than a matter of timing. The
second run (B) is a plain ``sys.executable -m pipeline.cli run``. Expected: B waits with a
message on stderr and then completes, or exits 3 at once with ``--no-wait``; a SIGKILLed
holder releases the lock; the tables end up equal to a clean run's either way. (Two OUTs
sharing one ``--cache-dir`` at once also work, checked by hand: not kept, it only adds
interpreter start-ups.)
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline import runner
from tests.conftest import ROOT
from tests.test_crash_safety import assert_same_tables, copy_cohort, env, rerun, tables_of

#: ``python -c PAUSED ARGS...`` = ``ttpipe ARGS...``, pausing at the first rename until the
#: file $TTPIPE_TEST_GATE exists (after creating $TTPIPE_TEST_PAUSED).
PAUSED = """
import os, sys, time
real, gate, paused, done = os.replace, os.environ["TTPIPE_TEST_GATE"], os.environ["TTPIPE_TEST_PAUSED"], []
def replace(src, dst, *a, **k):
    if not done:
        done.append(1)
        open(paused, "w").close()
        while not os.path.exists(gate):
            time.sleep(0.01)
    return real(src, dst, *a, **k)
os.replace = replace
from pipeline.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.fixture(scope="module")
def cohort(tmp_path_factory):
    root = tmp_path_factory.mktemp("conc")
    inputs = copy_cohort(root / "in")
    rerun(inputs, root / "clean")
    return inputs, tables_of(root / "clean")


def _wait(pred, timeout: float = 60.0, what: str = "") -> None:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


class Holder:
    """Run A: a ``ttpipe run`` paused while holding OUT's lock."""

    def __init__(self, tmp: Path, inputs: Path, out: Path) -> None:
        self.gate, self.paused = tmp / "gate", tmp / "paused"
        self.proc = subprocess.Popen(
            [sys.executable, "-c", PAUSED, "run", str(inputs), "--out", str(out), "-j1", "-q"],
            env=env(TTPIPE_TEST_GATE=str(self.gate), TTPIPE_TEST_PAUSED=str(self.paused)),
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        _wait(lambda: self.paused.exists() or self.proc.poll() is not None, what="run A to take the lock")
        assert self.proc.poll() is None, self.proc.communicate()

    def release(self) -> tuple[int, str]:
        self.gate.touch()
        _, err = self.proc.communicate(timeout=60)
        return self.proc.returncode, err

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.communicate(timeout=60)


def _ttpipe(inputs: Path, out: Path, *extra: str, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "pipeline.cli", "run", str(inputs), "--out", str(out), "-j1", "-q", *extra],
        env=env(), cwd=ROOT, text=True, **kw,
    )


def test_second_run_waits_with_a_message_then_completes(cohort, tmp_path):
    inputs, reference = cohort
    out = tmp_path / "out"
    a = Holder(tmp_path, inputs, out)
    err_file = tmp_path / "b.err"
    with open(err_file, "w") as fh:
        b = _ttpipe(inputs, out, stdout=subprocess.DEVNULL, stderr=fh)
        _wait(lambda: "waiting" in err_file.read_text() or b.poll() is not None, what="run B's message")
        assert b.poll() is None  # B is blocked on the lock
        msg = err_file.read_text()
        assert f"{out} is locked by another run (pid {a.proc.pid} since" in msg and "waiting..." in msg
        rc_a, err_a = a.release()
        rc_b = b.wait(timeout=60)
    assert rc_a == 0, err_a
    assert rc_b == 0, err_file.read_text()
    assert "4 unchanged" in err_file.read_text()  # B ran after A had finished everything
    assert len(list((out / "runs").glob("run-*.parquet"))) == 2
    assert_same_tables(out, reference)


def test_no_wait_exits_3_touches_nothing_and_a_killed_holder_frees_the_lock(cohort, tmp_path):
    inputs, reference = cohort
    out = tmp_path / "out"
    a = Holder(tmp_path, inputs, out)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    b = _ttpipe(inputs, out, "--no-wait", stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _, err_b = b.communicate(timeout=60)
    assert b.returncode == runner.EXIT_LOCKED
    assert "locked by another ttpipe run (held by pid" in err_b and str(out) in err_b
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    # the holder dies (SIGKILL: no cleanup at all): the lock goes with it
    a.kill()
    assert runner.run([inputs], out, jobs=1, wait=False).exit_code == 0
    assert_same_tables(out, reference)
