"""Euler YXY and Tilt-and-Torsion angles against the paper's glossary, SciPy and closed forms.

Rotations under test are built independently of ``pipeline.kinematics.angles``: with SciPy
(``Rotation.from_rotvec`` for the geometric TT definition, tilt about a horizontal axis then
torsion about the humerus' final axis; ``Rotation.from_euler("YXY")`` for Euler angles).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from pipeline.errors import ShapeError
from pipeline.kinematics import (
    tt_angles,
    tt_to_matrix,
    tt_to_yxy,
    unwrap_deg,
    wrap_deg,
    yxy_angles,
    yxy_to_isb_branch,
    yxy_to_matrix,
    yxy_to_tt,
)

pytestmark = pytest.mark.filterwarnings("error")

TOL = 1e-9  # deg


def tt_rotation(plane: float, elevation: float, rotation: float) -> np.ndarray:
    """TT forward kinematics, geometrically (Campeau-Lecours et al. 2020), without Euler angles.

    Tilt by ``elevation`` about the trunk x axis turned by ``plane`` about y (the elevation
    is a negative rotation about that axis, ISB sign), then torsion by ``rotation`` about the
    humerus' final long axis (= rotation about y applied first).
    """
    p = np.radians(plane)
    axis = np.array([np.cos(p), 0.0, -np.sin(p)])  # Ry(plane) @ x
    tilt = Rotation.from_rotvec(-np.radians(elevation) * axis)
    torsion = Rotation.from_rotvec(np.radians(rotation) * np.array([0.0, 1.0, 0.0]))
    return (tilt * torsion).as_matrix()


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest signed difference a - b (deg), NaN-aware."""
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


def assert_angles(actual: np.ndarray, expected: list[float], tol: float = TOL) -> None:
    expected_a = np.asarray(expected, dtype=float)
    actual = np.asarray(actual, dtype=float)
    assert np.array_equal(np.isnan(actual), np.isnan(expected_a)), (actual, expected_a)
    finite = ~np.isnan(expected_a)
    assert np.all(np.abs(angle_diff(actual[finite], expected_a[finite])) < tol), (
        actual,
        expected_a,
    )


# --- The paper's appendix: graphical glossary ---------------------------------------------

NAN = float("nan")
# column name -> (plane of elevation, θ1 in the table, θ3 in the top table)
TOP = {
    "extension": (-90.0, -90.0, 90.0),
    "abduction": (0.0, 0.0, 0.0),
    "scaption": (30.0, 30.0, -30.0),
    "flexion": (90.0, 90.0, -90.0),
}
# bottom table: θ3 for internal rotations -45°, 0°, 45° at 90° elevation
BOTTOM = {
    "extension": (-90.0, (45.0, 90.0, 135.0)),
    "abduction": (0.0, (-45.0, 0.0, 45.0)),
    "scaption": (30.0, (-75.0, -30.0, 15.0)),
    "flexion": (90.0, (-135.0, -90.0, -45.0)),
}
TOP_CASES = [
    pytest.param(name, e, id=f"top-{name}-elev{e:g}")
    for name in TOP
    for e in (10.0, 45.0, 90.0)  # "0° to 90°"; at exactly 0° the plane is undefined
]
BOTTOM_CASES = [
    pytest.param(name, i, id=f"bottom-{name}-rot{rot:g}")
    for name in BOTTOM
    for i, rot in enumerate((-45.0, 0.0, 45.0))
]


def test_glossary_neutral_position() -> None:
    R = tt_rotation(0.0, 0.0, 0.0)[None]
    assert_angles(yxy_angles(R)[0], [NAN, 0.0, NAN])  # θ1 undefined, θ2 0°, θ3 undefined
    assert_angles(tt_angles(R)[0], [NAN, 0.0, 0.0])  # plane undefined, elevation 0, rot 0


