"""End-to-end accuracy of stages 3-5 (landmarks, frames, angles) on simulated sprints.

The ground truth is the simulator's (noise-free angles and landmark positions); the pipeline
sees markers with 1 mm Gaussian noise per coordinate, occlusions, cluster reconstruction and,
for left trials, mirroring. Figures are printed (``pytest -s``) and recorded as junit
properties. Two landmark settings are measured: the defaults (no filter) and a 10 Hz
zero-lag low-pass (``lowpass_hz=10``, the setting we recommend for 1 mm marker noise). The
spec's angle bounds (TT plane/elevation <= 1 deg, TT rotation <= 2 deg) are asserted for
both settings; the landmark bound (reconstructed landmarks <= 2 mm) for the low-pass setting.

Why unfiltered reconstruction exceeds 2 mm: with 1 mm noise per coordinate an *observed*
marker already has 1.7 mm of 3-D error, and the ulnar styloid is rebuilt from a 3-marker
forearm plate ~15 cm away (lever arm): 3.4 mm unfiltered, 1.6 mm with the 10 Hz low-pass.
The chair's markers are spread over its frame, so the far wheel centre, 0.8 m away, is
rebuilt to 2.5 mm unfiltered (1 mm filtered).
"""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import simulate
from pipeline.kinematics.frames import median_plane, mirror
from pipeline.mapping import MarkerMapping
from pipeline.stages import angles as angles_stage
from pipeline.stages import frames as frames_stage
from pipeline.stages import landmarks as landmarks_stage
from pipeline.stages.landmarks import RECONSTRUCTED, LandmarkParams

PARTICIPANT, SPRINT, SEED = "P03", 2, 11
SETTINGS = {"default": LandmarkParams(), "lowpass10": LandmarkParams(lowpass_hz=10.0)}
ARM = ("lateral_epicondyle", "medial_epicondyle", "ulnar_styloid")
SWAP = {"wheel_centre_left": "wheel_centre_right", "wheel_centre_right": "wheel_centre_left"}


def _process(side: str, setting: str, noise: bool = True):
    sim = simulate.simulate_trial(PARTICIPANT, SPRINT, side, SEED, noise=noise)
    trial = sim.trial
    mapping = MarkerMapping.from_dict(trial.info.mapping)
    lm = landmarks_stage.run(trial, mapping, SETTINGS[setting])
    fr = frames_stage.run(lm, mapping.trunk, trial.info.inter_acromial_distance_m)
    return sim, lm, angles_stage.run(fr, lm)


@pytest.fixture(scope="module")
def results():
    return {(side, s): _process(side, s) for side in ("right", "left") for s in SETTINGS}


def _col(table, name):
    return table.column(name).to_numpy(zero_copy_only=False)


def _method(table, method):
    keep = _col(table, "method") == method
    return {c: _col(table, c)[keep] for c in table.column_names}


