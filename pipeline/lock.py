"""The run lock of an output folder: one ``ttpipe run`` (or ``cache gc``) at a time.

``OUT/.ttpipe/lock`` is held through the ``filelock`` package for the duration of a run:
``flock`` on Linux and macOS, ``msvcrt`` locking on Windows, an exclusively created file
where the filesystem has neither. The operating system releases a native lock when its
process dies (SIGKILL, power loss), so a crashed run never blocks the next. Who holds the lock
is written to ``OUT/.ttpipe/lock.owner`` (process id and start time) so that a waiting run
can say whom it waits for.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

from pipeline.errors import LockError, OutputError

__all__ = ["output_lock"]


def _owner(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError):
        return ""


@contextlib.contextmanager
def output_lock(out: str | os.PathLike[str], wait: bool = True) -> Iterator[None]:
    """Exclusive lock on ``out`` for the duration of the block.

    With ``wait``, a locked folder is waited for (saying so on stderr); without it,
    :class:`~pipeline.errors.LockError` names the holder.
    """
    from filelock import FileLock, Timeout

    out = Path(out)
    d = out / ".ttpipe"
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(d, f"cannot create the folder ({exc.strerror or exc})") from None
    owner = d / "lock.owner"
    lock = FileLock(str(d / "lock"))
    try:
        lock.acquire(timeout=0)
    except Timeout:
        holder = _owner(owner)
        if not wait:
            raise LockError(out, holder) from None
        print(f"ttpipe: {out} is locked by another run ({holder}); waiting...", file=sys.stderr)
        lock.acquire(timeout=-1)
    try:
        # informational only, written in place (a waiting run reads it while we hold the lock)
        with open(owner, "w", encoding="utf-8") as fh:
            fh.write(f"pid {os.getpid()} since {datetime.now(UTC).isoformat(timespec='seconds')}")
        yield
    finally:
        lock.release()
