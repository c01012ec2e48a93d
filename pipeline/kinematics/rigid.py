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
    e0 = 0.5 * (np.einsum("nki,nki->n", a, a) + np.einsum("nki,nki->n", b, b))
    rot = _rotation_from_covariance(h, e0, ok)
    # degenerate geometry: the visible reference markers must span a plane. The reference is
    # fixed, so this depends only on which markers are seen: check each visibility pattern once.
    pattern = seen.astype(np.int64) @ (1 << np.arange(seen.shape[1], dtype=np.int64))
    for pat in np.unique(pattern[ok]):
        sel = ((int(pat) >> np.arange(seen.shape[1])) & 1).astype(bool)
        pts = ref[sel] - ref[sel].mean(axis=0)
        sv = np.linalg.svd(pts, compute_uv=False)
        if not (sv.size > 1 and sv[1] / np.sqrt(max(sel.sum(), 1)) > collinear_tol_m):
            ok &= pattern != pat
    trans = c_obs - np.einsum("nij,nj->ni", rot, c_ref)
    pred = np.einsum("nij,kj->nki", rot, ref) + trans[:, None, :]
    res2 = np.where(seen, np.sum((pred - np.where(seen[..., None], obs, 0.0)) ** 2, axis=2), 0.0)
    rms = np.sqrt(res2.sum(axis=1) / safe)
    rot[~ok] = np.nan
    trans[~ok] = np.nan
    rms[~ok] = np.nan
    return rot, trans, rms


def _adjugate_column(m: dict[tuple[int, int], np.ndarray], j: int) -> list[np.ndarray]:
    """Column ``j`` of the adjugate of a stack of symmetric 4x4 matrices given entrywise."""

    def det3(r: list[int], c: list[int]) -> np.ndarray:
        (a, b, cc), (d, e, f), (g, h, i) = ([m[ri, ci] for ci in c] for ri in r)
        return a * (e * i - f * h) - b * (d * i - f * g) + cc * (d * h - e * g)

    out = []
    for i in range(4):
        rows = [r for r in range(4) if r != j]
        cols = [c for c in range(4) if c != i]
        out.append(((-1) ** (i + j)) * det3(rows, cols))
    return out


