"""The DAE engine: response sets against full simulations, interpolation, optimum, errors, bytes.

A small set (80-84 km/h, 1 km/h nodes, 5 damping nodes, 20 m approach) keeps CI fast; the default
set's figures over 54 cases are measured by benchmarks/dae_accuracy.py.
"""

import dataclasses

import numpy as np
import pytest

from app.physics.crossing import CoupledSystem, base_transition, run_approach, time_grid
from app.physics.dae import (
    dae_curve,
    damping_weights,
    full_simulation,
    histories_at_speed,
    node_histories,
    ramp_scale_factors,
    speed_weights,
)
from app.physics.presets import build_vehicle
from app.physics.profile import RoadProfile
from app.physics.ramps import UnitRampRoad
from app.physics.response_codec import (
    ResponseFormatError,
    decode_block,
    decode_set,
    encode_block,
    encode_set,
)
from app.physics.responses import (
    ResponseError,
    ResponseGrid,
    compute_response_set,
    empty_response_set,
    response_layout,
    rigid_translation,
)
from app.physics.synthesis import synthesize_profile, with_pothole, with_step

GRID = ResponseGrid(
    speed_min_kmh=80.0, speed_max_kmh=84.0, n_speeds=5, n_dampings=5, approach_m=20.0, window_fraction=0.3
)


@pytest.fixture(scope="module")
def small_set(truck, paper_bridge):
    return compute_response_set(truck, paper_bridge, GRID)


def _road(seed, roughness="B", x0=-21.0):
    return synthesize_profile(33.0, roughness=roughness, seed=seed, x0_m=x0)


@pytest.mark.parametrize("preset", ["harris2007-5axle", "quarter-car", "two-axle-rigid", "sprung-mass"])
def test_rigid_translation_moves_every_contact_by_one_without_spring_force(preset):
    vehicle = build_vehicle(preset)
    u = rigid_translation(vehicle)
    np.testing.assert_allclose(vehicle.contact_rows @ u, 1.0, atol=1e-12)
    np.testing.assert_allclose(vehicle.stiffness @ u, 0.0, atol=1e-6 * np.abs(vehicle.stiffness).max())


def test_entry_states_are_time_shifts_of_one_ramp(truck, paper_bridge):
    """The set's entry states (one run, shifted) against a separate approach run per ramp."""
    rs = empty_response_set(truck, paper_bridge, GRID)
    from app.physics.responses import compute_block

    block = compute_block(truck, paper_bridge, GRID, 2)
    lay = rs.layout
    crossing = GRID.crossing(block.speed_kmh)
    tg = time_grid(truck, paper_bridge, crossing)
    system = CoupledSystem(truck, paper_bridge, crossing.speed_m_s, GRID.damping_nodes_kns_m() * 1e3)
    base = base_transition(system, tg.dt_s)
    first_unreached = int(np.flatnonzero(lay.entry_lags() < 0)[0])
    picks = np.array([0, 7, lay.n_far - 1, lay.n_far, lay.n_far + 40, first_unreached])
    ramps = UnitRampRoad(GRID.start_x_m, 0.1, lay.n_ramps)

    class Picked:
        static_weight = np.zeros(len(picks))

        def at(self, x):
            e, s = ramps.at(x)
            return e[..., picks], s[..., picks]

    state = run_approach(system, tg, Picked(), base, {})  # (D, 2nv, R)
    expected = state.transpose(0, 2, 1).copy()
    far = picks < lay.n_far
    # a 1 mm fall moves the truck down 1 mm: bounce and every axle, no pitch (DOFs y_T, th_T, th_S, y_1..y_5)
    expected[:, far, : truck.n_dof] -= 1e-3 * np.array([1, 0, 0, 1, 1, 1, 1, 1])
    np.testing.assert_allclose(block.entry[:, picks], expected, rtol=0, atol=1e-6 * np.abs(expected).max())
    assert np.all(block.entry[:, first_unreached] == 0) and lay.ramp_x_m[first_unreached] >= -1e-9


def test_dae_equals_full_simulation_at_nodes(small_set, truck, paper_bridge):
    """Eq. (18) through the set's decomposition against full simulations on the same knots and steps:
    float32 storage is the only difference."""
    profiles = [_road(1, "B"), _road(2, "D"), with_step(_road(3, "A"), 0.0, 0.01)]
    for i in (0, 3):
        v = float(GRID.speed_nodes_kmh()[i])
        for p in profiles:
            full = full_simulation(truck, paper_bridge, small_set, p, v, GRID.damping_nodes_kns_m())
            H = node_histories(small_set, ramp_scale_factors(small_set, p), np.array([i]))[0]
            rows = small_set.layout.row_steps
            expected = full.midspan_moment_nm[:, rows, 0] / full.m0_nm
            np.testing.assert_allclose(H, expected, rtol=0, atol=5e-6 * np.abs(expected).max())
            np.testing.assert_allclose(H.max(axis=1), full.daf[:, 0], atol=1e-5)


def test_dae_between_speed_and_damping_nodes(small_set, truck, paper_bridge):
    """Off the grid the DAE is interpolated: within the accuracy target, 3e-3, of the full simulation."""
    profile = with_pothole(_road(4, "C"), -2.0, 0.6, 0.02)
    dampings = np.array([6.3, 10.0, 17.7, 31.0, 44.2])
    for v in (80.4, 81.5, 83.7):
        H = histories_at_speed(small_set, ramp_scale_factors(small_set, profile), v)
        dae = (damping_weights(small_set, dampings) @ H).max(axis=1)
        daf = full_simulation(truck, paper_bridge, small_set, profile, v, dampings).daf[:, 0]
        assert np.abs(dae - daf).max() <= 3e-3, (v, dae, daf)


