"""Least-squares rigid fits of marker clusters (vectorised, NaN-aware Kabsch/Söderkvist).

A rigid cluster of K markers has a *reference* configuration (K, 3) in some local frame. In
each frame we find the rotation R and translation t that best map the visible reference
markers onto the observed ones, ``observed ≈ R @ reference + t`` in the least-squares sense
(Söderkvist & Wedin 1993), using only the markers seen in that frame. Frames with fewer than
``min_markers`` visible markers, or with visible markers (nearly) collinear, give NaN.

Examples
--------
>>> import numpy as np
>>> ref = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]], dtype=float)
>>> obs = (ref + [1.0, 2.0, 3.0])[None]          # pure translation, one frame
>>> R, t, rms = fit_rigid(ref, obs)
>>> bool(np.allclose(R[0], np.eye(3))), bool(np.allclose(t[0], [1, 2, 3])), bool(rms[0] < 1e-12)
(True, True, True)
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import ShapeError

__all__ = ["fit_rigid", "reference_from_frames", "transform_points"]


def fit_rigid(
    reference: np.ndarray,
    observed: np.ndarray,
    min_markers: int = 3,
    collinear_tol_m: float = 1e-4,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame rigid transform from a reference cluster to observed markers.

    Parameters
    ----------
    reference
        (K, 3) marker coordinates in the cluster's local frame (m).
    observed
        (N, K, 3) observed marker positions (m), NaN where occluded.
    min_markers
        Minimum number of visible markers for a fit (at least 3).
    collinear_tol_m
        Frames whose visible markers spread less than this (second singular value of the
        centred marker cloud, m) off a line are rejected as degenerate.

    Returns
    -------
    R : (N, 3, 3) rotations, proper (det = +1); NaN where no fit.
    t : (N, 3) translations (m); NaN where no fit.
    rms : (N,) root-mean-square residual of the visible markers (m); NaN where no fit.
    """
    ref = np.asarray(reference, dtype=np.float64)
    obs = np.asarray(observed, dtype=np.float64)
    if ref.ndim != 2 or ref.shape[1] != 3:
        raise ShapeError(f"reference must be (K, 3), got {ref.shape}")
    if obs.ndim != 3 or obs.shape[1:] != ref.shape:
        raise ShapeError(f"observed must be (N, {ref.shape[0]}, 3), got {obs.shape}")
    if min_markers < 3:
        raise ShapeError("min_markers must be at least 3")
    n = obs.shape[0]
    seen = np.all(np.isfinite(obs), axis=2) & np.all(np.isfinite(ref), axis=1)[None, :]
    w = seen.astype(np.float64)  # (N, K)
    count = w.sum(axis=1)  # (N,)
    ok = count >= min_markers
    safe = np.where(ok, count, 1.0)
    obs0 = np.where(seen[..., None], obs, 0.0)
    ref0 = np.where(seen[..., None], ref[None], 0.0)
    c_obs = obs0.sum(axis=1) / safe[:, None]
    c_ref = ref0.sum(axis=1) / safe[:, None]
    a = (ref0 - c_ref[:, None, :]) * w[..., None]  # (N, K, 3)
    b = (obs0 - c_obs[:, None, :]) * w[..., None]
    h = np.einsum("nki,nkj->nij", a, b)  # (N, 3, 3) cross-covariance
    u, s, vt = np.linalg.svd(h)
    v = np.swapaxes(vt, 1, 2)
    ut = np.swapaxes(u, 1, 2)
    d = np.sign(np.linalg.det(v @ ut))
    d = np.where(d == 0, 1.0, d)
    diag = np.ones((n, 3))
    diag[:, 2] = d
    rot = (v * diag[:, None, :]) @ ut
    # degenerate geometry: the reference cloud of the visible markers must span a plane
    sv_ref = np.linalg.svd(np.einsum("nki,nkj->nij", a, a), compute_uv=False)
    ok &= np.sqrt(np.maximum(sv_ref[:, 1], 0.0)) > collinear_tol_m
    trans = c_obs - np.einsum("nij,nj->ni", rot, c_ref)
    pred = np.einsum("nij,kj->nki", rot, ref) + trans[:, None, :]
    res2 = np.where(seen, np.sum((pred - np.where(seen[..., None], obs, 0.0)) ** 2, axis=2), 0.0)
    rms = np.sqrt(res2.sum(axis=1) / safe)
    rot[~ok] = np.nan
    trans[~ok] = np.nan
    rms[~ok] = np.nan
    return rot, trans, rms


def transform_points(rot: np.ndarray, trans: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Map local points (L, 3) through per-frame transforms: (N, L, 3) = R @ p + t."""
    local = np.asarray(local, dtype=np.float64)
    if local.ndim != 2 or local.shape[1] != 3:
        raise ShapeError(f"local must be (L, 3), got {local.shape}")
    return np.einsum("nij,lj->nli", rot, local) + trans[:, None, :]


def reference_from_frames(observed: np.ndarray, min_frames: int = 1) -> np.ndarray:
    """A reference configuration from the frames where every marker is seen.

    The first fully visible frame is the initial reference; every fully visible frame is then
    fitted to it and the fitted local coordinates are averaged, which reduces noise.

    Parameters
    ----------
    observed
        (N, K, 3) marker positions (m), NaN where occluded.
    min_frames
        Minimum number of fully visible frames.

    Returns
    -------
    (K, 3) reference coordinates, or all-NaN if fewer than ``min_frames`` frames qualify.
    """
    obs = np.asarray(observed, dtype=np.float64)
    full = np.all(np.isfinite(obs), axis=(1, 2))
    if full.sum() < max(min_frames, 1):
        return np.full(obs.shape[1:], np.nan)
    frames = obs[full]
    first = frames[0] - frames[0].mean(axis=0)
    rot, trans, _ = fit_rigid(first, frames)
    good = np.all(np.isfinite(rot), axis=(1, 2))
    if not good.any():
        return np.full(obs.shape[1:], np.nan)
    # local = R^T (observed - t)
    local = np.einsum("nji,nkj->nki", rot[good], frames[good] - trans[good][:, None, :])
    return local.mean(axis=0)
