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


def _kabsch(h: np.ndarray) -> np.ndarray:
    """Textbook SVD Kabsch, written here (not the module's fallback, which the fits under
    test call on ill-conditioned frames): for covariances ``h = sum a_k b_k^T`` of centred
    reference points a_k and observed b_k, the proper rotation R minimising
    ``sum |R a_k - b_k|^2`` is ``V diag(1, 1, det(V U^T)) U^T`` with ``h = U S V^T``."""
    u, _, vt = np.linalg.svd(h)
    ut = np.swapaxes(u, -1, -2)
    d = np.sign(np.linalg.det(np.swapaxes(vt, -1, -2) @ ut))
    vt[..., 2, :] *= d[..., None]  # V diag(1, 1, d) is V with its last column times d
    return np.swapaxes(vt, -1, -2) @ ut


def test_the_local_kabsch_recovers_rotations():
    rot = Rotation.random(50, random_state=3).as_matrix()
    a = REF - REF.mean(axis=0)
    b = np.einsum("nij,kj->nki", rot, a)
    np.testing.assert_allclose(_kabsch(np.einsum("ki,nkj->nij", a, b)), rot, atol=1e-12)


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
        expected = _kabsch((a.T @ b)[None])[0]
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


def _kabsch_by_pattern(ref, obs):
    """Independent reference: SVD Kabsch (:func:`_kabsch`) per visibility pattern, with
    explicit centroids and residuals; NaN where fewer than 3 markers are seen."""
    n = obs.shape[0]
    rot, trans, rms = np.full((n, 3, 3), np.nan), np.full((n, 3), np.nan), np.full(n, np.nan)
    seen = np.isfinite(obs).all(axis=2)
    for pat in np.unique(seen, axis=0):
        if pat.sum() < 3:
            continue
        at = np.flatnonzero((seen == pat).all(axis=1))
        c_ref = ref[pat].mean(axis=0)
        b = obs[at][:, pat]
        c_obs = b.mean(axis=1)
        h = np.einsum("ki,fkj->fij", ref[pat] - c_ref, b - c_obs[:, None])
        r = _kabsch(h)
        t = c_obs - r @ c_ref
        res = np.einsum("fij,kj->fki", r, ref[pat]) + t[:, None] - b
        rot[at], trans[at] = r, t
        rms[at] = np.sqrt((res**2).sum(axis=2).mean(axis=1))
    return rot, trans, rms


