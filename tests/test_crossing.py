"""The crossing simulator against closed forms and independent integrations."""

import itertools

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from app.physics.beam import Bridge, influence_moment, max_static_midspan_moment_nm, static_midspan_moment_nm
from app.physics.crossing import Crossing, CrossingError, ProfileRoad, simulate_crossing
from app.physics.presets import build_vehicle
from app.physics.profile import RoadProfile
from app.physics.ramps import unit_ramp_coefficients, unit_ramp_responses
from app.physics.vehicle import GRAVITY_M_S2


def rough_profile(seed, x0=-20.0, end=10.0, rms=1.5e-3):
    """A very rough test road: smoothed white noise on 0.1 m knots (not tuned to anything)."""
    rng = np.random.default_rng(seed)
    n = round((end - x0) / 0.1) + 1
    e = np.convolve(rng.normal(0.0, rms, n), np.ones(3) / 3, mode="same")
    return ProfileRoad.from_arrays(x0, 0.1, e)


# --- the beam alone under a moving constant force: Fryba's closed-form modal solution ---------


def fryba_modal(bridge, force_n, speed_m_s, t):
    """q_j, q_j', q_j'' of q'' + 2 zeta w q' + w^2 q = P0 sin(W t) from rest, P0 = 2P/(mu L), W = j pi v/L."""
    L, mu, zeta = bridge.span_m, bridge.mass_per_length_kg_m, bridge.damping_ratio
    j = np.arange(1, bridge.n_modes + 1)[:, None]
    w = (j**2) * bridge.omega1_rad_s
    W = j * np.pi * speed_m_s / L
    P0 = 2 * force_n / (mu * L)
    den = (w**2 - W**2) ** 2 + (2 * zeta * w * W) ** 2
    Ap, Bp = P0 * (w**2 - W**2) / den, -P0 * 2 * zeta * w * W / den  # q_p = Ap sin + Bp cos
    wd = w * np.sqrt(1 - zeta**2)
    C1 = -Bp
    C2 = (zeta * w * C1 - Ap * W) / wd
    e = np.exp(-zeta * w * t)
    q = Ap * np.sin(W * t) + Bp * np.cos(W * t) + e * (C1 * np.cos(wd * t) + C2 * np.sin(wd * t))
    qd = (
        Ap * W * np.cos(W * t)
        - Bp * W * np.sin(W * t)
        - zeta * w * e * (C1 * np.cos(wd * t) + C2 * np.sin(wd * t))
        + e * wd * (-C1 * np.sin(wd * t) + C2 * np.cos(wd * t))
    )
    qdd = P0 * np.sin(W * t) - 2 * zeta * w * qd - w**2 * q
    return q, qd, qdd


# Bounds on the largest error relative to the largest value, per speed: (deflection, moment, moment
# against the 2000-mode plain modal sum), each just above what the code reaches (measured:
# 9.3e-7, 2.03e-6, 1.99e-4 at 36 km/h; 5.7e-6, 1.26e-5, 2.79e-4 at 90; 2.19e-5, 4.84e-5, 5.25e-4
# at 180).  The first two are the time discretisation alone (the modes are integrated exactly, the
# moving force's modal load is held first-order over each 1 ms step), so they grow like v^2: 24x
# from 36 to 180 km/h.  The third is mostly the reference's own truncation: the modal sum's tail
# past 2000 modes is 4/(pi^2 2000) = 2.0e-4 of the static moment, all of the gap at 36 km/h
# (it halves with 4000 modes); the rest, at speed, is what the 6 modes miss dynamically.
FRYBA_BOUNDS = {36.0: (1.2e-6, 2.5e-6, 2.2e-4), 90.0: (7e-6, 1.5e-5, 3.1e-4), 180.0: (2.6e-5, 6e-5, 5.8e-4)}