def test_speed_weights_are_cubic_lagrange():
    rs_grid = ResponseGrid(speed_min_kmh=60, speed_max_kmh=70, n_speeds=11)

    class FakeSet:
        grid = rs_grid

    node = float(rs_grid.speed_nodes_kmh()[3])
    idx, w = speed_weights(FakeSet(), node)
    assert idx.tolist() == [3] and w.tolist() == [1.0]
    for v in (60.3, 64.6, 69.9):
        idx, w = speed_weights(FakeSet(), v)
        nodes = np.log(rs_grid.speed_nodes_kmh()[idx])
        assert len(idx) == 4 and nodes.min() <= np.log(v) <= nodes.max()
        for power in range(4):  # exact for cubics in log(speed)
            assert np.dot(w, nodes**power) == pytest.approx(np.log(v) ** power, rel=1e-12)
    with pytest.raises(ResponseError, match="speed_kmh must be within the response set's 60-70 km/h"):
        speed_weights(FakeSet(), 71.0)


def test_damping_interpolation_reproduces_polynomials_in_theta(small_set):
    """Barycentric weights on Chebyshev-Lobatto nodes: exact for every polynomial of degree < P in
    theta (wrong end weights or first-kind weights fail this), and the identity at the nodes."""
    nodes = GRID.damping_nodes_kns_m()
    np.testing.assert_allclose(damping_weights(small_set, nodes), np.eye(len(nodes)), atol=1e-12)
    c = np.linspace(5, 45, 37)
    L = damping_weights(small_set, c)
    theta, theta_nodes = GRID.theta(c), GRID.theta(nodes)
    for degree in range(len(nodes)):
        np.testing.assert_allclose(L @ theta_nodes**degree, theta**degree, rtol=0, atol=1e-12)
    assert nodes[0] == 5.0 and nodes[-1] == 45.0


def test_optimum_is_the_continuous_minimum_of_the_curve(small_set):
    profile = _road(5, "C")
    result = dae_curve(small_set, profile, 81.3)
    H = histories_at_speed(small_set, ramp_scale_factors(small_set, profile), 81.3)
    dense = np.linspace(5, 45, 4001)
    brute = (damping_weights(small_set, dense) @ H).max(axis=1)
    assert result.dae_optimal <= brute.min() + 1e-6
    assert result.dae_optimal == pytest.approx(
        (damping_weights(small_set, [result.optimal_damping_kns_m]) @ H).max(), abs=1e-12
    )
    assert result.dae_passive == pytest.approx((damping_weights(small_set, [10.0]) @ H).max(), abs=1e-12)
    assert result.dae_optimal <= result.dae_passive
    assert result.dae.shape == result.damping_kns_m.shape


def test_optimum_at_a_bound_is_flagged_and_real(small_set, truck, paper_bridge):
    """When c_hat sits at a bound, the full simulation agrees the DAF keeps falling towards it."""
    flagged = []
    for seed in range(6, 14):
        profile = _road(seed, "C")
        result = dae_curve(small_set, profile, 82.0)
        if result.at_bound is None:
            continue
        flagged.append(result.at_bound)
        # the full simulation's DAF falls all the way to the bound
        cs = (
            np.array([45.0, 43.0, 41.0, 39.0])
            if result.at_bound == "upper"
            else np.array([5.0, 5.5, 6.0, 6.5])
        )
        daf = full_simulation(truck, paper_bridge, small_set, profile, 82.0, cs).daf[:, 0]
        assert np.all(np.diff(daf) >= -1e-6), (result.at_bound, daf)
        assert result.optimal_damping_kns_m == cs[0]
    assert flagged, "no case at a bound among 8 class C roads: the check above never ran"


def test_robust_optimum_minimises_the_worst_dae_over_the_band(small_set):
    profile = _road(15, "B")
    robust = dae_curve(small_set, profile, 82.0, speed_uncertainty_kmh=1.5)
    assert robust.speed_band_kmh == (80.5, 83.5)
    speeds = np.linspace(80.5, 83.5, 13)
    s = ramp_scale_factors(small_set, profile)

    def worst(c):
        L = damping_weights(small_set, [c])
        return max((L @ histories_at_speed(small_set, s, v)).max() for v in speeds)

    assert robust.dae_optimal == pytest.approx(worst(robust.optimal_damping_kns_m), abs=1e-9)
    for c in np.linspace(5, 45, 41):
        assert robust.dae_optimal <= worst(c) + 1e-9
    plain = dae_curve(small_set, profile, 82.0)
    assert robust.dae_optimal >= plain.dae_optimal - 1e-12


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"speed_kmh": 79.0}, "speed_kmh must be within the response set's 80-84 km/h, got 79"),
        ({"speed_kmh": 83.0, "speed_uncertainty_kmh": 2.0}, "speed band 81-85 km/h"),
        ({"speed_kmh": 82.0, "passive_damping_kns_m": 50.0}, "passive_damping_kns_m must be within"),
        ({"speed_kmh": 82.0, "speed_uncertainty_kmh": -1.0}, "speed_uncertainty_kmh must be >= 0"),
    ],
)
def test_query_errors_say_what_is_wrong(small_set, kwargs, message):
    with pytest.raises(ResponseError, match=message):
        dae_curve(small_set, _road(1), **kwargs)


def test_profile_that_misses_the_approach_or_deck_is_refused(small_set):
    short_start = RoadProfile(-15.0, 0.1, np.zeros(300))
    with pytest.raises(ResponseError, match=r"5\.000 m of approach before x = -15 m missing"):
        dae_curve(small_set, short_start, 82.0)
    short_end = RoadProfile(-20.0, 0.1, np.zeros(250))
    with pytest.raises(ResponseError, match=r"x from -20 m to 10 m.*after x = 4\.9 m missing"):
        dae_curve(small_set, short_end, 82.0)


