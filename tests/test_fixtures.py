"""The committed simulated fixtures regenerate identically and stay small.

"Identically" means every record in the same order and chunk layout, metadata and integer
streams exact, floats within 1e-9 (m, N, N m, rad, degrees). Not compared: the compressed bytes,
which depend on the installed zstd release (``zstandard`` 0.26 compresses differently from the
release the fixtures were made with), and the last bit of floats that come from numpy's
vectorised ``sin``/``cos`` and BLAS, which differ between numpy builds and CPUs (the simulated
SmartWheel forces differ by up to 1e-13 N between numpy 2.x releases). The project controls
neither.
"""

from __future__ import annotations

import importlib.util
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.io import read_trial, write_trial
from tests.mcap_helpers import assert_same_trial, mcap_layout

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "fixtures" / "make_fixtures.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("make_fixtures", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    out = tmp_path_factory.mktemp("fixtures")
    return out, _load_script().make_fixtures(out)


def test_fixture_cohort_is_committed_and_small(fixtures_dir):
    files = sorted((fixtures_dir / "sim").rglob("*"))
    files = [f for f in files if f.is_file()]
    names = sorted(f.relative_to(fixtures_dir / "sim").as_posix() for f in files)
    assert names == [f"{p}/{p}_sprint{k}.{ext}" for p in ("P01", "P02") for k in (1, 2)
                     for ext in ("mcap", "truth.parquet")]
    assert sum(f.stat().st_size for f in files) < 5 * 1024 * 1024
    readme = (fixtures_dir / "README.md").read_text(encoding="utf-8")
    assert "make_fixtures.py" in readme and "P02_sprint2.mcap" in readme


def test_regeneration_has_identical_content(regenerated, fixtures_dir):
    out, files = regenerated
    assert len(files) == 8
    for f in files:
        rel = f.relative_to(out)
        committed = fixtures_dir / "sim" / rel
        if f.suffix == ".parquet":
            a, b = pq.read_table(f), pq.read_table(committed)
            assert a.schema.equals(b.schema, check_metadata=True), rel
            for name in a.column_names:
                x, y = a[name].to_numpy(zero_copy_only=False), b[name].to_numpy(zero_copy_only=False)
                if x.dtype.kind == "f":
                    np.testing.assert_allclose(x, y, rtol=0, atol=1e-9, err_msg=f"{rel} {name}")
                else:
                    assert np.array_equal(x, y), (rel, name)
        else:
            assert mcap_layout(f) == mcap_layout(committed), rel
            assert_same_trial(read_trial(f), read_trial(committed), atol=1e-9)


def test_content_comparison_is_not_vacuous(regenerated, tmp_path):
    """A moved coordinate, a dropped frame and another chunk size are each a difference."""
    out, files = regenerated
    src = next(f for f in files if f.suffix == ".mcap")
    trial = read_trial(src)
    assert mcap_layout(src) == mcap_layout(src)
    write_trial(tmp_path / "small_chunks.mcap", trial, chunk_size=64 * 1024)
    assert mcap_layout(tmp_path / "small_chunks.mcap") != mcap_layout(src)
    trial.markers.positions[5, 0, 0] += 1e-6
    with pytest.raises(AssertionError):
        assert_same_trial(trial, read_trial(src), atol=1e-9)
    short = replace(trial, markers=replace(trial.markers, positions=trial.markers.positions[:-1],
                                           frame=trial.markers.frame[:-1],
                                           device_time_ns=trial.markers.device_time_ns[:-1],
                                           log_time_ns=trial.markers.log_time_ns[:-1]))
    write_trial(tmp_path / "short.mcap", short)
    assert mcap_layout(tmp_path / "short.mcap") != mcap_layout(src)


def test_fixtures_read_back_as_described(fixtures_dir):
    left = read_trial(fixtures_dir / "sim" / "P02" / "P02_sprint2.mcap")
    assert left.info.participant == "P02" and left.info.side == "left"
    assert sorted(left.wheels) == ["left"] and "AcromionL" in left.markers.labels
    right = read_trial(fixtures_dir / "sim" / "P01" / "P01_sprint1.mcap")
    assert right.info.side == "right" and right.markers.rate_hz == 120.0
    truth = pq.read_table(fixtures_dir / "sim" / "P01" / "P01_sprint1.truth.parquet")
    assert truth.num_rows == right.markers.n_frames
    assert truth.schema.metadata[b"seed"] == str(_load_script().SEED).encode()