@pytest.mark.parametrize("speed_kmh", sorted(FRYBA_BOUNDS))
def test_moving_force_matches_fryba(speed_kmh, paper_bridge):
    # a sprung mass without spring or damper is a constant force m g moving over the beam
    mass = 20000.0
    force = build_vehicle("sprung-mass", {"mass_kg": mass, "stiffness_n_m": 0.0, "damping_ns_m": 0.0})
    res = simulate_crossing(force, paper_bridge, Crossing(speed_kmh))
    t = res.grid.time_s
    v = speed_kmh / 3.6
    q, qd, qdd = fryba_modal(paper_bridge, mass * GRAVITY_M_S2, v, t)
    j = np.arange(1, paper_bridge.n_modes + 1)[:, None]
    deflection = (q * np.sin(j * np.pi / 2)).sum(axis=0)
    L, mu, zeta = paper_bridge.span_m, paper_bridge.mass_per_length_kg_m, paper_bridge.damping_ratio
    w = j**2 * paper_bridge.omega1_rad_s
    moment = mass * GRAVITY_M_S2 * influence_moment(L, L / 2, v * t) - (
        mu * (L / (j * np.pi)) ** 2 * (qdd + 2 * zeta * w * qd) * np.sin(j * np.pi / 2)
    ).sum(axis=0)
    got_w, got_m = res.midspan_deflection_m[0, :, 0], res.midspan_moment_nm[0, :, 0]
    bound_w, bound_m, bound_modal = FRYBA_BOUNDS[speed_kmh]
    assert np.abs(got_w - deflection).max() <= bound_w * np.abs(deflection).max()
    assert np.abs(got_m - moment).max() <= bound_m * np.abs(moment).max()
    # and with 6 modes the mode-acceleration moment is the converged plain modal moment
    # EI sum q_j (j pi/L)^2 sin(j pi/2), which needs ~2000 modes (its tail decays like 1/j^2)
    big = Bridge(n_modes=2000)
    q_big = fryba_modal(big, mass * GRAVITY_M_S2, v, t)[0]
    j_big = np.arange(1, 2001)[:, None]
    modal = (big.flexural_rigidity * q_big * (j_big * np.pi / L) ** 2 * np.sin(j_big * np.pi / 2)).sum(axis=0)
    assert np.abs(got_m - modal).max() <= bound_modal * np.abs(modal).max()


# --- the crawl ------------------------------------------------------------------------------


def quasi_static_moment(vehicle, bridge, front_x):
    """Midspan moment with the truck standing still at each position on the elastic beam.

    Independent of the simulator: the beam's flexibility from the closed-form Euler-Bernoulli
    deflection of a simply supported beam under a point load, not from modes.
    """
    L, EI = bridge.span_m, bridge.flexural_rigidity
    A, kc, K = vehicle.contact_rows, vehicle.contact_stiffness_n_m, vehicle.stiffness
    Fs, nv, nc = vehicle.static_contact_force_n, vehicle.n_dof, vehicle.n_contacts

    def flex(x, a):  # deflection at x from a unit load at a
        if x > a:
            x, a = a, x
        b = L - a
        return b * x * (L**2 - b**2 - x**2) / (6 * EI * L)

    out = []
    for xf in front_x:
        xs = xf - vehicle.contact_offset_m
        on = (xs >= 0) & (xs <= L)
        Fl = np.array(
            [[flex(xi, xj) if on[i] and on[j] else 0.0 for j, xj in enumerate(xs)] for i, xi in enumerate(xs)]
        )
        # unknowns y (nv), F (nc):  K y + A^T (F - Fs) = 0;  F - Fs - kc (A y - Fl F) = 0
        top = np.hstack([K, A.T])
        bottom = np.hstack([-kc[:, None] * A, np.eye(nc) + kc[:, None] * Fl])
        sol = np.linalg.solve(np.vstack([top, bottom]), np.concatenate([A.T @ Fs, Fs]))
        out.append((sol[nv:] * influence_moment(L, L / 2, xs)).sum())
    return np.array(out)


def entry_transient_nm(vehicle, bridge, speed_m_s):
    """Largest first-mode moment ringing when an axle load F starts or stops loading the deck.

    Mode 1 then sees a force ramp of slope F (pi v / L) (2 / mu L) from rest, whose free-vibration
    acceleration has amplitude P0 Omega / omega1; through eq. (12') that is a moment 2 F v / (pi omega1).
    """
    return 2 * vehicle.static_contact_force_n.max() * speed_m_s / (np.pi * bridge.omega1_rad_s)


