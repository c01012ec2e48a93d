"""Read C3D motion-capture files into a :class:`~pipeline.io.trial.MarkerStream`.

Library choice
--------------
Both maintained C3D libraries are installed; we read with **ezc3d** and fall back to the pure
Python **c3d** package only where ezc3d cannot read a file:

* correctness on the lab's files: ezc3d reads all four real recordings in
  ``shared/data/kineticstoolkit`` (OptiTrack Motive and ezc3d-written files); c3d 0.6 fails on
  the three racing files (``ANALOG:SCALE`` is an empty parameter and its reader asserts), and
  warns on the Motive file (missing ``POINT:DESCRIPTIONS``, premature EOF at the last frame);
* speed: ezc3d parses in C++ (0.05 s for the 3678-frame, 26-marker basketball sprint against
  0.07 s for c3d's per-frame Python generator, which also grows linearly in Python calls);
* variants: ezc3d reads Intel and DEC processor formats, integer (``POINT:SCALE`` > 0) and
  float (scale < 0) storage; it rejects SGI/MIPS (big-endian) files ("MIPS processor type not
  supported yet"), which c3d reads, so those go through c3d.

Conventions
-----------
Positions are converted to metres from ``POINT:UNITS`` (``mm``, ``cm``, ``dm``, ``m``; absent
means millimetres, as the C3D format's default, and is noted) and kept in the laboratory
frame as recorded (no axis change: the pipeline's anatomical frames do not depend on the lab
axes). A point whose residual is negative, or whose three coordinates are exactly zero (the
legacy "invalid" marker), or that is not finite, is occluded: NaN. Frame numbers count from
the file's first frame, 0-based (``max(header first frame - 1, 0)``, as ezc3d reports it);
``device_time_ns = round(frame * 1e9 / rate)`` and ``log_time_ns = device_time_ns`` (C3D holds
no recorder clock).

Examples
--------
>>> rec = read_c3d_recording("kinematics_basket_sprint.c3d")   # doctest: +SKIP
>>> rec.markers.rate_hz, rec.markers.n_frames, rec.units, rec.library   # doctest: +SKIP
(120.0, 3678, 'm', 'ezc3d')
"""

from __future__ import annotations

import os
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import CorruptFileError, DataQualityError, InputError
from pipeline.io.trial import MarkerStream

__all__ = ["C3dRecording", "UNIT_SCALE", "read_c3d", "read_c3d_recording"]

#: POINT:UNITS (lower case, stripped) -> metres per unit.
UNIT_SCALE: dict[str, float] = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0}

_PROCESSORS = {84: "intel", 85: "dec", 86: "mips"}


@dataclass(frozen=True, eq=False)
class C3dRecording:
    """A C3D file's marker stream plus what was learnt reading it.

    Attributes
    ----------
    markers
        Positions in metres, laboratory frame, NaN where occluded.
    units
        ``POINT:UNITS`` as found in the file (stripped), e.g. ``"mm"``.
    processor
        ``"intel"``, ``"dec"`` or ``"mips"`` (byte order / float format of the file).
    storage
        ``"float"`` or ``"int"`` (``POINT:SCALE`` < 0 or > 0).
    scale
        ``POINT:SCALE`` as stored.
    library
        ``"ezc3d"`` or ``"c3d"``: which library decoded the file.
    notes
        Anything defaulted or odd (e.g. missing units).
    """

    markers: MarkerStream
    units: str
    processor: str
    storage: str
    scale: float
    library: str
    notes: tuple[str, ...] = ()


def _header(path: Path) -> tuple[str, int]:
    """(processor name, raw header first frame); raise if the file is not C3D."""
    try:
        with path.open("rb") as fh:
            head = fh.read(512)
            if len(head) < 512:
                raise CorruptFileError(path, None, f"not a C3D file ({len(head)} bytes, < 512)")
            if head[1] != 0x50:
                raise CorruptFileError(path, None, "not a C3D file (header key byte is not 0x50)")
            block = head[0]
            if block < 2:
                raise CorruptFileError(path, None, f"bad parameter block number {block}")
            fh.seek((block - 1) * 512)
            phead = fh.read(4)
    except OSError as exc:
        raise InputError(path, None, f"cannot read ({exc.strerror or exc})") from None
    if len(phead) < 4:
        raise CorruptFileError(path, None, "file ends before its parameter section")
    proc = _PROCESSORS.get(phead[3] if phead[3] in _PROCESSORS else phead[3] + 83)
    if proc is None:
        raise CorruptFileError(path, "processor", f"unknown processor type {phead[3]}")
    endian = ">" if proc == "mips" else "<"
    first = struct.unpack(endian + "H", head[6:8])[0]
    return proc, first


def _metres_per_unit(path: Path, units: str) -> tuple[float, list[str]]:
    key = units.strip().lower()
    if not key:
        return 1e-3, ["POINT:UNITS absent: millimetres assumed"]
    if key not in UNIT_SCALE:
        raise DataQualityError(
            path, "POINT:UNITS", f"unknown unit {units!r} (known: {', '.join(UNIT_SCALE)})"
        )
    return UNIT_SCALE[key], []


