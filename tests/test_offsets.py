"""Offset models: the JSON record ingest stores in a trial's metadata."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.offsets import OffsetModel, fit_offsets


def test_json_record_round_trip_is_exact_and_keeps_provenance():
    rng = np.random.default_rng(3)
    theta = rng.uniform(0, 20, 500)
    v = np.column_stack([1 / 3 + np.sin(theta), np.cos(theta) * np.pi, rng.normal(size=500)])
    model = fit_offsets(theta, v)
    text = model.to_json(source="base.csv (csv-comma)", sha256="ab" * 32)
    d = json.loads(text)
    assert d["source"] == "base.csv (csv-comma)" and d["sha256"] == "ab" * 32
    back = OffsetModel.from_json(text, channels=3)
    np.testing.assert_array_equal(back.coefficients, model.coefficients)
    np.testing.assert_array_equal(back.rms_residual, model.rms_residual)
    assert back.n_samples == 500
    # a model from too few samples has NaN residuals: null in JSON (strict JSON, no NaN)
    empty = fit_offsets(theta[:2], v[:2])
    assert "NaN" not in empty.to_json()
    assert np.isnan(OffsetModel.from_json(empty.to_json()).rms_residual).all()


@pytest.mark.parametrize("text", [
    "not json",
    "[]",
    '{"coefficients": [[1, 2], [3, 4]], "n_samples": 5, "rms_residual": [0, 0]}',
    '{"coefficients": [[1], [2], [null]], "n_samples": 5, "rms_residual": [0]}',
    '{"coefficients": [[1], [2], [3]], "n_samples": 5, "rms_residual": [0, 1]}',
    '{"coefficients": [[1], [2], [3]], "rms_residual": [0]}',
    # from a trial's metadata: anything a JSON parser accepts
    '{"coefficients": [[1], [2], [3]], "n_samples": Infinity, "rms_residual": [0]}',
    '{"coefficients": [[1], [2], [3]], "n_samples": 1e400, "rms_residual": [0]}',
    '{"coefficients": [[1], [2], [3]], "n_samples": -4, "rms_residual": [0]}',
    '{"coefficients": [[1], [2], [3]], "n_samples": 4.5, "rms_residual": [0]}',
    "[" * 100000,
])
def test_bad_records_are_refused(text):
    with pytest.raises(ValueError):
        OffsetModel.from_json(text)


def test_channel_count_is_checked():
    model = fit_offsets(np.linspace(0, 9, 50), np.ones((50, 2)))
    with pytest.raises(ValueError, match="2 channel"):
        OffsetModel.from_json(model.to_json(), channels=6)
