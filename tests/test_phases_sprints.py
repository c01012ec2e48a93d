"""Real-session contacts on simulated sprints: sync taps before the sprint and a braking stop
after it change nothing of the pushes, the cycles or Table 2; offset removal from a baseline
recording, named in the config or carried by the trial.

Ground truth: the simulator's pushes and contacts (``SimulatedTrial.pushes``/``.contacts``)
and the same trial simulated without the contacts (every other draw is identical)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

import pipeline
from pipeline.config import Config
from pipeline.io import read_trial, write_trial
from pipeline.offsets import fit_offsets
from pipeline.report import table2, table2_markdown
from pipeline.simulate import simulate_baseline, simulate_cohort, simulate_trial
from pipeline.stages.phases import BASELINE_KEY, run
from tests.test_stage_phases import FRAME, true_clock_sync

TRIALS = [("P01", 1, "right", 0), ("P02", 2, "left", 1), ("P03", 3, "right", 2),
          ("P04", 4, "left", 3), ("P05", 1, "right", 4), ("P06", 2, "left", 5)]
CYCLE_COLUMNS = ["cycle", "phase", "kind", "start_s", "end_s", "peak_force_n", "included",
                 "excluded_reason"]


@pytest.mark.parametrize("trial", TRIALS, ids=[f"{p}-{s}" for p, s, _, _ in TRIALS])
def test_taps_and_stop_are_recognised_and_change_no_cycle(trial):
    participant, sprint, side, seed = trial
    bare = simulate_trial(participant, sprint, side, seed)
    full = simulate_trial(participant, sprint, side, seed, taps=2, stop=True)
    a = run(true_clock_sync(bare), side).cycles_table().to_pandas()
    b = run(true_clock_sync(full), side).cycles_table().to_pandas()
    # every simulated contact is found with its kind, within one marker frame
    contacts = b[b.phase == "contact"].reset_index(drop=True)
    truth = full.contacts
    assert contacts.kind.tolist() == [k for _, _, k in truth] == ["tap", "tap", "braking"]
    np.testing.assert_allclose(contacts.start_s, [s for s, _, _ in truth], atol=FRAME)
    np.testing.assert_allclose(contacts.end_s, [e for _, e, _ in truth], atol=FRAME)
    assert contacts.cycle.isna().all() and not contacts.included.any()
    # the pushes and recoveries: the same rows, numbers, boundaries and exclusions, apart
    # from where the incomplete last recovery ends (the stop instead of the recording's end)
    cyc = b[b.phase != "contact"].reset_index(drop=True).astype({"cycle": np.int32})
    assert len(cyc) == len(a) == 2 * len(bare.pushes)
    pd.testing.assert_frame_equal(cyc[CYCLE_COLUMNS].iloc[:-1], a[CYCLE_COLUMNS].iloc[:-1])
    assert cyc.start_s.iloc[-1] == a.start_s.iloc[-1] and not cyc.included.iloc[-1]
    assert cyc.end_s.iloc[-1] == contacts.start_s.iloc[-1]
    assert cyc.excluded_reason.iloc[-1].startswith("incomplete recovery: no push follows, it ends "
                                                   "at the braking contact")
    assert a.excluded_reason.iloc[-1] == "incomplete recovery: no push follows, it ends at the end of the recording"
    # numbering: push n of the table is the simulator's push n (the taps are not counted)
    np.testing.assert_allclose(cyc[cyc.phase == "push"].start_s, full.pushes[:, 0], atol=FRAME)


def _table2_of(out):
    cohort = pd.read_parquet(out / "cohort_stats")
    return cohort, table2(cohort)


@pytest.fixture(scope="module")
def two_cohorts(tmp_path_factory):
    """The same 2 x 2 cohort without and with taps and stops, through ``pipeline.run``."""
    root = tmp_path_factory.mktemp("cohorts")
    outs = {}
    for name, options in (("bare", {}), ("contacts", {"taps": 2, "stop": True})):
        simulate_cohort(root / name, participants=2, sprints=2, seed=5, **options)
        summary = pipeline.run([root / name], root / f"out_{name}", jobs=1)
        assert summary.exit_code == 0 and summary.ok == 4
        outs[name] = root / f"out_{name}"
    return outs


def test_table2_from_a_cohort_with_taps_equals_table2_without(two_cohorts):
    (ca, ta), (cb, tb) = _table2_of(two_cohorts["bare"]), _table2_of(two_cohorts["contacts"])
    assert table2_markdown(ta) == table2_markdown(tb)
    keys = ["phase", "angle", "method", "statistic"]
    ca, cb = ca.sort_values(keys).reset_index(drop=True), cb.sort_values(keys).reset_index(drop=True)
    pd.testing.assert_frame_equal(ca[keys + ["n_participants"]], cb[keys + ["n_participants"]])
    # the sync stage sees the stop's deceleration (the chair markers move differently after
    # it), so the clock offsets differ by tens of microseconds; no frame changes phase
    np.testing.assert_allclose(cb.mean_deg, ca.mean_deg, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cb.sd_deg, ca.sd_deg, rtol=0, atol=1e-9)
    pa_, pb = (pd.read_parquet(two_cohorts[k] / "phase_stats") for k in ("bare", "contacts"))
    k = ["participant", "sprint", "cycle", "phase", "method", "angle"]
    pa_, pb = pa_.sort_values(k).reset_index(drop=True), pb.sort_values(k).reset_index(drop=True)
    pd.testing.assert_frame_equal(pa_[k + ["n_frames", "included"]], pb[k + ["n_frames", "included"]])
    # the cycles: the contacts added, every push and recovery as before
    ya, yb = (pd.read_parquet(two_cohorts[k] / "cycles") for k in ("bare", "contacts"))
    assert (ya.kind != "contact").all() and set(ya.kind) == {"push", "recovery"}
    assert yb[yb.phase == "contact"].kind.value_counts().to_dict() == {"tap": 8, "braking": 4}
    ks = ["participant", "sprint", "cycle", "phase"]
    yb = yb[yb.phase != "contact"].astype({"cycle": ya.cycle.dtype}).sort_values(ks).reset_index(drop=True)
    ya = ya.sort_values(ks).reset_index(drop=True)
    pd.testing.assert_frame_equal(ya[ks + ["kind", "included"]], yb[ks + ["kind", "included"]])
    np.testing.assert_allclose(yb.start_s, ya.start_s, rtol=0, atol=2e-4)


def test_query_counts_pushes_not_contacts(two_cohorts):
    from pipeline.query import query

    out = two_cohorts["contacts"]
    got = query(out, "SELECT kind, count(*) AS n FROM cycles GROUP BY kind ORDER BY kind").to_pydict()
    counts = dict(zip(got["kind"], got["n"], strict=True))
    assert counts["tap"] == 8 and counts["braking"] == 4 and counts["push"] == counts["recovery"]
    pushes = query(out, "SELECT count(*) AS n FROM cycles WHERE phase = 'push'").to_pydict()["n"][0]
    assert pushes == counts["push"] == int((pd.read_parquet(two_cohorts["bare"] / "cycles").phase == "push").sum())


# ---- offset_removal = "baseline" -------------------------------------------------------------

OFFSET_N = 8.0  # offsets above the 5 N start threshold: without removal the pushes merge


def _write_csv(path, wheel):
    """A SmartWheel export (';'-separated, the columns of Kinetics Toolkit's files)."""
    n = wheel.n_samples
    ticks = np.rint(wheel.angle_rad / (2 * np.pi) * 4096).astype(np.int64)
    cols = np.zeros((n, 25))
    cols[:, 0] = cols[:, 1] = np.arange(1, n + 1)
    cols[:, 2] = ticks
    cols[:, 3] = np.degrees(wheel.angle_rad) % 360.0
    cols[:, 6:12] = cols[:, 12:18] = wheel.channels
    cols[:, 18:21], cols[:, 21:24] = wheel.forces, wheel.moments
    cols[:, 24] = wheel.total_force
    np.savetxt(path, cols, delimiter=";", fmt="%.10g")


@pytest.fixture(scope="module")
def offset_trials(tmp_path_factory):
    """A trial with 8 N offsets, written without and with its baseline in the metadata, and
    its baseline recording as a SmartWheel CSV."""
    root = tmp_path_factory.mktemp("baseline")
    sim = simulate_trial("P07", 1, "right", 12, force_offset_n=OFFSET_N)
    base = simulate_baseline("P07", 1, 12, force_offset_n=OFFSET_N)
    model = fit_offsets(base.angle_rad, np.concatenate([base.forces, base.moments], axis=1))
    (root / "plain").mkdir()
    (root / "own").mkdir()
    write_trial(root / "plain" / "P07_sprint1.mcap", sim.trial)
    info = dataclasses.replace(sim.trial.info, extra={
        **sim.trial.info.extra, BASELINE_KEY.format(side="right"): model.to_json(source="sim")})
    write_trial(root / "own" / "P07_sprint1.mcap", dataclasses.replace(sim.trial, info=info))
    _write_csv(root / "baseline.csv", base)
    return root, sim


def _pushes(out):
    c = pd.read_parquet(out / "cycles")
    return c[c.phase == "push"].sort_values("start_s")


@pytest.mark.parametrize("where", ["config", "trial"])
def test_baseline_offset_removal_through_the_pipeline(offset_trials, where):
    root, sim = offset_trials
    cfg = {"phases": {"offset_removal": "baseline"}}
    if where == "config":
        cfg["phases"]["baseline"] = str(root / "baseline.csv")
    src = root / ("plain" if where == "config" else "own")
    summary = pipeline.run([src], root / f"out_{where}", Config.from_mapping(cfg), jobs=1)
    assert summary.exit_code == 0, summary
    p = _pushes(root / f"out_{where}")
    truth = sim.pushes
    assert len(p) == len(truth)
    err = np.abs(np.concatenate([p.start_s - truth[:, 0], p.end_s - truth[:, 1]]))
    assert np.mean(err <= FRAME) >= 0.95 and err.max() <= 2 * FRAME


def test_without_removal_the_offsets_spoil_the_pushes(offset_trials):
    root, sim = offset_trials
    assert pipeline.run([root / "plain"], root / "out_none", jobs=1).exit_code == 0
    p = _pushes(root / "out_none")
    truth = sim.pushes
    assert len(p) != len(truth) or np.abs(p.end_s.to_numpy() - truth[:, 1]).max() > 2 * FRAME


def test_the_baseline_file_content_is_part_of_the_cache_key(offset_trials, tmp_path):
    root, _ = offset_trials
    copy = tmp_path / "b.csv"
    copy.write_bytes((root / "baseline.csv").read_bytes())
    cfg = Config.from_mapping({"phases": {"offset_removal": "baseline", "baseline": str(copy)}})
    out = tmp_path / "out"
    assert pipeline.run([root / "plain"], out, cfg, jobs=1).exit_code == 0
    again = pipeline.run([root / "plain"], out, cfg, jobs=1)
    assert again.unchanged == 1
    # the same path, other content: the phases (and what follows) are recomputed
    text = copy.read_text().splitlines()
    copy.write_text("\n".join(text[: len(text) // 2]) + "\n")
    changed = pipeline.run([root / "plain"], out, cfg, jobs=1)
    stages = {r.stage: r.status for o in changed.outcomes for r in o.records}
    assert changed.unchanged == 0 and stages["phases"] == "miss" and stages["sync"] == "hit"
    # a baseline that cannot be read is a configuration error
    bad = Config.from_mapping({"phases": {"offset_removal": "baseline", "baseline": str(tmp_path / "x")}})
    from pipeline.errors import ConfigError

    with pytest.raises(ConfigError, match="phases.baseline"):
        pipeline.run([root / "plain"], tmp_path / "out2", bad, jobs=1)


def test_a_trial_without_any_baseline_keeps_its_angles(offset_trials, tmp_path):
    root, _ = offset_trials
    cfg = Config.from_mapping({"phases": {"offset_removal": "baseline"}})
    summary = pipeline.run([root / "plain"], tmp_path / "out", cfg, jobs=1)
    assert summary.exit_code == 0
    notes = [n for o in summary.outcomes for n in o.notes]
    assert any("no baseline recording for the right SmartWheel" in n for n in notes)
    assert len(pd.read_parquet(tmp_path / "out" / "angles")) > 0
    stored = json.loads(read_trial(root / "own" / "P07_sprint1.mcap").info.extra["smartwheel_baseline_right"])
    assert stored["source"] == "sim" and len(stored["coefficients"]) == 3
