"""Rigid cluster fits against closed-form ground truth (random rotations from SciPy)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pipeline.errors import ShapeError
from pipeline.kinematics import fit_rigid, reference_from_frames, transform_points

REF = np.array([[0.0, 0.0, 0.0], [0.12, 0.01, 0.0], [0.02, 0.09, 0.01], [0.01, 0.02, 0.08]])


def _truth(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    rot = Rotation.random(n, random_state=seed).as_matrix()
    trans = rng.uniform(-2, 2, (n, 3))
    obs = np.einsum("nij,kj->nki", rot, REF) + trans[:, None, :]
    return rot, trans, obs


def test_exact_recovery_of_random_transforms():
    rot, trans, obs = _truth(500)
    r, t, rms = fit_rigid(REF, obs)
    np.testing.assert_allclose(r, rot, atol=1e-12)
    np.testing.assert_allclose(t, trans, atol=1e-12)
    assert np.nanmax(rms) < 1e-12
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)


def test_occluded_marker_and_too_few_markers():
    rot, trans, obs = _truth(4)
    obs[0, 1] = np.nan  # 3 of 4 visible: still exact
    obs[1, :2] = np.nan  # 2 visible: no fit
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r, t, rms = fit_rigid(REF, obs)
    np.testing.assert_allclose(r[0], rot[0], atol=1e-12)
    assert np.isnan(r[1]).all() and np.isnan(t[1]).all() and np.isnan(rms[1])
    np.testing.assert_allclose(r[2:], rot[2:], atol=1e-12)


def test_collinear_markers_are_rejected():
    ref = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])
    r, _, _ = fit_rigid(ref, ref[None] + 1.0)
    assert np.isnan(r).all()


def test_reflection_is_never_returned():
    # A mirrored cloud cannot be reached by a proper rotation; the fit stays proper.
    obs = (REF * [-1, 1, 1])[None]
    r, _, _ = fit_rigid(REF, obs)
    assert np.linalg.det(r[0]) == pytest.approx(1.0)


def test_reference_from_frames_and_landmark_transfer():
    rot, trans, obs = _truth(50, seed=3)
    rng = np.random.default_rng(1)
    noisy = obs + rng.normal(0, 0.0005, obs.shape)
    ref = reference_from_frames(noisy)
    # reference recovered up to a rigid motion: pairwise distances match the truth
    d_true = np.linalg.norm(REF[:, None] - REF[None], axis=2)
    d_est = np.linalg.norm(ref[:, None] - ref[None], axis=2)
    np.testing.assert_allclose(d_est, d_true, atol=5e-4)
    r, t, _ = fit_rigid(REF, obs)
    p = transform_points(r, t, np.array([[0.3, 0.0, 0.0]]))
    expected = np.einsum("nij,j->ni", rot, [0.3, 0, 0]) + trans
    np.testing.assert_allclose(p[:, 0], expected, atol=1e-12)


def test_shapes_are_checked():
    with pytest.raises(ShapeError):
        fit_rigid(REF, np.zeros((3, 5, 3)))


@pytest.mark.parametrize("ref", [REF, REF[:3], REF * [1, 1, 0]], ids=["4-markers", "3-markers", "planar"])
def test_quaternion_solution_equals_svd_kabsch_on_noisy_occluded_data(ref):
    """The closed-form (Horn/QCP) rotation equals SVD Kabsch, the textbook solution."""
    from pipeline.kinematics.rigid import _rotation_svd

    n = 2000
    rng = np.random.default_rng(7)
    rot = Rotation.random(n, random_state=7).as_matrix()
    obs = np.einsum("nij,kj->nki", rot, ref) + rng.normal(0, 0.002, (n, len(ref), 3))
    obs[rng.random((n, len(ref))) < 0.1] = np.nan
    r, t, _ = fit_rigid(ref, obs)
    # reference: Kabsch by SVD on the same centred, visible markers
    seen = np.isfinite(obs).all(axis=2)
    ok = seen.sum(axis=1) >= 3
    for i in np.flatnonzero(ok)[:200]:
        a = ref[seen[i]] - ref[seen[i]].mean(axis=0)
        b = obs[i, seen[i]] - obs[i, seen[i]].mean(axis=0)
        expected = _rotation_svd((a.T @ b)[None])[0]
        np.testing.assert_allclose(r[i], expected, atol=1e-10)
    assert np.isnan(r[~ok]).all()
    np.testing.assert_allclose(np.linalg.det(r[ok]), 1.0, atol=1e-12)


def test_ill_conditioned_frames_fall_back_to_svd():
    """A cluster turned by 180 deg about an axis gives a repeated eigenvalue in Horn's matrix."""
    ref = REF
    flip = Rotation.from_rotvec([0.0, 0.0, np.pi]).as_matrix()
    obs = (ref @ flip.T)[None]
    r, _, rms = fit_rigid(ref, obs)
    np.testing.assert_allclose(r[0], flip, atol=1e-9)
    assert rms[0] < 1e-9
