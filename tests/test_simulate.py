"""The sprint simulator against independent facts (geometry, SciPy, physics, the spec)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.cli import main
from pipeline.errors import ConfigError
from pipeline.simulate import (
    SMARTWHEEL_CALIBRATION,
    read_truth,
    simulate_cohort,
    simulate_trial,
    truth_path,
)

LANDMARKS = ("c7", "t12", "acromion", "glenohumeral", "lateral_epicondyle",
             "medial_epicondyle", "ulnar_styloid", "wheel_centre_left", "wheel_centre_right")


def _clean(participant="P01", sprint=1, side="right", seed=0, **kw):
    return simulate_trial(participant, sprint, side, seed, noise=False, occlusion=False, **kw)


def _lm(truth, name):
    return np.stack([truth[f"{name}_{a}"].to_numpy() for a in "xyz"], axis=1)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _col(truth, name):
    return truth[name].to_numpy(zero_copy_only=False)


@pytest.fixture(scope="module")
def right():
    return _clean("P04", 3, "right", seed=11)


@pytest.fixture(scope="module")
def noisy():
    return simulate_trial("P02", 1, "right", 5)


def _trunk(truth):
    """The paper's trunk frame rebuilt from C7, T12 and the wheel centres (numpy only)."""
    y = _unit(_lm(truth, "c7") - _lm(truth, "t12"))
    ml = _unit(_lm(truth, "wheel_centre_right") - _lm(truth, "wheel_centre_left"))
    x = _unit(np.cross(y, ml))
    x *= np.sign(x[:, :1])  # pointing forward: the sprint goes along lab +x
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=2)


def _humerus(truth, gh):
    """ISB humerus frame (Wu et al. 2005, option with the forearm), numpy only."""
    lat, med = _lm(truth, "lateral_epicondyle"), _lm(truth, "medial_epicondyle")
    e = 0.5 * (lat + med)
    y = _unit(gh - e)
    f = _lm(truth, "ulnar_styloid") - e
    z = _unit(np.cross(f, y))
    z *= np.sign(np.sum(z * (lat - med), axis=1))[:, None]  # pointing right (lateral)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=2), e


# -- geometry ------------------------------------------------------------------------------
def test_trunk_frame_from_c7_t12_and_wheel_centres_matches_true_inclination(right):
    truth = right.truth
    R_t = _trunk(truth)
    incl = np.degrees(np.arccos(R_t[:, 2, 1]))  # angle between trunk y and lab up
    np.testing.assert_allclose(incl, _col(truth, "trunk_inclination_deg"), atol=1e-9)
    assert np.all((incl > 20) & (incl < 45))
    # rotation about the mediolateral axis only: trunk z is the chair's left-to-right axis
    ml = _unit(_lm(truth, "wheel_centre_right") - _lm(truth, "wheel_centre_left"))
    np.testing.assert_allclose(R_t[:, :, 2], ml, atol=1e-12)
    np.testing.assert_allclose(R_t[:, :, 2], np.tile([0.0, -1.0, 0.0], (len(ml), 1)), atol=1e-12)


def test_rab_estimate_of_glenohumeral_centre_is_exact(right):
    truth = right.truth
    iad = right.trial.info.inter_acromial_distance_m
    gh = _lm(truth, "acromion") - 0.17 * iad * _trunk(truth)[:, :, 1]
    np.testing.assert_allclose(gh, _lm(truth, "glenohumeral"), atol=1e-12)
    assert 0.33 <= iad <= 0.42