@pytest.mark.parametrize("speed_kmh", [0.5, 1.0])
def test_crawl_is_quasi_static(truck, paper_bridge, speed_kmh):
    res = simulate_crossing(truck, paper_bridge, Crossing(speed_kmh, dt_max_s=5e-3), detail=False)
    front = res.grid.front_x_m
    moment = res.midspan_moment_nm[0, :, 0]
    m0 = res.m0_nm
    assert res.daf[0, 0] == pytest.approx(1.0, abs=1e-3)
    sample = np.arange(0, len(front), 25)
    quasi = quasi_static_moment(truck, paper_bridge, front[sample])
    ringing = entry_transient_nm(truck, paper_bridge, speed_kmh / 3.6)
    # Quasi-static plus the ringing each axle starts as it enters or leaves (gone, at 1.5 % damping,
    # long before the next axle arrives at a crawl), plus 5 % for the higher modes' share.
    deviation = np.abs(moment[sample] - quasi)
    assert deviation.max() <= 1.05 * ringing
    assert deviation.max() >= 0.5 * ringing  # the ringing is there, and scales with the speed
    # The static influence line of the static axle loads, to 0.2 % of M0 at 1 km/h: the ringing
    # above, and standing on the deflected deck (0.65 mm) the elastic truck shifts load between
    # its axles (the quasi-static solution's difference from the static loads).
    static = static_midspan_moment_nm(
        paper_bridge.span_m, truck.static_contact_force_n, truck.contact_offset_m, front
    )
    assert np.abs(moment - static).max() <= 2e-3 * m0
    assert np.abs(quasi - static[sample]).max() > 1e-4 * m0


def test_m0_is_the_maximum_over_all_positions(truck, paper_bridge):
    fine = np.linspace(-1, paper_bridge.span_m + truck.length_m + 1, 200001)
    brute = static_midspan_moment_nm(
        paper_bridge.span_m, truck.static_contact_force_n, truck.contact_offset_m, fine
    ).max()
    m0 = max_static_midspan_moment_nm(
        paper_bridge.span_m, truck.static_contact_force_n, truck.contact_offset_m
    )
    # the moment's slope in the position is at most sum(F)/2, so the scan misses at most that x spacing
    spacing = fine[1] - fine[0]
    assert brute - 1e-9 <= m0 <= brute + truck.static_contact_force_n.sum() / 2 * spacing


# --- the moving oscillator and the approach against an independent ODE integration ----------


def oscillator_ode(vehicle_params, bridge, speed_m_s, x0, profile):
    """Sprung mass on the beam, written from first principles for scipy's DOP853."""
    m, k, c = vehicle_params["mass_kg"], vehicle_params["stiffness_n_m"], vehicle_params["damping_ns_m"]
    L, mu, zeta, n = bridge.span_m, bridge.mass_per_length_kg_m, bridge.damping_ratio, bridge.n_modes
    j = np.arange(1, n + 1)
    w = j**2 * bridge.omega1_rad_s
    xk, ek = profile
    slope = np.diff(ek) / np.diff(xk)

    def segment_slope(i):
        return slope[i] if 0 <= i < len(slope) else 0.0

    def road(x, report=False):
        r = np.interp(x, xk, ek) - ek[0]
        i = np.searchsorted(xk, x, side="right") - 1
        if report and abs(x - xk[min(max(i, 0), len(xk) - 1)]) < 1e-9:
            # on a knot the damper force jumps; both sides of the comparison report the mean there
            return r, 0.5 * (segment_slope(i - 1) + segment_slope(i))
        return r, segment_slope(i)

    def forces(t, s, report=False):
        y, yd, q, qd = s[0], s[1], s[2 : 2 + n], s[2 + n :]
        x = x0 + speed_m_s * t
        on = 0.0 <= x <= L
        ph = np.sin(j * np.pi * x / L) if on else np.zeros(n)
        dph = j * np.pi / L * np.cos(j * np.pi * x / L) if on else np.zeros(n)
        r, rs = road(x, report)
        rel = y - ph @ q + r  # compression change, down positive, elevation up positive
        reld = yd - ph @ qd - speed_m_s * dph @ q + speed_m_s * rs
        F = m * GRAVITY_M_S2 + k * rel + c * reld
        return F, ph, y, yd, q, qd, x

    def rhs(t, s):
        F, ph, y, yd, q, qd, x = forces(t, s)
        ydd = -(F - m * GRAVITY_M_S2) / m
        qdd = 2 * F * ph / (mu * L) - 2 * zeta * w * qd - w**2 * q
        return np.concatenate([[yd, ydd], qd, qdd])

    def moment(t, s):
        F, ph, y, yd, q, qd, x = forces(t, s, report=True)
        qdd = 2 * F * ph / (mu * L) - 2 * zeta * w * qd - w**2 * q
        return (
            F * influence_moment(L, L / 2, x)
            - (mu * (L / (j * np.pi)) ** 2 * (qdd + 2 * zeta * w * qd) * np.sin(j * np.pi / 2)).sum()
        )

    return rhs, moment, n


