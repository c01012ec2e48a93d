"""Angles stage: YXY / TT columns against SciPy-made rotations, gimbal lock, unwrap, mirroring."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
from scipy.spatial.transform import Rotation
from test_stage_frames import IAD, NAMES, synth_landmarks

from pipeline.io.trial import MarkerStream, Trial, TrialInfo
from pipeline.mapping import MarkerMapping
from pipeline.stages import angles as stage
from pipeline.stages import frames as frames_stage
from pipeline.stages import landmarks as landmarks_stage
from pipeline.stages.angles import AngleParams
from pipeline.stages.landmarks import INTERPOLATED, MISSING, RECONSTRUCTED, Landmarks


def _wrap(a):
    return (np.asarray(a) + 180.0) % 360.0 - 180.0


def _angles(lm, trunk="paper", params: AngleParams | None = None):
    fr = frames_stage.run(lm, trunk, IAD)
    return stage.run(fr, lm, params or AngleParams())


def _method(table: pa.Table, method: str) -> dict[str, np.ndarray]:
    mask = np.asarray(table.column("method").to_numpy(zero_copy_only=False) == method)
    return {c: table.column(c).to_numpy(zero_copy_only=False)[mask] for c in table.column_names}


def test_columns_follow_the_paper_definitions():
    rng = np.random.default_rng(0)
    n = 200
    yxy = np.stack([rng.uniform(-170, 170, n), rng.uniform(-170, -10, n),
                    rng.uniform(-170, 170, n)], 1)
    lm, _, _ = synth_landmarks(yxy)
    table = _angles(lm, params=AngleParams(unwrap=False))
    assert table.schema.names == stage.schema().names and table.num_rows == 2 * n
    y, t = _method(table, "yxy"), _method(table, "tt")
    np.testing.assert_allclose(y["plane_of_elevation_deg"], yxy[:, 0], atol=1e-9)
    np.testing.assert_allclose(y["elevation_deg"], -yxy[:, 1], atol=1e-9)
    np.testing.assert_allclose(y["internal_rotation_deg"], yxy[:, 2], atol=1e-9)
    np.testing.assert_allclose(t["plane_of_elevation_deg"], yxy[:, 0], atol=1e-9)
    np.testing.assert_allclose(t["elevation_deg"], -yxy[:, 1], atol=1e-9)
    np.testing.assert_allclose(_wrap(t["internal_rotation_deg"] - yxy[:, 0] - yxy[:, 2]), 0,
                               atol=1e-9)
    assert set(y["reference_frame"]) == {"trunk"} and set(y["landmarks_status"]) == {"observed"}
    assert not y["gimbal_lock"].any() and not t["humerus_fallback"].any()
    np.testing.assert_array_equal(y["frame"], lm.frame)
    np.testing.assert_array_equal(t["time_s"], lm.time_s)


def test_gimbal_lock_tt_rotation_defined_yxy_not():
    rho = np.linspace(-40, 40, 9)
    lm, _, r_rel = synth_landmarks(np.stack([rho, np.zeros(9), np.zeros(9)], 1))
    # arm exactly at the side: the shoulder rotation is a pure rotation about y
    np.testing.assert_allclose(r_rel, Rotation.from_euler("y", rho[:, None], degrees=True).as_matrix(),
                               atol=1e-15)
    table = _angles(lm)
    y, t = _method(table, "yxy"), _method(table, "tt")
    assert t["gimbal_lock"].all() and y["gimbal_lock"].all()
    assert np.isnan(t["plane_of_elevation_deg"]).all() and np.isnan(y["internal_rotation_deg"]).all()
    np.testing.assert_allclose(t["internal_rotation_deg"], rho, atol=1e-6)
    np.testing.assert_allclose(t["elevation_deg"], 0.0, atol=1e-6)


def test_unwrap_keeps_rotation_continuous_across_180():
    n = 100
    rot = np.linspace(150, 210, n)  # TT internal rotation crossing +180
    plane = np.full(n, 30.0)
    yxy = np.stack([plane, np.full(n, -60.0), rot - plane], 1)
    lm, _, _ = synth_landmarks(yxy)
    t = _method(_angles(lm), "tt")
    np.testing.assert_allclose(t["internal_rotation_deg"], rot, atol=1e-9)
    raw = _method(_angles(lm, params=AngleParams(unwrap=False)), "tt")["internal_rotation_deg"]
    assert raw.max() <= 180 and np.abs(np.diff(raw)).max() > 300


def test_nan_frames_and_status():
    n = 30
    lm, _, _ = synth_landmarks(np.tile([20.0, -50.0, 10.0], (n, 1)))
    pos, st = lm.positions.copy(), lm.status.copy()
    pos[5:8, NAMES.index("c7")] = np.nan
    st[5:8, NAMES.index("c7")] = MISSING
    st[10:12, NAMES.index("medial_epicondyle")] = RECONSTRUCTED
    st[15, NAMES.index("wheel_centre_left")] = INTERPOLATED
    pos[20:22, NAMES.index("ulnar_styloid")] = np.nan  # epicondyle fallback: still defined
    st[20:22, NAMES.index("ulnar_styloid")] = MISSING
    st[25, NAMES.index("wheelchair_front")] = MISSING  # not used by the paper trunk
    lm2 = Landmarks(lm.names, pos, st, lm.frame, lm.time_s, source="s.mcap")
    t = _method(_angles(lm2), "tt")
    assert np.isnan(t["elevation_deg"][5:8]).all() and np.isfinite(t["elevation_deg"][8:]).all()
    status = t["landmarks_status"]
    assert list(status[5:8]) == ["missing"] * 3 and list(status[10:12]) == ["reconstructed"] * 2
    assert status[15] == "interpolated" and status[25] == "observed"
    assert list(status[20:22]) == ["observed"] * 2 and t["humerus_fallback"][20:22].all()
    assert not t["gimbal_lock"][5:8].any()  # undefined because missing, not gimbal lock
    np.testing.assert_allclose(t["plane_of_elevation_deg"][20:22], 20.0, atol=1e-9)


def _markers_trial(lm: Landmarks, side: str, labels: tuple[str, ...]) -> Trial:
    n = lm.n_frames
    ms = MarkerStream(labels, lm.positions, lm.frame, np.arange(n) * 8_333_333, np.arange(n), 120.0)
    return Trial(TrialInfo("P01", side=side), ms, source=f"{side}.mcap")


def test_left_trial_mirrored_gives_the_right_trial_angles():
    rng = np.random.default_rng(5)
    n = 120
    yxy = np.stack([rng.uniform(-60, 90, n), rng.uniform(-120, -15, n), rng.uniform(-90, 90, n)], 1)
    lm, _, _ = synth_landmarks(yxy, seed=9)
    labels = tuple(x.upper() for x in NAMES)
    mapping = MarkerMapping.from_dict({"landmarks": dict(zip(NAMES, labels, strict=True))})
    right = landmarks_stage.run(_markers_trial(lm, "right", labels), mapping)
    # the left recording: every marker reflected through an arbitrary fixed plane; the image
    # of the right wheel centre is the left recording's left wheel centre (and so on)
    normal = np.array([0.3, -0.9, 0.2]) / np.linalg.norm([0.3, -0.9, 0.2])
    d = (lm.positions - [1.0, 2.0, 0.5]) @ normal
    left_pos = lm.positions - 2 * d[..., None] * normal
    swap = {"wheel_centre_left": "wheel_centre_right", "wheel_centre_right": "wheel_centre_left",
            "wheelchair_rear_left": "wheelchair_rear_right",
            "wheelchair_rear_right": "wheelchair_rear_left"}
    left_mapping = MarkerMapping.from_dict(
        {"landmarks": {swap.get(nm, nm): lab for nm, lab in zip(NAMES, labels, strict=True)}}
    )
    left_lm = Landmarks(lm.names, left_pos, lm.status, lm.frame, lm.time_s)
    left = landmarks_stage.run(_markers_trial(left_lm, "left", labels), left_mapping)
    for trunk in ("paper", "wheelchair"):
        a_r, a_l = _angles(right, trunk), _angles(left, trunk)
        for col in ("plane_of_elevation_deg", "elevation_deg", "internal_rotation_deg"):
            np.testing.assert_allclose(a_l.column(col).to_numpy(), a_r.column(col).to_numpy(),
                                       atol=1e-9, err_msg=f"{trunk} {col}")
    t = _method(_angles(left), "tt")
    np.testing.assert_allclose(t["elevation_deg"], -yxy[:, 1], atol=1e-9)


def test_conforms_to_the_angles_schema_with_id_and_statistics_columns():
    from pipeline.io import tables
    lm, _, _ = synth_landmarks(np.tile([20.0, -50.0, 10.0], (10, 1)))
    table = _angles(lm)
    n = table.num_rows
    extra = {"participant": pa.array(["P01"] * n), "session": pa.array(["1"] * n),
             "trial": pa.array(["1"] * n), "sprint": pa.array([1] * n, pa.int32()),
             "side": pa.array(["right"] * n), "phase": pa.array([None] * n, pa.string()),
             "cycle": pa.array([None] * n, pa.int32()), "included": pa.array([False] * n),
             "qc_ok": pa.array([True] * n)}
    full = pa.table({**extra, **{c: table.column(c) for c in table.column_names}})
    out = tables.conform(full, "angles")
    spec_names = [f["name"] for f in tables.table_spec("angles")["fields"]]
    assert out.schema.names == spec_names
    assert spec_names[:5] == ["participant", "session", "trial", "sprint", "side"]
    for f in stage.schema():
        assert tables.load_schema("angles").field(f.name).type == f.type


def test_the_unwrap_restarts_where_noise_sets_the_plane_near_the_side():
    """The arm passing close to the side (elevation 0.05-0.5°, the plane set by noise and
    flipping by ~180°) in every one of 6 cycles, elsewhere at 40° elevation: the plane and
    YXY rotation stay the computed angles near the side, so no whole turns pile up over the
    trial (each cycle's 40° stretch has the truth's plane and rotation, not a multiple of 360°
    away); TT's internal rotation is defined there and is continuous."""
    rng = np.random.default_rng(11)
    parts = []
    for _ in range(6):
        far = np.stack([np.full(20, 30.0), np.full(20, -40.0), np.full(20, 20.0)], 1)
        near = np.stack([rng.choice([-170.0, 10.0], 8) + rng.normal(0, 5, 8), -rng.uniform(0.05, 0.5, 8),
                         np.zeros(8)], 1)
        near[:, 2] = 50.0 - near[:, 0]  # TT rotation theta1 + theta3 = 50 throughout
        parts += [far, near]
    yxy = np.concatenate(parts)
    lm, _, _ = synth_landmarks(yxy)
    y, t = _method(_angles(lm), "yxy"), _method(_angles(lm), "tt")
    far = np.abs(yxy[:, 1]) > 10
    for m in (y, t):
        np.testing.assert_allclose(m["plane_of_elevation_deg"][far], 30.0, atol=1e-6)
    np.testing.assert_allclose(y["internal_rotation_deg"][far], 20.0, atol=1e-6)
    assert (np.abs(y["plane_of_elevation_deg"]) <= 180.0).all()
    np.testing.assert_allclose(t["internal_rotation_deg"][~far], 50.0, atol=1e-6)
    # without the restart (0°), the flips were carried on: whole turns away from the truth
    carried = _method(_angles(lm, params=AngleParams(unwrap_restart_below_deg=0.0)), "yxy")
    assert np.abs(carried["plane_of_elevation_deg"][far] - 30.0).max() >= 359.0