def _rotation_from_covariance(h: np.ndarray, e0: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Proper rotations maximising tr(R h) per frame (Horn's quaternion, QCP eigenvalue).

    The largest eigenvalue of Horn's symmetric 4x4 matrix is found by Newton iterations on
    its characteristic polynomial from the upper bound ``e0`` (Theobald 2005), the
    eigenvector from the adjugate of (K - lambda I). Frames where that is ill-conditioned (a
    nearly repeated largest eigenvalue) are solved by SVD (Kabsch with the reflection fix).
    """
    n = h.shape[0]
    sxx, sxy, sxz = h[:, 0, 0], h[:, 0, 1], h[:, 0, 2]
    syx, syy, syz = h[:, 1, 0], h[:, 1, 1], h[:, 1, 2]
    szx, szy, szz = h[:, 2, 0], h[:, 2, 1], h[:, 2, 2]
    k = {
        (0, 0): sxx + syy + szz, (0, 1): syz - szy, (0, 2): szx - sxz, (0, 3): sxy - syx,
        (1, 1): sxx - syy - szz, (1, 2): sxy + syx, (1, 3): szx + sxz,
        (2, 2): -sxx + syy - szz, (2, 3): syz + szy,
        (3, 3): -sxx - syy + szz,
    }
    for (i, j) in list(k):
        k[j, i] = k[i, j]
    # characteristic polynomial of the traceless K: x^4 + c2 x^2 + c1 x + c0
    c2 = -2.0 * np.einsum("nij,nij->n", h, h)
    c1 = -8.0 * (
        sxx * (syy * szz - syz * szy) - sxy * (syx * szz - syz * szx) + sxz * (syx * szy - syy * szx)
    )
    col0 = _adjugate_column(k, 0)
    c0 = sum(k[0, i] * col0[i] for i in range(4))  # det(K) by the first row
    lam = e0.copy()
    for _ in range(50):
        lam2 = lam * lam
        p = (lam2 + c2) * lam2 + c1 * lam + c0
        dp = 4.0 * lam2 * lam + 2.0 * c2 * lam + c1
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(dp != 0, p / dp, 0.0)
        lam = lam - step
        if not np.any(np.abs(step) > 1e-14 * np.maximum(np.abs(lam), 1e-300)):
            break
    a = {key: (val - lam if key[0] == key[1] else val) for key, val in k.items()}
    cols = [np.stack(_adjugate_column(a, j), axis=1) for j in range(4)]  # 4 x (N, 4)
    norms = np.stack([np.einsum("ni,ni->n", c, c) for c in cols], axis=1)  # (N, 4)
    best = np.argmax(norms, axis=1)
    q = np.stack(cols, axis=1)[np.arange(n), best]  # (N, 4)
    qn = np.sqrt(norms[np.arange(n), best])
    scale = np.maximum(e0, 1e-300)
    good = ok & np.isfinite(qn) & (qn > 1e-9 * scale**3)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = q / qn[:, None]
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    rot = np.empty((n, 3, 3))
    rot[:, 0, 0] = w * w + x * x - y * y - z * z
    rot[:, 0, 1] = 2 * (x * y - w * z)
    rot[:, 0, 2] = 2 * (x * z + w * y)
    rot[:, 1, 0] = 2 * (x * y + w * z)
    rot[:, 1, 1] = w * w - x * x + y * y - z * z
    rot[:, 1, 2] = 2 * (y * z - w * x)
    rot[:, 2, 0] = 2 * (x * z - w * y)
    rot[:, 2, 1] = 2 * (y * z + w * x)
    rot[:, 2, 2] = w * w - x * x - y * y + z * z
    hard = ok & ~good
    if hard.any():
        rot[hard] = _rotation_svd(h[hard])
    return rot


def _rotation_svd(h: np.ndarray) -> np.ndarray:
    """Kabsch by SVD with the reflection fix (the reference implementation)."""
    u, _s, vt = np.linalg.svd(h)
    v = np.swapaxes(vt, 1, 2)
    ut = np.swapaxes(u, 1, 2)
    d = np.sign(np.linalg.det(v @ ut))
    d = np.where(d == 0, 1.0, d)
    diag = np.ones((h.shape[0], 3))
    diag[:, 2] = d
    return (v * diag[:, None, :]) @ ut


def transform_points(rot: np.ndarray, trans: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Map local points (L, 3) through per-frame transforms: (N, L, 3) = R @ p + t."""
    local = np.asarray(local, dtype=np.float64)
    if local.ndim != 2 or local.shape[1] != 3:
        raise ShapeError(f"local must be (L, 3), got {local.shape}")
    return np.einsum("nij,lj->nli", rot, local) + trans[:, None, :]


def reference_from_frames(
    observed: np.ndarray, min_frames: int = 1, max_frames: int | None = None
) -> np.ndarray:
    """A reference configuration from the frames where every marker is seen.

    The first fully visible frame is the initial reference; every fully visible frame is then
    fitted to it and the fitted local coordinates are averaged, which reduces noise.

    Parameters
    ----------
    observed
        (N, K, 3) marker positions (m), NaN where occluded.
    min_frames
        Minimum number of fully visible frames.
    max_frames
        Use at most this many fully visible frames, evenly spread over the trial (the
        average of a few hundred frames already has negligible noise); None: all.

    Returns
    -------
    (K, 3) reference coordinates, or all-NaN if fewer than ``min_frames`` frames qualify.
    """
    obs = np.asarray(observed, dtype=np.float64)
    full = np.all(np.isfinite(obs), axis=(1, 2))
    if full.sum() < max(min_frames, 1):
        return np.full(obs.shape[1:], np.nan)
    idx = np.flatnonzero(full)
    if max_frames is not None and idx.size > max_frames:
        idx = idx[np.unique(np.linspace(0, idx.size - 1, max(int(max_frames), 1)).round().astype(int))]
    frames = obs[idx]
    first = frames[0] - frames[0].mean(axis=0)
    rot, trans, _ = fit_rigid(first, frames)
    good = np.all(np.isfinite(rot), axis=(1, 2))
    if not good.any():
        return np.full(obs.shape[1:], np.nan)
    # local = R^T (observed - t)
    local = np.einsum("nji,nkj->nki", rot[good], frames[good] - trans[good][:, None, :])
    return local.mean(axis=0)
