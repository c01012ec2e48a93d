"""SmartWheel readers on synthetic files: both CSV flavours, the binary, calibration, errors.

Expected values are the arrays written into the files (and, for the calibration, the
closed-form beam geometry evaluated on known loads)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.errors import ConfigError, CorruptFileError, SchemaError, TimestampError
from pipeline.io.smartwheel import (
    RECORD_DTYPE,
    SmartWheelCalibration,
    detect_format,
    read_smartwheel,
)


def _table(n: int, rng: np.random.Generator) -> np.ndarray:
    t = np.zeros((n, 25))
    t[:, 0] = t[:, 1] = np.arange(1, n + 1)
    t[:, 2] = 1000 + np.cumsum(rng.integers(0, 20, n))
    t[:, 3] = np.round((t[:, 2] / 4096 * 360) % 360, 2)
    t[:, 6:18] = rng.integers(1900, 2200, (n, 12))
    t[:, 18:24] = np.round(rng.normal(0, 20, (n, 6)), 2)
    t[:, 24] = np.round(np.linalg.norm(t[:, 18:21], axis=1), 3)
    return t


def _write_csv(path, table, sep, trailing=False, blank_first=False):
    lines = [sep.join(f"{v:g}" for v in row) + (sep if trailing else "") for row in table]
    path.write_text(("\n" if blank_first else "") + "\n".join(lines) + "\n")
    return path


def _write_bin(path, channels, ticks, hi_bits=None):
    n = channels.shape[0]
    rec = np.zeros(n + 1, dtype=RECORD_DTYPE)
    raw = channels.astype(np.int64)
    if hi_bits is not None:
        raw = raw | (hi_bits.astype(np.int64) << 12)
    rec["channels"][1:] = raw.astype(np.uint16).view(np.int16)
    rec["ticks"][1:] = ticks
    rec["channels"][0] = 4242  # header record: must be dropped
    path.write_bytes(rec.tobytes())
    return path


@pytest.mark.parametrize("sep,trailing", [(";", False), (",", True)])
def test_csv_flavours(tmp_path, sep, trailing):
    t = _table(50, np.random.default_rng(1))
    f = _write_csv(tmp_path / "w.csv", t, sep, trailing, blank_first=True)
    assert detect_format(f) == ("csv-semicolon" if sep == ";" else "csv-comma")
    w = read_smartwheel(f, "right")
    assert w.side == "right" and w.rate_hz == 240.0 and w.n_samples == 50
    np.testing.assert_array_equal(w.forces, t[:, 18:21])
    np.testing.assert_array_equal(w.moments, t[:, 21:24])
    np.testing.assert_array_equal(w.channels, t[:, 6:12])
    np.testing.assert_array_equal(w.sample, np.arange(1, 51))
    np.testing.assert_allclose(w.angle_rad, t[:, 2] * 2 * math.pi / 4096)
    # wrapped degrees of column 3 agree with the encoder
    np.testing.assert_allclose(np.rad2deg(w.angle_rad) % 360, t[:, 3], atol=0.006)
    np.testing.assert_array_equal(w.device_time_ns, np.round(np.arange(50) * 1e9 / 240))


def test_binary_low_12_bits_and_header_dropped(tmp_path):
    rng = np.random.default_rng(2)
    ch = rng.integers(0, 4096, (30, 6))
    ticks = np.arange(30) * 7 - 100
    f = _write_bin(tmp_path / "w.txt", ch, ticks, hi_bits=rng.integers(0, 16, (30, 6)))
    assert detect_format(f) == "binary"
    w = read_smartwheel(f, "left", rate_hz=200.0)
    np.testing.assert_array_equal(w.channels, ch)
    np.testing.assert_allclose(w.angle_rad, ticks * 2 * math.pi / 4096)
    assert np.isnan(w.forces).all() and np.isnan(w.moments).all()
    np.testing.assert_array_equal(w.device_time_ns, np.arange(30) * 5_000_000)


def test_smartwheel_calibration_closed_form(tmp_path):
    # channels for a pure radial load on beam 1 at wheel angle theta: only channel 0 moves
    theta = np.array([0.0, math.pi / 2, math.pi])
    ch = np.full((3, 6), 2048.0)
    ch[:, 0] += 100.0
    cal = SmartWheelCalibration.from_dict(
        {"gains": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6], "offsets": [1, 2, 3, 4, 5, 6]}
    )
    f, m = cal.apply(ch, theta)
    np.testing.assert_allclose(f[:, 0], 0.1 * 100 * np.sin(theta) + 1, atol=1e-12)
    np.testing.assert_allclose(f[:, 1], 0.2 * 100 * np.cos(theta) + 2, atol=1e-12)
    np.testing.assert_allclose(f[:, 2], 3.0)
    np.testing.assert_allclose(m[:, 2], 0.6 * 100 + 6)
    np.testing.assert_allclose(m[:, :2], [[4, 5]] * 3)
    mat = SmartWheelCalibration.from_dict({"model": "matrix", "matrix": np.eye(6).tolist()})
    f2, m2 = mat.apply(ch, theta)
    np.testing.assert_allclose(np.c_[f2, m2], ch - 2048)
    # applied by the reader to a binary file
    b = _write_bin(tmp_path / "c.txt", ch.astype(int), np.round(theta / (2 * math.pi) * 4096))
    w = read_smartwheel(b, "left", calibration={"gains": [1] * 6})
    np.testing.assert_allclose(w.forces[:, 1], 100 * np.cos(w.angle_rad), atol=1e-9)


def test_calibration_errors_name_the_key():
    with pytest.raises(ConfigError, match=r"calibration.smartwheel.gains: must be \(6,\)"):
        SmartWheelCalibration.from_dict({"gains": [1, 2]})
    with pytest.raises(ConfigError, match="model"):
        SmartWheelCalibration.from_dict({"model": "magic", "gains": [1] * 6})
    with pytest.raises(ConfigError, match="gainz: unknown key"):
        SmartWheelCalibration.from_dict({"gainz": [1] * 6})


def test_errors_name_file_line_and_problem(tmp_path):
    t = _table(5, np.random.default_rng(3))
    short = _write_csv(tmp_path / "short.csv", t[:, :10], ";")
    with pytest.raises(SchemaError, match=r"short.csv: channel line 1: 10 columns"):
        read_smartwheel(short, "left")
    ragged = tmp_path / "ragged.csv"
    lines = _write_csv(tmp_path / "x.csv", t, ";").read_text().splitlines()
    lines[3] = lines[3] + ";7"
    ragged.write_text("\n".join(lines))
    with pytest.raises(SchemaError, match=r"line 4: 26 columns where line 1 has 25"):
        read_smartwheel(ragged, "left")
    bad = tmp_path / "bad.csv"
    lines = _write_csv(tmp_path / "y.csv", t, ",", trailing=True).read_text().splitlines()
    lines[2] = lines[2].replace(lines[2].split(",")[7], "abc", 1)
    bad.write_text("\n".join(lines))
    with pytest.raises(CorruptFileError, match=r"bad.csv: channel line 3, column \d+: not a number: 'abc'"):
        read_smartwheel(bad, "left")
    empty = tmp_path / "empty.csv"
    empty.write_text("\n\n")
    with pytest.raises(CorruptFileError, match="empty.csv: empty file"):
        read_smartwheel(empty, "left")
    odd = tmp_path / "odd.txt"
    odd.write_bytes(b"\x01\x00" * 20)  # 40 bytes
    with pytest.raises(CorruptFileError, match=r"odd.txt: channel record: 40 bytes .* 26-byte"):
        read_smartwheel(odd, "left")
    back = t.copy()
    back[3, 1] = 1
    f = _write_csv(tmp_path / "back.csv", back, ";")
    with pytest.raises(TimestampError, match=r"sample numbers must increase \(line 4: 1 after 3\)"):
        read_smartwheel(f, "left")
    with pytest.raises(ConfigError, match="side"):
        read_smartwheel(f, "middle")


def test_a_csv_with_a_byte_order_mark_reads_as_without(tmp_path):
    """Excel's UTF-8 BOM (non-ASCII bytes) is a CSV, not a binary file: every value as
    without it, whatever the file's size (a multiple of 26 bytes once decoded garbage)."""
    t = _table(40, np.random.default_rng(4))
    plain = _write_csv(tmp_path / "plain.csv", t, ",")
    text = plain.read_bytes()
    pad = (-(len(text) + 3)) % 26  # a size that is also a whole number of binary records
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + text + b"\n" * pad)
    assert (bom.stat().st_size % 26 == 0) and detect_format(bom) == "csv-comma"
    a, b = read_smartwheel(plain, "left"), read_smartwheel(bom, "left")
    for name in ("forces", "moments", "channels", "angle_rad", "sample"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


@pytest.mark.parametrize(("column", "value", "what"), [(2, "nan", "encoder ticks"), (2, "inf", "encoder ticks"),
                                                       (1, "5.5", "sample number"), (1, "1e30", "sample number")])
def test_counters_that_are_not_whole_numbers_are_named(tmp_path, column, value, what):
    t = _table(8, np.random.default_rng(5))
    lines = _write_csv(tmp_path / "x.csv", t, ";").read_text().splitlines()
    cells = lines[4].split(";")
    cells[column] = value
    lines[4] = ";".join(cells)
    f = tmp_path / "bad.csv"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(CorruptFileError, match=rf"bad.csv: channel line 5, column {column}: {what} must be a whole"):
        read_smartwheel(f, "left")
