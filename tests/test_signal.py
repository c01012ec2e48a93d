"""The gap spline kernel (signal.not_a_knot_fill) against SciPy's CubicSpline and a dense
solve, on random knots, gaps and rows."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from pipeline.errors import ShapeError
from pipeline.signal import _solve_tridiagonal, not_a_knot_fill


def _case(rng: np.random.Generator, g_rows: int, n: int, uniform: bool):
    x = np.arange(n, dtype=float) if uniform else np.cumsum(rng.uniform(0.1, 3.0, n))
    y = rng.normal(size=(g_rows, 3, n)).cumsum(axis=2)
    valid = rng.random((g_rows, n)) > rng.uniform(0.0, 0.5)
    for g in range(g_rows):  # at least 4 knots, and a gap if there is room for one
        if valid[g].sum() < 4:
            valid[g, rng.choice(n, 4, replace=False)] = True
    fill = np.zeros_like(valid)
    for g in range(g_rows):
        k = np.flatnonzero(valid[g])
        fill[g, k[0] : k[-1]] = ~valid[g, k[0] : k[-1]]
    return x, y, valid, fill


@pytest.mark.parametrize("uniform", [True, False], ids=["frame-index", "uneven-knots"])
def test_not_a_knot_fill_equals_scipy_cubic_spline(uniform):
    """Rows of 4 to 1000 samples, a third to all of them knots: every filled value equals
    SciPy's CubicSpline(not-a-knot) of its row to rounding."""
    rng = np.random.default_rng(7 if uniform else 8)
    checked = 0
    for _ in range(60):
        x, y, valid, fill = _case(rng, int(rng.integers(1, 9)), int(rng.choice([4, 5, 7, 12, 60, 480, 1000])), uniform)
        got = not_a_knot_fill(x, y, valid, fill)
        g, f = np.nonzero(fill)
        assert got.shape == (3, g.size)
        for row in range(y.shape[0]):
            sel = g == row
            if sel.any():
                spline = CubicSpline(x[valid[row]], y[row][:, valid[row]], axis=1, bc_type="not-a-knot")
                expected = spline(x[f[sel]])
                scale = np.abs(y[row]).max()
                np.testing.assert_allclose(got[:, sel], expected, rtol=0, atol=1e-13 * scale)
                checked += int(sel.sum())
    assert checked > 5000


def test_cubics_and_lines_are_reproduced_exactly():
    x = np.arange(40, dtype=float)
    valid = np.ones((2, 40), dtype=bool)
    valid[0, [3, 4, 5, 20, 33]] = False
    valid[1, 10:19] = False
    y = np.stack([np.stack([x**3 - 4 * x, 2 * x + 1, 0 * x]), np.stack([x, x**2, -(x**3)])])
    got = not_a_knot_fill(x, y, valid, ~valid)
    g, f = np.nonzero(~valid)
    np.testing.assert_allclose(got, y[g, :, f].T, rtol=1e-12, atol=1e-9)


def test_tridiagonal_solver_equals_a_dense_solve():
    rng = np.random.default_rng(3)
    for m in (1, 2, 3, 7, 8, 100, 1023, 1024, 2500):
        sub, sup = rng.uniform(0, 1, m), rng.uniform(0, 1, m)
        diag = sub + sup + rng.uniform(0.1, 2.0, m)  # diagonally dominant
        rhs = rng.normal(size=(3, m))
        a = np.diag(diag) + np.diag(sub[1:], -1) + np.diag(sup[:-1], 1)
        np.testing.assert_allclose(_solve_tridiagonal(sub, diag, sup, rhs), np.linalg.solve(a, rhs.T).T,
                                   rtol=1e-12, atol=1e-12)


def test_nothing_to_fill_and_bad_shapes():
    x = np.arange(6.0)
    y = np.zeros((1, 3, 6))
    valid = np.ones((1, 6), dtype=bool)
    assert not_a_knot_fill(x, y, valid, ~valid).shape == (3, 0)
    with pytest.raises(ShapeError):
        not_a_knot_fill(x, y, valid[:, :5], valid[:, :5])
    few = np.zeros((1, 6), dtype=bool)
    few[0, [0, 2, 5]] = True
    with pytest.raises(ShapeError, match="4 knots"):
        not_a_knot_fill(x, y, few, ~few)


def test_what_would_spoil_other_rows_is_refused():
    """The rows' systems are coupled where they join: a NaN knot value, a sample outside its
    row's knots, a y that is not (G, C, N) are ShapeErrors, not NaN or values leaking
    from a neighbour row."""
    x = np.arange(10.0)
    y = np.tile(x**2, (2, 3, 1))
    valid = np.ones((2, 10), dtype=bool)
    valid[:, [0, 4, 9]] = False
    inside = np.zeros_like(valid)
    inside[:, 4] = True
    np.testing.assert_allclose(not_a_knot_fill(x, y, valid, inside), np.full((3, 2), 16.0))
    bad = y.copy()
    bad[1, 0, 2] = np.nan
    with pytest.raises(ShapeError, match="finite"):
        not_a_knot_fill(x, bad, valid, inside)
    for outside in (0, 9):
        where = inside.copy()
        where[0, outside] = True
        with pytest.raises(ShapeError, match="strictly between"):
            not_a_knot_fill(x, y, valid, where)
    with pytest.raises(ShapeError, match=r"\(G, C, N\)"):
        not_a_knot_fill(x, y[0], valid, inside)
