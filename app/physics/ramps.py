"""Unit-ramp road inputs and the batched responses to them (notes §4, eq. 16-18).

A unit ramp at knot ``x_k`` is a fall of ``h_unit`` (1 mm) over the next knot interval, flat after:
``ramp_k(x) = -h_unit * clip((x - x_k)/dx, 0, 1)`` (elevation positive up).  Any profile on the knots
is ``r(x) = r(x_0) + sum_k s_k ramp_k(x)`` with ``s_k = (r_k - r_{k+1})/h_unit``, so by linearity the
midspan moment on it is ``M_f + sum_k s_k dM_unit(k)`` (18), where ``dM_unit(k)`` is the response to
ramp k alone without the static loads (a column with static weight 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.physics.beam import Bridge
from app.physics.crossing import Crossing, CrossingResult, simulate_crossing
from app.physics.profiles import H_UNIT_M
from app.physics.vehicle import VehicleModel


@dataclass(frozen=True, eq=False)
class UnitRampRoad:
    """One road column per unit ramp at knots ``x0_m + k*dx_m``, k = 0..n_ramps-1 (no static loads)."""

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

    def at(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = (np.asarray(x_m, dtype=float)[..., None] - self.knot_x_m) / self.dx_m
        elevation = -self.h_unit_m * np.clip(u, 0.0, 1.0)
        # slope -h/dx inside the ramp, half of it on either end knot (mean of the two sides)
        inside = (u > 1e-6) & (u < 1.0 - 1e-6)
        on_end = (np.abs(u) <= 1e-6) | (np.abs(u - 1.0) <= 1e-6)
        slope = -(self.h_unit_m / self.dx_m) * (inside + 0.5 * on_end)
        return elevation, slope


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
