"""Ground-truth angles and forward kinematics of the right-side scene (noise-free).

Lab frame (OptiTrack-like, deliberately not ISB): x forward (sprint direction), y to the
left, z up, metres. The chair translates along +x; its median plane is ``y = chair_y0``.

* Trunk (the paper's frame): forward inclination ``beta`` about the mediolateral axis only,
  ``y_t = (sin b, 0, cos b)`` (T12 -> C7), ``x_t = (cos b, 0, -sin b)`` (forward),
  ``z_t = x_t x y_t = (0, -1, 0)`` (to the right, from the left to the right wheel centre).
* Humerus relative to the trunk from the Tilt-and-Torsion angles with SciPy:
  ``R_rel = Rotation.from_euler("YXY", [plane, -elevation, tt_ir - plane], degrees=True)``,
  ``R_humerus = R_trunk @ R_rel`` (columns are the x, y, z axes in lab coordinates).
* Acromion = GH + 0.17 IAD along trunk y (Rab et al.); elbow centre ``E = GH - L_h y_h``;
  epicondyles ``E +/- (w/2) z_h`` (lateral is +z, to the right); ulnar styloid
  ``E + L_f (-cos(flex) y_h + sin(flex) x_h)``: the ISB humerus frame (Wu 2005, with the
  forearm) rebuilt from these landmarks is exactly ``R_humerus``.
* Forearm frame ``R_f = R_h @ Rz(flex)`` about ``z_h`` through E. Wheel markers turn about
  the axle (+y) by the wheel angle ``theta = theta0 + x / 0.31``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.simulate.params import WHEEL_RADIUS_M, ParticipantParams, TrialParams
from pipeline.simulate.timeline import Timeline

__all__ = ["Scene", "angle_patterns", "right_scene"]

_TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class Scene:
    """Noise-free right-side scene at the marker frames.

    ``angles``: name -> (N,) degrees (``plane``, ``elevation``, ``tt_ir``, ``flexion``,
    ``trunk``). ``landmarks``: canonical name -> (N, 3) m (plus ``glenohumeral``).
    ``markers``: right-side label -> (N, 3) m. ``R_trunk``, ``R_humerus``: (N, 3, 3).
    ``displacement``: (N,) chair x displacement (m); ``wheel_angle``: (N,) rad.
    """

    angles: dict[str, np.ndarray]
    landmarks: dict[str, np.ndarray]
    markers: dict[str, np.ndarray]
    R_trunk: np.ndarray
    R_humerus: np.ndarray
    displacement: np.ndarray
    speed: np.ndarray
    wheel_angle: np.ndarray


def angle_patterns(pp: ParticipantParams, phi: np.ndarray) -> dict[str, np.ndarray]:
    """True angles (degrees) at cumulative cycle phase ``phi`` (see ParticipantParams)."""
    a = _TWO_PI * phi
    flex = pp.flex_mean + pp.flex_amp * np.cos(a - _TWO_PI * pp.flex_lag)
    return {
        "plane": pp.plane_mean - pp.plane_amp * np.cos(a) + pp.plane_h2 * np.sin(2.0 * a),
        "elevation": pp.elev_mean + pp.elev_amp * np.cos(a - _TWO_PI * pp.elev_lag),
        "tt_ir": pp.ir_mean + pp.ir_amp * np.sin(a - _TWO_PI * pp.ir_lag),
        "flexion": np.clip(flex, 30.0, 110.0),
        "trunk": pp.trunk_incl_deg + pp.trunk_osc_deg * 0.5 * (1.0 - np.cos(a)),
    }


def _apply(R: np.ndarray, local: np.ndarray) -> np.ndarray:
    """(N,3,3) @ (K,3) -> (N,K,3)."""
    return np.einsum("nij,kj->nki", R, local)


def right_scene(pp: ParticipantParams, tp: TrialParams, tl: Timeline, t: np.ndarray) -> Scene:
    """Evaluate the noise-free right-side scene at simulation times ``t`` (s)."""
    n = t.shape[0]
    ang = angle_patterns(pp, tl.phase(t))
    disp = tl.displacement(t)
    speed = tl.speed(t)
    origin = np.zeros((n, 3))
    origin[:, 0] = tp.chair_x0_m + disp
    origin[:, 1] = tp.chair_y0_m
    half = 0.5 * pp.track_m
    wc_right = origin + np.array([0.0, -half, WHEEL_RADIUS_M])
    wc_left = origin + np.array([0.0, half, WHEEL_RADIUS_M])

    beta = np.deg2rad(ang["trunk"])
    sb, cb = np.sin(beta), np.cos(beta)
    R_t = np.zeros((n, 3, 3))
    R_t[:, 0, 0], R_t[:, 2, 0] = cb, -sb  # x_t
    R_t[:, 0, 1], R_t[:, 2, 1] = sb, cb  # y_t
    R_t[:, 1, 2] = -1.0  # z_t
    x_t, y_t, z_t = R_t[:, :, 0], R_t[:, :, 1], R_t[:, :, 2]

    hip = origin + np.array([pp.hip_x_m, 0.0, pp.hip_z_m])
    t12 = hip + pp.t12_height_m * y_t - pp.back_depth_m * x_t
    c7 = t12 + pp.trunk_length_m * y_t
    iad = pp.inter_acromial_m
    acromion = c7 + pp.gh_forward_m * x_t - pp.gh_below_c7_m * y_t + 0.5 * iad * z_t
    gh = acromion - 0.17 * iad * y_t

    euler = np.stack([ang["plane"], -ang["elevation"], ang["tt_ir"] - ang["plane"]], axis=1)
    R_rel = Rotation.from_euler("YXY", euler, degrees=True).as_matrix()
    R_h = R_t @ R_rel
    x_h, y_h, z_h = R_h[:, :, 0], R_h[:, :, 1], R_h[:, :, 2]
    elbow = gh - pp.humerus_m * y_h
    hw = 0.5 * pp.epicondyle_width_m
    lat = elbow + hw * z_h
    med = elbow - hw * z_h
    fl = np.deg2rad(ang["flexion"])
    sf, cf = np.sin(fl), np.cos(fl)
    styloid = elbow + pp.forearm_m * (-cf[:, None] * y_h + sf[:, None] * x_h)

    # forearm frame: rotate the humerus frame about z_h by the flexion
    Rz = np.zeros((n, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = cf, -sf, sf, cf, 1.0
    R_f = R_h @ Rz

    wheel_angle = tp.wheel_angle0_rad + disp / WHEEL_RADIUS_M
    ca, sa = np.cos(wheel_angle), np.sin(wheel_angle)
    R_w = np.zeros((n, 3, 3))
    R_w[:, 0, 0], R_w[:, 0, 2], R_w[:, 1, 1], R_w[:, 2, 0], R_w[:, 2, 2] = ca, sa, 1.0, -sa, ca

    arm = gh[:, None, :] + _apply(R_h, pp.arm_cluster)
    fore = elbow[:, None, :] + _apply(R_f, pp.forearm_cluster)
    chair = wc_right[:, None, :] + pp.chair_cluster[None, :, :]
    wheel = wc_right[:, None, :] + _apply(R_w, pp.wheel_cluster)

    landmarks = {
        "c7": c7,
        "t12": t12,
        "acromion": acromion,
        "lateral_epicondyle": lat,
        "medial_epicondyle": med,
        "ulnar_styloid": styloid,
        "wheel_centre_left": wc_left,
        "wheel_centre_right": wc_right,
        "glenohumeral": gh,
    }
    markers = {
        "C7": c7,
        "T12": t12,
        "AcromionR": acromion,
        "LateralEpicondyleR": lat,
        "MedialEpicondyleR": med,
        "UlnarStyloidR": styloid,
        "WheelCentreL": wc_left,
        "WheelCentreR": wc_right,
    }
    for name, arr in (("ArmR", arm), ("ForearmR", fore), ("Chair", chair), ("WheelR", wheel)):
        for k in range(arr.shape[1]):
            markers[f"{name}{k + 1}"] = arr[:, k, :]
    return Scene(ang, landmarks, markers, R_t, R_h, disp, speed, wheel_angle)