def _occluded_cloud(ref, n, seed, p_hidden=0.25, noise=0.0005):
    """Random rotations (a quarter of them within 0.1 rad of a half turn, where the
    quaternion's scalar part is small), lab-frame offsets, noise and random occlusion."""
    rng = np.random.default_rng(seed)
    rot = Rotation.random(n, random_state=seed)
    axes = rng.normal(size=(n // 4, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    half = Rotation.from_rotvec(axes * (np.pi - rng.uniform(0, 0.1, (n // 4, 1))))
    mats = rot.as_matrix()
    mats[: n // 4] = half.as_matrix()
    obs = np.einsum("nij,kj->nki", mats, ref) + rng.uniform(-3, 3, (n, 1, 3))
    obs += rng.normal(0, noise, obs.shape)
    obs[rng.random(obs.shape[:2]) < p_hidden] = np.nan
    return obs


@pytest.mark.parametrize("k", [4, 6, 22], ids=["4-markers", "6-markers", "22-markers"])
def test_every_visibility_pattern_matches_svd_kabsch(k):
    """Many visibility patterns per call (22 markers: more than a bin count handles), a
    reference far from its origin, half turns: rotation, translation and RMS residual
    equal SVD Kabsch fitted pattern by pattern."""
    rng = np.random.default_rng(k)
    ref = rng.normal(0, 1, (k, 3))
    ref = 0.08 * ref / np.linalg.norm(ref, axis=1, keepdims=True) + [1.2, -0.7, 2.5]
    obs = _occluded_cloud(ref, 3000, seed=k, p_hidden=0.25 if k < 22 else 0.6)
    r, t, rms = fit_rigid(ref, obs)
    er, et, erms = _kabsch_by_pattern(ref, obs)
    np.testing.assert_array_equal(np.isnan(r), np.isnan(er))
    ok = np.isfinite(erms)
    assert ok.sum() > 2000
    np.testing.assert_allclose(r[ok], er[ok], atol=1e-10, rtol=0)
    np.testing.assert_allclose(t[ok], et[ok], atol=1e-9, rtol=0)
    np.testing.assert_allclose(rms[ok], erms[ok], atol=1e-12, rtol=1e-9)
    np.testing.assert_allclose(np.linalg.det(r[ok]), 1.0, atol=1e-12)


def test_rotations_match_scipy_align_vectors():
    ref = REF + [0.5, 0.5, 1.0]
    obs = _occluded_cloud(ref, 400, seed=11, p_hidden=0.15, noise=0.001)
    r, _, _ = fit_rigid(ref, obs)
    seen = np.isfinite(obs).all(axis=2)
    checked = 0
    for i in np.flatnonzero(seen.sum(axis=1) >= 3):
        a, b = ref[seen[i]], obs[i, seen[i]]
        expected, _ = Rotation.align_vectors(b - b.mean(axis=0), a - a.mean(axis=0))
        np.testing.assert_allclose(r[i], expected.as_matrix(), atol=1e-9)
        checked += 1
    assert checked > 300


def test_degenerate_pattern_is_rejected_only_where_it_occurs():
    # markers 0, 1, 2 on a line: frames seeing only them give NaN, other patterns fit
    ref = np.array([[0.0, 0, 0], [0.05, 0, 0], [0.1, 0, 0], [0.02, 0.08, 0.0], [0.0, 0.03, 0.07]])
    obs = _occluded_cloud(ref, 200, seed=2, p_hidden=0.0, noise=0.0)
    obs[:50, 3:] = np.nan  # only the collinear three
    obs[50:100, 4] = np.nan  # a plane: fine
    r, t, rms = fit_rigid(ref, obs)
    assert np.isnan(r[:50]).all() and np.isnan(t[:50]).all() and np.isnan(rms[:50]).all()
    er, _, _ = _kabsch_by_pattern(ref, obs)
    np.testing.assert_allclose(r[50:], er[50:], atol=1e-10)


def test_reference_from_frames_equals_mean_of_svd_fits_to_the_first_frame():
    obs = _occluded_cloud(REF, 900, seed=4, p_hidden=0.02, noise=0.0005)
    full = np.flatnonzero(np.isfinite(obs).all(axis=(1, 2)))
    for max_frames in (None, 100):
        idx = full
        if max_frames is not None:
            idx = full[np.unique(np.linspace(0, full.size - 1, max_frames).round().astype(int))]
        frames = obs[idx]
        first = frames[0] - frames[0].mean(axis=0)
        b = frames - frames.mean(axis=1, keepdims=True)
        r = _kabsch(np.einsum("ki,fkj->fij", first, b))
        t = frames.mean(axis=1) - np.einsum("fij,j->fi", r, first.mean(axis=0))
        expected = np.einsum("fji,fkj->fki", r, frames - t[:, None]).mean(axis=0)
        got = reference_from_frames(obs, min_frames=10, max_frames=max_frames)
        np.testing.assert_allclose(got, expected, atol=1e-12)
    assert np.isnan(reference_from_frames(obs[:5], min_frames=10)).all()


def test_transform_points_and_covariance_solver_match_direct_formulas():
    from pipeline.kinematics.rigid import _rotation_from_covariance, _rotation_svd

    rng = np.random.default_rng(8)
    rot = Rotation.random(300, random_state=8).as_matrix()
    trans = rng.normal(size=(300, 3))
    rot[5] = np.nan
    local = rng.normal(size=(4, 3))
    got = transform_points(rot, trans, local)
    np.testing.assert_allclose(got, np.einsum("nij,lj->nli", rot, local) + trans[:, None], atol=1e-14)
    assert np.isnan(got[5]).all() and got.flags.c_contiguous
    h = rng.normal(size=(300, 3, 3))
    e0 = 0.5 * (np.einsum("nij,nij->n", h, h) + 3.0)  # any upper bound of the eigenvalue
    e0 = np.maximum(e0, np.linalg.svd(h, compute_uv=False).sum(axis=1) + 1e-3)
    ok = rng.random(300) < 0.9
    r = _rotation_from_covariance(h, e0, ok)
    assert np.isnan(r[~ok]).all()
    np.testing.assert_allclose(r[ok], _kabsch(h[ok]), atol=1e-9)
    np.testing.assert_allclose(_rotation_svd(h[ok]), _kabsch(h[ok]), atol=1e-12)  # the fallback too