def test_incomplete_set_is_refused(truck, paper_bridge, small_set):
    rs = empty_response_set(truck, paper_bridge, GRID).with_block(small_set.blocks[0])
    with pytest.raises(ResponseError, match=r"incomplete: speed nodes \[1, 2, 3, 4\] are missing"):
        dae_curve(rs, _road(1), 82.0)


def test_any_profile_spacing_is_accepted(small_set):
    """A 0.05 m profile and the same road at 0.1 m give the same DAE: the knots are interpolated."""
    fine = synthesize_profile(33.0, roughness="B", seed=3, x0_m=-21.0, dx_m=0.05)
    coarse = RoadProfile(fine.x0_m, 0.1, fine.elevation_m[::2])
    a, b = dae_curve(small_set, fine, 81.0), dae_curve(small_set, coarse, 81.0)
    assert a.dae_optimal == pytest.approx(b.dae_optimal, abs=1e-9)


def test_grid_validation_names_the_field():
    with pytest.raises(ResponseError, match="speed_min_kmh must be < speed_max_kmh"):
        ResponseGrid(speed_min_kmh=90, speed_max_kmh=80)
    with pytest.raises(ResponseError, match=r"approach_m must be a multiple of the 0\.1 m knot spacing"):
        ResponseGrid(approach_m=50.05)
    with pytest.raises(ResponseError, match=r"n_dampings must be in 2\.\.64"):
        ResponseGrid(n_dampings=1)


def test_layout_of_the_default_set(truck, paper_bridge):
    """600 ramps from -50 m; direct columns from one truck length (10.3 m) before the deck; every
    deck step with a static moment of at least 0.3 M0 kept, the others only at knots."""
    lay = response_layout(truck, paper_bridge, ResponseGrid())
    assert lay.n_ramps == 600 and lay.ramp_x_m[0] == -50.0
    first_direct = lay.ramp_x_m[lay.n_far]
    assert -10.5 < first_direct <= -10.3
    assert lay.substeps == 6
    # static moment by hand: the five axle loads on the midspan influence line x(L - x)/L... / 2
    steps = np.arange(lay.n_entry + 1, lay.n_steps + 1)
    front = -50.0 + steps / 60.0
    loads, offsets = truck.static_contact_force_n, truck.contact_offset_m
    a = front[:, None] - offsets[None, :]
    g = np.where((a >= 0) & (a <= 10), np.minimum(a, 10 - a) / 2, 0.0)
    static = g @ loads
    m0 = 0.0
    for x in np.linspace(0, 30, 30001):
        b = x - offsets
        m0 = max(m0, float(np.where((b >= 0) & (b <= 10), np.minimum(b, 10 - b) / 2, 0.0) @ loads))
    window = steps[static >= 0.3 * m0 + 1e-6]
    kept = set(lay.row_steps.tolist())
    assert set(window.tolist()) <= kept
    outside = sorted(kept - set(window.tolist()))
    assert all((n - lay.n_entry - 1) % 6 == 0 for n in outside)  # knots only


# ---- bytes ----


def test_block_roundtrip(small_set):
    block = small_set.blocks[1]
    same = decode_block(encode_block(block, "float32"))
    assert np.array_equal(same.moment, block.moment) and np.array_equal(same.entry, block.entry)
    approx = decode_block(encode_block(block, "int16"))
    peak = np.abs(block.moment).max(axis=1, keepdims=True)
    # half a quantum per value, plus float32 rounding of the scaled product
    assert np.all(np.abs(approx.moment - block.moment) <= 0.51 * peak / 32767)


def test_set_roundtrip_gives_the_same_answers(small_set):
    profile = _road(9, "C")
    for codec, tol in (("float32", 0.0), ("int16", 2e-4)):
        back = decode_set(encode_set(small_set, codec))
        assert back.complete and back.model_fingerprint == small_set.model_fingerprint
        a, b = dae_curve(small_set, profile, 81.7), dae_curve(back, profile, 81.7)
        assert abs(a.dae_optimal - b.dae_optimal) <= tol
        np.testing.assert_allclose(a.dae, b.dae, atol=tol)


def test_encoding_is_deterministic(small_set):
    assert encode_set(small_set) == encode_set(small_set)


def test_corrupt_bytes_are_refused(small_set):
    data = bytearray(encode_block(small_set.blocks[0]))
    data[-100] ^= 0x01
    with pytest.raises(ResponseFormatError, match="checksum mismatch"):
        decode_block(bytes(data))
    good = encode_block(small_set.blocks[0])
    with pytest.raises(ResponseFormatError, match="format version 7"):
        decode_block(good[:5] + (7).to_bytes(2, "little") + good[7:])
    with pytest.raises(ResponseFormatError, match="starts with"):
        decode_block(b"XXXXX" + good[5:])
    with pytest.raises(ResponseFormatError, match="too short"):
        decode_block(good[:4])
    with pytest.raises(ResponseFormatError, match="payload is"):
        decode_block(good[:-2])
    with pytest.raises(ResponseFormatError, match="not a response set"):
        decode_set(good)


def _set_with_header(small_set, edit):
    """The set's bytes with its header edited (and re-digested, so only the consistency checks
    stand between the edit and a wrong answer)."""
    import hashlib
    import json
    import struct

    data = encode_set(small_set)
    magic, version, n, _ = struct.unpack_from("<5sHI32s", data)
    start = struct.calcsize("<5sHI32s")
    header = json.loads(data[start : start + n])
    edit(header)
    head = json.dumps(header, separators=(",", ":"), sort_keys=True).encode()
    return (
        struct.pack("<5sHI32s", magic, version, len(head), hashlib.sha256(head).digest())
        + head
        + data[start + n :]
    )


