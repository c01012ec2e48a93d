"""Trial metadata, mapping and error types: parsing, validation and messages."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from pipeline.errors import MappingError, MetadataError, MissingChannelError
from pipeline.io import MarkerStream, TrialInfo
from pipeline.mapping import MarkerMapping

MAPPING = {
    "trunk": "paper",
    "landmarks": {
        "c7": "C7",
        "t12": "T12",
        "acromion": "AcrR",
        "lateral_epicondyle": "ELR",
        "medial_epicondyle": "EMR",
        "ulnar_styloid": "USR",
        "wheel_centre_left": "WL",
        "wheel_centre_right": "WR",
    },
    "clusters": {
        "arm": {"markers": ["A1", "A2", "A3"], "landmarks": ["medial_epicondyle"]},
    },
    "wheels": {"right": {"markers": ["W1", "W2", "W3"]}},
}


def test_trial_info_round_trip():
    info = TrialInfo("P01", "1", "T03", 2, "left", 120.0, 240.0, 0.37, MAPPING, {"note": "x"})
    rec = info.to_record()
    assert all(isinstance(v, str) for v in rec.values())
    back = TrialInfo.from_record(rec, "f.mcap")
    assert back == info


@pytest.mark.parametrize(
    ("key", "value", "fragment"),
    [
        ("side", "up", "must be 'left' or 'right'"),
        ("marker_rate_hz", "abc", "not a number"),
        ("marker_rate_hz", "-120", "positive"),
        ("mapping", "{not json", "invalid JSON"),
        ("participant", " ", "is empty"),
    ],
)
def test_trial_info_errors_name_file_and_key(key, value, fragment):
    rec = TrialInfo("P01", mapping=MAPPING).to_record()
    rec[key] = value
    with pytest.raises(MetadataError) as info:
        TrialInfo.from_record(rec, "bad.mcap")
    assert info.value.file == "bad.mcap" and info.value.channel == key
    assert fragment in str(info.value) and "bad.mcap" in str(info.value)


def test_missing_participant_is_reported():
    rec = TrialInfo("P01", mapping=MAPPING).to_record()
    del rec["participant"]
    with pytest.raises(MetadataError, match="participant"):
        TrialInfo.from_record(rec, "x.mcap")


def test_mapping_round_trip_and_check():
    m = MarkerMapping.from_dict(MAPPING)
    assert MarkerMapping.from_dict(m.to_dict()) == m
    labels = ["C7", "T12", "AcrR", "ELR", "EMR", "USR", "WL", "WR", "A1", "A2", "A3"]
    m.check(labels)
    with pytest.raises(MappingError) as err:
        m.check([x for x in labels if x not in ("T12", "USR")], "sprint.mcap")
    msg = str(err.value)
    assert "t12" in msg and "ulnar_styloid" in msg and "sprint.mcap" in msg


def test_mapping_rejects_unknown_landmarks_and_small_clusters():
    with pytest.raises(MetadataError, match="unknown landmark"):
        MarkerMapping.from_dict({"landmarks": {"elbow": "E"}})
    with pytest.raises(MetadataError, match="at least 3"):
        MarkerMapping.from_dict({"clusters": {"arm": {"markers": ["a", "b"]}}})


@pytest.mark.parametrize(("data", "key"), [
    ({"wheels": ["a", "b"]}, "mapping.wheels"),
    ({"wheels": {"left": 3}}, "mapping.wheels.left.markers"),
    ({"clusters": {"arm": {"markers": 5}}}, "mapping.clusters.arm.markers"),
    ({"clusters": {"arm": {"markers": "abc"}}}, "mapping.clusters.arm.markers"),  # not a, b, c
    ({"clusters": {"arm": {"markers": ["a", "b", "c"], "landmarks": 3}}}, "mapping.clusters.arm.landmarks"),
    ({"clusters": {"arm": {"markers": ["a", "b", "c"], "reference": [1, 2]}}}, "mapping.clusters.arm.reference"),
])
def test_a_malformed_mapping_is_a_metadata_error_naming_the_key(data, key):
    with pytest.raises(MetadataError) as err:
        MarkerMapping.from_dict(data, "m.toml")
    assert err.value.channel == key and str(err.value).startswith(f"m.toml: channel {key}: ")


def test_marker_stream_validates_shapes():
    with pytest.raises(ValueError):
        MarkerStream(("a",), np.zeros((3, 2, 3)), [0, 1, 2], [0, 1, 2], [0, 1, 2], 120)
    s = MarkerStream(("a", "b"), np.zeros((3, 2, 3)), [0, 1, 2], [0, 1, 2], [0, 1, 2], 120)
    assert s.positions.dtype == np.float64 and s.get("b").shape == (3, 3)


def test_errors_keep_fields_across_pickling():
    err = MissingChannelError("s1.mcap", "/markers")
    back = pickle.loads(pickle.dumps(err))  # noqa: S301 - our own object, not input data
    assert (back.file, back.channel, str(back)) == (err.file, err.channel, str(err))
    merr = MappingError("f.c3d", ["t12"], "trunk 'paper'")
    back = pickle.loads(pickle.dumps(merr))  # noqa: S301
    assert back.missing == ("t12",) and str(back) == str(merr)
