"""Segment frames from landmarks, GH estimate and mirroring (left arms processed as right).

Postures are synthesised from ground-truth Tilt-and-Torsion angles: landmarks are placed in
the humerus frame R_h = R_trunk @ R_tt (R_tt built geometrically with SciPy's rotvec, see
tests/test_angles.py), then the pipeline's frame builders must give the angles back.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.errors import ConfigError, ShapeError
from pipeline.kinematics import (
    elbow_flexion_deg,
    glenohumeral_from_acromion,
    humerus_frame,
    median_plane,
    mirror,
    relative_rotation,
    trunk_frame,
    tt_angles,
    wheelchair_frame,
)

pytestmark = pytest.mark.filterwarnings("error")

IAD = 0.36


def tt_rotation(plane: float, elevation: float, rotation: float) -> np.ndarray:
    p = np.radians(plane)
    axis = np.array([np.cos(p), 0.0, -np.sin(p)])
    tilt = Rotation.from_rotvec(-np.radians(elevation) * axis)
    torsion = Rotation.from_rotvec(np.radians(rotation) * np.array([0.0, 1.0, 0.0]))
    return (tilt * torsion).as_matrix()


def scene(tt: np.ndarray, flexion_deg: np.ndarray, seed: int = 0) -> dict[str, np.ndarray]:
    """Landmarks (N, 3) of a right-arm posture in a random lab pose, for TT angles (N, 3)."""
    n = tt.shape[0]
    rng = np.random.default_rng(seed)
    lab_r = Rotation.random(n, random_state=seed).as_matrix()  # trunk frame in the lab
    lab_t = rng.uniform(-2, 2, (n, 3))

    def to_lab(local: np.ndarray, r: np.ndarray = lab_r, t: np.ndarray = lab_t) -> np.ndarray:
        return np.einsum("nij,nj->ni", r, local) + t

    def const(v: list[float]) -> np.ndarray:
        return np.tile(np.array(v, dtype=float), (n, 1))

    # trunk: C7 at the trunk origin, T12 0.4 m below; rear wheel centres left/right
    out = {
        "c7": to_lab(const([0.0, 0.0, 0.0])),
        "t12": to_lab(const([0.0, -0.4, 0.0])),
        "wheel_left": to_lab(const([-0.15, -0.7, -0.3])),
        "wheel_right": to_lab(const([-0.15, -0.7, 0.3])),
        "front": to_lab(const([0.5, -0.9, 0.0])),
    }
    gh_local = np.array([0.02, -0.05, 0.19])  # right shoulder, in the trunk frame
    r_h = lab_r @ np.stack([tt_rotation(*row) for row in tt])  # humerus in the lab
    gh = to_lab(np.tile(gh_local, (n, 1)))
    f = np.radians(flexion_deg)
    elbow = np.array([0.0, -0.3, 0.0])
    forearm = np.column_stack([np.sin(f), -np.cos(f), np.zeros(n)]) * 0.25
    out["gh"] = gh
    out["acromion"] = gh + lab_r[:, :, 1] * 0.17 * IAD
    out["el"] = gh + np.einsum("nij,nj->ni", r_h, np.tile(elbow + [0, 0, 0.04], (n, 1)))
    out["em"] = gh + np.einsum("nij,nj->ni", r_h, np.tile(elbow - [0, 0, 0.04], (n, 1)))
    out["us"] = gh + np.einsum("nij,nj->ni", r_h, elbow + forearm)
    out["lab_r"] = lab_r
    out["r_h"] = r_h
    return out


def angles_of(s: dict[str, np.ndarray], left: str = "wheel_left", right: str = "wheel_right"):
    r_t, _ = trunk_frame(s["c7"], s["t12"], s[right] - s[left])
    gh = glenohumeral_from_acromion(s["acromion"], r_t, inter_acromial_distance_m=IAD)
    r_h, _, fallback = humerus_frame(gh, s["el"], s["em"], s["us"])
    return tt_angles(relative_rotation(r_t, r_h)), fallback


def random_tt(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [rng.uniform(-170, 170, n), rng.uniform(5, 170, n), rng.uniform(-90, 90, n)]
    )


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a - b + 180.0) % 360.0 - 180.0


def assert_proper_orthonormal(r: np.ndarray) -> None:
    eye = np.einsum("nji,njk->nik", r, r)
    assert np.max(np.abs(eye - np.eye(3))) < 1e-12
    assert np.max(np.abs(np.linalg.det(r) - 1.0)) < 1e-12


def test_frames_are_proper_and_orthonormal() -> None:
    rng = np.random.default_rng(1)
    p = [rng.normal(size=(500, 3)) for _ in range(4)]
    assert_proper_orthonormal(trunk_frame(p[0], p[1], p[2])[0])
    assert_proper_orthonormal(wheelchair_frame(p[0], p[1], p[2])[0])
    r, o, _ = humerus_frame(p[0], p[1], p[2], p[3])
    assert_proper_orthonormal(r)
    np.testing.assert_array_equal(o, p[0])


def test_trunk_and_wheelchair_frames_in_a_known_pose() -> None:
    # lab: X forward, Y up, Z right, trunk leaning 30° forward
    a = np.radians(30.0)
    c7 = np.array([[0.4 * np.sin(a), 1.0 + 0.4 * np.cos(a), 0.0]])
    t12 = np.array([[0.0, 1.0, 0.0]])
    r, o = trunk_frame(c7, t12, np.array([0.1, 0.05, 0.6]))  # ML not horizontal-perfect
    np.testing.assert_allclose(r[0][:, 1], [np.sin(a), np.cos(a), 0.0], atol=1e-15)
    assert r[0][0, 0] > 0.8  # x forward
    assert r[0][2, 2] > 0.9  # z right
    np.testing.assert_array_equal(o, c7)
    r, o = wheelchair_frame(
        np.array([0.0, 0.3, 0.3]), np.array([0.0, 0.3, -0.3]), np.array([0.6, 0.3, 0.1])
    )
    np.testing.assert_allclose(r[0], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(o[0], [0.0, 0.3, 0.0])


def test_right_arm_flexed_90_forearm_forward() -> None:
    gh = np.array([[0.0, 1.4, 0.2]])
    el, em = np.array([[0.0, 1.1, 0.24]]), np.array([[0.0, 1.1, 0.16]])
    us = np.array([[0.25, 1.1, 0.2]])  # forearm forward
    r, _, fb = humerus_frame(gh, el, em, us)
    np.testing.assert_allclose(r[0], np.eye(3), atol=1e-15)  # x forward, y up, z right
    assert not fb[0]
    np.testing.assert_allclose(elbow_flexion_deg(gh, el, em, us), [90.0])


def test_pipeline_recovers_ground_truth_angles() -> None:
    tt = random_tt(300, 2)
    flexion = np.random.default_rng(3).uniform(30, 150, 300)
    s = scene(tt, flexion)
    got, fallback = angles_of(s)
    assert not fallback.any()
    assert np.max(np.abs(angle_diff(got, tt))) < 1e-9
    np.testing.assert_allclose(elbow_flexion_deg(s["gh"], s["el"], s["em"], s["us"]), flexion)


def test_extended_elbow_falls_back_to_the_epicondyles_and_is_flagged() -> None:
    tt = random_tt(6, 4)
    flexion = np.array([0.0, 5.0, 19.0, 21.0, 90.0, 170.0])
    s = scene(tt, flexion)
    got, fallback = angles_of(s)
    np.testing.assert_array_equal(fallback, [True, True, True, False, False, True])
    assert np.max(np.abs(angle_diff(got, tt))) < 1e-9  # both definitions agree on this arm
    _, _, fb = humerus_frame(s["gh"], s["el"], s["em"], s["us"], fallback_below_deg=2.0)
    np.testing.assert_array_equal(fb, [True, False, False, False, False, False])


def test_left_arm_mirrored_through_the_median_plane_gives_the_right_arms_angles() -> None:
    tt = random_tt(200, 5)
    flexion = np.random.default_rng(6).uniform(0, 150, 200)  # includes fall-back frames
    right = scene(tt, flexion, seed=7)
    expected, expected_fb = angles_of(right)
    # A left-arm trial: the mirror image of the right-arm scene (through an arbitrary plane),
    # moved by an arbitrary proper motion; its wheel centres swap sides.
    q, nrm = np.array([0.3, -1.0, 2.0]), np.array([0.2, 0.9, -0.4])
    move = Rotation.from_euler("xyz", [20, -70, 35], degrees=True).as_matrix()
    keys = ("c7", "t12", "acromion", "el", "em", "us", "wheel_left", "wheel_right")
    left = {k: mirror(right[k], q, nrm) @ move.T + [1.0, 0.5, -2.0] for k in keys}
    left["wheel_left"], left["wheel_right"] = left["wheel_right"], left["wheel_left"]
    # process it as the stage does: mirror everything through the wheelchair's median plane
    point, normal = median_plane(left["wheel_left"], left["wheel_right"])
    as_right = {k: mirror(v, point, normal) for k, v in left.items()}
    got, fb = angles_of(as_right, left="wheel_right", right="wheel_left")  # swapped sides
    assert np.max(np.abs(angle_diff(got, expected))) < 1e-9
    np.testing.assert_array_equal(fb, expected_fb)
    # forgetting the swap gives a trunk frame with x backwards: different angles
    wrong, _ = angles_of(as_right)
    assert np.nanmax(np.abs(angle_diff(wrong, expected))) > 10


def test_mirror_properties() -> None:
    rng = np.random.default_rng(8)
    p = rng.normal(size=(50, 4, 3))
    q, n = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    m = mirror(p, q, n)
    np.testing.assert_allclose(mirror(m, q, n), p, atol=1e-12)
    # distances preserved, midpoint on the plane, displacement along the normal
    np.testing.assert_allclose(
        np.linalg.norm(m[:, 0] - m[:, 1], axis=-1), np.linalg.norm(p[:, 0] - p[:, 1], axis=-1)
    )
    mid = 0.5 * (p + m) - q[:, None, :]
    np.testing.assert_allclose(np.einsum("nkj,nj->nk", mid, n), 0.0, atol=1e-12)
    d = m - p
    np.testing.assert_allclose(np.linalg.norm(np.cross(d, n[:, None, :]), axis=-1), 0, atol=1e-12)
    # a fixed plane works too
    np.testing.assert_allclose(mirror(p[0], np.zeros(3), [0, 0, 1])[:, 2], -p[0][:, 2])


def test_glenohumeral_offset() -> None:
    r = Rotation.from_euler("z", [[30.0]], degrees=True).as_matrix()
    acr = np.array([[0.1, 1.5, 0.2]])
    gh = glenohumeral_from_acromion(acr, r, inter_acromial_distance_m=0.4)
    np.testing.assert_allclose(gh[0], acr[0] - 0.068 * r[0][:, 1])
    gh = glenohumeral_from_acromion(acr, r, offset=[0.01, -0.05, 0.0])
    np.testing.assert_allclose(gh[0], acr[0] + r[0] @ [0.01, -0.05, 0.0])
    with pytest.raises(ConfigError):
        glenohumeral_from_acromion(acr, r, inter_acromial_distance_m=-1.0)


def test_nan_and_degenerate_inputs_give_nan_frames_only_there() -> None:
    tt = random_tt(4, 9)
    s = scene(tt, np.full(4, 80.0))
    s["c7"][0] = np.nan
    s["el"][1, 2] = np.nan
    s["us"][2] = np.nan
    s["t12"][3] = s["c7"][3]  # degenerate trunk
    got, fallback = angles_of(s)
    assert np.isnan(got).all()
    assert not fallback.any()
    s2 = scene(tt, np.full(4, 80.0))
    s2["us"][2] = np.nan
    got2, _ = angles_of(s2)
    assert np.isnan(got2[2]).all() and np.isfinite(got2[[0, 1, 3]]).all()
    r, o, _ = humerus_frame(s2["gh"], s2["el"], s2["em"], s2["us"])
    assert np.isnan(r[2]).all() and np.isnan(o[2]).all() and np.isfinite(r[[0, 1, 3]]).all()
    r, _ = wheelchair_frame(np.zeros(3), np.zeros(3), np.ones(3))
    assert np.isnan(r).all()


def test_shape_errors() -> None:
    with pytest.raises(ShapeError):
        trunk_frame(np.zeros((3, 2)), np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(ShapeError):
        trunk_frame(np.zeros((3, 3)), np.zeros((4, 3)), np.zeros(3))
    with pytest.raises(ShapeError):
        mirror(np.zeros((5, 3)), np.zeros((4, 3)), np.ones(3))