@pytest.mark.parametrize("damping_ns_m", [0.0, 30e3])
def test_moving_oscillator_matches_independent_integration(damping_ns_m, paper_bridge):
    params = {"mass_kg": 5750.0, "stiffness_n_m": 1.595e6, "damping_ns_m": damping_ns_m}
    vehicle = build_vehicle("sprung-mass", params)
    x0, speed_kmh = -6.0, 72.0
    knots = np.arange(x0, paper_bridge.span_m + 0.05, 0.1)
    elevation = 2e-3 * np.sin(2 * np.pi * knots / 3.7) + 1e-3 * np.sin(2 * np.pi * knots / 1.3)
    road = ProfileRoad.from_arrays(x0, 0.1, elevation)
    res = simulate_crossing(
        vehicle, paper_bridge, Crossing(speed_kmh, start_x_m=x0, dt_max_s=2.5e-4), road=road
    )
    v = speed_kmh / 3.6
    rhs, moment_of, n = oscillator_ode(params, paper_bridge, v, x0, (knots, elevation))
    t = res.grid.time_s
    # integrate knot interval by knot interval: the road slope jumps at knots
    knot_times = np.arange(0, t[-1] + 1e-12, 0.1 / v)
    state = np.zeros(2 + 2 * n)
    ref_w, ref_m = [], []
    for a, b in itertools.pairwise(knot_times):
        inside = t[(t >= a - 1e-12) & (t < b - 1e-12)]
        sol = solve_ivp(
            rhs, (a, b), state, method="DOP853", rtol=1e-10, atol=1e-13, t_eval=inside, dense_output=False
        )
        for ti, si in zip(sol.t, sol.y.T, strict=True):
            ref_w.append(si[2 : 2 + n] @ np.sin(np.arange(1, n + 1) * np.pi / 2))
            ref_m.append(moment_of(ti, si))
        state = solve_ivp(rhs, (a, b), state, method="DOP853", rtol=1e-10, atol=1e-13).y[:, -1]
    m_ref, w_ref = np.array(ref_m), np.array(ref_w)
    count = len(m_ref)
    got_m = res.midspan_moment_nm[0, :count, 0]
    got_w = res.midspan_deflection_m[0, :count, 0]
    assert np.abs(got_w - w_ref).max() <= 1e-5 * np.abs(w_ref).max()
    assert np.abs(got_m - m_ref).max() <= 1e-5 * np.abs(m_ref).max()


# --- convergence, modes, batching -------------------------------------------------------------


def test_halving_the_time_step_changes_daf_by_less_than_4e5(truck, paper_bridge):
    road = rough_profile(11, x0=-50.0)
    dampings = [5e3, 10e3, 45e3]
    base = simulate_crossing(
        truck, paper_bridge, Crossing(120.0, start_x_m=-50.0), road, dampings, detail=False
    )
    fine = simulate_crossing(
        truck,
        paper_bridge,
        Crossing(120.0, start_x_m=-50.0, dt_max_s=base.grid.dt_s / 2),
        road,
        dampings,
        detail=False,
    )
    assert fine.grid.dt_s == pytest.approx(base.grid.dt_s / 2)
    # Measured: 3.3e-5 (5 kNs/m) on this very rough road at 120 km/h; the bound sits just above.
    # The change is the sampling of the moment's peak (its max over the steps, not over time), not a
    # drift of the modes, so it depends on the road and speed: 5e-6 to 1.7e-5 on a smooth road, up
    # to 1.5e-4 on this road at 60-72 km/h, and up to 6e-4 on an ISO class C road at 72-90 km/h.
    assert np.abs(fine.daf - base.daf).max() < 4e-5