@pytest.mark.parametrize(("column", "elevation"), TOP_CASES)
def test_glossary_top_table(column: str, elevation: float) -> None:
    plane, theta1, theta3 = TOP[column]
    R = tt_rotation(plane, elevation, 0.0)[None]
    assert_angles(yxy_angles(R)[0], [theta1, -elevation, theta3])
    assert_angles(tt_angles(R)[0], [theta1, elevation, 0.0])


@pytest.mark.parametrize("rotation", [-45.0, 0.0, 45.0])
def test_glossary_bottom_non_elevated(rotation: float) -> None:
    R = tt_rotation(0.0, 0.0, rotation)[None]
    assert_angles(yxy_angles(R)[0], [NAN, 0.0, NAN])
    assert_angles(tt_angles(R)[0], [NAN, 0.0, rotation])


@pytest.mark.parametrize(("column", "index"), BOTTOM_CASES)
def test_glossary_bottom_table(column: str, index: int) -> None:
    plane, theta3s = BOTTOM[column]
    rotation = (-45.0, 0.0, 45.0)[index]
    R = tt_rotation(plane, 90.0, rotation)[None]
    assert_angles(yxy_angles(R)[0], [plane, -90.0, theta3s[index]])
    assert_angles(tt_angles(R)[0], [plane, 90.0, rotation])


# --- Closed forms -------------------------------------------------------------------------


def test_matrix_identities_used_by_the_closed_form() -> None:
    rng = np.random.default_rng(3)
    e = np.column_stack(
        [rng.uniform(-180, 180, 500), rng.uniform(-180, 0, 500), rng.uniform(-180, 180, 500)]
    )
    R = Rotation.from_euler("YXY", e, degrees=True).as_matrix()
    t1, t2, t3 = np.radians(e).T
    assert np.allclose(R[:, 0, 2] - R[:, 2, 0], (1 + np.cos(t2)) * np.sin(t1 + t3), atol=1e-14)
    assert np.allclose(R[:, 0, 0] + R[:, 2, 2], (1 + np.cos(t2)) * np.cos(t1 + t3), atol=1e-14)
    assert np.allclose(R[:, 0, 2] + R[:, 2, 0], -(1 - np.cos(t2)) * np.sin(t1 - t3), atol=1e-14)
    assert np.allclose(R[:, 0, 0] - R[:, 2, 2], (1 - np.cos(t2)) * np.cos(t1 - t3), atol=1e-14)
    assert np.allclose(yxy_to_matrix(e), R, atol=1e-15)


def test_abduction_and_flexion_move_a_right_elbow_right_and_forward() -> None:
    elbow = np.array([0.0, -1.0, 0.0])  # humerus -y in the humerus frame
    assert np.allclose(tt_to_matrix(np.array([[0.0, 90.0, 0.0]]))[0] @ elbow, [0, 0, 1])
    assert np.allclose(tt_to_matrix(np.array([[90.0, 90.0, 0.0]]))[0] @ elbow, [1, 0, 0])
    assert np.allclose(tt_to_matrix(np.array([[-90.0, 90.0, 0.0]]))[0] @ elbow, [-1, 0, 0])


def test_tt_to_matrix_matches_the_geometric_definition() -> None:
    rng = np.random.default_rng(4)
    a = np.column_stack(
        [rng.uniform(-180, 180, 200), rng.uniform(0, 180, 200), rng.uniform(-180, 180, 200)]
    )
    expected = np.stack([tt_rotation(*row) for row in a])
    assert np.allclose(tt_to_matrix(a), expected, atol=1e-14)


