"""Verify: the full time-domain simulation at a sweep of dampings (one batched run), and the
minimum of the DAF refined between the sweep's neighbours of its best point.  Pure numerics, run
in a separate process by the API (app.api.pool), so everything here is picklable."""

from __future__ import annotations

from collections.abc import Callable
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
# the DAE's minimiser and this either side ride along with the sweep's batched run: the DAE is
# within 1.5e-3 of the DAF and its choice within 2.1e-4 (benchmarks/README.md, "DAE engine")
BRACKET_KNS_M = 0.25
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
    # how the optimum was refined: "dae-bracket" (the full simulation confirmed the DAE's
    # minimum, see `sweep_daf`), "bounded-search" (Brent between the sweep's neighbours) or "none"
    refined_by: str = "none"


def parabola_vertex(c: tuple[float, float, float], f: tuple[float, float, float]) -> float:
    """The minimiser of the parabola through three points (c sorted, the middle one lowest)."""
    (a, m, b), (fa, fm, fb) = c, f
    num = (m - a) ** 2 * (fm - fb) - (m - b) ** 2 * (fm - fa)
    den = (m - a) * (fm - fb) - (m - b) * (fm - fa)
    return m if den == 0 else m - 0.5 * num / den


def sweep_daf(
    vehicle: VehicleModel,
    bridge: Bridge,
    crossing: Crossing,
    road: ProfileRoad | None,
    damping_kns_m: list[float],
    guess_kns_m: float | None = None,
) -> SweepResult:
    """DAF (notes eq. 13) at each damping of the sweep (sorted, distinct), and the optimum.

    With ``guess_kns_m`` (the DAE's minimiser, app.physics.dae.dae_curve) inside the sweep's range,
    the batched run also simulates the guess and `BRACKET_KNS_M` either side.  When the lowest
    DAF of every damping simulated is the guess's, with both sides higher, the full simulation
    agrees that the minimum lies there: the vertex of the parabola through the three is simulated
    too (unless within `REFINE_XTOL_KNS_M` of the guess), and the lower is the optimum; at an end
    of the range, a point `REFINE_XTOL_KNS_M` inside it decides.  Otherwise, or
    with no guess, bounded Brent minimisation between the two neighbours of the best sweep point
    (the DAF need not be unimodal over the whole range, but is smooth near a minimum).  Every DAF
    reported is a full simulation's."""
    dampings = sorted(set(damping_kns_m))
    first, last = dampings[0], dampings[-1]

    def run(cs: list[float]) -> tuple[np.ndarray, float]:
        result = simulate_crossing(vehicle, bridge, crossing, road, np.asarray(cs) * 1e3, detail=False)
        return result.daf[:, 0], result.m0_nm

    trio: list[float] = []
    if guess_kns_m is not None and len(dampings) > 1 and first <= guess_kns_m <= last:
        trio = sorted({min(max(guess_kns_m + d, first), last) for d in (-BRACKET_KNS_M, 0.0, BRACKET_KNS_M)})
    simulated = dampings + [c for c in trio if c not in dampings]
    values, m0_nm = run(simulated)
    at = dict(zip(simulated, map(float, values), strict=True))
    daf = [at[c] for c in dampings]
    best_c = min(at, key=at.__getitem__)
    best = at[best_c]
    if trio and best_c in trio:
        found = _confirm_bracket(trio, at, best_c, first, last, run)
        if found is not None:
            c, f = found
            if f < best:
                best_c, best = c, f
            return SweepResult(tuple(dampings), tuple(daf), m0_nm, best_c, best, "dae-bracket")
    refined_by = "none"
    if len(dampings) > 1:
        j = int(np.argmin(daf))
        lo, hi = dampings[max(j - 1, 0)], dampings[min(j + 1, len(dampings) - 1)]
        result = minimize_scalar(
            lambda c: float(run([c])[0][0]),
            bounds=(lo, hi),
            method="bounded",
            options={"xatol": REFINE_XTOL_KNS_M},
        )
        refined_by = "bounded-search"
        if result.fun < best:
            best_c, best = float(result.x), float(result.fun)
    return SweepResult(tuple(dampings), tuple(daf), m0_nm, best_c, best, refined_by)


def _confirm_bracket(
    trio: list[float],
    at: dict[float, float],
    best_c: float,
    first: float,
    last: float,
    run: Callable[[list[float]], tuple[np.ndarray, float]],
) -> tuple[float, float] | None:
    """The refined optimum when the trio around the DAE's guess brackets the lowest DAF (see
    `sweep_daf`), else None."""
    if len(trio) == 3 and best_c == trio[1]:
        fs = (at[trio[0]], at[trio[1]], at[trio[2]])
        v = parabola_vertex((trio[0], trio[1], trio[2]), fs)
        # within the refinement's own tolerance of the guess, the guess stands (simulating the
        # vertex there changed no optimum of benchmarks/verify_speed.py's 12 cases and cost 60 ms)
        if abs(v - best_c) <= REFINE_XTOL_KNS_M or not trio[0] < v < trio[2]:
            return best_c, at[best_c]
        return v, float(run([v])[0][0])
    if best_c in (first, last):  # at an end of the range, with the trio's point inside it higher
        inside = best_c + REFINE_XTOL_KNS_M if best_c == first else best_c - REFINE_XTOL_KNS_M
        f_inside = float(run([inside])[0][0])
        if f_inside > at[best_c]:
            return best_c, at[best_c]
    return None


def verify_work(vehicle: VehicleModel, bridge: Bridge, crossing: Crossing, n_dampings: int) -> float:
    """The work of `sweep_daf`, in deck-step runs: (deck steps + approach steps / 40) x (sweep
    dampings + the refinement's runs).  Measured on 2 cores: 85-180 us per unit over speeds of
    10-83 km/h, approaches of 50-1000 m and 9-41 dampings (the sweep's dampings share one run, so
    counting each as a run overestimates wide sweeps)."""
    grid = time_grid(vehicle, bridge, crossing)
    steps = (grid.n_steps - grid.n_entry) + grid.n_entry * APPROACH_STEP_WEIGHT
    return steps * (n_dampings + REFINE_RUNS)