def test_isb_humerus_frame_from_landmarks_gives_the_true_angles(right):
    truth = right.truth
    R_t = _trunk(truth)
    R_h, elbow = _humerus(truth, _lm(truth, "glenohumeral"))
    R_rel = np.swapaxes(R_t, 1, 2) @ R_h
    plane, elev = _col(truth, "plane_of_elevation_deg"), _col(truth, "elevation_deg")
    tt = _col(truth, "tt_internal_rotation_deg")
    # geometry: elevation is the angle between the humerus and the trunk long axes; the
    # plane of elevation is the azimuth of the arm (0 abduction = trunk z, 90 flexion = x)
    d = -R_rel[:, :, 1]
    np.testing.assert_allclose(np.degrees(np.arccos(R_rel[:, 1, 1])), elev, atol=1e-7)
    np.testing.assert_allclose(np.degrees(np.arctan2(d[:, 0], d[:, 2])), plane, atol=1e-7)
    # TT: tilt about the axis in the plane of elevation, then torsion about the humerus
    axis = np.stack([np.cos(np.radians(plane)), np.zeros_like(plane),
                     -np.sin(np.radians(plane))], axis=1)
    tilt = Rotation.from_rotvec(axis * np.radians(-elev)[:, None]).as_matrix()
    torsion = np.swapaxes(tilt, 1, 2) @ R_rel  # must be a rotation about y
    np.testing.assert_allclose(torsion[:, 1, 1], 1.0, atol=1e-12)
    np.testing.assert_allclose(np.degrees(np.arctan2(torsion[:, 0, 2], torsion[:, 0, 0])),
                               tt, atol=1e-7)
    # YXY from SciPy's own decomposition (its branch has theta2 >= 0: map to the ISB one)
    e = Rotation.from_matrix(R_rel).as_euler("YXY", degrees=True)
    wrap = lambda a: (a + 180.0) % 360.0 - 180.0  # noqa: E731
    np.testing.assert_allclose(wrap(e[:, 0] + 180 - _col(truth, "yxy_plane_of_elevation_deg")),
                               0, atol=1e-6)
    np.testing.assert_allclose(e[:, 1], _col(truth, "yxy_elevation_deg"), atol=1e-6)
    np.testing.assert_allclose(wrap(e[:, 2] + 180 - _col(truth, "yxy_internal_rotation_deg")),
                               0, atol=1e-6)
    # elbow flexion: 180 deg minus the angle between the upper arm and the forearm
    u, f = _unit(_lm(truth, "glenohumeral") - elbow), _unit(_lm(truth, "ulnar_styloid") - elbow)
    flex = 180.0 - np.degrees(np.arccos(np.clip(np.sum(u * f, axis=1), -1, 1)))
    np.testing.assert_allclose(flex, _col(truth, "elbow_flexion_deg"), atol=1e-6)


def test_truth_landmarks_are_the_noise_free_markers(right):
    m, truth = right.trial.markers, right.truth
    for lm, label in right.trial.info.mapping["landmarks"].items():
        np.testing.assert_allclose(m.get(label), _lm(truth, lm), atol=1e-12, err_msg=lm)


def test_clusters_are_rigid_with_the_landmarks_they_carry(right):
    m, mapping = right.trial.markers, right.trial.info.mapping
    for name, c in mapping["clusters"].items():
        pts = [m.get(k) for k in c["markers"]]
        pts += [m.get(mapping["landmarks"][lm]) for lm in c["landmarks"]]
        for i in range(len(pts)):
            for j in range(i + 1, len(pts)):
                d = np.linalg.norm(pts[i] - pts[j], axis=1)
                assert np.ptp(d) < 1e-9, (name, i, j)
                if i < len(c["markers"]) and j < len(c["markers"]):
                    # segment plates: 5-10 cm; the chair's markers spread over its frame
                    hi = 0.9 if name == "wheelchair" else 0.11
                    assert 0.045 < d[0] < hi, (name, i, j, d[0])
        assert len(c["markers"]) in (3, 4)
        cen = np.mean([p[0] for p in pts[: len(c["markers"])]], axis=0)
        sv = np.linalg.svd(np.array([p[0] for p in pts[: len(c["markers"])]]) - cen,
                           compute_uv=False)
        assert sv[1] > 0.02  # not collinear