def test_conversions_match_the_papers_functions() -> None:
    """The supplementary code's yxy_to_tt / tt_to_yxy (its θ2 sign kept as is, wrap [-180, 180))."""

    def paper_yxy_to_tt(y: np.ndarray) -> np.ndarray:
        t = y.copy()
        t[:, 2] += t[:, 0]
        return np.mod(t + 180, 360) - 180

    def paper_tt_to_yxy(t: np.ndarray) -> np.ndarray:
        y = t.copy()
        y[:, 2] -= y[:, 0]
        return np.mod(y + 180, 360) - 180

    rng = np.random.default_rng(5)
    a = rng.uniform(-400, 400, (300, 3))
    a[:, 1] = rng.uniform(-180, 0, 300)
    ours, paper = yxy_to_tt(a), paper_yxy_to_tt(a)
    assert np.all(np.abs(angle_diff(ours[:, [0, 2]], paper[:, [0, 2]])) < 1e-12)
    assert np.array_equal(ours[:, 1], -a[:, 1])
    ours, paper = tt_to_yxy(a), paper_tt_to_yxy(a)
    assert np.all(np.abs(angle_diff(ours[:, [0, 2]], paper[:, [0, 2]])) < 1e-12)
    for out in (yxy_to_tt(a), tt_to_yxy(a)):
        assert np.all((out[:, [0, 2]] > -180) & (out[:, [0, 2]] <= 180))
    assert np.allclose(tt_to_yxy(yxy_to_tt(a))[:, [0, 2]], wrap_deg(a[:, [0, 2]]), atol=1e-12)


def test_wrap_deg_range() -> None:
    x = np.array([-540.0, -180.0, -179.5, 0.0, 180.0, 180.5, 540.0, 720.0, np.nan])
    expected = np.array([180.0, 180.0, -179.5, 0.0, 180.0, -179.5, 180.0, 0.0, np.nan])
    np.testing.assert_array_equal(wrap_deg(x), expected)


def test_yxy_to_isb_branch_is_the_same_rotation() -> None:
    r = Rotation.random(300, random_state=6)
    sc = r.as_euler("YXY", degrees=True)
    isb = yxy_to_isb_branch(sc)
    assert np.all(isb[:, 1] <= 0)
    assert np.allclose(Rotation.from_euler("YXY", isb, degrees=True).as_matrix(), r.as_matrix())


# --- Gimbal lock --------------------------------------------------------------------------


@given(
    plane=st.floats(-180, 180),
    rotation=st.floats(-180, 180),
)
@settings(max_examples=200, deadline=None)
def test_internal_rotation_exact_at_zero_elevation(plane: float, rotation: float) -> None:
    # the paper's construction: any plane, θ2 = 0, θ3 = rotation - plane
    R = Rotation.from_euler("YXY", [[plane, 0.0, rotation - plane]], degrees=True).as_matrix()
    tt = tt_angles(R)[0]
    assert np.isnan(tt[0])
    assert tt[1] == 0.0
    assert abs(angle_diff(tt[2], rotation)) < TOL
    y = yxy_angles(R)[0]
    assert np.isnan(y[0]) and np.isnan(y[2]) and y[1] == 0.0


def test_tiny_elevations_keep_rotation_exact_and_flag_the_plane() -> None:
    e = np.array([0.0, 1e-9, 5e-7, 2e-6, 1e-3, 1.0])
    R = np.stack([tt_rotation(40.0, x, -25.0) for x in e])
    tt = tt_angles(R)
    assert np.all(np.abs(tt[:, 1] - e) < 1e-12)
    assert np.all(np.abs(angle_diff(tt[:, 2], -25.0)) < TOL)
    np.testing.assert_array_equal(np.isnan(tt[:, 0]), e < 1e-6)
    assert np.all(np.abs(angle_diff(tt[3:, 0], 40.0)) < 1e-6)
    # the threshold is a parameter
    assert np.isnan(tt_angles(R, plane_undefined_below_deg=2.0)[:, 0]).all()


def test_at_180_elevation_plane_and_rotation_are_undefined() -> None:
    R = np.stack([tt_rotation(30.0, 180.0, 10.0), tt_rotation(30.0, 179.0, 10.0)])
    tt = tt_angles(R)
    assert_angles(tt[0], [NAN, 180.0, NAN])
    assert_angles(tt[1], [30.0, 179.0, 10.0])
    y = yxy_angles(R)
    assert_angles(y[0], [NAN, -180.0, NAN])
    assert_angles(y[1], [30.0, -179.0, -20.0])


