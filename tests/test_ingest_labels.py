"""Ingest of C3D files from other labs: renamed labels in the summary, the MCAP channel
metadata (read back with the ``mcap`` package, not our reader), ``ttpipe inspect`` and the
mapping; corrupt and truncated files as clear errors of ``ttpipe ingest``.

C3D files are written with ezc3d (see tests/test_c3d.py); expected positions are the values
written, as float32 storage keeps them, in metres.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from pipeline.cli import main
from pipeline.ingest import MAX_RENAMED_NOTES, ingest_manifest, ingest_trial
from pipeline.io import read_trial
from pipeline.io.inspect import format_report, inspect_file
from pipeline.mapping import MarkerMapping
from tests.test_c3d import as_stored, ezc3d_write

LABELS = ["A1", "A2", "A3", "", "C7", "A1"]
NAMES = ["A1", "A2", "A3", "point_004", "C7", "A1_2"]  # by the documented rule


def _file(tmp_path, labels=LABELS, n=12):
    rng = np.random.default_rng(11)
    xyz = rng.uniform(-1500, 1500, (n, len(labels), 3))
    return ezc3d_write(tmp_path / "P02_sprint.c3d", labels, xyz), xyz


def _channel_metadata(path) -> dict[str, str]:
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    (ch,) = [c for c in summary.channels.values() if c.topic == "/markers"]
    return dict(ch.metadata)


def test_renamed_labels_in_summary_channel_metadata_and_inspect(tmp_path, capsys):
    f, xyz = _file(tmp_path)
    out = tmp_path / "t.mcap"
    res = ingest_trial(f, out)
    assert [(r.point, r.original, r.label) for r in res.renamed] == [
        (4, "", "point_004"), (6, "A1", "A1_2")]
    assert "P02_sprint.c3d: point 4: empty label, named 'point_004'" in res.notes
    assert "P02_sprint.c3d: point 6: label 'A1' repeats point 1, named 'A1_2'" in res.notes

    meta = _channel_metadata(out)
    assert json.loads(meta["labels"]) == NAMES
    assert json.loads(meta["original_labels"]) == {"point_004": "", "A1_2": "A1"}

    back = read_trial(out)
    assert back.markers.labels == tuple(NAMES)
    assert back.markers.original_labels == {"point_004": "", "A1_2": "A1"}
    np.testing.assert_array_equal(back.markers.positions, as_stored(xyz) * 1e-3)

    report = inspect_file(out)
    assert [(m.label, m.original_label) for m in report.markers] == [
        ("A1", None), ("A2", None), ("A3", None), ("point_004", ""), ("C7", None),
        ("A1_2", "A1")]
    text = format_report(report)
    assert "2 renamed at ingest" in text
    row = next(line for line in text.splitlines() if line.lstrip().startswith("A1_2"))
    assert row.rstrip().endswith("'A1'")
    assert main(["inspect", str(out), "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert js["markers"][3] == {"label": "point_004", "original_label": "",
                                "occluded_fraction": 0.0, "longest_gap_frames": 0}


def test_files_without_renamed_labels_have_no_extra_metadata(tmp_path):
    f, _ = _file(tmp_path, labels=["A", "B"])
    ingest_trial(f, tmp_path / "t.mcap")
    assert "original_labels" not in _channel_metadata(tmp_path / "t.mcap")
    assert read_trial(tmp_path / "t.mcap").markers.original_labels == {}


def test_mapping_names_generated_labels_and_is_told_about_repeats(tmp_path):
    f, _ = _file(tmp_path)
    m = tmp_path / "m.toml"
    m.write_text('[landmarks]\nc7 = "point_004"\nt12 = "C7"\n'
                 '[clusters.arm]\nmarkers = ["A1", "A2", "A3"]\nlandmarks = []\n'
                 '[clusters.other]\nmarkers = ["A1_2", "A2", "A3"]\nlandmarks = []\n')
    res = ingest_trial(f, tmp_path / "t.mcap", mapping=m)
    mm = MarkerMapping.from_dict(res.info.mapping)
    assert mm.label("c7") == "point_004"
    assert [c.markers for c in mm.clusters] == [("A1", "A2", "A3"), ("A1_2", "A2", "A3")]
    assert ("mapping label 'A1' is point 1 of P02_sprint.c3d, which repeats the label "
            "(point 6 is 'A1_2'; name those in the mapping to use them)") in res.notes


def test_many_renamed_labels_are_summarised(tmp_path):
    n = MAX_RENAMED_NOTES + 5
    f, _ = _file(tmp_path, labels=["A"] + [""] * n, n=3)
    res = ingest_trial(f, tmp_path / "t.mcap")
    assert len(res.renamed) == n
    listed = [x for x in res.notes if ": empty label, named" in x]
    assert len(listed) == MAX_RENAMED_NOTES
    assert f"P02_sprint.c3d: 5 more point(s) renamed ({n} in all; `ttpipe inspect` on the MCAP " \
           "lists them)" in res.notes
    assert len(read_trial(tmp_path / "t.mcap").markers.original_labels) == n


def test_command_reports_renamed_labels(tmp_path, capsys):
    f, _ = _file(tmp_path)
    assert main(["ingest", "--c3d", str(f), "--out", str(tmp_path / "t.mcap")]) == 0
    out = capsys.readouterr().out
    assert "note: P02_sprint.c3d: point 6: label 'A1' repeats point 1, named 'A1_2'" in out


@pytest.mark.parametrize(("cut", "says"), [
    (600, "channel POINT:"),  # inside the parameter section: names the parameter
    (-100, "inside frame 11 of 12 (10 complete;"),
])
def test_command_refuses_truncated_files_naming_where(tmp_path, capsys, cut, says):
    f, _ = _file(tmp_path)
    raw = f.read_bytes()
    data_at = (int.from_bytes(raw[16:18], "little") - 1) * 512
    assert len(raw) == data_at + 12 * 6 * 16  # no padding after the last frame
    f.write_bytes(raw[:cut])
    out = tmp_path / "t.mcap"
    assert main(["ingest", "--c3d", str(f), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{f}: " in err and says in err and "Traceback" not in err
    assert not out.exists()


def test_manifest_row_with_a_truncated_c3d_fails_alone(tmp_path):
    f, _ = _file(tmp_path)
    (tmp_path / "cut.c3d").write_bytes(f.read_bytes()[:-100])
    man = tmp_path / "trials.csv"
    man.write_text(f"c3d,trial\n{f.name},a\ncut.c3d,b\n")
    res = ingest_manifest(man, tmp_path / "out")
    assert [r.ok for r in res] == [True, False]
    assert "cut.c3d" in res[1].error and "inside frame 11 of 12 (10 complete;" in res[1].error
    assert res[0].renamed and not res[1].renamed