def test_a_block_from_another_grid_is_refused(small_set, truck, paper_bridge):
    from app.physics.response_codec import check_block_fits

    other = dataclasses.replace(GRID, speed_max_kmh=85.0, n_speeds=2)
    foreign = compute_response_set(truck, paper_bridge, other)
    with pytest.raises(ResponseFormatError, match="is not the set's node"):
        check_block_fits(empty_response_set(truck, paper_bridge, GRID), foreign.blocks[1])
    mixed = dataclasses.replace(small_set, blocks=(*small_set.blocks[:-1], foreign.blocks[1]), _cache={})
    with pytest.raises(ResponseFormatError, match="is not the set's node"):
        decode_set(encode_set(mixed))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda h: h["layout"].update(ramp_x0_m=-19.0), "ramps do not start at the approach"),
        (
            lambda h: h["layout"].update(in_window=h["layout"]["in_window"][:-3]),
            "row arrays of different lengths",
        ),
        (lambda h: h["layout"].update(n_coarse=10**6), "row arrays of different lengths"),
        (
            lambda h: h["layout"].update(row_steps=[s + 3 for s in h["layout"]["row_steps"]]),
            "outside the deck",
        ),
        (lambda h: h["layout"].update(n_ramps=10**12), "ramp counts out of range"),
    ],
)
def test_an_inconsistent_set_header_is_refused(small_set, edit, message):
    with pytest.raises(ResponseFormatError, match=message):
        decode_set(_set_with_header(small_set, edit))


def test_a_duplicated_block_is_refused(small_set):
    twice = dataclasses.replace(small_set, blocks=(small_set.blocks[0], small_set.blocks[0]), _cache={})
    with pytest.raises(ResponseFormatError, match="speed node 0 twice"):
        decode_set(encode_set(twice))


def test_a_corrupted_or_truncated_set_is_refused(small_set):
    import hashlib
    import struct

    data = bytearray(encode_set(small_set))
    data[60] ^= 0x20  # inside the header
    with pytest.raises(ResponseFormatError, match="header checksum mismatch"):
        decode_set(bytes(data))
    with pytest.raises(ResponseFormatError, match="payload is"):
        decode_set(encode_set(small_set)[:-1000])
    nested = b"[" * 100_000 + b"]" * 100_000
    bomb = struct.pack("<5sHI32s", b"BFDRS", 1, len(nested), hashlib.sha256(nested).digest()) + nested
    with pytest.raises(ResponseFormatError, match="not valid JSON"):
        decode_set(bomb)


def test_full_simulation_refuses_another_model(small_set, paper_bridge):
    with pytest.raises(ResponseError, match="different vehicle or bridge"):
        full_simulation(build_vehicle("quarter-car"), paper_bridge, small_set, _road(1), 82.0, [10.0])


@pytest.fixture(scope="module")
def low_set(truck, paper_bridge):
    """60-61 km/h: the low end, where the moment is most jagged between knots."""
    return compute_response_set(
        truck, paper_bridge, ResponseGrid(speed_min_kmh=60.0, speed_max_kmh=61.0, n_speeds=2, approach_m=20.0)
    )


def test_peak_rows_hold_the_max_at_low_speed(low_set):
    from app.physics.dae import peak_rows

    L = damping_weights(low_set, np.linspace(5, 45, 401))
    for seed in range(40, 52):
        profile = with_pothole(_road(seed, "D"), 1.0 + 0.7 * (seed - 40), 0.3, 0.04)
        for v in (60.0, 60.5):
            s = ramp_scale_factors(low_set, profile)
            part, _ = peak_rows(low_set, s, v)
            every = histories_at_speed(low_set, s, v)
            np.testing.assert_allclose((L @ part).max(axis=1), (L @ every).max(axis=1), rtol=0, atol=1e-6)


def test_peak_rows_hold_the_max_of_every_curve_damping(small_set):
    """The two-stage evaluation (coarse rows, then fine rows near coarse peaks) against all rows, on
    very rough roads (class D, and a deep pothole on the deck) where the moment is most jagged."""
    from app.physics.dae import _curve_dampings, peak_rows

    _, L = _curve_dampings(small_set)
    roads = [_road(seed, "D") for seed in range(20, 30)] + [with_pothole(_road(31, "B"), 4.0, 0.5, 0.05)]
    selected = []
    for k, profile in enumerate(roads):
        v = 80.0 + 4.0 * k / len(roads)
        s = ramp_scale_factors(small_set, profile)
        part, rows = peak_rows(small_set, s, v)
        every = histories_at_speed(small_set, s, v)
        # float32 products over a subset of rows round differently: 1e-6 of M0
        np.testing.assert_allclose(part, every[:, rows], rtol=0, atol=1e-6)
        np.testing.assert_allclose((L @ part).max(axis=1), (L @ every).max(axis=1), rtol=0, atol=1e-6)
        selected.append(len(rows) / small_set.layout.n_rows)
    assert max(selected) < 0.9  # otherwise the two stages save nothing