# -- chair and wheel -------------------------------------------------------------------------
def test_wheel_rolls_without_slipping_and_the_sprint_covers_9_m(right):
    truth, m = right.truth, right.trial.markers
    x = m.get("WheelCentreR")[:, 0]
    dist = x - x[0]
    angle = _col(truth, "wheel_angle_rad")
    np.testing.assert_allclose((angle - angle[0]) * 0.31, dist, atol=1e-9)
    # a marker on the wheel turns about the axle by the same angle (clockwise seen from +y)
    rel = m.get("WheelR1") - m.get("WheelCentreR")
    phi = np.unwrap(np.arctan2(rel[:, 2], rel[:, 0]))
    np.testing.assert_allclose(-(phi - phi[0]) * 0.31, dist, atol=1e-9)
    pushes = right.pushes
    t = m.time_s()
    at = lambda s: np.interp(s, t, dist)  # noqa: E731
    assert at(pushes[-1, 1]) >= 9.0 > at(pushes[-1, 0]) or at(pushes[-2, 1]) < 9.0 <= at(t[-1])
    assert at(pushes[-2, 0]) < 9.0
    # 1 s still, then pushes from rest; the chair is still before the first push
    assert 0.9 <= pushes[0, 0] <= 1.15
    assert np.ptp(dist[t < pushes[0, 0]]) == 0.0
    assert 6 <= len(pushes) <= 10
    dur = pushes[:, 1] - pushes[:, 0]
    assert 0.38 <= dur[0] <= 0.55 and 0.17 <= dur[-1] <= 0.3 and np.all(np.diff(dur[:4]) < 0.02)


def test_smartwheel_clock_follows_the_documented_model(noisy):
    clean = _clean("P02", 1, "right", 5, force_offset_n=0.0)
    meta = clean.truth.schema.metadata
    offset = json.loads(meta[b"wheel_clock_offset_s"])
    drift = json.loads(meta[b"wheel_clock_drift_ppm"])
    assert 0.05 <= abs(offset) <= 0.3 and 10 <= abs(drift) <= 100
    assert "wheel_clock_offset_s" not in clean.trial.info.to_record()
    w, m = clean.trial.wheels["right"], clean.trial.markers
    t_marker = offset + w.device_time_ns / 1e9 * (1 + drift * 1e-6)
    t_rel = t_marker - m.device_time_ns[0] / 1e9
    assert t_rel[0] < -0.3 and t_rel[-1] > m.time_s()[-1] + 0.15  # starts before, ends after
    assert w.device_time_ns[0] < 0.05e9  # wheel clock starts near 0
    np.testing.assert_allclose(np.diff(w.device_time_ns), 1e9 / 240, atol=1)
    # on the corrected clock the wheel angle matches the chair displacement of the markers
    x = m.get("WheelCentreR")[:, 0]
    inside = (t_rel >= 0) & (t_rel <= m.time_s()[-1])
    disp = np.interp(t_rel[inside], m.time_s(), x - x[0])
    ang = w.angle_rad[inside]
    np.testing.assert_allclose((ang - ang[0]) * 0.31, disp - disp[0], atol=2e-4)
    # thresholds: 5 N crossed upwards / 2 N downwards within one marker frame of each push
    f = w.total_force
    up = np.flatnonzero((f[1:] >= 5) & (f[:-1] < 5)) + 1
    down = np.flatnonzero((f[1:] < 2) & (f[:-1] >= 2)) + 1
    pushes = clean.pushes
    for s, e in pushes:
        assert np.min(np.abs(t_rel[up] - s)) <= 1 / 120
        assert np.min(np.abs(t_rel[down] - e)) <= 1 / 120
    # recorder clock: both streams on it, with their latencies (markers 8 ms, wheel 3 ms)
    lat_m = np.median(m.log_time_ns - (m.device_time_ns - m.device_time_ns[0]) -
                      m.device_time_ns[0])
    lat_w = np.median(w.log_time_ns - np.rint(t_marker * 1e9))
    assert abs((lat_m - lat_w) / 1e6 - 5.0) < 0.5
    assert np.all(np.diff(m.log_time_ns) >= 0) and np.all(np.diff(w.log_time_ns) >= 0)