@pytest.mark.parametrize("speed_kmh", [60.0, 120.0])
def test_six_modes_are_enough(truck, speed_kmh):
    """Doubling the default 6 modes to 12 changes the DAF by < 3e-4; 3 -> 6 changes it more."""
    road = rough_profile(5)
    dafs = {}
    for n in (3, 6, 12):
        res = simulate_crossing(
            truck,
            Bridge(n_modes=n),
            Crossing(speed_kmh, start_x_m=-20.0),
            road,
            [5e3, 10e3, 45e3],
            detail=False,
        )
        dafs[n] = res.daf
    change_6_12 = np.abs(dafs[12] - dafs[6]).max()
    change_3_6 = np.abs(dafs[6] - dafs[3]).max()
    assert change_6_12 < 3e-4, (change_3_6, change_6_12)
    assert change_6_12 < change_3_6


def test_batched_dampings_and_roads_equal_separate_runs(truck, paper_bridge):
    roads = [rough_profile(s) for s in (1, 2)]
    both = ProfileRoad.from_arrays(-20.0, 0.1, np.stack([r.elevation_m[:, 0] for r in roads], axis=1))
    crossing = Crossing(90.0, start_x_m=-20.0)
    batched = simulate_crossing(truck, paper_bridge, crossing, both, [7e3, 30e3])
    for d_i, c in enumerate([7e3, 30e3]):
        for r_i, road in enumerate(roads):
            single = simulate_crossing(truck, paper_bridge, crossing, road, c)
            np.testing.assert_allclose(
                batched.midspan_moment_nm[d_i, :, r_i],
                single.midspan_moment_nm[0, :, 0],
                rtol=1e-12,
                atol=1e-6,
            )
            np.testing.assert_allclose(
                batched.contact_force_n[d_i, :, :, r_i],
                single.contact_force_n[0, :, :, 0],
                rtol=1e-12,
                atol=1e-6,
            )


@pytest.mark.parametrize("vehicle", ["harris2007-5axle", "sprung-mass"])
def test_the_direct_step_is_the_map_step(paper_bridge, vehicle):
    """run_deck's two forms of one step (the map formed and applied, or the step applied to the
    state: arithmetic in another order) give the same histories, with contact dampers too (the
    sprung mass's tyre damper is its controlled damping), for several dampings and columns."""
    from app.physics import crossing as cr

    veh = build_vehicle(vehicle)
    roads = np.stack([rough_profile(s).elevation_m[:, 0] for s in (3, 4, 5)], axis=1)
    road = ProfileRoad.from_arrays(-20.0, 0.1, roads)
    crossing = Crossing(75.0, start_x_m=-20.0)
    dampings = np.array([3e3, 12e3, 40e3])
    grid = cr.time_grid(veh, paper_bridge, crossing)
    system = cr.CoupledSystem(veh, paper_bridge, crossing.speed_m_s, dampings)
    base = cr.base_transition(system, grid.dt_s)
    out = {}
    for form in ("maps", "direct"):
        n_t = grid.n_steps + 1
        sink = {
            "moment": np.zeros((n_t, 3, 3)),
            "deflection": np.zeros((n_t, 3, 3)),
            "force": np.empty((n_t, 3, veh.n_contacts, 3)),
            "ride": np.empty((n_t, 3, 3)),
        }
        state = cr.run_approach(system, grid, road, base, sink)
        cr.run_deck(system, grid, road, base, state, sink, form=form)
        out[form] = sink
    for key in ("moment", "deflection", "force", "ride"):
        scale = np.max(np.abs(out["maps"][key]))
        np.testing.assert_allclose(out["direct"][key], out["maps"][key], rtol=0, atol=1e-11 * scale)
    # a verify (one column) takes the direct form, a response set's many columns the maps
    assert 1 <= cr.DIRECT_MAX_COLUMNS < 200