def _occlude(xyz: np.ndarray, residual: np.ndarray) -> np.ndarray:
    """NaN where residual < 0, all three coordinates are 0, or any is not finite."""
    bad = (residual < 0) | np.all(xyz == 0.0, axis=2) | ~np.all(np.isfinite(xyz), axis=2)
    out = xyz.astype(np.float64, copy=True)
    out[bad] = np.nan
    return out


def _read_ezc3d(path: Path) -> tuple[list[str], np.ndarray, np.ndarray, float, str, float, int]:
    import ezc3d

    c = ezc3d.c3d(str(path))
    point = c["parameters"]["POINT"]
    labels = [str(x).strip() for x in point["LABELS"]["value"]]
    pts = np.asarray(c["data"]["points"], dtype=np.float64)  # (4, M, N)
    xyz = np.transpose(pts[:3], (2, 1, 0))  # (N, M, 3)
    res = np.asarray(c["data"]["meta_points"]["residuals"], dtype=np.float64)  # (1, M, N)
    residual = np.transpose(res[0], (1, 0)) if res.size else np.zeros(xyz.shape[:2])
    rate = float(c["header"]["points"]["frame_rate"])
    if "RATE" in point and len(point["RATE"]["value"]):
        rate = float(point["RATE"]["value"][0])
    units_v = point.get("UNITS", {}).get("value", [])
    units = str(units_v[0]) if len(units_v) else ""
    scale = float(point["SCALE"]["value"][0]) if "SCALE" in point else -1.0
    first = int(c["header"]["points"]["first_frame"])
    return labels, xyz, residual, rate, units, scale, first


def _read_pyc3d(path: Path) -> tuple[list[str], np.ndarray, np.ndarray, float, str, float, int]:
    import c3d

    with path.open("rb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the library warns on benign omissions
        reader = c3d.Reader(fh)
        labels = [str(x).strip() for x in reader.point_labels]
        frames = [p[:, :4].copy() for _, p, _ in reader.read_frames(copy=False)]
        rate = float(reader.point_rate)
        try:
            units = reader.get("POINT:UNITS").string_value
        except (AttributeError, KeyError):
            units = ""
        scale = float(reader.point_scale)
        first = max(int(reader.first_frame) - 1, 0)
    data = np.stack(frames) if frames else np.zeros((0, len(labels), 4))
    return labels, data[:, :, :3], data[:, :, 3], rate, str(units), scale, first


def read_c3d_recording(path: str | os.PathLike[str]) -> C3dRecording:
    """Read a C3D file's points (see the module docstring for conventions).

    Parameters
    ----------
    path
        The C3D file.

    Returns
    -------
    C3dRecording
        Markers in metres (laboratory frame, NaN occluded) and the file's format details.

    Raises
    ------
    CorruptFileError
        Not a C3D file, or neither library can decode it.
    DataQualityError
        Unknown ``POINT:UNITS``, a non-positive rate, or duplicate labels.
    """
    path = Path(path)
    processor, _ = _header(path)
    library = "c3d" if processor == "mips" else "ezc3d"
    try:
        parsed = _read_pyc3d(path) if library == "c3d" else _read_ezc3d(path)
    except Exception as first_exc:
        other = "ezc3d" if library == "c3d" else "c3d"
        try:
            parsed = _read_ezc3d(path) if other == "ezc3d" else _read_pyc3d(path)
            library = other
        except Exception as exc:
            raise CorruptFileError(
                path, None, f"cannot decode C3D ({library}: {first_exc}; {other}: {exc})"
            ) from None
    labels, xyz, residual, rate, units, scale, first = parsed
    if not (np.isfinite(rate) and rate > 0):
        raise DataQualityError(path, "POINT:RATE", f"frame rate must be positive, got {rate!r}")
    if len(set(labels)) != len(labels):
        dup = sorted({x for x in labels if labels.count(x) > 1})
        raise DataQualityError(path, "POINT:LABELS", f"duplicate labels {', '.join(dup)}")
    if xyz.shape[1] != len(labels):
        raise CorruptFileError(
            path, "POINT:LABELS", f"{len(labels)} labels for {xyz.shape[1]} points"
        )
    k, notes = _metres_per_unit(path, units)
    with np.errstate(invalid="ignore"):
        positions = _occlude(xyz, residual) * k
    n = positions.shape[0]
    frame = first + np.arange(n, dtype=np.int64)
    device = np.round(frame * (1e9 / rate)).astype(np.int64)
    markers = MarkerStream(tuple(labels), positions, frame, device, device.copy(), rate)
    storage = "float" if scale < 0 else "int"
    return C3dRecording(markers, units.strip(), processor, storage, scale, library, tuple(notes))


def read_c3d(path: str | os.PathLike[str]) -> MarkerStream:
    """The marker stream of a C3D file (metres, lab frame, NaN occluded).

    See :func:`read_c3d_recording` for the units, processor and library used.
    """
    return read_c3d_recording(path).markers