def test_tt_to_matrix_reads_a_nan_plane_at_zero_elevation_as_any_plane() -> None:
    R = tt_rotation(0.0, 0.0, 33.0)[None]
    assert np.allclose(tt_to_matrix(tt_angles(R)), R, atol=1e-15)
    assert np.isnan(tt_to_matrix(np.array([[np.nan, 10.0, 0.0]]))).all()


# --- Properties ---------------------------------------------------------------------------

finite_angle = st.floats(-179.999, 180.0)


@given(plane=finite_angle, elevation=st.floats(0.01, 179.9), rotation=finite_angle)
@settings(max_examples=300, deadline=None)
def test_tt_angles_inverts_tt_to_matrix(plane: float, elevation: float, rotation: float) -> None:
    a = np.array([[plane, elevation, rotation]])
    back = tt_angles(tt_to_matrix(a))[0]
    assert np.all(np.abs(angle_diff(back, a[0])) < TOL), (back, a)


quaternion = st.tuples(*[st.floats(-1, 1) for _ in range(4)]).filter(
    lambda q: sum(c * c for c in q) > 1e-3
)


@given(q=st.lists(quaternion, min_size=1, max_size=20))
@settings(max_examples=200, deadline=None)
def test_parity_with_scipy(q: list[tuple[float, float, float, float]]) -> None:
    r = Rotation.from_quat(np.array(q))
    R = r.as_matrix()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # gimbal lock rows are dropped below
        sc = yxy_to_isb_branch(r.as_euler("YXY", degrees=True))
    away = (-sc[:, 1] > 0.1) & (-sc[:, 1] < 179.9)
    ours = yxy_angles(R)
    assert np.all(np.abs(angle_diff(ours[away], sc[away])) < TOL)
    tt = tt_angles(R)
    expected_tt = np.column_stack([sc[:, 0], -sc[:, 1], sc[:, 0] + sc[:, 2]])
    assert np.all(np.abs(angle_diff(tt[away], expected_tt[away])) < TOL)
    assert np.all(np.abs(tt[:, 1] + sc[:, 1]) < 1e-6)  # elevation agrees everywhere


def test_scipy_parity_on_many_random_rotations() -> None:
    r = Rotation.random(20000, random_state=7)
    sc = yxy_to_isb_branch(r.as_euler("YXY", degrees=True))
    ours = yxy_angles(r.as_matrix())
    assert np.max(np.abs(angle_diff(ours, sc))) < TOL


# --- NaN, shapes --------------------------------------------------------------------------


def test_nan_in_nan_out_without_warnings() -> None:
    R = np.stack([tt_rotation(10.0, 20.0, 30.0), np.full((3, 3), np.nan)])
    for f in (tt_angles, yxy_angles):
        out = f(R)
        assert np.isnan(out[1]).all() and np.isfinite(out[0]).all()
    a = np.array([[np.nan, 10.0, 0.0], [10.0, 20.0, 30.0]])
    assert np.isnan(yxy_to_matrix(a)[0]).all() and np.isfinite(yxy_to_matrix(a)[1]).all()
    assert np.isnan(yxy_to_tt(a)[0, [0, 2]]).all()


def test_empty_input() -> None:
    assert tt_angles(np.empty((0, 3, 3))).shape == (0, 3)
    assert tt_to_matrix(np.empty((0, 3))).shape == (0, 3, 3)


@pytest.mark.parametrize("bad", [np.eye(3), np.zeros((2, 3, 4))])
def test_bad_rotation_shapes(bad: np.ndarray) -> None:
    with pytest.raises(ShapeError):
        tt_angles(bad)
    with pytest.raises(ShapeError):
        yxy_angles(bad)


def test_bad_angle_shapes() -> None:
    for f in (tt_to_matrix, yxy_to_matrix, yxy_to_tt, tt_to_yxy, yxy_to_isb_branch):
        with pytest.raises(ShapeError):
            f(np.zeros(3))


