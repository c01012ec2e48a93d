"""The qc stage wired into ``ttpipe run``: the angles' ``qc_ok``, the ``qc`` table, failing
trials (kept, flagged, left out of the statistics, exit code 1), ``on_fail = "keep"``, and
trials whose mapping cannot give shoulder angles (partial, not failed).

Expected values come from the construction of each case: a label moved onto another marker
for known frames (exactly those frames must be rejected and must not reach the statistics;
the statistics of the clean trial with those frames removed by hand are the reference), the
racing trial mapped as its labels read (examples/README.md: the rear wheelchair markers are
labelled the other way round), and a mapping without the humerus landmarks.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pytest

import pipeline
from pipeline.config import Config
from pipeline.io import read_trial, write_trial
from pipeline.mapping import MarkerMapping
from pipeline.stages import stats

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures" / "sim"
EXAMPLES = ROOT / "examples"
RIGHT = FIXTURES / "P01" / "P01_sprint1.mcap"


def table(out: Path, name: str):
    return ds.dataset(out / name, format="parquet", partitioning="hive").to_table()


def status_of(summary, source: Path) -> str:
    return next(o.status for o in summary.outcomes if Path(o.source) == source.resolve())


@pytest.fixture(scope="module")
def jumping(tmp_path_factory):
    """P01's right sprint, and a copy whose lateral epicondyle label jumps onto the ulnar
    styloid's marker for frames 200-209 (every other frame as recorded)."""
    d = tmp_path_factory.mktemp("jump")
    clean = d / "clean" / "P01_sprint1.mcap"
    clean.parent.mkdir()
    shutil.copy(RIGHT, clean)
    trial = read_trial(RIGHT)
    labels = trial.markers.labels
    le, us = labels.index("LateralEpicondyleR"), labels.index("UlnarStyloidR")
    pos = trial.markers.positions.copy()
    bad = np.arange(200, 210)
    visible = np.isfinite(pos[bad, us]).all(axis=1)
    bad = bad[visible]
    pos[bad, le] = pos[bad, us]
    from dataclasses import replace

    jumped = d / "jumped" / "P01_sprint1.mcap"
    jumped.parent.mkdir()
    write_trial(jumped, replace(trial, markers=replace(trial.markers, positions=pos)))
    return clean, jumped, trial.markers.frame[bad]


