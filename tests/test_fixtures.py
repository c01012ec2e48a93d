"""The committed simulated fixtures regenerate byte-identically and stay small."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pyarrow.parquet as pq
import pytest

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


def test_regeneration_is_byte_identical(regenerated, fixtures_dir):
    out, files = regenerated
    assert len(files) == 8
    for f in files:
        rel = f.relative_to(out)
        committed = fixtures_dir / "sim" / rel
        if f.suffix == ".parquet" and f.read_bytes() != committed.read_bytes():
            # a different pyarrow may encode differently: then the decoded data must agree
            a, b = pq.read_table(f), pq.read_table(committed)
            assert a.equals(b) and a.schema.metadata == b.schema.metadata, rel
            continue
        assert f.read_bytes() == committed.read_bytes(), rel


def test_fixtures_read_back_as_described(fixtures_dir):
    from pipeline.io import read_trial

    left = read_trial(fixtures_dir / "sim" / "P02" / "P02_sprint2.mcap")
    assert left.info.participant == "P02" and left.info.side == "left"
    assert sorted(left.wheels) == ["left"] and "AcromionL" in left.markers.labels
    right = read_trial(fixtures_dir / "sim" / "P01" / "P01_sprint1.mcap")
    assert right.info.side == "right" and right.markers.rate_hz == 120.0
    truth = pq.read_table(fixtures_dir / "sim" / "P01" / "P01_sprint1.truth.parquet")
    assert truth.num_rows == right.markers.n_frames
    assert truth.schema.metadata[b"seed"] == str(_load_script().SEED).encode()