# --- superposition: the DAE's foundation -----------------------------------------------------


@pytest.mark.parametrize("speed_kmh", [60.0, 83.4, 120.0])
def test_superposition_of_unit_ramps_is_exact(truck, paper_bridge, speed_kmh):
    x0 = -20.0
    road = rough_profile(int(speed_kmh), x0=x0)
    crossing = Crossing(speed_kmh, start_x_m=x0)
    dampings = [5e3, 17e3, 45e3]
    full = simulate_crossing(truck, paper_bridge, crossing, road, dampings, detail=False)
    smooth = simulate_crossing(truck, paper_bridge, crossing, ProfileRoad.smooth(x0), dampings, detail=False)
    s = unit_ramp_coefficients(RoadProfile(road.x0_m, road.dx_m, road.elevation_m[:, 0]))
    ramps = unit_ramp_responses(truck, paper_bridge, crossing, len(s), dampings)
    predicted = smooth.midspan_moment_nm[..., 0] + ramps.midspan_moment_nm @ s
    got = full.midspan_moment_nm[..., 0]
    assert np.abs(predicted - got).max() <= 1e-6 * np.abs(got).max()
    dae = predicted.max(axis=1) / full.m0_nm
    np.testing.assert_allclose(dae, full.daf[:, 0], rtol=1e-6)


def test_deflection_sign_and_magnitude(truck, paper_bridge):
    """Deflection is positive down and of the order of the static midspan deflection of the axle loads."""
    res = simulate_crossing(truck, paper_bridge, Crossing(1.0, dt_max_s=5e-3), detail=False)
    L, EI = paper_bridge.span_m, paper_bridge.flexural_rigidity
    # static midspan deflection of one load P at a: P a (3L^2 - 4a^2)/(48 EI) for a <= L/2
    front = res.grid.front_x_m
    xs = front[:, None] - truck.contact_offset_m
    a = np.minimum(xs, L - xs)
    on = (xs >= 0) & (xs <= L)
    w = np.where(on, truck.static_contact_force_n * a * (3 * L**2 - 4 * a**2) / (48 * EI), 0).sum(axis=1)
    got = res.midspan_deflection_m[0, :, 0]
    assert got.max() > 0
    assert np.abs(got - w).max() <= 0.02 * w.max()  # modal truncation and the truck-deck interaction


def test_daf_below_one_comes_from_unloading_axles(truck, paper_bridge):
    """On a very rough road at 120 km/h the DAF can fall below 1: the axles on the deck are then
    bouncing upward (unloading) when the truck stands where its static moment is largest."""
    road = rough_profile(3, rms=2e-3)
    res = simulate_crossing(truck, paper_bridge, Crossing(120.0, start_x_m=-20.0), road, [5e3])
    assert res.daf[0, 0] < 1.0
    front = res.grid.front_x_m
    static = static_midspan_moment_nm(
        paper_bridge.span_m, truck.static_contact_force_n, truck.contact_offset_m, front
    )
    at_worst = np.argmax(static)
    xs = front[at_worst] - truck.contact_offset_m
    weights = influence_moment(paper_bridge.span_m, paper_bridge.span_m / 2, xs)
    dynamic = res.contact_force_n[0, at_worst, :, 0] - truck.static_contact_force_n
    assert (weights * dynamic).sum() < 0


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"speed_kmh": 0.0}, "speed_kmh"),
        ({"speed_kmh": -5.0}, "speed_kmh"),
        ({"speed_kmh": float("nan")}, "speed_kmh"),
        ({"speed_kmh": 50.0, "start_x_m": 3.0}, "start_x_m"),
        ({"speed_kmh": 50.0, "dt_max_s": 0.0}, "dt_max_s"),
    ],
)
def test_bad_crossing_parameters(kwargs, fragment):
    with pytest.raises(CrossingError, match=fragment):
        Crossing(**kwargs)
