"""Push detection on the real SmartWheel exports of ../shared/data/kineticstoolkit.

The expected pushes are established independently of :mod:`pipeline.stages.phases`:

- a plain per-sample threshold loop written here (same published thresholds: start above 5 N,
  end below 2 N, phases of at least 0.1 s, peak at least 25 N), at whole-sample resolution;
- ``scipy.signal.find_peaks`` on |F|: every clear force peak lies in a push and vice versa;
- facts read off the signal by eye (README of the data and a plot): the wheel is still until
  about 9.7 s, the 13.6 N transient at 3.16-3.20 s is not a push; 12 propulsive pushes from
  9.71 s to 25.95 s, then 2 braking ones (negative Mz) at 26.7-28.1 s and 30.4-31.1 s:
  14 contacts, 12 pushes and 2 braking contacts.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.signal import find_peaks

from pipeline.offsets import fit_offsets
from pipeline.stages.phases import PhaseParams, build_phases, detect_pushes

pytestmark = pytest.mark.realdata

FS = 240.0


def _load(path, sep):
    d = np.genfromtxt(path, delimiter=sep)[:, :24]  # the offsets exports end with a comma
    t = np.arange(d.shape[0]) / FS
    return t, d[:, 18:21], d[:, 21:24], np.radians(d[:, 3])


@pytest.fixture(scope="module")
def propulsion(shared_data):
    return _load(shared_data / "pushrimkinetics_propulsion.csv", ";")


def reference_loop(total, fs=FS, start=5.0, end=2.0, min_s=0.1, min_peak=25.0):
    """Sample-resolution pushes [i0, i1) from a plain loop (independent of the stage)."""
    raw = []
    on = False
    for i, f in enumerate(total):
        if not on and f > start:
            on, i0 = True, i
        elif on and f < end:
            on = False
            raw.append([i0, i])
    merged = []
    for seg in raw:
        if merged and (seg[0] - merged[-1][1]) / fs < min_s:
            merged[-1][1] = seg[1]
        else:
            merged.append(list(seg))
    return [(a, b) for a, b in merged
            if (b - a) / fs >= min_s and max(total[a:b]) >= min_peak]


def test_push_count_and_boundaries_match_an_independent_loop(propulsion):
    t, forces, moments, _ = propulsion
    total = np.sqrt((forces**2).sum(axis=1))
    ref = reference_loop(total.tolist())
    p = detect_pushes(t, forces, moments)
    assert len(ref) == len(p) == 14
    i0 = np.array([a for a, _ in ref])
    i1 = np.array([b for _, b in ref])
    # the stage interpolates the crossing between the sample before and the first sample
    # past the threshold: within one wheel sample of the loop's, never after it
    assert np.all((p.start_s <= t[i0] + 1e-12) & (p.start_s >= t[i0] - 1 / FS))
    assert np.all((p.end_s <= t[i1] + 1e-12) & (p.end_s >= t[i1] - 1 / FS))


def test_pushes_match_what_the_signal_shows(propulsion):
    t, forces, moments, _ = propulsion
    p = detect_pushes(t, forces, moments)
    assert p.start_s[0] == pytest.approx(9.71, abs=0.01)  # the wheel is still before
    assert not ((p.start_s < 3.3) & (p.end_s > 3.1)).any()  # the 13.6 N transient
    assert p.braking.tolist() == [False] * 12 + [True, True]
    assert p.kind.tolist() == ["push"] * 12 + ["braking"] * 2
    np.testing.assert_allclose(p.start_s[-2:], [26.73, 30.41], atol=0.01)
    np.testing.assert_allclose(p.end_s[-2:], [28.06, 31.07], atol=0.01)
    assert p.end_s[11] == pytest.approx(25.95, abs=0.01)
    durations = p.end_s[:12] - p.start_s[:12]
    assert durations[1:].min() > 0.45 and durations[1:].max() < 0.7  # after the first push
    # the first push's peak: the largest |F| of the recording's samples inside it
    total = np.sqrt((forces**2).sum(axis=1))
    inside = (t >= p.start_s[0]) & (t <= p.end_s[0])
    assert p.peak_force_n[0] == pytest.approx(total[inside].max(), rel=1e-12)


def test_force_peaks_and_pushes_coincide(propulsion):
    t, forces, moments, _ = propulsion
    total = np.sqrt((forces**2).sum(axis=1))
    p = detect_pushes(t, forces, moments)
    peaks, _ = find_peaks(total, height=25.0, prominence=20.0)
    inside = ((t[peaks][:, None] >= p.start_s) & (t[peaks][:, None] < p.end_s)).any(axis=1)
    assert inside.all()  # no clear force peak outside a push
    per_push = ((t[peaks][None, :] >= p.start_s[:, None]) & (t[peaks][None, :] < p.end_s[:, None])).sum(axis=1)
    assert (per_push >= 1).all()  # no push without a clear peak


def test_cycles_on_a_120_hz_marker_clock(propulsion):
    t, forces, moments, _ = propulsion
    mt = np.arange(0.0, t[-1], 1 / 120)
    ph = build_phases(detect_pushes(t, forces, moments), mt, "left")
    ct = ph.cycles_table().to_pandas()
    assert (ct.phase == "push").sum() == 12 and (ct.phase == "recovery").sum() == 12
    assert ct[ct.phase == "contact"].kind.tolist() == ["braking", "braking"]
    assert ct[ct.phase == "contact"].cycle.isna().all()
    inc = ct[ct.included]
    # pushes 1-2 transitional; the recovery after push 12 ends in the braking stop at
    # 26.73 s: incomplete; the two braking contacts are not pushes
    assert sorted(set(inc.cycle)) == list(range(3, 13))
    assert len(inc) == 10 + 9  # 10 pushes and 9 complete recoveries
    rec12 = ct[(ct.cycle == 12) & (ct.phase == "recovery")].iloc[0]
    assert rec12.end_s == pytest.approx(26.73, abs=0.01)
    assert rec12.excluded_reason.startswith("incomplete recovery: no push follows, it ends at "
                                            "the braking contact at 26.7")


def test_offset_removal_on_recoveries_matches_the_baseline_recording(shared_data):
    t, forces, moments, theta = _load(shared_data / "pushrimkinetics_offsets_propulsion.csv", ",")
    tb, fb, mb, thb = _load(shared_data / "pushrimkinetics_offsets_baseline.csv", ",")
    baseline = fit_offsets(thb, np.concatenate([fb, mb], axis=1))
    # the baseline (nobody touches the rim) is explained by the sinusoid: |F| 15 N -> ~3 N
    resid = baseline.remove(thb, np.concatenate([fb, mb], axis=1))
    assert np.sqrt((fb**2).sum(axis=1)).max() > 15.0
    assert np.sqrt((resid[:, :3] ** 2).sum(axis=1)).max() < 3.5
    pb = detect_pushes(t, forces, moments, PhaseParams(offset_removal="baseline"),
                       angle_rad=theta, baseline=baseline)
    pr = detect_pushes(t, forces, moments, PhaseParams(offset_removal="recovery"),
                       angle_rad=theta)
    assert len(pb) == len(pr) == 26
    err = np.abs(np.concatenate([pr.start_s - pb.start_s, pr.end_s - pb.end_s]))
    assert err.max() < 0.02 and np.mean(err <= 1 / 120) >= 0.95
    np.testing.assert_allclose(pr.offsets.coefficients[:, :3], baseline.coefficients[:, :3],
                               atol=0.5)
    # without offset removal the ~9 N offsets merge pushes: the count is wrong
    assert len(detect_pushes(t, forces, moments)) < 20


def test_offsets_recordings_keep_their_pushes_now_with_kinds(shared_data):
    t, forces, moments, theta = _load(shared_data / "pushrimkinetics_offsets_propulsion.csv", ",")
    tb, fb, mb, thb = _load(shared_data / "pushrimkinetics_offsets_baseline.csv", ",")
    baseline = fit_offsets(thb, np.concatenate([fb, mb], axis=1))
    for p in (detect_pushes(t, forces, moments, PhaseParams(offset_removal="recovery"), angle_rad=theta),
              detect_pushes(t, forces, moments, PhaseParams(offset_removal="baseline"),
                            angle_rad=theta, baseline=baseline)):
        assert p.kind.tolist() == ["push"] * 26
        # the weakest, the last one (0.33 s, 27 N), keeps a mean Mz well above 1 N m
        assert p.mean_mz_nm.min() > 1.5
    # nothing on the baseline recording itself (wheel turned by hand) is a contact once its
    # offsets are removed
    assert len(detect_pushes(tb, fb, mb, PhaseParams(offset_removal="baseline"), angle_rad=thb,
                             baseline=baseline)) == 0


def _csv_model(path):
    """Offset model fitted here on the CSV's own columns (angle from the encoder count,
    column 2, 4096 per revolution), by numpy least squares."""
    d = np.genfromtxt(path, delimiter=",")[:, :24]
    theta = d[:, 2] * 2 * np.pi / 4096
    a = np.column_stack([np.ones_like(theta), np.sin(theta), np.cos(theta)])
    coef, *_ = np.linalg.lstsq(a, d[:, 18:24], rcond=None)
    return theta, d[:, 18:24], coef


def test_read_baseline_fits_the_recording_and_removes_its_offsets(shared_data):
    import hashlib

    from pipeline.stages.phases import baseline_digest, read_baseline

    path = shared_data / "pushrimkinetics_offsets_baseline.csv"
    digest, model = read_baseline(path, "left")
    assert digest == hashlib.sha256(path.read_bytes()).hexdigest()
    assert baseline_digest(PhaseParams(offset_removal="baseline", baseline=str(path))) == digest
    theta, values, coef = _csv_model(path)
    np.testing.assert_allclose(model.coefficients, coef, rtol=1e-9, atol=1e-9)
    # offsets removed, |F| during the hand-turned rotation goes from 9 N (median; 15 N at
    # most, above the 5 N start threshold) to the noise: ~1 N, below the start threshold
    raw = np.sqrt((values[:, :3] ** 2).sum(axis=1))
    res = model.remove(theta, values)
    clean = np.sqrt((res[:, :3] ** 2).sum(axis=1))
    assert raw.max() > 15.0 and np.median(raw) > 8.0
    assert clean.max() < 3.5 and np.median(clean) < np.median(raw) / 7
    assert np.percentile(clean, 99) < 2.5


def test_ingest_stores_the_trials_baseline_and_the_stage_uses_it(shared_data, tmp_path):
    from types import SimpleNamespace

    from pipeline.ingest import ingest_manifest
    from pipeline.io import read_trial
    from pipeline.offsets import OffsetModel
    from pipeline.stages.phases import read_baseline, run, trial_baseline
    from tests.test_ingest import _trial_files

    c3d, _ = _trial_files(tmp_path)
    man = tmp_path / "trials.csv"
    rel = "../" * len(tmp_path.parts)  # shared data by a path relative to the manifest
    prop = f"{rel}{str(shared_data / 'pushrimkinetics_offsets_propulsion.csv').lstrip('/')}"
    base = f"{rel}{str(shared_data / 'pushrimkinetics_offsets_baseline.csv').lstrip('/')}"
    man.write_text("c3d,smartwheel_right,smartwheel_right_baseline,participant,trial\n"
                   f"{c3d.name},{prop},{base},P1,a\n"
                   f"{c3d.name},,{base},P2,b\n")
    res = ingest_manifest(man, tmp_path / "out")
    assert res[0].ok, res[0].error
    assert not res[1].ok and "smartwheel_right_baseline" in res[1].error
    assert any("baseline pushrimkinetics_offsets_baseline.csv: offsets fitted on 6562 samples"
               in n for n in res[0].notes)
    trial = read_trial(res[0].path)
    record = json.loads(trial.info.extra["smartwheel_baseline_right"])
    path = shared_data / "pushrimkinetics_offsets_baseline.csv"
    digest, model = read_baseline(path, "right")
    assert record["sha256"] == digest
    assert record["source"] == "pushrimkinetics_offsets_baseline.csv (csv-comma)"
    stored = trial_baseline(trial.info.extra, "right", PhaseParams(offset_removal="baseline"))
    np.testing.assert_array_equal(stored.coefficients, model.coefficients)
    assert isinstance(stored, OffsetModel) and stored.n_samples == 6562
    # the stage with the trial's baseline finds the 26 pushes that the recovery fit finds
    w = trial.wheels["right"]
    t = w.device_time_ns / 1e9
    sync = SimpleNamespace(marker_time_s=np.arange(0.0, t[-1], 1 / 120), wheels={
        "right": SimpleNamespace(side="right", time_s=t, forces=w.forces, moments=w.moments,
                                 angle_rad=w.angle_rad)})
    pb = run(sync, "right", params=PhaseParams(offset_removal="baseline"), baseline=stored)
    pr = run(sync, "right", params=PhaseParams(offset_removal="recovery"))
    assert pb.n_pushes == pr.n_pushes == 26
    push = np.array(pb.phase) == "push"
    assert np.abs(pb.start_s[push] - pr.start_s[push]).max() < 0.02