def test_the_row_bound_never_drops_a_row_that_holds_a_maximum(small_set):
    """`_rows_that_count` against every row at 2001 dampings, on rough roads and potholes."""
    from app.physics.dae import _rows_that_count

    g = small_set.grid
    c = np.linspace(g.damping_min_kns_m, g.damping_max_kns_m, 2001)
    L = damping_weights(small_set, c)
    window = small_set.layout.in_window
    kept_share = []
    for k in range(12):
        p = _road(40 + k, "CD"[k % 2])
        if k >= 8:
            p = with_pothole(p, -2.0 + k * 0.7, 0.5, 0.04)
        s = ramp_scale_factors(small_set, p)
        Hn = node_histories(small_set, s, np.arange(g.n_speeds))
        for v in (80.0, 81.3, 83.6):
            idx, w = speed_weights(small_set, v)
            Hv = np.tensordot(w, Hn[idx], axes=1)
            inside, outside = _rows_that_count(small_set, Hv[None], window)
            m = L @ Hv  # (c, rows): every row
            np.testing.assert_array_equal(m[:, window].max(axis=1), m[:, inside].max(axis=1))
            # a dropped row outside the window is below the window's DAE less the flag's margin
            dropped = np.setdiff1d(np.flatnonzero(~window), outside)
            if dropped.size:
                assert (m[:, dropped].max(axis=1) < m[:, window].max(axis=1) - 0.05).all()
            kept_share.append((len(inside) + len(outside)) / len(window))
    assert max(kept_share) < 0.6  # and it does drop rows (else the bound would be useless)


def test_dae_curve_from_histories_is_dae_curve_from_blocks(small_set):
    g = small_set.grid
    for k in range(6):
        p = _road(70 + k, "ABCD"[k % 4])
        Hn = node_histories(small_set, ramp_scale_factors(small_set, p), np.arange(g.n_speeds))
        hist = {i: Hn[i] for i in range(g.n_speeds)}
        for v, band in ((80.4, 0.0), (81.0, 0.0), (82.2, 0.6)):
            a = dae_curve(small_set, p, v, speed_uncertainty_kmh=band)
            b = dae_curve(small_set, p, v, speed_uncertainty_kmh=band, histories=hist)
            np.testing.assert_allclose(b.dae, a.dae, rtol=1e-6)
            assert abs(b.dae_optimal - a.dae_optimal) < 1e-6
            assert (b.at_bound, b.peak_in_window) == (a.at_bound, a.peak_in_window)
    with pytest.raises(ResponseError, match="speed node 3"):
        dae_curve(small_set, p, 81.3, histories={0: Hn[0], 1: Hn[1], 2: Hn[2]})


def test_a_profile_on_the_sets_knots_is_read_at_them_as_the_road_kernel_reads_it(small_set):
    from app.physics.dae import _knot_elevations
    from app.physics.profile import RoadProfile
    from app.physics.road import elevation_at

    lay = small_set.layout
    knots = np.append(lay.ramp_x_m, lay.profile_end_m)
    rng = np.random.default_rng(2)
    for before, after, shift in ((0, 0, 0.0), (7, 3, 0.0), (7, 3, 0.05), (7, 3, 1e-12), (0, 0, -1e-12)):
        x0 = float(knots[0]) - 0.1 * before + shift
        n = len(knots) + before + after + (1 if shift else 0)
        profile = RoadProfile(x0, 0.1, rng.normal(scale=0.01, size=n))
        expected = elevation_at(knots, profile.x0_m, profile.dx_m, profile.elevation_m)
        np.testing.assert_array_equal(_knot_elevations(small_set, profile), expected)


def test_warm_up_compiles_every_loop_a_query_meets(small_set, tmp_path):
    """In a fresh process: after `warm_up`, queries of mapped block files (int16, read-only), of a
    set decoded whole (float32, writable), between and at speed nodes, over a band and from
    histories compile nothing more, so a restarted API does not make its first queries wait for
    the compiler."""
    import subprocess
    import sys

    from app.physics.response_codec import encode_set

    (tmp_path / "set.bfdrs").write_bytes(encode_set(small_set, "float32"))
    child = f"""
import numpy as np
from pathlib import Path
from app.store.blockstore import map_block_file, write_block_file
from app.physics import peaks, rowdot
from app.physics.dae import dae_curve, node_histories, ramp_scale_factors, warm_up
from app.physics.response_codec import decode_set, decode_split_block, encode_block
from app.physics.synthesis import synthesize_profile

warm_up()
loops = [rowdot._add_rows, rowdot._add_stencil_rows, rowdot._entry_products, rowdot._query_vectors,
         peaks.hot_ranges, peaks.rows_that_count, peaks.window_maxima, peaks.zoom,
         peaks.damping_weights_at, peaks.gather_rows, peaks.peak_histories, peaks.curve_and_optimum]
before = [len(f.signatures) for f in loops]
whole = decode_set(Path({str(tmp_path / "set.bfdrs")!r}).read_bytes())
mapped = []
for b in whole.blocks:
    path = Path({str(tmp_path)!r}) / f"{{b.speed_index}}.blk"
    split = decode_split_block(encode_block(b, "int16"), whole.layout.n_coarse)
    _, file_sha256 = write_block_file(path, "s", "d", split)
    mapped.append(map_block_file(path, "s", b.speed_index, "d", file_sha256)[0])
as_mapped = type(whole)(whole.grid, whole.layout, whole.m0_nm, whole.vehicle_name,
                        whole.model_fingerprint, tuple(mapped))
profile = synthesize_profile(33.0, roughness="C", seed=3, x0_m=-21.0)  # as _road(3, "C")
node = float(whole.grid.speed_nodes_kmh()[1])
for rs in (as_mapped, whole):
    dae_curve(rs, profile, 81.3)
    dae_curve(rs, profile, node)
    dae_curve(rs, profile, 81.3, speed_uncertainty_kmh=1.0)
    kept = dict(enumerate(node_histories(rs, ramp_scale_factors(rs, profile), np.arange(rs.grid.n_speeds))))
    dae_curve(rs, profile, 81.3, histories=kept)
after = [len(f.signatures) for f in loops]
assert after == before, (before, after, [f.signatures for f in loops])
print("same", before)
"""
    done = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and "same" in done.stdout, done.stderr[-3000:]


