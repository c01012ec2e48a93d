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
    assert p.peak_force_n[0] == pytest.approx(171.5, abs=0.1)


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
