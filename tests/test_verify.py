"""Verify's refinement (app.physics.verify.sweep_daf): bracketed by a guess when the full simulation
confirms it, else the bounded search; every DAF a full simulation's."""

import numpy as np
import pytest

from app.physics.crossing import simulate_crossing
from app.physics.synthesis import synthesize_profile
from app.physics.verify import REFINE_XTOL_KNS_M, inputs_without_set, parabola_vertex, sweep_daf

SWEEP = [5.0, 15.0, 25.0, 35.0, 45.0]


def test_parabola_vertex_is_the_minimiser_of_the_parabola_through_three_points():
    def f(c):
        return 2.0 * (c - 3.7) ** 2 + 1.0

    for c in ((3.0, 3.5, 4.5), (2.0, 3.9, 4.0), (3.6, 3.8, 6.0)):
        assert parabola_vertex(c, tuple(f(x) for x in c)) == pytest.approx(3.7, abs=1e-12)
    assert parabola_vertex((1.0, 2.0, 3.0), (1.0, 1.0, 1.0)) == 2.0  # flat: the middle point


@pytest.fixture(scope="module", params=[43, 41], ids=["optimum-inside", "optimum-at-45"])
def case(request, truck, paper_bridge):
    """A class-C road from 8 m before the deck at 90 km/h (a short simulation): seed 43's DAF is
    lowest near 11 kNs/m, seed 41's keeps falling to the range's end (measured on a 41-point
    sweep)."""
    profile = synthesize_profile(20.0, roughness="C", seed=request.param, x0_m=-8.0)
    crossing, road = inputs_without_set(profile, paper_bridge.span_m, 90.0, 50.0)
    return truck, paper_bridge, crossing, road


@pytest.fixture(scope="module")
def searched(case):
    return sweep_daf(*case, SWEEP)


def test_without_a_guess_the_bounded_search_refines_between_the_sweeps_neighbours(case, searched):
    truck, bridge, crossing, road = case
    assert searched.refined_by == "bounded-search"
    direct = simulate_crossing(truck, bridge, crossing, road, np.asarray(SWEEP) * 1e3, detail=False).daf[:, 0]
    np.testing.assert_allclose(searched.daf, direct, rtol=0, atol=1e-12)
    j = int(np.argmin(direct))
    assert SWEEP[max(j - 1, 0)] <= searched.optimal_damping_kns_m <= SWEEP[min(j + 1, len(SWEEP) - 1)]
    assert searched.optimal_daf <= direct.min()


def test_a_guess_the_simulation_confirms_brackets_the_refinement(request, case, searched):
    truck, bridge, crossing, road = case
    at_end = request.node.callspec.id.endswith("optimum-at-45")
    assert (searched.optimal_damping_kns_m == SWEEP[-1]) == at_end  # each path of the bracket once
    # as near as the DAE's minimiser lies (benchmarks/verify_speed.py), within the sweep's range
    guess = min(searched.optimal_damping_kns_m + 0.1, SWEEP[-1])
    bracketed = sweep_daf(*case, SWEEP, guess)
    assert bracketed.refined_by == "dae-bracket"
    assert bracketed.daf == searched.daf  # the sweep's own points are the same simulations
    assert abs(bracketed.optimal_damping_kns_m - searched.optimal_damping_kns_m) <= REFINE_XTOL_KNS_M
    assert bracketed.optimal_daf <= searched.optimal_daf + 2e-4
    # the optimum's DAF is a full simulation's at the optimum's damping
    alone = simulate_crossing(
        truck, bridge, crossing, road, [bracketed.optimal_damping_kns_m * 1e3], detail=False
    )
    assert bracketed.optimal_daf == pytest.approx(float(alone.daf[0, 0]), abs=1e-12)


def test_a_guess_the_simulation_refutes_falls_back_to_the_bounded_search(case, searched):
    far = SWEEP[0] if searched.optimal_damping_kns_m > 25.0 else SWEEP[-1] - 1.0
    refuted = sweep_daf(*case, SWEEP, far)
    assert refuted.refined_by == "bounded-search"
    assert refuted.optimal_damping_kns_m == searched.optimal_damping_kns_m
    assert refuted.optimal_daf == searched.optimal_daf
    outside = sweep_daf(*case, SWEEP, 60.0)  # outside the sweep: no bracket tried
    assert outside.refined_by == "bounded-search" and outside.optimal_daf == searched.optimal_daf