# decode_block and the dae imports at its top) ----


def test_a_set_of_split_blocks_answers_as_its_decoded_blocks(small_set, low_set):
    """Blocks as a host's files hold them (`SplitBlock`: int16 rows, the scale in the vector)
    against the same stored bytes decoded, on a 4-node stencil (small_set) and a 2-node one padded
    to four (low_set): the speed interpolation is the node histories' weighted sum, and the peak
    rows, their histories and the DAE curve are the decoded blocks' own; every coarse row is read."""
    from app.physics.dae import peak_rows
    from app.physics.response_codec import decode_split_block

    for rs, v in ((small_set, 81.3), (low_set, 60.4)):
        stored = [encode_block(b, "int16") for b in rs.blocks]
        whole = dataclasses.replace(rs, blocks=tuple(decode_block(d) for d in stored), _cache={})
        split = dataclasses.replace(
            rs, blocks=tuple(decode_split_block(d, rs.layout.n_coarse) for d in stored), _cache={}
        )
        idx, w = speed_weights(rs, v)
        assert len(idx) == min(4, rs.grid.n_speeds)
        for profile in (_road(60, "D"), with_pothole(_road(61, "B"), 3.0, 0.5, 0.04)):
            s = ramp_scale_factors(rs, profile)
            ref = np.tensordot(w, node_histories(whole, s, idx).astype(np.float64), axes=1)
            tol = 1e-5 * np.abs(ref).max()
            for each in (whole, split):
                np.testing.assert_allclose(
                    node_histories(each, s, idx), node_histories(whole, s, idx), atol=tol
                )
                np.testing.assert_allclose(histories_at_speed(each, s, v), ref, rtol=0, atol=tol)
            part_w, rows_w = peak_rows(whole, s, v)
            part_s, rows_s = peak_rows(split, s, v)
            np.testing.assert_array_equal(rows_s, rows_w)
            # every coarse row is evaluated, the last (the deck's end) too, then fine rows only
            n_coarse = rs.layout.n_coarse
            np.testing.assert_array_equal(rows_w[:n_coarse], np.arange(n_coarse))
            assert (rows_w[n_coarse:] >= n_coarse).all()
            np.testing.assert_allclose(part_s, part_w, rtol=0, atol=tol)
            np.testing.assert_allclose(
                dae_curve(split, profile, v).dae, dae_curve(whole, profile, v).dae, atol=tol
            )


def test_the_window_flag_and_the_curve_are_the_maxima_over_the_window_and_outside(small_set):
    """`dae_curve` from histories in which one row is made to lead: the curve is the max over
    every row and ``peak_in_window`` is False exactly when a row outside the window comes within
    `WINDOW_MARGIN` of the window's DAE at some curve damping (the first row outside, row 0, and
    the last row of the window are the edges of the window-first order the maxima are read in)."""
    from app.physics.dae import WINDOW_MARGIN, _curve_dampings

    g, window = small_set.grid, small_set.layout.in_window
    assert not window[0] and window[-1]
    _, L = _curve_dampings(small_set)
    p = _road(77, "C")
    Hn = node_histories(small_set, ramp_scale_factors(small_set, p), np.arange(g.n_speeds)).astype(np.float64)
    v = 81.3
    idx, w = speed_weights(small_set, v)
    m = L @ np.tensordot(w, Hn[idx], axes=1)
    top = m[:, window].max(axis=1)
    flags = []
    for row, value in ((None, 0.0), (0, top.min() - 0.02), (0, top.max() + 0.3), (-1, top.max() + 0.3)):
        H = Hn.copy()
        if row is not None:
            H[:, :, row] = value  # the same at every node: that value at every damping and speed
        result = dae_curve(small_set, p, v, histories={i: H[i] for i in range(g.n_speeds)})
        m = L @ np.tensordot(w, H[idx], axes=1)
        inside, outside = m[:, window].max(axis=1), m[:, ~window].max(axis=1)
        np.testing.assert_allclose(result.dae, np.maximum(inside, outside), rtol=0, atol=1e-9)
        assert result.peak_in_window == bool(np.all(outside < inside - WINDOW_MARGIN))
        flags.append(result.peak_in_window)
    assert flags == [True, False, False, True]


def _hot_ranges_as_stated(coarse, detect, margin, bounds):
    """`peak_rows`'s rule in numpy: a coarse row is hot when at some detection damping it is
    within margin + 2 x (the largest change of the histories to a neighbouring detection damping)
    of that damping's max; the fine rows of every interval next to a hot row, runs merged."""
    m = detect @ coarse
    n_d, n_c = m.shape
    change = np.abs(np.diff(m, axis=0)).max(axis=1)
    near = np.zeros(n_d)
    near[1:] = change
    near[:-1] = np.maximum(near[:-1], change)
    hot = (m >= m.max(axis=1, keepdims=True) - margin - 2.0 * near[:, None]).any(axis=0)
    on = [(i < n_c and hot[i]) or (i > 0 and hot[i - 1]) for i in range(n_c + 1)]
    starts, stops, i = [], [], 0
    while i <= n_c:
        if not on[i]:
            i += 1
            continue
        j = i
        while j <= n_c and on[j]:
            j += 1
        if bounds[j] > bounds[i]:
            starts.append(bounds[i])
            stops.append(bounds[j])
        i = j
    rows = np.concatenate([np.arange(n_c)] + [np.arange(a, b) for a, b in zip(starts, stops, strict=True)])
    return np.array(starts, dtype=np.int64), np.array(stops, dtype=np.int64), rows