def test_smartwheel_forces_moments_and_raw_channels(noisy):
    w = noisy.trial.wheels["right"]
    f = w.total_force
    peak = f.max()
    assert 60 <= peak <= 200
    assert 10 <= w.moments[:, 2].max() <= 40
    m, s = noisy.trial.markers, noisy.truth.schema.metadata
    offset = json.loads(s[b"wheel_clock_offset_s"])
    drift = json.loads(s[b"wheel_clock_drift_ppm"])
    t_rel = offset + w.device_time_ns / 1e9 * (1 + drift * 1e-6) - m.device_time_ns[0] / 1e9
    in_push = np.zeros(len(f), bool)
    for a, b in noisy.pushes:
        in_push |= (t_rel > a + 0.02) & (t_rel < b - 0.02)
    assert np.all(w.moments[in_push, 2] > 0)  # propulsive
    rec = ~in_push & (t_rel > 0.5)
    for a, b in noisy.pushes:
        rec &= ~((t_rel > a - 0.01) & (t_rel < b + 0.01))
    assert np.median(f[rec]) < 2.0 and np.median(f[in_push]) > 30
    # raw channels: 12-bit, fixed linear calibration + 2048 (inverted by least squares)
    assert w.channels.min() >= 0 and w.channels.max() <= 4095
    np.testing.assert_array_equal(w.channels, np.rint(w.channels))
    phys = np.linalg.solve(SMARTWHEEL_CALIBRATION, (w.channels - 2048.0).T).T
    np.testing.assert_allclose(phys[:, :3], w.forces, atol=0.15)
    np.testing.assert_allclose(phys[:, 3:], w.moments, atol=0.03)


def test_force_offsets_follow_the_wheel_angle():
    base = _clean("P01", 1, "right", 3, force_offset_n=0.0).trial.wheels["right"]
    off = _clean("P01", 1, "right", 3, force_offset_n=1.0).trial.wheels["right"]
    d = off.forces - base.forces
    fit = np.linalg.lstsq(np.stack([np.sin(off.angle_rad), np.cos(off.angle_rad)], 1), d,
                          rcond=None)
    assert np.allclose(fit[1], 0, atol=1e-12)  # exactly a sinusoid of the wheel angle
    assert np.allclose(np.max(np.abs(d[:, :2]), axis=0), 1.0, atol=0.01)
    assert np.all(base.total_force[base.total_force > 0] > 0)


# -- mirroring, truth table, reproducibility ------------------------------------------------
def test_left_trial_is_the_mirror_image_of_the_right_trial():
    r = simulate_trial("P03", 2, "right", 9)
    l = simulate_trial("P03", 2, "left", 9)  # noqa: E741
    rt = r.truth
    y0 = np.mean(0.5 * (_lm(rt, "wheel_centre_left")[:, 1] + _lm(rt, "wheel_centre_right")[:, 1]))
    swap = {"WheelCentreR": "WheelCentreL", "WheelCentreL": "WheelCentreR"}
    rl, ll = r.trial.markers, l.trial.markers
    for label in rl.labels:
        mirrored = swap.get(label) or label.replace("R", "L") if label not in ("C7", "T12") \
            else label
        if label.startswith("Chair"):
            mirrored = label
        a = rl.get(label).copy()
        b = ll.get(mirrored).copy()
        b[:, 1] = 2 * y0 - b[:, 1]
        np.testing.assert_allclose(b, a, atol=1e-9, err_msg=label)
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    for col in ("plane_of_elevation_deg", "elevation_deg", "tt_internal_rotation_deg",
                "yxy_internal_rotation_deg", "elbow_flexion_deg", "phase", "cycle"):
        assert rt[col].equals(l.truth[col]), col
    assert sorted(l.trial.wheels) == ["left"] and l.trial.info.side == "left"
    np.testing.assert_array_equal(l.trial.wheels["left"].forces, r.trial.wheels["right"].forces)
    mp = l.trial.info.mapping
    assert mp["wheels"] == {"left": {"markers": ["WheelL1", "WheelL2", "WheelL3"]}}
    assert mp["landmarks"]["acromion"] == "AcromionL"
    # the visible wheel centre of a left trial is the left one (the recorded side)
    assert np.isfinite(ll.get("WheelCentreL")).all()
    np.testing.assert_allclose(l.truth["wheel_centre_left_y"].to_numpy() - y0,
                               y0 - rt["wheel_centre_right_y"].to_numpy(), atol=1e-12)
    assert np.all(l.truth["wheel_centre_left_y"].to_numpy() > y0)  # y is to the left


