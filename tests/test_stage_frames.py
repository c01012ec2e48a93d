"""Frames stage on synthetic landmarks built from known trunk and humerus orientations (SciPy)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.errors import ConfigError, DataQualityError
from pipeline.stages import frames as stage
from pipeline.stages.frames import FrameParams, Frames
from pipeline.stages.landmarks import MISSING, Landmarks

NAMES = ("c7", "t12", "acromion", "lateral_epicondyle", "medial_epicondyle", "ulnar_styloid",
         "wheel_centre_left", "wheel_centre_right", "wheelchair_rear_right",
         "wheelchair_rear_left", "wheelchair_front")
IAD = 0.38


def synth_landmarks(yxy_deg: np.ndarray, flexion_deg: float | np.ndarray = 70.0, seed: int = 0,
                    trunk_is_chair: bool = False):
    """Landmarks (right side) whose humerus-in-trunk rotation is intrinsic YXY ``yxy_deg``.

    Returns (Landmarks, R_trunk, R_relative) with SciPy-made ground truth. The trunk is tilted
    and yawed at random; the chair markers share the trunk orientation (so ``wheelchair``
    gives the same relative rotation when ``trunk_is_chair``).
    """
    n = len(yxy_deg)
    rng = np.random.default_rng(seed)
    r_t = Rotation.from_rotvec(rng.normal(0, 0.3, (n, 3))).as_matrix()
    r_rel = Rotation.from_euler("YXY", yxy_deg, degrees=True).as_matrix()
    r_h = r_t @ r_rel
    c7 = rng.normal(0, 0.5, (n, 3)) + [0, 0, 1.2]

    def at(origin, rot, local):
        return origin + np.einsum("nij,j->ni", rot, local)

    t12 = at(c7, r_t, [0.0, -0.4, 0.0])
    ml = at(np.zeros((n, 3)), r_t, [0.0, 0.1, 0.6])  # has a y part: must be projected out
    centre = at(c7, r_t, [0.05, -0.6, 0.0])
    wl, wr = centre - ml / 2, centre + ml / 2
    acromion = at(c7, r_t, [0.0, -0.03, 0.19])
    gh = at(acromion, r_t, [0.0, -0.17 * IAD, 0.0])
    elbow = at(gh, r_h, [0.0, -0.3, 0.0])
    el, em = at(elbow, r_h, [0.0, 0.0, 0.03]), at(elbow, r_h, [0.0, 0.0, -0.03])
    phi = np.radians(np.broadcast_to(flexion_deg, (n,)))
    f_local = 0.25 * np.stack([np.sin(phi), -np.cos(phi), np.zeros(n)], 1)
    us = elbow + np.einsum("nij,nj->ni", r_h, f_local)
    rear_r = at(centre, r_t, [-0.1, 0.0, 0.3])
    rear_l = at(centre, r_t, [-0.1, 0.0, -0.3])
    front = at(centre, r_t, [0.6, 0.0, 0.05])  # z part is projected out
    pos = np.stack([c7, t12, acromion, el, em, us, wl, wr, rear_r, rear_l, front], 1)
    lm = Landmarks(NAMES, pos, np.zeros((n, len(NAMES)), np.int8), np.arange(n), np.arange(n) / 120,
                   source="synth.mcap")
    return lm, r_t, r_rel


def _random_yxy(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(-170, 170, n), rng.uniform(-170, -10, n),
                     rng.uniform(-170, 170, n)], 1)


def test_paper_trunk_and_humerus_recover_the_known_rotation():
    lm, r_t, r_rel = synth_landmarks(_random_yxy(300))
    fr = stage.run(lm, "paper", IAD)
    np.testing.assert_allclose(fr.trunk_rotation, r_t, atol=1e-12)
    np.testing.assert_allclose(fr.relative, r_rel, atol=1e-12)
    np.testing.assert_allclose(fr.trunk_origin, lm.get("c7"), atol=0)
    assert fr.reference_frame == "trunk" and not fr.fallback.any()
    np.testing.assert_allclose(np.linalg.det(fr.humerus_rotation), 1.0, atol=1e-12)


def test_wheelchair_trunk_definition():
    lm, r_t, r_rel = synth_landmarks(_random_yxy(50, 1), seed=2)
    fr = stage.run(lm, "wheelchair", IAD)
    # the chair markers span the trunk orientation, so the relative rotation is the same
    np.testing.assert_allclose(fr.relative, r_rel, atol=1e-12)
    assert fr.reference_frame == "wheelchair"


def test_straight_elbow_falls_back_and_still_exact():
    flex = np.where(np.arange(100) < 50, 10.0, 60.0)
    lm, _, r_rel = synth_landmarks(_random_yxy(100, 3), flexion_deg=flex)
    fr = stage.run(lm, "paper", IAD)
    assert fr.fallback[:50].all() and not fr.fallback[50:].any()
    np.testing.assert_allclose(fr.relative, r_rel, atol=1e-12)  # epicondyles along z here
    fr30 = stage.run(lm, "paper", IAD, FrameParams(fallback_below_deg=65.0))
    assert fr30.fallback.all()


def test_missing_styloid_uses_epicondyles_missing_wheel_centre_gives_nan():
    lm, _, r_rel = synth_landmarks(_random_yxy(40, 4))
    pos = lm.positions.copy()
    pos[5:10, NAMES.index("ulnar_styloid")] = np.nan
    pos[20:25, NAMES.index("wheel_centre_left")] = np.nan
    lm2 = Landmarks(lm.names, pos, np.where(np.isnan(pos[..., 0]), MISSING, 0), lm.frame,
                    lm.time_s, source="synth.mcap")
    fr = stage.run(lm2, "paper", IAD)
    assert fr.fallback[5:10].all() and fr.fallback.sum() == 5
    np.testing.assert_allclose(fr.relative[5:10], r_rel[5:10], atol=1e-12)
    assert np.isnan(fr.relative[20:25]).all() and not fr.fallback[20:25].any()
    assert np.isfinite(fr.relative[25:]).all()


def test_gh_offset_scales_with_inter_acromial_distance():
    lm, r_t, _ = synth_landmarks(_random_yxy(10, 5))
    fr = stage.run(lm, "paper", 0.5, FrameParams(inter_acromial_distance_m=IAD))
    expected = lm.get("acromion") + np.einsum("nij,j->ni", r_t, [0, -0.17 * IAD, 0])
    np.testing.assert_allclose(fr.humerus_origin, expected, atol=1e-12)
    fr2 = stage.run(lm, "paper", 0.5, FrameParams(gh_offset_ratio=0.0))
    np.testing.assert_allclose(fr2.humerus_origin, lm.get("acromion"), atol=1e-12)


def test_unbuildable_frames_raise_naming_file_and_landmark():
    lm, _, _ = synth_landmarks(_random_yxy(20, 6))
    pos = lm.positions.copy()
    st = lm.status.copy()
    pos[:, 1] = np.nan
    st[:, 1] = MISSING
    bad = Landmarks(lm.names, pos, st, lm.frame, lm.time_s, source="synth.mcap")
    with pytest.raises(DataQualityError, match=r"synth\.mcap.*t12") as exc:
        stage.run(bad, "paper", IAD)
    assert exc.value.channel == "t12" and exc.value.file == "synth.mcap"
    pos = lm.positions.copy()
    st = lm.status.copy()
    pos[:, 3] = np.nan
    st[:, 3] = MISSING
    with pytest.raises(DataQualityError, match="lateral_epicondyle"):
        stage.run(Landmarks(lm.names, pos, st, lm.frame, lm.time_s), "paper", IAD)
    with pytest.raises(ConfigError):
        stage.run(lm, "pelvis", IAD)
    with pytest.raises(ConfigError):
        stage.run(lm, "paper", -1.0)


def test_frames_table_round_trip_is_bit_exact():
    lm, _, _ = synth_landmarks(_random_yxy(30, 7), flexion_deg=np.linspace(5, 90, 30))
    pos = lm.positions.copy()
    pos[3:6, 0] = np.nan
    fr = stage.run(Landmarks(lm.names, pos, lm.status, lm.frame, lm.time_s, source="x.mcap"),
                   "paper", IAD)
    back = Frames.from_table(fr.to_table())
    for name in ("trunk_rotation", "trunk_origin", "humerus_rotation", "humerus_origin",
                 "relative", "fallback", "frame", "time_s"):
        assert getattr(back, name).tobytes() == getattr(fr, name).tobytes(), name
    assert (back.reference_frame, back.trunk, back.source) == ("trunk", "paper", "x.mcap")
    assert np.isnan(back.relative[3:6]).all() and back.fallback.any()