# --- unwrap -------------------------------------------------------------------------------


def test_unwrap_matches_numpy_on_the_finite_samples() -> None:
    rng = np.random.default_rng(8)
    truth = np.cumsum(rng.normal(0, 30, (400, 3)), axis=0)
    x = wrap_deg(truth)
    x[rng.random((400, 3)) < 0.3] = np.nan
    x[:5, 1] = np.nan  # leading gap
    out = unwrap_deg(x)
    np.testing.assert_array_equal(np.isnan(out), np.isnan(x))
    for j in range(3):
        keep = ~np.isnan(x[:, j])
        np.testing.assert_allclose(out[keep, j], np.unwrap(x[keep, j], period=360.0))


def test_unwrap_across_a_gap_and_other_axis() -> None:
    x = np.array([170.0, np.nan, np.nan, -170.0, -150.0, 170.0])
    np.testing.assert_array_equal(
        unwrap_deg(x), np.array([170.0, np.nan, np.nan, 190.0, 210.0, 170.0])
    )
    np.testing.assert_array_equal(unwrap_deg(x[None, :], axis=1)[0], unwrap_deg(x))
    assert np.isnan(unwrap_deg(np.full((4, 2), np.nan))).all()


def test_angles_never_reach_minus_180():
    """(-180°, 180°] holds where rounding reaches -180°: wrap_deg of values just past ±180°,
    and a Tilt-and-Torsion rotation of 180° at every plane of elevation."""
    from pipeline.kinematics.angles import tt_to_matrix, wrap_deg

    x = np.array([180.0 + k * 2.8421709430404007e-14 for k in range(-3, 4)]
                 + [-180.0 + k * 2.8421709430404007e-14 for k in range(-3, 4)] + [540.0, -540.0])
    w = wrap_deg(x)
    assert ((w > -180.0) & (w <= 180.0)).all(), w
    np.testing.assert_allclose(np.mod(w - x + 180.0, 360.0) - 180.0, 0.0, atol=1e-12)
    planes = np.arange(-170.0, 171.0)
    tt = np.stack([planes, np.full_like(planes, 60.0), np.full_like(planes, 180.0)], axis=1)
    got = tt_angles(tt_to_matrix(tt))
    assert (got[:, 2] > -180.0).all() and (got[:, 2] <= 180.0).all()
    np.testing.assert_allclose(np.mod(got[:, 2], 360.0), 180.0, atol=1e-9)  # 180° up to rounding


def test_a_rotation_with_a_nan_or_infinite_entry_gives_nan_angles():
    """The closed forms read only some entries: a NaN or inf anywhere must still give NaN."""
    rng = np.random.default_rng(5)
    r = Rotation.random(4, random_state=rng).as_matrix()
    r[0, 0, 2] = np.nan
    r[1, 0, 1] = np.inf
    r[2, 1, 0] = -np.inf
    for f in (yxy_angles, tt_angles):
        out = f(r)
        assert np.isnan(out[:3]).all(), (f.__name__, out)
        assert np.isfinite(out[3]).all()


def test_unwrap_restarts_after_breaks():
    x = np.array([170.0, -170.0, -150.0, 10.0, -175.0, 170.0, -170.0, np.nan, 175.0])
    breaks = np.array([0, 0, 0, 1, 0, 0, 0, 0, 0], dtype=bool)
    # before the break: unwrapped; at it: as given; from the next sample: a new chain
    np.testing.assert_array_equal(unwrap_deg(x, breaks=breaks),
                                  [170.0, 190.0, 210.0, 10.0, -175.0, -190.0, -170.0, np.nan, -185.0])
    np.testing.assert_array_equal(unwrap_deg(x, breaks=np.zeros(9, dtype=bool)), unwrap_deg(x))
    with pytest.raises(ShapeError):
        unwrap_deg(x, breaks=breaks[:5])
