"""C3D reader: storage (int/float), byte orders (Intel/DEC/SGI-MIPS), units, occlusion.

Files are written in the test with the ``c3d`` library's ``Writer`` (which writes Intel only);
the DEC and SGI/MIPS variants are derived by re-encoding every number of that file following
the C3D format description (header words, parameter records, point data), independently of
the code under test. Expected positions are the arrays handed to the writer.
"""

from __future__ import annotations

import struct
import warnings
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import CorruptFileError, DataQualityError
from pipeline.io.c3d import read_c3d, read_c3d_recording

c3d = pytest.importorskip("c3d")

LABELS = ["RASI", "LASI", "C7", "Wand:Tip"]


# -- independent re-encoding of an Intel C3D file into DEC or big-endian (SGI/MIPS) ---------
def _f32_dec(raw: bytes) -> bytes:
    """IEEE little-endian float32 bytes -> DEC F-float bytes (value*4, 16-bit words swapped)."""
    x = np.frombuffer(raw, dtype="<f4").astype(np.float64)
    bits = (x * 4.0).astype("<f4").view("<u4")
    bits = np.where(x == 0, 0, bits).astype("<u4")
    swapped = ((bits & 0xFFFF) << 16) | (bits >> 16)
    return swapped.astype("<u4").tobytes()


def _f32(raw: bytes, proc: str) -> bytes:
    if proc == "dec":
        return _f32_dec(raw)
    return np.frombuffer(raw, dtype="<f4").astype(">f4").tobytes()


def _i16(raw: bytes, proc: str) -> bytes:
    if proc == "dec":
        return raw
    return np.frombuffer(raw, dtype="<i2").astype(">i2").tobytes()


def reencode(src: bytes, proc: str) -> bytes:
    """Re-encode an Intel C3D file (no analog data) as ``proc`` = "dec" or "mips"."""
    b = bytearray(src)
    # header: words 2-6, 9, 10, 148-152 are int16; 7-8, 11-12, 153-188 are float32 (1-based)
    for w in (2, 3, 4, 5, 6, 9, 10, 148, 149, 150, 151, 152):
        o = 2 * (w - 1)
        b[o : o + 2] = _i16(src[o : o + 2], proc)
    for w in [7, 11, *range(153, 189, 2)]:
        o = 2 * (w - 1)
        b[o : o + 4] = _f32(src[o : o + 4], proc)
    npts = struct.unpack("<H", src[2:4])[0]
    scale = struct.unpack("<f", src[12:16])[0]
    data_start = struct.unpack("<H", src[16:18])[0]
    first, last = struct.unpack("<HH", src[6:10])
    # parameter section
    p = (src[0] - 1) * 512
    b[p + 3] = {"dec": 85, "mips": 86}[proc]
    i = p + 4
    while True:
        nchar = abs(struct.unpack("b", src[i : i + 1])[0])
        gid = struct.unpack("b", src[i + 1 : i + 2])[0]
        if nchar == 0:
            break
        j = i + 2 + nchar
        offset = struct.unpack("<h", src[j : j + 2])[0]
        b[j : j + 2] = _i16(src[j : j + 2], proc)
        if gid > 0:  # parameter
            k = j + 2
            ptype = struct.unpack("b", src[k : k + 1])[0]
            ndim = src[k + 1]
            dims = list(src[k + 2 : k + 2 + ndim])
            d0 = k + 2 + ndim
            count = int(np.prod(dims)) if ndim else 1
            size = abs(ptype) * count
            if ptype == 2:
                b[d0 : d0 + size] = _i16(src[d0 : d0 + size], proc)
            elif ptype == 4:
                b[d0 : d0 + size] = _f32(src[d0 : d0 + size], proc)
        if offset == 0:
            break
        i = j + offset
    # point data (4 values per point per frame)
    d = (data_start - 1) * 512
    n_frames = last - first + 1
    nbytes = n_frames * npts * 4 * (4 if scale < 0 else 2)
    chunk = src[d : d + nbytes]
    b[d : d + nbytes] = _f32(chunk, proc) if scale < 0 else _i16(chunk, proc)
    return bytes(b)