def _wrap(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _rms(a):
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def _angle_errors(sim, table, statuses=("observed", "reconstructed", "interpolated")):
    truth = sim.truth
    tt = _method(table, "tt")
    np.testing.assert_array_equal(tt["frame"], _col(truth, "frame"))
    elev_true = _col(truth, "elevation_deg")
    use = (elev_true >= 10.0) & np.isin(tt["landmarks_status"], statuses)
    err = {
        "plane": _wrap(tt["plane_of_elevation_deg"] - _col(truth, "plane_of_elevation_deg"))[use],
        "elevation": (tt["elevation_deg"] - elev_true)[use],
        "tt_ir": _wrap(tt["internal_rotation_deg"] - _col(truth, "tt_internal_rotation_deg"))[use],
    }
    out = {k: _rms(v) for k, v in err.items()}
    out["valid_fraction"] = float(np.isfinite(err["plane"]).mean())
    return out


#: bounds (deg) per setting: the spec's, for both (measured on P03 sprint 2 seed 11:
#: unfiltered plane 0.50, elevation 0.37, rotation 0.61; with 10 Hz 0.19, 0.17, 0.28)
ANGLE_BOUNDS = {"default": (1.0, 1.0, 2.0), "lowpass10": (1.0, 1.0, 2.0)}


@pytest.mark.parametrize("setting", list(SETTINGS))
@pytest.mark.parametrize("side", ["right", "left"])
def test_tt_angles_match_ground_truth(results, side, setting, record_property):
    sim, _, table = results[side, setting]
    e = _angle_errors(sim, table)
    print(f"\n[{side}, {setting}] TT RMS error (true elevation >= 10 deg): plane "
          f"{e['plane']:.3f} deg, elevation {e['elevation']:.3f} deg, internal rotation "
          f"{e['tt_ir']:.3f} deg, valid frames {100 * e['valid_fraction']:.1f} %")
    for k, v in e.items():
        record_property(f"{side}_{setting}_{k}", v)
    plane, elevation, rotation = ANGLE_BOUNDS[setting]
    assert e["plane"] <= plane and e["elevation"] <= elevation and e["tt_ir"] <= rotation
    assert e["valid_fraction"] > 0.95


def _truth_positions(sim, names):
    truth = sim.truth
    return {nm: np.stack([_col(truth, f"{nm}_{a}") for a in "xyz"], 1)
            for nm in names if f"{nm}_x" in truth.column_names}


def _as_recorded(lm):
    """Landmark positions back on the recorded side (undo the stage's mirroring).

    The stage mirrors through the plane bisecting its own wheel centres; that plane maps the
    centres onto each other, so the mirrored centres define the same plane and mirroring
    again through it (and swapping the names back) is the exact inverse. This compares
    reconstruction with the truth as recorded, whatever the accuracy of the plane estimate.
    """
    pos = {nm: lm.get(nm) for nm in lm.names}
    if not lm.mirrored:
        return pos
    point, normal = median_plane(pos["wheel_centre_left"], pos["wheel_centre_right"])
    return {SWAP.get(nm, nm): mirror(p, point, normal) for nm, p in pos.items()}


def _reconstruction_errors(sim, lm):
    truth = _truth_positions(sim, lm.names)
    mine = _as_recorded(lm)
    out = {}
    for nm in lm.names:
        rec = lm.status_of(SWAP.get(nm, nm) if lm.mirrored else nm) == RECONSTRUCTED
        if nm in truth and rec.sum() >= 10:
            out[nm] = (_rms(np.linalg.norm(mine[nm][rec] - truth[nm][rec], axis=1)), rec.mean())
    return out


#: 3-D RMS bounds (m): (arm landmarks, far wheel centre). Measured unfiltered: arm 1.7-3.4 mm
#: (the 3-marker forearm plate limits the ulnar styloid), far wheel centre 2.5 mm; with 10 Hz:
#: arm 0.6-1.6 mm, far wheel centre 1.0 mm (see the module docstring).
LANDMARK_BOUNDS = {"default": (0.004, 0.003), "lowpass10": (0.002, 0.002)}


@pytest.mark.parametrize("setting", list(SETTINGS))
@pytest.mark.parametrize("side", ["right", "left"])
def test_reconstructed_landmarks_match_ground_truth(results, side, setting, record_property):
    sim, lm, _ = results[side, setting]
    errors = _reconstruction_errors(sim, lm)
    print(f"\n[{side}, {setting}] reconstructed landmark 3-D RMS error: " + "; ".join(
        f"{nm} {1000 * rms:.2f} mm ({100 * frac:.0f} % of frames)"
        for nm, (rms, frac) in errors.items()))
    assert set(ARM[1:]) <= set(errors), "the simulation occludes these: they must be rebuilt"
    arm_bound, far_bound = LANDMARK_BOUNDS[setting]
    for nm, (rms, _) in errors.items():
        record_property(f"{side}_{setting}_{nm}_rms_m", rms)
        assert rms <= (arm_bound if nm in ARM else far_bound), nm


@pytest.mark.parametrize("side", ["right", "left"])
def test_reconstruction_is_exact_without_noise(side):
    sim, lm, table = _process(side, "default", noise=False)
    errors = _reconstruction_errors(sim, lm)
    assert errors and max(rms for rms, _ in errors.values()) < 1e-9
    e = _angle_errors(sim, table, ("observed", "reconstructed"))
    assert max(e["plane"], e["elevation"], e["tt_ir"]) < 1e-6
    e = _angle_errors(sim, table)  # cubic-spline gaps are close, not exact
    assert max(e["plane"], e["elevation"], e["tt_ir"]) < 0.01


def test_left_trials_are_as_accurate_as_right_ones(results):
    for setting in SETTINGS:
        e_r = _angle_errors(results["right", setting][0], results["right", setting][2])
        e_l = _angle_errors(results["left", setting][0], results["left", setting][2])
        print(f"\n[{setting}] left {e_l} vs right {e_r}")
        for k in ("plane", "elevation", "tt_ir"):
            assert e_l[k] <= 1.05 * e_r[k] + 0.01, (setting, k)


def test_yxy_rotation_range_per_push_is_several_times_tt(results, record_property):
    sim, _, table = results["right", "default"]
    phase = _col(sim.truth, "phase")
    cycle = _col(sim.truth, "cycle")
    yxy, tt = _method(table, "yxy"), _method(table, "tt")
    ranges = []
    for c in np.unique(cycle[phase == "push"]):
        sel = (phase == "push") & (cycle == c)
        y, t = yxy["internal_rotation_deg"][sel], tt["internal_rotation_deg"][sel]
        if np.isfinite(y).sum() < 5 or np.isfinite(t).sum() < 5:
            continue
        ranges.append((np.nanmax(y) - np.nanmin(y), np.nanmax(t) - np.nanmin(t)))
    assert len(ranges) >= 3
    r = np.array(ranges)
    ratio = float(r[:, 0].mean() / r[:, 1].mean())
    print(f"\nper-push internal-rotation range: YXY {r[:, 0].mean():.1f} deg, "
          f"TT {r[:, 1].mean():.1f} deg, ratio {ratio:.2f} over {len(r)} pushes")
    record_property("yxy_over_tt_range_ratio", ratio)
    # the paper reports 123 vs 26 deg (ratio 4.7); measured here: about 6.5 (92 vs 14 deg)
    assert ratio >= 3.0