def test_a_jumping_label_rejects_exactly_its_frames_and_they_leave_the_statistics(jumping, tmp_path):
    clean, jumped, bad_frames = jumping
    s_clean = pipeline.run([clean], tmp_path / "clean", jobs=1)
    s_jump = pipeline.run([jumped], tmp_path / "jumped", jobs=1)
    assert s_clean.exit_code == 0 and s_jump.exit_code == 0, s_jump.format()  # a warning only
    a_clean, a_jump = table(tmp_path / "clean", "angles"), table(tmp_path / "jumped", "angles")
    assert pc.all(a_clean["qc_ok"]).as_py()
    rejected = a_jump.filter(pc.invert(a_jump["qc_ok"]))
    assert sorted(set(rejected["frame"].to_pylist())) == sorted(bad_frames.tolist())
    qc_rows = table(tmp_path / "jumped", "qc").to_pylist()
    warned = [r for r in qc_rows if r["status"] == "warn"]
    assert warned and all(r["first_frame"] == int(bad_frames[0]) for r in warned), warned
    assert any("LateralEpicondyleR" in r["labels"] for r in warned)
    # the statistics: those of the jumped trial's angles with the rejected frames removed by
    # hand (the angles on the other frames are the clean trial's, up to the cluster fits
    # that the jump does not reach)
    labelled = a_jump.drop_columns(["participant", "session", "trial", "sprint", "side"])
    kept = labelled.filter(labelled["qc_ok"])
    cycles = table(tmp_path / "jumped", "cycles")
    expected = stats.phase_stats(kept, cycles).to_pandas().set_index(["cycle", "phase", "method", "angle"])
    got = table(tmp_path / "jumped", "phase_stats").to_pandas().set_index(["cycle", "phase", "method", "angle"])
    for col in ("min_deg", "mean_deg", "max_deg", "n_frames"):
        np.testing.assert_allclose(got.loc[expected.index, col], expected[col], rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def swapped_pair(tmp_path_factory):
    """P01's right sprint as recorded, and the same recording as another trial whose mapping
    exchanges C7 and T12 (the trunk upside down: orientation.up must fail)."""
    d = tmp_path_factory.mktemp("swap") / "inputs"
    d.mkdir()
    good = d / "good.mcap"
    shutil.copy(RIGHT, good)
    trial = read_trial(RIGHT)
    m = dict(trial.info.mapping)
    lm = dict(m["landmarks"])
    lm["c7"], lm["t12"] = lm["t12"], lm["c7"]
    m["landmarks"] = lm
    bad = d / "swapped.mcap"
    write_trial(bad, trial.with_info(mapping=m, trial=trial.info.trial + "-swapped"))
    return good, bad


def test_a_failing_trial_keeps_its_rows_is_flagged_and_leaves_the_statistics(swapped_pair, tmp_path):
    good, bad = swapped_pair
    out = tmp_path / "out"
    summary = pipeline.run([good, bad], out, jobs=1)
    assert summary.exit_code == 1
    assert status_of(summary, good) == "ok" and status_of(summary, bad) == "failed"
    failure = dict(summary.failures)[str(bad.resolve())]
    assert failure.startswith("qc: ") and "orientation.up" in failure and "swap" in failure
    bad_trial = read_trial(bad).info.trial
    # its rows are kept: angles (with qc_ok), qc, cycles, phase_stats
    angles = table(out, "angles")
    assert bad_trial in set(angles["trial"].to_pylist())
    qc_tab = table(out, "qc")
    qc_rows = qc_tab.filter(pc.equal(qc_tab["trial"], bad_trial)).to_pylist()
    assert {r["check"] for r in qc_rows if r["status"] == "fail"} >= {"orientation.up"}
    # every phase of the failing trial is excluded, with the qc as reason
    cycles = table(out, "cycles").to_pandas()
    rows = cycles[(cycles.trial == bad_trial) & cycles.phase.isin(["push", "recovery"])]
    assert len(rows) and not rows.included.any()
    assert rows.excluded_reason.str.contains("qc: trial failed").all()
    # the participant and cohort statistics are those of the good trial alone
    alone = pipeline.run([good], tmp_path / "alone", jobs=1)
    assert alone.exit_code == 0
    for name, keys in (("participant_stats", ["phase", "method", "angle", "statistic"]),
                       ("cohort_stats", ["phase", "angle", "method", "statistic"])):
        got = table(out, name).to_pandas().sort_values(keys)
        ref = table(tmp_path / "alone", name).to_pandas().sort_values(keys)
        col = "value_deg" if name == "participant_stats" else "mean_deg"
        np.testing.assert_array_equal(got[col].to_numpy(), ref[col].to_numpy())
    # the manifest says why, and an unchanged re-run still fails it
    runs = table(out, "runs").to_pandas()
    mine = runs[runs.source == str(bad.resolve())]
    assert set(mine.trial_status) == {"failed"} and mine.reason.str.startswith("qc: ").any()
    again = pipeline.run([good, bad], out, jobs=1)
    assert again.exit_code == 1 and status_of(again, bad) == "failed"
    assert dict(again.failures)[str(bad.resolve())] == failure


def test_on_fail_keep_keeps_the_failing_trial_in_the_statistics(swapped_pair, tmp_path):
    good, bad = swapped_pair
    config = Config.from_mapping({"qc": {"on_fail": "keep"}})
    summary = pipeline.run([good, bad], tmp_path / "out", config, jobs=1)
    assert summary.exit_code == 1 and status_of(summary, bad) == "failed"
    cycles = table(tmp_path / "out", "cycles").to_pandas()
    rows = cycles[cycles.trial == read_trial(bad).info.trial]
    assert rows.included.any()
    assert not rows.excluded_reason.fillna("").str.contains("qc: trial failed").any()
    assert pipeline.run([good], tmp_path / "alone", jobs=1).exit_code == 0
    keys = ["phase", "method", "angle", "statistic"]
    got = table(tmp_path / "out", "participant_stats").to_pandas().sort_values(keys)
    ref = table(tmp_path / "alone", "participant_stats").to_pandas().sort_values(keys)
    assert (got.n_cycles.to_numpy() > ref.n_cycles.to_numpy()).all()  # the failing trial counts


@pytest.fixture(scope="module")
def racing(shared_data, tmp_path_factory):
    """The racing trial ingested with the example mapping, and with the rear wheelchair
    markers mapped as their labels read."""
    from pipeline.ingest import ingest_trial

    d = tmp_path_factory.mktemp("racing_run") / "inputs"
    d.mkdir()
    good = d / "good.mcap"
    ingest_trial(shared_data / "kinematics_racing_full.c3d", good, mapping=EXAMPLES / "racing_full.toml",
                 participant="R01", trial="good")
    mapping = MarkerMapping.from_toml(EXAMPLES / "racing_full.toml").to_dict()
    mapping["landmarks"]["wheelchair_rear_right"] = "WheelchairRearR"  # as the labels read
    mapping["landmarks"]["wheelchair_rear_left"] = "WheelchairRearL"
    swapped = d / "swapped.mcap"
    write_trial(swapped, read_trial(good).with_info(mapping=mapping, trial="swapped"))
    return good, swapped


@pytest.mark.realdata
def test_racing_mapped_as_labelled_fails_the_run_naming_the_swap(racing, tmp_path):
    good, swapped = racing
    summary = pipeline.run([good, swapped], tmp_path / "out", jobs=1)
    assert summary.exit_code == 1
    assert status_of(summary, good) == "ok" and status_of(summary, swapped) == "failed"
    failure = dict(summary.failures)[str(swapped.resolve())]
    assert "swap WheelchairRearR and WheelchairRearL in the mapping" in failure
    qc_tab = table(tmp_path / "out", "qc")
    fail = {r["check"]: r for r in qc_tab.filter(pc.equal(qc_tab["trial"], "swapped")).to_pylist()
            if r["status"] == "fail"}
    assert set(fail["bilateral.wheelchair_rear"]["labels"]) == {"WheelchairRearR", "WheelchairRearL"}
    good_rows = qc_tab.filter(pc.equal(qc_tab["trial"], "good"))
    assert "fail" not in set(good_rows["status"].to_pylist())
    assert set(table(tmp_path / "out", "angles")["trial"].to_pylist()) == {"good", "swapped"}


def test_a_mapping_without_the_humerus_gives_a_partial_trial(tmp_path):
    """No epicondyles nor ulnar styloid in the mapping: no angles, but sync, cycles (the
    pushes from the SmartWheel, excluded for their missing angles) and qc; the note lists
    what the angles would need."""
    trial = read_trial(RIGHT)
    m = dict(trial.info.mapping)
    drop = {"lateral_epicondyle", "medial_epicondyle", "ulnar_styloid"}
    m["landmarks"] = {k: v for k, v in m["landmarks"].items() if k not in drop}
    m["clusters"] = {k: {**v, "landmarks": [x for x in v["landmarks"] if x not in drop]}
                     for k, v in m.get("clusters", {}).items()}
    src = tmp_path / "in" / "noarm.mcap"
    src.parent.mkdir()
    write_trial(src, trial.with_info(mapping=m))
    out = tmp_path / "out"
    summary = pipeline.run([src], out, jobs=1, tables=["landmarks"])
    assert summary.exit_code == 0
    o = summary.outcomes[0]
    assert o.status == "partial"
    note = next(n for n in o.notes if n.startswith("no shoulder angles"))
    for lm in drop:
        assert lm in note
    assert "PARTIAL" in summary.format() and "no shoulder angles" in summary.format()
    for name in ("angles", "phase_stats", "profiles"):
        assert table(out, name).num_rows == 0, name
    for name in ("sync", "cycles", "qc", "landmarks"):
        assert table(out, name).num_rows > 0, name
    cycles = table(out, "cycles").to_pandas()
    pushes = cycles[cycles.phase == "push"]
    full = pipeline.run([RIGHT], tmp_path / "full", jobs=1)
    assert full.exit_code == 0
    ref = table(tmp_path / "full", "cycles").to_pandas()
    # the same pushes as with the full mapping (they come from the SmartWheel alone)
    np.testing.assert_array_equal(pushes.start_s.to_numpy(), ref[ref.phase == "push"].start_s.to_numpy())
    assert not cycles.included.any()
    runs = table(out, "runs").to_pandas()
    assert set(runs.trial_status) == {"partial"} and "failed" not in set(runs.status)
    # nothing was a failure: a re-run is unchanged and still partial-free of errors
    again = pipeline.run([src], out, jobs=1)
    assert again.exit_code == 0 and again.failed == 0


def test_the_report_lists_the_failing_checks_and_the_trials_left_out(swapped_pair, tmp_path):
    from pipeline.report import write_report

    good, bad = swapped_pair
    out = tmp_path / "out"
    assert pipeline.run([good, bad], out, jobs=1).exit_code == 1
    written = write_report(out, log=None)
    text = written["qc.md"].read_text(encoding="utf-8")
    qc_tab = table(out, "qc").to_pandas()
    bad_trial = read_trial(bad).info.trial
    failing = qc_tab[(qc_tab.trial == bad_trial) & (qc_tab.status == "fail")]
    assert len(failing)
    # the cohort line: the good trial in, the failing one out with its checks named
    assert f"1 of 2 trials in the statistics; left out: 1 (qc: {', '.join(sorted(failing.check))})" in text
    for r in failing.itertuples():
        assert f"| {r.check} | {r.message} | {r.suggestion} |" in text
    assert "Plausibility checks" in written["report.html"].read_text(encoding="utf-8")


@pytest.mark.realdata
def test_ingest_prints_the_checks_of_the_trial_it_wrote(shared_data, tmp_path, capsys):
    from pipeline.cli import main

    text = (EXAMPLES / "racing_full.toml").read_text(encoding="utf-8")
    as_read = (text.replace('wheelchair_rear_right = "WheelchairRearL"', "RIGHT")
               .replace('wheelchair_rear_left = "WheelchairRearR"', "LEFT")
               .replace("RIGHT", 'wheelchair_rear_right = "WheelchairRearR"')
               .replace("LEFT", 'wheelchair_rear_left = "WheelchairRearL"'))
    assert as_read != text
    mapping = tmp_path / "as_read.toml"
    mapping.write_text(as_read, encoding="utf-8")
    for toml, verdict in ((EXAMPLES / "racing_full.toml", "PASS"), (mapping, "FAIL")):
        capsys.readouterr()
        assert main(["ingest", "--c3d", str(shared_data / "kinematics_racing_full.c3d"), "--mapping",
                     str(toml), "--out", str(tmp_path / f"{verdict}.mcap")]) == 0
        printed = capsys.readouterr().out
        assert f"checks: {tmp_path / f'{verdict}.mcap'}: {verdict} (" in printed
    assert "suggestion: swap WheelchairRearR and WheelchairRearL in the mapping" in printed