def test_truth_columns_and_ranges_match_the_paper():
    for p in ("P01", "P05", "P08"):
        sim = simulate_trial(p, 1, "right", 0)
        t = sim.truth
        plane, elev = _col(t, "plane_of_elevation_deg"), _col(t, "elevation_deg")
        tt, yxy = _col(t, "tt_internal_rotation_deg"), _col(t, "yxy_internal_rotation_deg")
        assert plane.min() >= -60 and plane.max() <= 60 and np.ptp(plane) > 70
        assert elev.min() >= 25 and elev.max() <= 60
        assert np.abs(tt).max() <= 20
        flex = _col(t, "elbow_flexion_deg")
        assert flex.min() >= 25 and flex.max() <= 115
        phase, cycle = _col(t, "phase"), t["cycle"].to_numpy(zero_copy_only=False)
        assert set(phase) <= {"push", "recovery", None}
        pushes, time = sim.pushes, _col(t, "time_s")
        for n, (a, b) in enumerate(pushes, start=1):
            sel = phase == "push"
            idx = sel & (cycle == n)
            assert np.all((time[idx] >= a) & (time[idx] < b))
            ratio = np.ptp(yxy[idx]) / np.ptp(tt[idx])
            assert ratio > 2.5, (p, n, ratio)
            rec = (phase == "recovery") & (cycle == n)
            if n < len(pushes):
                assert rec.sum() > 0
                assert np.all((time[rec] >= b) & (time[rec] < pushes[n, 0]))
            else:
                assert rec.sum() == 0  # the last, incomplete recovery is null
        assert all(f"{lm}_{a}" in t.column_names for lm in LANDMARKS for a in "xyz")
        dev = sim.trial.markers.device_time_ns
        np.testing.assert_array_equal(time, (dev - dev[0]) / 1e9)  # the shared convention
        np.testing.assert_array_equal(_col(t, "frame"), sim.trial.markers.frame)
        meta = t.schema.metadata
        for key in (b"wheel_clock_offset_s", b"wheel_clock_drift_ppm", b"pushes", b"seed",
                    b"simulator_version"):
            assert key in meta


def test_noise_and_occlusion_are_as_specified(noisy):
    m, t = noisy.trial.markers, noisy.truth
    hidden = ~np.isfinite(m.positions[:, :, 0])
    col = {lab: j for j, lab in enumerate(m.labels)}
    err = m.get("C7") - _lm(t, "c7")
    assert 0.0008 < np.nanstd(err) < 0.0012
    first_push = noisy.pushes[0, 0]
    time = m.time_s()
    opp = hidden[:, col["WheelCentreL"]]
    assert not opp[time < first_push - 0.1].any() and opp[time > first_push].all()
    assert not hidden[:, col["WheelCentreR"]].any()

    def runs(mask):
        d = np.diff(np.r_[0, mask.astype(int), 0])
        return np.flatnonzero(d == -1) - np.flatnonzero(d == 1)

    for lab in ("MedialEpicondyleR", "UlnarStyloidR"):
        frac = hidden[:, col[lab]].mean()
        assert 0.2 < frac < 0.7, (lab, frac)
        r = runs(hidden[:, col[lab]])
        assert r.size >= 2 and np.all(r[1:-1] >= 0.2 * 120 - 1) and r.max() <= 120 + 1
    for lab in ("C7", "T12", "AcromionR", "LateralEpicondyleR"):
        r = runs(hidden[:, col[lab]])
        assert r.size > 0 and r.max() <= 20  # short gaps (may touch)
    mp = noisy.trial.info.mapping
    dropouts = 0
    for c in mp["clusters"].values():
        cols = [col[k] for k in c["markers"]]
        assert hidden[:, cols].sum(axis=1).max() <= 1  # single-marker dropouts only
        dropouts += hidden[:, cols].sum()
    assert dropouts > 0
    # the styloid can always be had: its own marker or the full forearm cluster
    fa = [col[k] for k in mp["clusters"]["forearm"]["markers"]]
    assert not (hidden[:, col["UlnarStyloidR"]] & hidden[:, fa].any(axis=1)).any()


