"""The road kernel (app.physics.road) against independent computations: numpy's interp for the
elevation, central differences of it for the slope between knots, and the mean of the two
segments' slopes, written out knot by knot, at the knots."""

from __future__ import annotations

import numpy as np
import pytest

from app.physics.road import KNOT_TOL, elevation_and_slope_at, elevation_at, slope_at

X0_M, DX_M = -0.7, 0.25


@pytest.fixture
def table() -> np.ndarray:
    return np.random.default_rng(7).normal(0.0, 0.01, size=(9, 3))  # 9 knots, 3 columns


def test_elevation_is_numpys_interp_flat_outside(table):
    knots = X0_M + DX_M * np.arange(table.shape[0])
    x = np.concatenate([np.random.default_rng(1).uniform(X0_M - 1, knots[-1] + 1, 400), knots])
    got = elevation_at(x, X0_M, DX_M, table)
    assert got.shape == (x.size, 3)
    for j in range(3):
        np.testing.assert_allclose(got[:, j], np.interp(x, knots, table[:, j]), rtol=0, atol=1e-15)


def test_slope_between_knots_is_the_central_difference(table):
    knots = X0_M + DX_M * np.arange(table.shape[0])
    x = np.random.default_rng(2).uniform(X0_M - 1, knots[-1] + 1, 400)
    h = 1e-6
    away = np.abs((x - X0_M) / DX_M - np.rint((x - X0_M) / DX_M)) > 10 * h / DX_M
    x = x[away]
    got = slope_at(x, X0_M, DX_M, table)
    for j in range(3):
        fd = (np.interp(x + h, knots, table[:, j]) - np.interp(x - h, knots, table[:, j])) / (2 * h)
        np.testing.assert_allclose(got[:, j], fd, rtol=0, atol=1e-8)
    outside = (x < knots[0]) | (x > knots[-1])
    assert outside.any() and np.all(got[outside] == 0.0)


def test_slope_at_a_knot_is_the_mean_of_its_segments_and_snaps_within_the_tolerance(table):
    k_last = table.shape[0] - 1
    segment = np.diff(table, axis=0) / DX_M
    for k in range(k_last + 1):
        left = segment[k - 1] if k > 0 else np.zeros(3)  # the flat extension is a segment of slope 0
        right = segment[k] if k < k_last else np.zeros(3)
        expected = 0.5 * (left + right)
        for nudge in (0.0, 0.5 * KNOT_TOL, -0.5 * KNOT_TOL):
            x = X0_M + DX_M * (k + nudge)
            np.testing.assert_allclose(slope_at(np.array([x]), X0_M, DX_M, table)[0], expected, atol=1e-12)
            np.testing.assert_array_equal(elevation_at(np.array([x]), X0_M, DX_M, table)[0], table[k])
        # beyond the tolerance the position is inside a segment again
        if 0 < k < k_last:
            x_off = X0_M + DX_M * (k + 100 * KNOT_TOL)
            np.testing.assert_allclose(slope_at(np.array([x_off]), X0_M, DX_M, table)[0], right, atol=1e-12)


def test_trapezoids_of_the_slope_give_the_elevation_exactly_but_on_the_knots(table):
    """Why the knot slope is the mean: the crossing's first-order-hold input integrates the slope
    by the trapezoidal rule.  With the mean at a knot, the step ending on it is too high by
    (s_right - s_left) h / 4 and the step starting there too low by as much, so with two or more
    steps per knot interval the running integral is exact at every point between knots, and on a
    knot off by just that quarter (a one-sided slope would carry an error on from every knot)."""
    knots = X0_M + DX_M * np.arange(table.shape[0])
    segment = np.vstack([np.zeros((1, 3)), np.diff(table, axis=0) / DX_M, np.zeros((1, 3))])
    for n in (2, 3, 8):
        x = np.linspace(knots[0] - DX_M, knots[-1] + DX_M, n * (table.shape[0] + 1) + 1)
        h = x[1] - x[0]
        s = slope_at(x, X0_M, DX_M, table)
        integral = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (s[1:] + s[:-1]) * h, axis=0)])
        rise = elevation_at(x, X0_M, DX_M, table) - elevation_at(x[:1], X0_M, DX_M, table)
        on_knot = np.zeros(x.size, dtype=bool)
        on_knot[n:-n:n] = True
        np.testing.assert_allclose(integral[~on_knot], rise[~on_knot], atol=1e-14)
        quarter = 0.25 * np.diff(segment, axis=0) * h  # (s_right - s_left) h / 4 at each knot
        np.testing.assert_allclose(integral[on_knot] - rise[on_knot], quarter, atol=1e-14)


def test_one_location_serves_both_and_bad_input_is_refused(table):
    x = np.linspace(-2, 3, 57)
    e, s = elevation_and_slope_at(x, X0_M, DX_M, table)
    np.testing.assert_array_equal(e, elevation_at(x, X0_M, DX_M, table))
    np.testing.assert_array_equal(s, slope_at(x, X0_M, DX_M, table))
    with pytest.raises(ValueError, match="at least 2 knots"):
        elevation_at(x, X0_M, DX_M, table[:1])
    with pytest.raises(ValueError, match="finite"):
        slope_at(np.array([np.nan]), X0_M, DX_M, table)