def test_hot_ranges_follow_the_stated_rule():
    """`app.physics.peaks.hot_ranges` against the rule of `peak_rows` written in numpy, on random
    histories whose change between detection dampings is as large as the margin (so the 2 x change
    term decides), with empty coarse intervals and margins from 0 to 0.2."""
    from app.physics.peaks import hot_ranges

    rng = np.random.default_rng(3)
    n_p, n_c, n_d = 5, 40, 9
    for trial in range(200):
        coarse = rng.normal(scale=0.3, size=(n_p, n_c)) + np.linspace(0, 1, n_c) * rng.normal()
        coarse[:, rng.integers(n_c)] += rng.uniform(0, 0.5)
        theta = np.linspace(0, 1, n_d)[:, None]
        detect = np.abs(1 - np.abs(theta * (n_p - 1) - np.arange(n_p)[None, :]))
        detect = np.where(np.abs(theta * (n_p - 1) - np.arange(n_p)[None, :]) < 1, detect, 0.0)
        detect /= detect.sum(axis=1, keepdims=True)  # hat weights: rows sum to 1
        margin = [0.0, 0.02, 0.05, 0.2][trial % 4]
        counts = rng.integers(0, 4, size=n_c + 1)  # some intervals have no fine rows
        bounds = n_c + np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        got = hot_ranges(coarse, detect, margin, bounds)
        want = _hot_ranges_as_stated(coarse, detect, margin, bounds)
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"trial {trial}")


def test_the_planned_block_file_is_the_written_ones_size(small_set):
    """`planned_file_bytes` (a set's cache budget, before any block is read) against the payload
    of a block file written from one of its int16 blocks."""
    from app.physics.response_codec import decode_split_block
    from app.store.blockstore import block_file_bytes, planned_file_bytes

    lay = small_set.layout
    split = decode_split_block(encode_block(small_set.blocks[0], "int16"), lay.n_coarse)
    assert planned_file_bytes(lay, small_set.grid) == block_file_bytes(split)


def test_the_row_bound_is_the_stated_one_and_holds_where_negative_weights_matter(small_set):
    """`_rows_that_count` against its bound written in numpy (hi, lo over the damping nodes; the
    reach N (hi - lo); the window's floor; `WINDOW_MARGIN` below it outside), on random histories
    whose node values spread widely (where the damping weights' negative parts lift a row above all
    its node values), and the bound's promise checked at 4001 dampings."""
    from app.physics.dae import WINDOW_MARGIN, _negative_weight, _rows_that_count

    g = small_set.grid
    L = damping_weights(small_set, np.linspace(g.damping_min_kns_m, g.damping_max_kns_m, 4001))
    N = _negative_weight(small_set)
    rng = np.random.default_rng(17)
    n_rows = 300
    window = rng.random(n_rows) < 0.6
    dropped_total = 0
    for trial in range(20):
        n_s = 1 + trial % 3
        base = rng.normal(scale=0.2, size=(n_s, 1, n_rows)) + 1.0
        spread = rng.uniform(0, 0.4, size=(n_s, 1, n_rows)) * rng.normal(size=(n_s, g.n_dampings, n_rows))
        H = base + spread
        inside, outside = _rows_that_count(small_set, H, window)
        hi, lo = H.max(axis=1), H.min(axis=1)  # (speeds, rows)
        reach = N * (hi - lo)
        upper = (hi + reach).max(axis=0)
        floor = (lo - reach)[:, window].max() - 1e-9
        np.testing.assert_array_equal(inside, np.flatnonzero(window & (upper >= floor)))
        np.testing.assert_array_equal(outside, np.flatnonzero(~window & (upper >= floor - WINDOW_MARGIN)))
        m = L @ H  # (speeds, c, rows)
        dae_window = m[:, :, window].max(axis=2).max(axis=0)
        np.testing.assert_array_equal(m[:, :, inside].max(axis=2).max(axis=0), dae_window)
        dropped = np.setdiff1d(np.flatnonzero(~window), outside)
        if dropped.size:
            assert (m[:, :, dropped].max(axis=2).max(axis=0) < dae_window - WINDOW_MARGIN).all()
        dropped_total += n_rows - len(inside) - len(outside)
    assert dropped_total > 0  # the bound does drop rows here


def test_the_zoom_finds_the_curves_minimum_on_either_side_of_the_best_grid_point(small_set):
    """On several roads and speeds (minima left and right of the best of the 81 curve points,
    inside the range and at its bounds) the zoomed ``c_hat`` is no worse than the best of 4001
    dampings, and ``dae_optimal`` is the DAE at ``c_hat``."""
    g = small_set.grid
    dense = np.linspace(g.damping_min_kns_m, g.damping_max_kns_m, 4001)
    L = damping_weights(small_set, dense)
    sides = set()
    for k in range(12):
        profile = _road(90 + k, "BCD"[k % 3])
        v = 80.2 + 0.31 * k
        result = dae_curve(small_set, profile, v)
        H = histories_at_speed(small_set, ramp_scale_factors(small_set, profile), v)
        brute = (L @ H).max(axis=1)
        assert result.dae_optimal <= brute.min() + 1e-7, (
            k,
            result.optimal_damping_kns_m,
            dense[brute.argmin()],
        )
        at_c_hat = (damping_weights(small_set, [result.optimal_damping_kns_m]) @ H).max()
        assert result.dae_optimal == pytest.approx(at_c_hat, abs=1e-12)
        j = int(np.argmin(result.dae))
        sides.add(np.sign(round(result.optimal_damping_kns_m - result.damping_kns_m[j], 9)))
    assert {-1.0, 1.0} <= sides  # minima on both sides of the best grid point were zoomed into


