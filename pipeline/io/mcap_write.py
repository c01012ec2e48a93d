"""Write a :class:`~pipeline.io.trial.Trial` as an MCAP file (the inverse of ``read_trial``).

Layout of the file (see schemas/README.md): header, the ``trial`` metadata record, then
zstd chunks (:data:`CHUNK_SIZE` bytes uncompressed, a few thousand marker frames each)
holding the schemas, the channels and the messages of ``/markers``, ``/smartwheel/left`` and
``/smartwheel/right`` merged by log time, then the summary (schemas, channels, statistics,
chunk and metadata indexes) and the footer. Message ``publish_time`` is the device clock,
``log_time`` the recorder's clock.

Output is deterministic (no wall-clock stamps, fixed library string, fixed compression
level): the same Trial gives byte-identical files. The file is written to a temporary file
in the target directory and moved into place with :func:`os.replace` (atomic).

Examples
--------
>>> import tempfile, numpy as np
>>> from pipeline.io import MarkerStream, Trial, TrialInfo, read_trial
>>> m = MarkerStream(("a",), np.zeros((3, 1, 3)), [0, 1, 2], [0, 10, 20], [0, 10, 20], 120.0)
>>> path = tempfile.mkdtemp() + "/t.mcap"
>>> write_trial(path, Trial(TrialInfo("P01"), m))
>>> read_trial(path).markers.device_time_ns.tolist()
[0, 10, 20]
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from pipeline.io.proto import (
    DESCRIPTOR_SET,
    MARKER_SCHEMA,
    RECORD_HEADER,
    WHEEL_SCHEMA,
    marker_layout,
    wheel_layout,
)
from pipeline.io.trial import SIDES, MarkerStream, Trial, WheelStream

__all__ = ["CHUNK_SIZE", "LIBRARY", "MARKER_TOPIC", "WHEEL_TOPICS", "encode_markers",
           "encode_wheel", "write_trial"]

MARKER_TOPIC = "/markers"
WHEEL_TOPICS = {side: f"/smartwheel/{side}" for side in SIDES}
#: Uncompressed chunk size (bytes): ~3000 marker frames of 26 markers with both wheels.
CHUNK_SIZE = 4 * 1024 * 1024
#: Header ``library`` field: the file-format version, not the package version, so that
#: fixtures stay byte-identical across releases.
LIBRARY = "ttpipe-mcap/1"
WHEEL_UNITS = json.dumps(
    {"forces": "N", "moments": "N m", "angle_rad": "rad", "channels": "counts"},
    sort_keys=True,
)


def encode_markers(markers: MarkerStream, channel_id: int = 1) -> np.ndarray:
    """Encode every frame as an MCAP Message record (structured array, one row per frame).

    ``publish_time`` = ``device_time_ns``, ``log_time`` = ``log_time_ns``, ``sequence`` =
    frame index (mod 2**32). ``rec.tobytes()`` is the concatenation of the records.
    """
    n, m = markers.n_frames, len(markers.labels)
    lay = marker_layout(m)
    rec = lay.empty(n, channel_id)
    rec["sequence"] = np.arange(n, dtype=np.uint64) & 0xFFFFFFFF
    rec["log_time"] = markers.log_time_ns.view(np.uint64)
    rec["publish_time"] = markers.device_time_ns.view(np.uint64)
    rec["device_time_ns"] = markers.device_time_ns
    rec["frame"] = markers.frame
    if m:
        rec["positions"] = markers.positions.reshape(n, 3 * m)
    return rec


def encode_wheel(wheel: WheelStream, channel_id: int) -> np.ndarray:
    """Encode every SmartWheel sample as an MCAP Message record (see :func:`encode_markers`)."""
    n = wheel.n_samples
    rec = wheel_layout().empty(n, channel_id)
    rec["sequence"] = np.arange(n, dtype=np.uint64) & 0xFFFFFFFF
    rec["log_time"] = wheel.log_time_ns.view(np.uint64)
    rec["publish_time"] = wheel.device_time_ns.view(np.uint64)
    rec["device_time_ns"] = wheel.device_time_ns
    rec["sample"] = wheel.sample
    rec["forces"] = wheel.forces
    rec["moments"] = wheel.moments
    rec["angle_rad"] = wheel.angle_rad
    rec["channels"] = wheel.channels
    return rec


def _write(stream, trial: Trial, chunk_size: int) -> None:
    writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    writer.start(profile="", library=LIBRARY)
    writer.add_metadata("trial", trial.info.to_record())
    marker_schema = writer.register_schema(MARKER_SCHEMA, "protobuf", DESCRIPTOR_SET)
    m = trial.markers
    streams: list[np.ndarray] = []
    cid = writer.register_channel(
        MARKER_TOPIC,
        "protobuf",
        marker_schema,
        {"labels": json.dumps(list(m.labels)), "units": "m", "rate_hz": repr(float(m.rate_hz))},
    )
    streams.append(encode_markers(m, cid))
    sides = [s for s in SIDES if s in trial.wheels]
    if sides:
        wheel_schema = writer.register_schema(WHEEL_SCHEMA, "protobuf", DESCRIPTOR_SET)
        for side in sides:
            w = trial.wheels[side]
            meta = {"side": side, "rate_hz": repr(float(w.rate_hz)), "units": WHEEL_UNITS}
            cid = writer.register_channel(WHEEL_TOPICS[side], "protobuf", wheel_schema, meta)
            streams.append(encode_wheel(w, cid))
    # merge by log time (stable: markers first, then left, right on equal times)
    log = np.concatenate([s["log_time"] for s in streams])
    which = np.concatenate([np.full(len(s), i, np.int64) for i, s in enumerate(streams)])
    row = np.concatenate([np.arange(len(s)) for s in streams])
    order = np.argsort(log, kind="stable")
    log_sorted = log[order].tolist()
    pub = np.concatenate([s["publish_time"] for s in streams])[order].tolist()
    seq = np.concatenate([s["sequence"] for s in streams])[order].tolist()
    cids = np.concatenate([s["channel_id"] for s in streams])[order].tolist()
    blobs = [memoryview(s.tobytes()) for s in streams]
    sizes = [s.dtype.itemsize for s in streams]
    hdr = RECORD_HEADER
    add = writer.add_message
    for k, (i, r) in enumerate(zip(which[order].tolist(), row[order].tolist(), strict=True)):
        size = sizes[i]
        start = r * size
        add(cids[k], log_sorted[k], bytes(blobs[i][start + hdr : start + size]), pub[k], seq[k])
    writer.finish()


def write_trial(
    path: str | os.PathLike[str], trial: Trial, *, chunk_size: int = CHUNK_SIZE
) -> None:
    """Write ``trial`` to ``path`` as MCAP, atomically and deterministically.

    Parameters
    ----------
    path
        Destination ``.mcap`` file; its directory must exist. Replaced atomically.
    trial
        The trial: ``/markers`` from ``trial.markers`` (positions in m), one
        ``/smartwheel/<side>`` channel per wheel, and the ``trial`` metadata record from
        ``trial.info.to_record()``.
    chunk_size
        Uncompressed bytes per chunk (default :data:`CHUNK_SIZE`); smaller in tests.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            _write(f, trial, int(chunk_size))
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
