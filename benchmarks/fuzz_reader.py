"""Fuzz ``read_trial`` with many truncations and byte flips of a small written file.

    python -m benchmarks.fuzz_reader --cases 2000 [--seed 0]

Prints how many cases returned a Trial, how many raised each TtpipeError subclass, and every
unexpected exception (anything else is a bug). Exit code 1 if there was any.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import traceback
import warnings
from pathlib import Path

import numpy as np

from pipeline.errors import TtpipeError
from pipeline.io import MarkerStream, Trial, TrialInfo, WheelStream, read_trial, write_trial


def small_trial(n: int = 240, m: int = 3) -> Trial:
    """A two-chunk-sized trial with both wheels and NaN gaps."""
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(n, m, 3))
    pos[rng.random((n, m)) < 0.2] = np.nan
    t = np.arange(n, dtype=np.int64) * 8_333_333
    markers = MarkerStream(tuple(f"M{i}" for i in range(m)), pos, np.arange(n), t, t + 10, 120.0)
    q = 2 * n
    tw = np.arange(q, dtype=np.int64) * 4_166_667
    wheels = {
        s: WheelStream(s, np.arange(q), tw, tw + 5, rng.normal(size=(q, 3)), rng.normal(size=(q, 3)),
                       rng.normal(size=q), rng.normal(size=(q, 6)), 240.0)
        for s in ("left", "right")
    }
    return Trial(TrialInfo("P01", mapping={"trunk": "paper"}), markers, wheels)


def mutate(data: bytes, rng: np.random.Generator) -> bytes:
    """A truncation, 1-8 byte flips, or both."""
    kind = rng.integers(3)
    buf = bytearray(data)
    if kind in (0, 2):
        buf = buf[: int(rng.integers(0, len(buf)))]
    if kind in (1, 2) and buf:
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(len(buf)))
            buf[i] ^= int(rng.integers(1, 256))
    return bytes(buf)


def check(path: Path) -> str:
    """'ok', the TtpipeError class name, or raises the unexpected exception."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            read_trial(path)
        except TtpipeError as exc:
            return type(exc).__name__
    return "ok"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    outcomes: collections.Counter[str] = collections.Counter()
    unexpected: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "src.mcap"
        write_trial(src, small_trial(), chunk_size=16 * 1024)
        data = src.read_bytes()
        path = Path(tmp) / "case.mcap"
        for case in range(args.cases):
            path.write_bytes(mutate(data, rng))
            try:
                outcomes[check(path)] += 1
            except Exception:
                outcomes["UNEXPECTED"] += 1
                unexpected.append(f"case {case}:\n{traceback.format_exc()}")
    print(f"fuzz_reader: {args.cases} cases on a {len(data)}-byte file (seed {args.seed})")
    for name, count in outcomes.most_common():
        print(f"  {name:24s} {count}")
    for text in unexpected[:10]:
        print(text)
    return 1 if unexpected else 0


if __name__ == "__main__":
    sys.exit(main())