def test_simulation_is_seeded_and_reproducible():
    a = simulate_trial("P07", 2, "right", 42)
    b = simulate_trial("P07", 2, "right", 42)
    c = simulate_trial("P07", 2, "right", 43)
    np.testing.assert_array_equal(a.trial.markers.positions, b.trial.markers.positions)
    np.testing.assert_array_equal(a.trial.wheels["right"].forces, b.trial.wheels["right"].forces)
    assert a.truth.equals(b.truth) and a.truth.schema.metadata == b.truth.schema.metadata
    assert a.trial.info == b.trial.info
    assert a.truth.num_rows != c.truth.num_rows or not a.truth.equals(c.truth)
    # same participant, other sprint: same anthropometrics, other pushes
    d = simulate_trial("P07", 3, "right", 42)
    assert d.trial.info.inter_acromial_distance_m == a.trial.info.inter_acromial_distance_m
    assert not np.array_equal(d.pushes[:3], a.pushes[:3])


def test_repeated_sprints_for_long_trials_stay_in_the_lab():
    sim = simulate_trial("P01", 1, "right", 0, duration_s=40.0, both_wheels=True)
    m, t = sim.trial.markers, sim.truth
    assert m.n_frames == 40 * 120
    assert np.nanmax(np.abs(m.positions)) < 30.0
    within = t["push_in_sprint"].to_numpy(zero_copy_only=False)
    assert np.sum(within == 1) > 0 and np.sum(np.diff(np.nan_to_num(within)) < 0) >= 2
    speed = _col(t, "chair_speed_m_s")
    assert np.sum(np.abs(speed) < 1e-12) > 120  # at rest between sprints
    assert sorted(sim.trial.wheels) == ["left", "right"]
    off = json.loads(t.schema.metadata[b"wheel_clock_offset_s"])
    assert set(off) == {"left", "right"} and off["left"] != off["right"]


def test_bad_arguments_raise_config_errors():
    with pytest.raises(ConfigError, match="side"):
        simulate_trial("P01", 1, "up", 0)
    with pytest.raises(ConfigError, match="participant"):
        simulate_trial("../x", 1, "right", 0)
    with pytest.raises(ConfigError, match="duration"):
        simulate_trial("P01", 1, "right", 0, duration_s=-1.0)


# -- files and command line -------------------------------------------------------------------
def test_cohort_files_round_trip(tmp_path):
    from pipeline.io import read_trial

    paths = simulate_cohort(tmp_path, participants=1, sprints=2, seed=4)
    assert [p.relative_to(tmp_path).as_posix() for p in paths] == [
        "P01/P01_sprint1.mcap", "P01/P01_sprint2.mcap"]
    sim = simulate_trial("P01", 2, "left", 4)
    back = read_trial(paths[1])
    np.testing.assert_array_equal(back.markers.positions, sim.trial.markers.positions)
    assert back.info.side == "left" and "left" in back.wheels
    truth = read_truth(truth_path(paths[1]))
    assert truth.equals(sim.truth)
    assert truth.schema.metadata[b"pushes"] == sim.truth.schema.metadata[b"pushes"]
    assert not list(tmp_path.rglob("*.tmp"))


