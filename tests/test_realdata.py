"""Real lab recordings (shared/data/kineticstoolkit): ingest and read back.

Expected values come from the files themselves, read independently: the C3D with the pure
Python ``c3d`` package (the reader under test uses ezc3d), the SmartWheel CSV with numpy's
own text parser."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from pipeline.ingest import ingest_trial
from pipeline.io import read_trial
from pipeline.io.smartwheel import read_smartwheel

pytestmark = pytest.mark.realdata
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _occlusion_via_c3d_package(path: Path) -> tuple[list[str], np.ndarray, int]:
    import c3d

    with path.open("rb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = c3d.Reader(fh)
        labels = [s.strip() for s in r.point_labels]
        res = np.stack([p[:, 3] for _, p, _ in r.read_frames()])
    return labels, (res < 0).mean(axis=0), res.shape[0]


@pytest.mark.parametrize("with_mapping", [False, True])
def test_basketball_sprint(shared_data, tmp_path, with_mapping):
    f = shared_data / "kinematics_basket_sprint.c3d"
    mapping = EXAMPLES / "basketball_sprint.toml" if with_mapping else None
    res = ingest_trial(f, tmp_path / "b.mcap", mapping=mapping)
    t = read_trial(tmp_path / "b.mcap")
    labels, occ, n = _occlusion_via_c3d_package(f)
    assert t.markers.labels == tuple(labels) and len(labels) == 26
    assert t.markers.rate_hz == 120.0 and t.markers.n_frames == n == 3678
    got = np.isnan(t.markers.positions).any(axis=2).mean(axis=0)
    np.testing.assert_array_equal(got, occ)
    if with_mapping:
        assert t.info.side == "left"
        missing = t.info.extra["mapping_missing"]
        for lm in ("t12", "medial_epicondyle", "ulnar_styloid"):
            assert lm in missing
        assert any("mapping incomplete" in n for n in res.notes)
    else:
        assert t.info.mapping == {}


def test_racing_full_with_mapping(shared_data, tmp_path):
    res = ingest_trial(shared_data / "kinematics_racing_full.c3d", tmp_path / "r.mcap",
                       mapping=EXAMPLES / "racing_full.toml")
    t = read_trial(tmp_path / "r.mcap")
    assert "mapping_missing" not in t.info.extra
    assert t.info.mapping["trunk"] == "wheelchair" and t.info.side == "right"
    assert len(t.markers.labels) == 46 and t.markers.n_frames == 700
    assert t.markers.rate_hz == pytest.approx(69.99, abs=0.01)
    assert res.path == tmp_path / "r.mcap"


def test_racing_propulsion_with_static(shared_data, tmp_path):
    res = ingest_trial(shared_data / "kinematics_racing_propulsion.c3d", tmp_path / "p.mcap",
                       mapping=EXAMPLES / "racing_propulsion_static.toml",
                       static=shared_data / "kinematics_racing_static.c3d")
    arm = res.info.mapping["clusters"]["ArmR"]
    assert set(arm["reference"]) == {"ArmR1", "ArmR2", "ArmR3"}
    assert "lateral_epicondyle" in arm["calibration"]
    # the marker-to-epicondyle distances of the calibration equal the static trial's
    from pipeline.io.c3d import read_c3d

    s = read_c3d(shared_data / "kinematics_racing_static.c3d")
    d_static = np.nanmedian(np.linalg.norm(s.get("ArmR1") - s.get("LateralEpicondyleR"), axis=1))
    d_cal = np.linalg.norm(np.subtract(arm["reference"]["ArmR1"], arm["calibration"]["lateral_epicondyle"]))
    assert d_cal == pytest.approx(d_static, abs=5e-4)


def _csv(path: Path, sep: str) -> np.ndarray:
    a = np.genfromtxt(path, delimiter=sep)
    return a[~np.all(np.isnan(a), axis=1)]


@pytest.mark.parametrize(
    "name,sep,n",
    [("pushrimkinetics_propulsion.csv", ";", 7777),
     ("pushrimkinetics_offsets_propulsion.csv", ",", 7682),
     ("pushrimkinetics_offsets_baseline.csv", ",", 6562)],
)
def test_smartwheel_csv_forces(shared_data, name, sep, n):
    w = read_smartwheel(shared_data / name, "left")
    a = _csv(shared_data / name, sep)
    assert w.rate_hz == 240.0 and w.n_samples == n == a.shape[0]
    np.testing.assert_array_equal(w.forces, a[:, 18:21])
    np.testing.assert_array_equal(w.moments, a[:, 21:24])


def test_smartwheel_binary_equals_csv(shared_data, tmp_path):
    a = _csv(shared_data / "pushrimkinetics_propulsion.csv", ";")
    b = read_smartwheel(shared_data / "pushrimkinetics_propulsion.txt", "left")
    n = a.shape[0]
    assert b.n_samples == 7803  # 26 more samples than the CSV export
    np.testing.assert_array_equal(b.channels[:n], a[:, 6:12])
    np.testing.assert_array_equal(np.round(b.angle_rad[:n] * 4096 / (2 * np.pi)), a[:, 2])
    assert np.isnan(b.forces).all()
    # with the example calibration the binary's forces follow the CSV's
    res = ingest_trial(shared_data / "kinematics_basket_sprint.c3d", tmp_path / "w.mcap",
                       smartwheel_left=shared_data / "pushrimkinetics_propulsion.txt",
                       mapping=EXAMPLES / "smartwheel_binary.toml")
    w = read_trial(tmp_path / "w.mcap").wheels["left"]
    rms = np.sqrt(np.mean((w.forces[:n] - a[:, 18:21]) ** 2, axis=0))
    assert np.all(rms < 1.5), rms
    assert np.corrcoef(w.moments[:n, 2], a[:, 23])[0, 1] > 0.99
    assert any("calibration" in note for note in res.notes)
