"""Hypothesis fuzzing of the reader: truncations and byte flips never leak a foreign exception.

The long run is ``python -m benchmarks.fuzz_reader --cases 2000``.
"""

from __future__ import annotations

import warnings

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from benchmarks.fuzz_reader import small_trial
from pipeline.errors import TtpipeError
from pipeline.io import Trial, read_trial, write_trial


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz") / "src.mcap"
    write_trial(path, small_trial(n=120), chunk_size=8 * 1024)
    return path.read_bytes()


def _outcome(tmp_path, data: bytes) -> object:
    path = tmp_path / "case.mcap"
    path.write_bytes(data)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return read_trial(path)
        except TtpipeError as exc:
            return exc


SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@SETTINGS
@given(cut=st.floats(0, 1, allow_nan=False))
def test_truncation_gives_trial_or_ttpipe_error(tmp_path, source, cut):
    n = int(cut * len(source))
    out = _outcome(tmp_path, source[:n])
    assert isinstance(out, Trial | TtpipeError)
    if isinstance(out, Trial) and n < len(source) - 8:
        assert out.partial or out.notes


@SETTINGS
@given(
    flips=st.lists(
        st.tuples(st.floats(0, 1, exclude_max=True, allow_nan=False), st.integers(1, 255)),
        min_size=1,
        max_size=6,
    )
)
def test_byte_flips_give_trial_or_ttpipe_error(tmp_path, source, flips):
    buf = bytearray(source)
    for where, mask in flips:
        buf[int(where * len(buf))] ^= mask
    out = _outcome(tmp_path, bytes(buf))
    assert isinstance(out, Trial | TtpipeError)