def test_cli_simulate_writes_and_prints(tmp_path, capsys):
    out = tmp_path / "cohort"
    assert main(["simulate", str(out), "--participants", "1", "--sprints", "1",
                 "--seed", "2", "--duration", "3"]) == 0
    text = capsys.readouterr().out
    assert str(out / "P01" / "P01_sprint1.mcap") in text
    assert (out / "P01" / "P01_sprint1.truth.parquet").is_file()
    assert read_truth(out / "P01" / "P01_sprint1.truth.parquet").num_rows == 360
    assert main(["simulate", str(out), "--participants", "0"]) == 2
    assert "participants" in capsys.readouterr().err


# -- taps before the sprint and a braking stop after it ---------------------------------------


def _wheel_time(sim):
    """Wheel sample times on the marker clock from frame 0, by the TRUE clock model."""
    meta, w = sim.truth.schema.metadata, sim.trial.wheels[sim.trial.info.side]
    offset = json.loads(meta[b"wheel_clock_offset_s"])
    drift = json.loads(meta[b"wheel_clock_drift_ppm"])
    return offset + w.device_time_ns / 1e9 * (1 + drift * 1e-6) - sim.trial.markers.device_time_ns[0] / 1e9


@pytest.fixture(scope="module")
def with_contacts():
    """The same noisy, occluded trial without and with two taps and a stop."""
    return (simulate_trial("P03", 1, "right", 21),
            simulate_trial("P03", 1, "right", 21, taps=2, stop=True))


def test_taps_and_stop_leave_pushes_angles_and_noise_unchanged(with_contacts):
    bare, full = with_contacts
    assert full.trial.markers.positions.shape == bare.trial.markers.positions.shape
    np.testing.assert_array_equal(full.pushes, bare.pushes)
    for name in ("plane_of_elevation_deg", "elevation_deg", "tt_internal_rotation_deg",
                 "phase", "cycle"):
        assert full.truth.column(name).equals(bare.truth.column(name)), name
    kinds = [k for _, _, k in full.contacts]
    assert kinds == ["tap", "tap", "braking"] and bare.contacts == []
    stop = full.contacts[-1][0]
    # markers: identical (noise and occlusions too) until the stop slows the chair
    t = full.trial.markers.time_s()
    before = t < stop
    np.testing.assert_array_equal(full.trial.markers.positions[before],
                                  bare.trial.markers.positions[before])
    np.testing.assert_array_equal(np.isnan(full.trial.markers.positions),
                                  np.isnan(bare.trial.markers.positions))
    # wheel: identical outside the contacts (same noise draws), and before the stop
    tw = _wheel_time(full)
    wf, wb = full.trial.wheels["right"], bare.trial.wheels["right"]
    outside = np.ones(tw.size, bool)
    for a, b, _ in full.contacts:
        outside &= ~((tw >= a) & (tw < b))
    np.testing.assert_array_equal(wf.forces[outside & (tw < stop)], wb.forces[outside & (tw < stop)])
    np.testing.assert_array_equal(wf.angle_rad[tw < stop], wb.angle_rad[tw < stop])