def test_the_zooms_compiled_weights_are_the_damping_weights(small_set):
    """`peaks.damping_weights_at` (the zoom's) against `damping_weights` (numpy): dampings between
    the nodes, at the nodes (one-hot) and at the range's ends, to rounding."""
    from app.physics.dae import _barycentric
    from app.physics.peaks import damping_weights_at

    g = small_set.grid
    nodes, barycentric = _barycentric(g)
    at_nodes = g.damping_scale_kns_m * nodes / (1.0 - nodes)
    c = np.concatenate([np.linspace(g.damping_min_kns_m, g.damping_max_kns_m, 997), at_nodes])
    got = damping_weights_at(c, nodes, barycentric, g.damping_scale_kns_m)
    np.testing.assert_allclose(got, damping_weights(small_set, c), rtol=0, atol=1e-13)
    np.testing.assert_array_equal(got[-len(nodes) :], np.eye(len(nodes)))
    assert np.abs(got.sum(axis=1) - 1.0).max() < 1e-13


def _zoom_as_stated(rs, H, c_grid, extra_c, rounds, points):
    """`dae_curve`'s zoom in numpy, the rule `peaks.zoom` compiles: the DAE at dampings c is the
    max over speeds and rows of ``damping_weights(c) @ H``; ``points`` dampings between the grid
    minimum's neighbours, then between the best point's neighbours within the last interval,
    ``rounds`` times; ``extra_c`` rides along with the first round, and is no candidate."""

    def dae(c):
        return np.einsum("cp,spr->csr", damping_weights(rs, c), H).max(axis=(1, 2))

    curve = dae(c_grid)
    j = int(np.argmin(curve))
    lo, hi = c_grid[max(j - 1, 0)], c_grid[min(j + 1, len(c_grid) - 1)]
    best_c, best, extra = c_grid[j], curve[j], np.nan
    for n in range(rounds):
        cs = np.linspace(lo, hi, points)
        values = dae(np.append(cs, extra_c) if n == 0 else cs)
        if n == 0:
            extra, values = values[-1], values[:-1]
        k = int(np.argmin(values))
        if values[k] < best:
            best_c, best = cs[k], values[k]
        step = cs[1] - cs[0]
        lo, hi = max(lo, best_c - step), min(hi, best_c + step)
    return curve, best_c, best, extra


def test_the_compiled_zoom_is_the_stated_refinement(small_set):
    """`peaks.zoom` against its rule in numpy (`_zoom_as_stated`): on random histories (two
    speeds, window rows and others); on a DAE that is a parabola in theta with the passive damping
    put at its minimum, between zoom points, so that the passive damping's DAE, riding along with
    the first round, is below every zoom point's and must not be taken for one; and on DAEs
    monotone in damping, whose minimum is at either end of the range."""
    from app.physics.dae import _barycentric
    from app.physics.peaks import zoom

    g = small_set.grid
    nodes, barycentric = _barycentric(g)
    c_grid = np.linspace(g.damping_min_kns_m, g.damping_max_kns_m, 81)
    rng = np.random.default_rng(11)
    cases = [(rng.normal(size=(2, len(nodes), 6)), 3, rng.uniform(5.0, 45.0)) for _ in range(8)]
    theta_min = 0.5 * (nodes[1] + nodes[2]) + 0.013
    parabola = ((nodes - theta_min) ** 2)[None, :, None]
    c_min = g.damping_scale_kns_m * theta_min / (1.0 - theta_min)
    cases.append((np.concatenate([parabola, parabola - 1.0], axis=2), 1, c_min))
    for sign in (1.0, -1.0):  # minimum at the lower end, then at the upper end
        cases.append((np.tile(sign * nodes[None, :, None], (1, 1, 2)), 1, 10.0))
    for H, n_in, extra_c in cases:
        H = np.ascontiguousarray(H, dtype=np.float64)
        curve, *want = _zoom_as_stated(small_set, H, c_grid, extra_c, 2, 21)
        got = zoom(H, n_in, nodes, barycentric, g.damping_scale_kns_m, c_grid, curve, extra_c, 2, 21)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_the_zooms_weights_just_off_a_node_interpolate(small_set):
    """`peaks.damping_weights_at` just off a damping node (1e-7 to 1e-12 away in theta) against
    `damping_weights` (numpy): interpolated there as numpy interpolates, not rounded to the node
    (only dampings within 1e-14 in theta are the node itself)."""
    from app.physics.dae import _barycentric
    from app.physics.peaks import damping_weights_at

    g = small_set.grid
    nodes, barycentric = _barycentric(g)
    off = np.array([-1e-7, -1e-9, -1e-12, 1e-12, 1e-9, 1e-7])
    theta = (nodes[:, None] + off[None, :]).ravel()
    theta = theta[(theta >= nodes[0]) & (theta <= nodes[-1])]
    c = g.damping_scale_kns_m * theta / (1.0 - theta)
    got = damping_weights_at(c, nodes, barycentric, g.damping_scale_kns_m)
    want = damping_weights(small_set, c)
    assert not np.isin(want, [0.0, 1.0]).all(axis=1).any()  # interpolated, none one-hot
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)


def test_a_set_made_by_replace_answers_for_its_own_blocks(small_set):
    """`missing_speed_indices` keeps its answer with the tuple of blocks it is for: a set made by
    `dataclasses.replace` with other blocks shares the first's cache, and each answers for its own
    blocks (counted here in a loop) whichever asks first; the list returned is the caller's."""
    blocks = small_set.blocks
    other = dataclasses.replace(small_set, blocks=(None, *blocks[1:3], None, *blocks[4:]))
    assert other._cache is small_set._cache
    for rs in (small_set, other, small_set, other):
        want = [i for i, b in enumerate(rs.blocks) if b is None]
        got = rs.missing_speed_indices()
        assert got == want and rs.complete == (not want)
        got.append(99)
    assert other.missing_speed_indices() == [0, 3]