def write_c3d(
    path: Path,
    positions: np.ndarray,
    residual: np.ndarray,
    *,
    scale: float,
    units: str,
    rate: float = 100.0,
    labels: list[str] = LABELS,
    proc: str = "intel",
) -> Path:
    """Write (N, M, 3) positions (file units) and (N, M) residuals with c3d.Writer."""
    w = c3d.Writer(point_rate=rate, point_scale=scale, point_units=units.ljust(4))
    w.set_point_labels(labels)
    frames = []
    for i in range(positions.shape[0]):
        pts = np.zeros((len(labels), 5), dtype=np.float32)
        pts[:, :3] = positions[i]
        pts[:, 3] = residual[i]
        frames.append((pts, np.zeros((0, 0))))
    w.add_frames(frames)
    tmp = path.with_suffix(".intel.c3d")
    with tmp.open("wb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        w.write(fh)
    raw = tmp.read_bytes()
    path.write_bytes(raw if proc == "intel" else reencode(raw, proc))
    return path


def _data(rng: np.random.Generator, n: int, scale: float, units: str):
    """Positions on the storage grid (exact in int storage) and residuals with occlusions."""
    span = 2000.0 if units == "mm" else 2.0
    if scale > 0:
        top = min(int(span / scale), 30000)  # int16 storage
        q = rng.integers(-top, top, (n, len(LABELS), 3))
        pos = (q * np.float32(scale)).astype(np.float32).astype(np.float64)
    else:
        pos = rng.uniform(-span, span, (n, len(LABELS), 3)).astype(np.float32).astype(np.float64)
    res = np.full((n, len(LABELS)), 1.0 if scale > 0 else 0.25)
    res[3, 1] = -1.0  # occluded by residual
    res[5:8, 2] = -1.0
    return pos, res


@pytest.mark.parametrize("proc", ["intel", "dec", "mips"])
@pytest.mark.parametrize("scale", [-1.0, 0.05])
@pytest.mark.parametrize("units", ["mm", "m"])
def test_variants_read_back_in_metres(tmp_path, proc, scale, units):
    rng = np.random.default_rng(abs(hash((proc, scale, units))) % 2**32)
    if units == "m" and scale > 0:
        scale = 0.0001
    pos, res = _data(rng, 12, scale, units)
    f = write_c3d(tmp_path / "t.c3d", pos, res, scale=scale, units=units, proc=proc)
    rec = read_c3d_recording(f)
    m = rec.markers
    assert rec.processor == proc
    assert rec.storage == ("float" if scale < 0 else "int")
    assert rec.library == ("c3d" if proc == "mips" else "ezc3d")
    assert m.labels == tuple(LABELS)
    assert m.rate_hz == pytest.approx(100.0)
    assert m.n_frames == 12
    k = 1e-3 if units == "mm" else 1.0
    expected = pos * k
    expected[res < 0] = np.nan
    occluded = np.isnan(m.positions).any(axis=2)
    np.testing.assert_array_equal(occluded, res < 0)
    # float32 storage: relative 2e-6; int storage: the writer truncates to the grid, so one
    # quantum (scale) of tolerance
    atol = 1e-9 if scale < 0 else 1.01 * scale * k
    np.testing.assert_allclose(m.positions, expected, rtol=2e-6, atol=atol)
    np.testing.assert_array_equal(m.frame, np.arange(12))
    np.testing.assert_array_equal(m.device_time_ns, np.arange(12) * 10_000_000)
    np.testing.assert_array_equal(m.log_time_ns, m.device_time_ns)


def test_all_zero_point_is_occluded_and_axes_are_kept(tmp_path):
    pos = np.zeros((4, len(LABELS), 3))
    pos[:, 0] = [10.0, -20.0, 30.0]  # x, y, z as recorded (lab axes untouched)
    pos[:, 1] = [1.0, 0.0, 0.0]
    res = np.zeros((4, len(LABELS)))
    f = write_c3d(tmp_path / "z.c3d", pos, res, scale=-1.0, units="mm")
    m = read_c3d(f)
    np.testing.assert_allclose(m.get("RASI"), np.tile([0.010, -0.020, 0.030], (4, 1)), rtol=1e-7)
    np.testing.assert_allclose(m.get("LASI")[:, 0], 0.001, rtol=1e-7)
    assert np.isnan(m.get("C7")).all() and np.isnan(m.get("Wand:Tip")).all()


def test_unknown_units_named(tmp_path):
    pos = np.ones((2, len(LABELS), 3))
    f = write_c3d(tmp_path / "u.c3d", pos, np.zeros((2, 4)), scale=-1.0, units="ft")
    with pytest.raises(DataQualityError, match=r"POINT:UNITS.*'ft'"):
        read_c3d(f)


def test_not_a_c3d_file(tmp_path):
    f = tmp_path / "x.c3d"
    f.write_bytes(b"hello" * 200)
    with pytest.raises(CorruptFileError, match="not a C3D file"):
        read_c3d(f)
    (tmp_path / "e.c3d").write_bytes(b"")
    with pytest.raises(CorruptFileError, match="x.c3d|e.c3d"):
        read_c3d(tmp_path / "e.c3d")
