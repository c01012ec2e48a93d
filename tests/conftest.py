"""Shared test fixtures: paths to the bundled fixtures and to ../shared/data."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"
SHARED_DATA = ROOT.parent / "shared" / "data" / "kineticstoolkit"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real lab recordings (../shared/data/kineticstoolkit); skip if absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real recordings not found at {SHARED_DATA} (../shared/data is absent)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    return FIXTURES
