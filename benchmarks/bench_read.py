"""Read speed and memory of ``read_trial`` against the floor and the stock mcap reader.

    python -m benchmarks.bench_read [--frames 500000] [--markers 26]

Writes a marker-only file to a temporary directory and measures, in one run:
(a) the floor: read and decompress every chunk (no decoding); (b) ``read_trial``;
(c) the stock ``mcap`` reader (``iter_decoded_messages`` with mcap-protobuf-support) plus a
per-message copy into numpy. Prints frames/s, the ratios b/a and b/c (as times), and the peak
memory of (b), measured with tracemalloc in a fresh subprocess, against the decoded array size.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline.io import MarkerStream, Trial, TrialInfo, read_trial, write_trial


def make_file(path: Path, frames: int, markers: int) -> int:
    rng = np.random.default_rng(0)
    pos = rng.normal(scale=0.5, size=(frames, markers, 3)).round(5)  # mm-ish precision
    pos[rng.random((frames, markers)) < 0.1] = np.nan
    t = np.arange(frames, dtype=np.int64) * 8_333_333
    m = MarkerStream(tuple(f"M{i:02d}" for i in range(markers)), pos, np.arange(frames), t, t + 1000, 120.0)
    write_trial(path, Trial(TrialInfo("BENCH"), m))
    return pos.nbytes + 3 * t.nbytes


def floor(path: Path) -> int:
    import zstandard
    from mcap.reader import make_reader

    n = 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        for ci in reader.get_summary().chunk_indexes:
            f.seek(ci.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(ci.compression) + 8)
            data = zstandard.ZstdDecompressor().decompress(f.read(ci.compressed_size), max_output_size=ci.uncompressed_size)
            n += len(data)
    return n


def stock(path: Path) -> np.ndarray:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    rows = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, msg, proto in reader.iter_decoded_messages(topics=["/markers"]):
            rows.append((msg.publish_time, proto.frame, np.array(proto.positions)))
    return np.stack([r[2] for r in rows])


def peak_child(path: str) -> None:
    import tracemalloc

    tracemalloc.start()
    t = read_trial(path)
    _, peak = tracemalloc.get_traced_memory()
    m = t.markers
    print(json.dumps({"peak": peak, "decoded": m.positions.nbytes + m.frame.nbytes * 3}))


def timed(fn, *a):
    t0 = time.perf_counter()
    out = fn(*a)
    return time.perf_counter() - t0, out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=500_000)
    parser.add_argument("--markers", type=int, default=26)
    parser.add_argument("--peak-child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.peak_child:
        peak_child(args.peak_child)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.mcap"
        tw, decoded = timed(make_file, path, args.frames, args.markers)
        n = args.frames
        print(f"file: {n} frames x {args.markers} markers, {path.stat().st_size / 1e6:.1f} MB (written in {tw:.1f} s)")
        ta, _ = timed(floor, path)
        tb, trial = timed(read_trial, path)
        tc, arr = timed(stock, path)
        assert np.array_equal(arr.reshape(trial.markers.positions.shape), trial.markers.positions, equal_nan=True)
        print(f"(a) floor, read + decompress chunks: {n / ta:12,.0f} frames/s  ({ta:.3f} s)")
        print(f"(b) read_trial                     : {n / tb:12,.0f} frames/s  ({tb:.3f} s)")
        print(f"(c) mcap iter_decoded + protobuf   : {n / tc:12,.0f} frames/s  ({tc:.3f} s)")
        print(f"time b/a = {tb / ta:.2f} (target <= 3)   speed-up c/b = {tc / tb:.1f}x (target >= 5)")
        out = subprocess.run(
            [sys.executable, "-m", "benchmarks.bench_read", "--peak-child", str(path)],
            capture_output=True, text=True, check=True,
        )
        mem = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"peak traced memory of (b): {mem['peak'] / 1e6:.1f} MB vs decoded arrays "
            f"{mem['decoded'] / 1e6:.1f} MB: ratio {mem['peak'] / mem['decoded']:.2f} (target <= 2)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
