"""Unit ramps (notes §4, eq. 16-18): a profile as a sum of ramps, the ramps as road columns, and the
batched responses to them.

A unit ramp at knot ``x_k`` is a fall of ``h_unit`` (1 mm) over the next knot interval, flat after:
``ramp_k(x) = -h_unit * clip((x - x_k)/dx, 0, 1)`` (elevation positive up).  Any profile on the knots
is ``r(x) = r(x_0) + sum_k s_k ramp_k(x)`` with ``s_k = (r_k - r_{k+1})/h_unit`` (paper eq. (16)-(17)),
so ``s_k > 0`` where the road falls over segment k, and by linearity the midspan moment on it is
``M_f + sum_k s_k dM_unit(k)`` (18), where ``dM_unit(k)`` is the response to ramp k alone without
the static loads (a column with static weight 0).

Ramps are read with the road kernel of :mod:`app.physics.road`, as every other road input: ramp k
is the column of knot elevations ``0`` at knots ``<= k`` and ``-h_unit`` after, so its elevation is
the clip above and its slope ``-h_unit/dx`` inside, half that on its two knots, 0 elsewhere, and
the superposition of ramps equals the profile's own road in elevation and slope alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from app.physics.beam import Bridge
from app.physics.crossing import Crossing, CrossingResult, simulate_crossing
from app.physics.profile import FloatArray, RoadProfile, finite, positive, require
from app.physics.road import KNOT_SPACING_M, elevation_and_slope_at, elevation_at
from app.physics.vehicle import VehicleModel

H_UNIT_M = 1e-3
"""Unit ramp height (paper section 4: a fall of 0.001 m over 0.1 m)."""


def unit_ramp_coefficients(profile: RoadProfile | FloatArray, h_unit_m: float = H_UNIT_M) -> FloatArray:
    """Ramp scale factors ``s_k = (r_k - r_{k+1}) / h_unit``, k = 0..K-2 (paper eq. (16)-(17)).

    Parameters
    ----------
    profile : RoadProfile or ndarray
        Profile on the method's knots (see `app.physics.resample.prepare_profile`), or its
        elevations (a query's hot path skips building the profile).
    h_unit_m : float
        Unit ramp height, m.

    Returns
    -------
    ndarray, shape (K-1,)
        Dimensionless; ``s_k > 0`` where the road falls over segment k.
    """
    h = positive(h_unit_m, "h_unit_m")
    r = profile.elevation_m if isinstance(profile, RoadProfile) else np.asarray(profile)
    return np.asarray((r[:-1] - r[1:]) / h)


def unit_ramp_elevation_m(
    x_m: npt.ArrayLike,
    knot_x_m: npt.ArrayLike,
    dx_m: float = KNOT_SPACING_M,
    h_unit_m: float = H_UNIT_M,
) -> FloatArray:
    """Elevation of the unit ramp at ``knot_x_m``, m.

    0 before the knot, a linear fall to ``-h_unit_m`` over ``[knot_x_m, knot_x_m + dx_m]``, and
    ``-h_unit_m`` after it. ``x_m`` and ``knot_x_m`` broadcast, so ``x[:, None]`` against
    ``knots[None, :]`` gives every ramp at every position.
    """
    dx = positive(dx_m, "dx_m")
    h = positive(h_unit_m, "h_unit_m")
    offset = np.asarray(x_m, dtype=np.float64) - np.asarray(knot_x_m, dtype=np.float64)
    # the ramp is the road of two knots (0, -h) at 0 and dx, read at the offset from its knot
    return elevation_at(offset, 0.0, dx, np.array([0.0, -h]))


def profile_from_ramps(
    x0_m: float,
    dx_m: float,
    r0_m: float,
    s: npt.ArrayLike,
    *,
    h_unit_m: float = H_UNIT_M,
) -> RoadProfile:
    """Inverse of `unit_ramp_coefficients`: ``r_k = r0 - h_unit * sum_{j<k} s_j``.

    Parameters
    ----------
    x0_m, dx_m : float
        First knot and knot spacing, m.
    r0_m : float
        Elevation at the first knot, m.
    s : array_like, shape (K-1,)
        Ramp scale factors, dimensionless.
    h_unit_m : float
        Unit ramp height, m.

    Returns
    -------
    RoadProfile
        K knots.
    """
    h = positive(h_unit_m, "h_unit_m")
    r0 = finite(r0_m, "r0_m")
    scale = np.asarray(s, dtype=np.float64)
    require(scale.ndim == 1 and scale.size >= 1, f"s must be 1-D with >= 1 entry, got {scale.shape}")
    elevation = r0 - h * np.concatenate(([0.0], np.cumsum(scale)))
    return RoadProfile(x0_m=x0_m, dx_m=dx_m, elevation_m=elevation)


@dataclass(frozen=True, eq=False)
class UnitRampRoad:
    """One road column per unit ramp at knots ``x0_m + k*dx_m``, k = 0..n_ramps-1 (no static loads).

    The columns share the knots ``x0_m + k*dx_m``, k = 0..n_ramps, and are read with the road kernel
    (`app.physics.road.elevation_and_slope_at`): column k is 0 up to knot k and ``-h_unit_m`` from
    knot k + 1 on.
    """

    x0_m: float
    dx_m: float
    n_ramps: int
    h_unit_m: float = H_UNIT_M

    @property
    def static_weight(self) -> np.ndarray:
        return np.zeros(self.n_ramps)

    @property
    def knot_x_m(self) -> np.ndarray:
        return self.x0_m + self.dx_m * np.arange(self.n_ramps)

    @cached_property
    def elevation_m(self) -> FloatArray:
        """(n_ramps + 1, n_ramps): ramp k's elevation at knot j, ``-h_unit_m`` for j > k, else 0."""
        return np.tril(np.full((self.n_ramps + 1, self.n_ramps), -self.h_unit_m), k=-1)

    def at(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return elevation_and_slope_at(x_m, self.x0_m, self.dx_m, self.elevation_m)


def unit_ramp_responses(
    vehicle: VehicleModel,
    bridge: Bridge,
    crossing: Crossing,
    n_ramps: int,
    damping_ns_m: np.ndarray | list[float] | float | None = None,
) -> CrossingResult:
    """Responses to unit ramps at the first ``n_ramps`` knots from ``crossing.start_x_m``.

    All ramps and all damping values run as columns of one integration; ``midspan_moment_nm`` of the
    result is ``dM_unit`` (D, N+1, n_ramps).
    """
    road = UnitRampRoad(crossing.start_x_m, crossing.knot_spacing_m, n_ramps)
    return simulate_crossing(vehicle, bridge, crossing, road, damping_ns_m, detail=False)
