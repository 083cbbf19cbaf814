"""Verify: the full time-domain simulation at a sweep of dampings (one batched run), and the
minimum of the DAF refined between the sweep's neighbours of its best point.  Pure numerics, run
in a separate process by the API (app.api.pool), so everything here is picklable."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from app.physics.beam import Bridge
from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing, time_grid
from app.physics.profile import RoadProfile
from app.physics.resample import prepare_profile
from app.physics.responses import QueryError
from app.physics.vehicle import VehicleModel

# the refinement stops when c is known to this (DAF changes by ~1e-4 over it near a minimum)
REFINE_XTOL_KNS_M = 0.05
# bounded Brent between two sweep points 5 kNs/m apart to 0.05 kNs/m: about a dozen single runs
REFINE_RUNS = 12
# a step on the rigid approach (one small matrix product) against one on the deck (its own
# transition map): measured 1/40 or less
APPROACH_STEP_WEIGHT = 1 / 40


def inputs_without_set(
    profile: RoadProfile, span_m: float, speed_kmh: float, max_approach_m: float
) -> tuple[Crossing, ProfileRoad]:
    """The crossing and road of a simulation that no response set stands for: the profile on the
    method's knots, unfiltered as the set's road would be; the truck starts in static equilibrium
    at its first knot, which must lie at or before the deck (x = 0) and at most ``max_approach_m``
    before it (the approach's steps bound the work); the profile must reach the deck's end.
    `QueryError` naming ``profile`` otherwise."""
    knots = prepare_profile(profile, filter_base_m=None)
    if knots.x0_m > 0 or knots.end_m < span_m - 1e-9:
        raise QueryError(
            "profile",
            f"must cover x from <= 0 m to {span_m:g} m (the deck); it covers {knots.x0_m:g} m to "
            f"{knots.end_m:g} m",
        )
    if knots.x0_m < -max_approach_m:
        raise QueryError(
            "profile",
            f"starts {-knots.x0_m:g} m before the deck; with no precompute covering the request the "
            f"simulation starts there, and at most {max_approach_m:g} m is accepted",
        )
    road = ProfileRoad.from_arrays(knots.x0_m, knots.dx_m, knots.elevation_m)
    return Crossing(speed_kmh, start_x_m=knots.x0_m), road


@dataclass(frozen=True)
class SweepResult:
    damping_kns_m: tuple[float, ...]
    daf: tuple[float, ...]
    m0_nm: float
    optimal_damping_kns_m: float
    optimal_daf: float


def sweep_daf(
    vehicle: VehicleModel,
    bridge: Bridge,
    crossing: Crossing,
    road: ProfileRoad | None,
    damping_kns_m: list[float],
) -> SweepResult:
    """DAF (notes eq. 13) at each damping of the sweep (sorted, distinct), and the optimum: the
    sweep's best point, or a better one found by bounded Brent minimisation between its two
    neighbours (the DAF need not be unimodal over the whole range, but is smooth near a minimum)."""
    dampings = sorted(set(damping_kns_m))

    def run(cs: list[float]) -> tuple[np.ndarray, float]:
        result = simulate_crossing(vehicle, bridge, crossing, road, np.asarray(cs) * 1e3, detail=False)
        return result.daf[:, 0], result.m0_nm

    daf, m0_nm = run(dampings)
    j = int(np.argmin(daf))
    best_c, best = dampings[j], float(daf[j])
    if len(dampings) > 1:
        lo, hi = dampings[max(j - 1, 0)], dampings[min(j + 1, len(dampings) - 1)]
        found = minimize_scalar(
            lambda c: float(run([c])[0][0]),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": REFINE_XTOL_KNS_M},
        )
        if found.fun < best:
            best_c, best = float(found.x), float(found.fun)
    return SweepResult(tuple(dampings), tuple(map(float, daf)), m0_nm, best_c, best)


def verify_work(vehicle: VehicleModel, bridge: Bridge, crossing: Crossing, n_dampings: int) -> float:
    """The work of `sweep_daf`, in deck-step runs: (deck steps + approach steps / 40) x (sweep
    dampings + the refinement's runs).  Measured on 2 cores: 85-180 us per unit over speeds of
    10-83 km/h, approaches of 50-1000 m and 9-41 dampings (the sweep's dampings share one run, so
    counting each as a run overestimates wide sweeps)."""
    grid = time_grid(vehicle, bridge, crossing)
    steps = (grid.n_steps - grid.n_entry) + grid.n_entry * APPROACH_STEP_WEIGHT
    return steps * (n_dampings + REFINE_RUNS)