def test_taps_are_short_light_and_do_not_move_the_chair():
    sim = _clean("P05", 2, "right", 4, taps=2, force_offset_n=0.0)
    w, tw = sim.trial.wheels["right"], _wheel_time(sim)
    taps = [(a, b) for a, b, k in sim.contacts if k == "tap"]
    assert len(taps) == 2 and sim.truth.schema.metadata[b"taps"] == b"2"
    first_push = sim.pushes[0, 0]
    gain = sim.trial_params.wheel_gain["primary"]
    for (a, b), peak, c in zip(taps, sim.timeline.contact_peak_n, sim.timeline.contact_tangential,
                               strict=True):
        assert 0.05 <= b - a <= 0.12 and 0.1 <= a and b < first_push - 0.25
        inside = (tw >= a) & (tw < b)
        s = (tw[inside] - a) / (b - a)
        # the documented profile, noise-free: |F| = gain peak sin(pi s^0.8)^0.6
        np.testing.assert_allclose(w.total_force[inside],
                                   gain * peak * np.sin(np.pi * s**0.8) ** 0.6, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(w.forces[inside, 0], c * w.total_force[inside], atol=1e-9)
        np.testing.assert_allclose(w.moments[inside, 2], 0.27 * w.forces[inside, 0], atol=1e-12)
        assert 30 * 0.92 <= w.total_force[inside].max() <= 50 * 1.08
        assert -0.2 <= c <= 0.15  # mostly radial: |mean Mz| <= 0.27 m x 0.2 x mean |F|
    x = sim.truth.column("chair_displacement_m").to_numpy()
    assert np.ptp(x[sim.trial.markers.time_s() < first_push]) == 0.0


def test_the_stop_brakes_the_chair_with_a_negative_moment():
    sim = _clean("P06", 1, "right", 8, stop=True, force_offset_n=0.0)
    (a, b, kind), = sim.contacts
    assert kind == "braking"
    t = sim.trial.markers.time_s()
    assert sim.pushes[-1, 1] + 0.2 < a and b <= t[-1] - 0.05 + 1e-12
    # the marker recording keeps its length
    assert t.size == _clean("P06", 1, "right", 8, force_offset_n=0.0).trial.markers.time_s().size
    w, tw = sim.trial.wheels["right"], _wheel_time(sim)
    inside = (tw > a + 0.02) & (tw < b - 0.02)
    assert np.all(w.moments[inside, 2] < 0) and np.all(w.forces[inside, 0] < 0)
    # the chair slows at the trial's brake deceleration, or stops
    v = sim.timeline.speed(np.array([a, b]))
    expected = max(v[0] - sim.trial_params.brake_decel * (b - a), 0.0)
    assert v[1] == pytest.approx(expected, abs=1e-9)
    assert v[0] > 2.0


def test_repeated_sprints_get_taps_and_stops_between_them():
    sim = simulate_trial("P01", 1, "right", 0, duration_s=40.0, taps=1, stop=True)
    kinds = [k for _, _, k in sim.contacts]
    n_sprints = int(sim.timeline.push_sprint.max())
    assert n_sprints >= 2 and kinds.count("tap") >= n_sprints - 1 and "braking" in kinds
    starts = sim.pushes[:, 0][np.r_[True, np.diff(sim.timeline.push_sprint[:len(sim.pushes)]) > 0]]
    for a, _, k in sim.contacts:
        if k == "tap":  # each tap comes before a sprint's first push, in the still phase
            assert np.any((starts - a > 0.25) & (starts - a < 1.2))
    with pytest.raises(ConfigError, match="simulate.taps"):
        simulate_trial("P01", 1, "right", 0, taps=3)


def test_simulated_baseline_records_the_trial_wheels_offsets():
    from pipeline.offsets import fit_offsets
    from pipeline.simulate import simulate_baseline

    base = simulate_baseline("P02", 3, 7, force_offset_n=6.0, noise=False)
    trial = _clean("P02", 3, "right", 7, force_offset_n=6.0).trial.wheels["right"]
    nofs = _clean("P02", 3, "right", 7, force_offset_n=0.0).trial.wheels["right"]
    model = fit_offsets(base.angle_rad, np.concatenate([base.forces, base.moments], axis=1))
    # the baseline's model gives the offsets the trial's wheel carries, at its own angles
    predicted = model.evaluate(trial.angle_rad)
    np.testing.assert_allclose(predicted[:, :3], trial.forces - nofs.forces, atol=1e-9)
    np.testing.assert_allclose(predicted[:, 5], trial.moments[:, 2] - nofs.moments[:, 2], atol=1e-9)
    assert np.abs(base.total_force).max() > 5.0  # the offsets exceed the 5 N start threshold
    noisy = simulate_baseline("P02", 3, 7, force_offset_n=6.0)
    assert noisy.forces.std() > base.forces.std() * 0.99
    assert np.array_equal(simulate_baseline("P02", 3, 7, force_offset_n=6.0).forces, noisy.forces)
