"""The crossing on any modal beam, with load effects (app/physics/crossing.py, effects.py,
interstep.py), against references written here: the closed-form simply supported span, an exact
integration of the whole finite-element system under a moving force (all its modes, its own
Hermite elements), brute-force static extremes, and a brute-force search between time steps.
And `bfd simulate` with a bridge as built."""

import itertools
import json

import numpy as np
import pytest
from scipy.linalg import eigh, expm

from app.cli import simulate_case
from app.errors import InputError
from app.physics import interstep
from app.physics.beam import Bridge, max_static_midspan_moment_nm
from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing
from app.physics.effects import load_effects, static_effects, static_extremes
from app.physics.fe_beam import modal_beam
from app.physics.influence import Effect, default_effects
from app.physics.presets import build_vehicle
from app.physics.structure import Structure, Support
from app.physics.synthesis import synthesize_profile
from app.physics.vehicle import GRAVITY_M_S2

EI_N_M2 = 4.8654e10
MU_KG_M = 18358.0
DAMPINGS_NS_M = [5e3, 10e3, 45e3]


def _structure(spans_m, n_modes=6, supports=None):
    return Structure.build(
        spans_m=spans_m,
        supports=supports or ["pin"] * (len(spans_m) + 1),
        flexural_rigidity_n_m2=EI_N_M2,
        mass_per_length_kg_m=MU_KG_M,
        n_modes=n_modes,
    )


def _road(length_m, roughness, seed, x0_m=-40.0):
    p = synthesize_profile(length_m - x0_m + 20.0, roughness=roughness, seed=seed, x0_m=x0_m)
    return ProfileRoad.from_arrays(p.x0_m, p.dx_m, p.elevation_m)


# --- one simply supported span: the finite-element path against the closed form -----------------

SS_EFFECTS = (
    Effect("moment", 5.0),
    Effect("moment", 3.3),
    Effect("shear", 2.0),
    Effect("shear", 10.0),
    Effect("deflection", 5.0),
    Effect("deflection", 7.1),
)


def test_simple_span_through_the_fe_path_gives_the_closed_form_answers(truck):
    """Frequencies to 1e-6, static extremes to 1e-12 and every effect's DAF to 1e-5 (measured:
    3.3e-7, 2.2e-16 and at most 1.2e-7) on a class C and a class D road at 60-120 km/h, with the
    extremes at the steps and between them alike."""
    bridge = Bridge()
    beam = modal_beam(
        Structure.build(
            spans_m=[10.0],
            supports=["pin", "pin"],
            flexural_rigidity_n_m2=bridge.flexural_rigidity,
            mass_per_length_kg_m=bridge.mass_per_length_kg_m,
        )
    )
    np.testing.assert_allclose(beam.omega_rad_s, bridge.omega_rad_s, rtol=1e-6)
    closed, fe = load_effects(bridge, SS_EFFECTS), load_effects(beam, SS_EFFECTS)
    for cls, seed in (("C", 11), ("D", 12)):
        road = _road(10.0, cls, seed)
        for speed_kmh in (60.0, 90.0, 120.0):
            for peaks in ("at-steps", "between-steps"):
                crossing = Crossing(speed_kmh, start_x_m=road.x0_m, effect_peaks=peaks)
                a = simulate_crossing(
                    truck, bridge, crossing, road, DAMPINGS_NS_M, detail=False, effects=closed
                )
                b = simulate_crossing(truck, beam, crossing, road, DAMPINGS_NS_M, detail=False, effects=fe)
                np.testing.assert_allclose(b.static_extreme, a.static_extreme, rtol=1e-12)
                assert np.abs(b.effect_daf - a.effect_daf).max() <= 1e-5, (cls, speed_kmh, peaks)


def test_a_bridge_keeps_its_answers_and_its_one_default_effect_is_eq_13(truck):
    """A `Bridge`'s default effect is its midspan moment: the same history bit for bit, M0 as the
    old exact rule has it, and its DAF eq. (13)'s; its extremes stay at the steps by default."""
    bridge = Bridge()
    road = _road(10.0, "C", 3)
    crossing = Crossing(80.0, start_x_m=road.x0_m)
    res = simulate_crossing(truck, bridge, crossing, road, DAMPINGS_NS_M)
    assert res.effects == (Effect("moment", 5.0),)
    assert np.array_equal(res.effect_history[0], res.midspan_moment_nm)
    m0 = max_static_midspan_moment_nm(10.0, truck.static_contact_force_n, truck.contact_offset_m)
    assert res.static_extreme[0] == m0 == res.m0_nm
    assert np.array_equal(res.effect_daf[0], res.daf) and np.array_equal(res.governing_daf, res.daf)
    between = simulate_crossing(
        truck, bridge, Crossing(80.0, start_x_m=road.x0_m, effect_peaks="between-steps"), road, DAMPINGS_NS_M
    )
    assert np.array_equal(between.daf, res.daf)  # eq. (13) itself stays at the steps
    assert np.all(between.effect_daf >= res.effect_daf) and between.effect_daf.max() > res.effect_daf.max()


# --- static extremes: exact against a brute-force dense evaluation --------------------------------


@pytest.mark.parametrize(
    ("deck", "effects"),
    [
        (Bridge(), SS_EFFECTS),
        (modal_beam(_structure([15.0, 20.0, 15.0])), None),
        (
            modal_beam(_structure([15.0, 20.0, 15.0])),
            (
                Effect("shear", 15.0),
                Effect("shear", 22.3),
                Effect("deflection", 25.0),
                Effect("moment", 35.0),
            ),
        ),
        (
            modal_beam(_structure([12.0, 18.0], supports=["fixed", Support(5e9, 0.0), "pin"])),
            None,
        ),
    ],
    ids=["simple-span", "three-spans-defaults", "three-spans-others", "fixed-and-bearing"],
)
def test_static_extremes_are_exact(truck, deck, effects):
    """The piecewise-cubic rule against every 0.2 mm of vehicle position: never beaten, and above
    it by no more than the largest slope times the grid's half-spacing."""
    le = load_effects(deck, effects)
    exact = static_extremes(le, truck.static_contact_force_n, truck.contact_offset_m)
    spacing = 2e-4
    front = np.arange(-0.01, le.deck_length_m + truck.length_m + 0.01, spacing)
    dense = static_effects(le, truck.static_contact_force_n, truck.contact_offset_m, front)
    signed = dense * np.sign(exact)
    change = np.abs(np.diff(dense, axis=0))
    # a shear's line jumps: its slope is that of the steps that do not cross a jump
    smooth = np.where(change < 0.5 * change.max(axis=0), change, 0.0)
    slope = np.where(le.jumps, smooth.max(axis=0), change.max(axis=0)) / spacing
    assert np.all(np.abs(exact) >= signed.max(axis=0) - 1e-12 * np.abs(exact))
    assert np.all(np.abs(exact) - signed.max(axis=0) <= slope * spacing / 2 + 1e-12 * np.abs(exact))
    assert np.all(np.abs(exact) >= np.abs(dense).max(axis=0) * (1 - 1e-12))  # the larger of max and min


def test_hogging_moments_have_negative_static_extremes_and_positive_dafs(truck):
    beam = modal_beam(_structure([15.0, 20.0, 15.0]))
    res = simulate_crossing(truck, beam, Crossing(80.0), damping_ns_m=DAMPINGS_NS_M, detail=False)
    assert res.effects == default_effects(beam.structure)
    kinds = [(e.kind, e.x_m) for e in res.effects]
    assert kinds == [("moment", 7.5), ("moment", 25.0), ("moment", 42.5), ("moment", 15.0), ("moment", 35.0)]
    assert np.all(res.static_extreme[:3] > 0) and np.all(res.static_extreme[3:] < 0)
    assert np.all(res.dynamic_extreme[3:] < 0) and np.all(res.effect_daf > 0.9)
    assert np.array_equal(res.governing_effect, np.argmax(res.effect_daf, axis=0))
    assert res.m0_nm == res.static_extreme[0]
    with pytest.raises(ValueError, match="effect histories"):
        res.midspan_moment_nm  # noqa: B018


# --- a moving force on two equal spans: the whole finite-element system, integrated exactly --------


def _hermite(s, h):
    xi = s / h
    return np.stack(
        [1 - 3 * xi**2 + 2 * xi**3, h * xi * (1 - xi) ** 2, 3 * xi**2 - 2 * xi**3, h * xi**2 * (xi - 1)], -1
    )


def _element(ei, mu, h):
    k = (ei / h**3) * np.array(
        [
            [12, 6 * h, -12, 6 * h],
            [6 * h, 4 * h * h, -6 * h, 2 * h * h],
            [-12, -6 * h, 12, -6 * h],
            [6 * h, 2 * h * h, -6 * h, 4 * h * h],
        ]
    )
    m = (mu * h / 420) * np.array(
        [
            [156, 22 * h, 54, -13 * h],
            [22 * h, 4 * h * h, 13 * h, -3 * h * h],
            [54, 13 * h, 156, -22 * h],
            [-13 * h, -3 * h * h, -22 * h, 4 * h * h],
        ]
    )
    return k, m


def full_fe_crossing(span_m, n_spans, force_n, speed_m_s, zeta, sections, per_span=20, per_element=40):
    """A force crossing ``n_spans`` equal pinned spans: every mode of a ``per_span``-element mesh
    (modal damping ``zeta`` on all of them, C = M Phi diag(2 zeta w) Phi^T M), integrated exactly
    (matrix exponential of the system with the load's nodal forces, cubic in time within each
    element, as extra states) at ``per_element`` instants an element.  Effects at nodes from the
    end forces of the element to the node's right: ``K_e u + M_e (u'' + W M u') - f_e`` (the
    damping force is the mass-weighted load of W M u'); at each instant with the load at the
    section both on its left and just right of it (a shear's jump).  Returns (2, sections, times)."""
    h = span_m / per_span
    ne = per_span * n_spans
    x = np.arange(ne + 1) * h
    nd = 2 * (ne + 1)
    ke, me = _element(EI_N_M2, MU_KG_M, h)
    K, M = np.zeros((nd, nd)), np.zeros((nd, nd))
    for e in range(ne):
        K[2 * e : 2 * e + 4, 2 * e : 2 * e + 4] += ke
        M[2 * e : 2 * e + 4, 2 * e : 2 * e + 4] += me
    free = np.setdiff1d(np.arange(nd), [2 * per_span * i for i in range(n_spans + 1)])
    K, M = K[np.ix_(free, free)], M[np.ix_(free, free)]
    w2, phi = eigh(K, M)
    W = phi @ np.diag(2 * zeta * np.sqrt(w2)) @ phi.T
    C, Minv, n = M @ W @ M, np.linalg.inv(M), len(free)
    dt = h / speed_m_s / per_element
    taus = np.linspace(0.0, h / speed_m_s, 4)
    states, loads = [np.zeros(2 * n)], [0.0]
    for e in range(ne):
        nodal = np.zeros((4, nd))
        nodal[:, 2 * e : 2 * e + 4] = force_n * _hermite(speed_m_s * taus, h)
        coef = np.linalg.solve(taus[:, None] ** np.arange(4), nodal[:, free]).T  # cubic in tau
        Z = np.zeros((2 * n + 4, 2 * n + 4))
        Z[:n, n : 2 * n] = np.eye(n)
        Z[n : 2 * n, :n], Z[n : 2 * n, n : 2 * n] = -Minv @ K, -Minv @ C
        Z[n : 2 * n, 2 * n :] = Minv @ coef
        Z[2 * n + 1, 2 * n], Z[2 * n + 2, 2 * n + 1], Z[2 * n + 3, 2 * n + 2] = 1.0, 2.0, 3.0
        step = expm(Z * dt)
        s = np.concatenate([states[-1], [1.0, 0.0, 0.0, 0.0]])
        for k in range(per_element):
            s = step @ s
            states.append(s[: 2 * n])
            loads.append(x[e] + (k + 1) * dt * speed_m_s)
    out = np.zeros((2, len(sections), len(states)))
    for k, (y, a) in enumerate(zip(states, loads, strict=True)):
        f = np.zeros(nd)
        e_load = min(int(a / h + 1e-9), ne - 1)
        if 0.0 < a:
            f[2 * e_load : 2 * e_load + 4] = force_n * _hermite(a - x[e_load], h)
        u, ud, udd, w = (np.zeros(nd) for _ in range(4))
        u[free], ud[free] = y[:n], y[n:]
        udd[free] = Minv @ (f[free] - C @ y[n:] - K @ y[:n])
        w[free] = W @ (M @ y[n:])
        for j, (kind, xs) in enumerate(sections):
            e = round(xs / h)
            d = slice(2 * e, 2 * e + 4)
            ends = ke @ u[d] + me @ (udd[d] + w[d])
            for side, loaded in ((0, x[e] < a <= x[e] + h), (1, x[e] <= a <= x[e] + h)):
                r = ends - (force_n * _hermite(a - x[e], h) if loaded else 0.0)
                # the left end's moment is sagging M; its vertical end force is -V (V = dM/dx)
                out[side, j, k] = {"moment": r[1], "shear": -r[0], "deflection": u[2 * e]}[kind]
    return out


TWO_SPAN_SECTIONS = (
    ("moment", 7.5),
    ("moment", 22.5),
    ("moment", 15.0),
    ("shear", 15.0),
    ("shear", 6.0),
    ("deflection", 7.5),
)
# DAF of each section against the mode count at 120 km/h (the mode-acceleration form; measured)
N_MODES = (1, 2, 3, 4, 6, 8, 10)


@pytest.fixture(scope="module")
def force():
    """A sprung mass without spring or damper: a constant force m g moving over the deck."""
    return build_vehicle("sprung-mass", {"mass_kg": 20000.0, "stiffness_n_m": 0.0, "damping_ns_m": 0.0})


@pytest.mark.parametrize("speed_kmh", [60.0, 120.0])
def test_moving_force_on_two_spans_matches_the_whole_fe_system(force, speed_kmh, capsys):
    """Every default effect (the two midspan moments and the hogging moment over the pier) and a
    shear and a deflection, within 1e-3 of the reference's DAF from 4 modes on, with the mode count
    converged: the table printed is each DAF against n_modes.  Measured at 120 km/h: the moments
    within 3.6e-5 of the reference from 6 modes (the pier's 1.4e-4 at 4), the deflection within
    1e-5 from 4; the shears within 7.6e-4 from 4 modes, 4.9e-4 from 6 and 3.1e-4 at 10, converging
    more slowly (a shear's mode-acceleration weights fall as 1/j, a moment's as 1/j^2; the
    reference's own shear moves by 7e-5 on a mesh twice as fine); from 8 to 10 modes no DAF moves
    by more than 1.5e-4."""
    P = 20000.0 * GRAVITY_M_S2
    ref = full_fe_crossing(15.0, 2, P, speed_kmh / 3.6, 0.015, TWO_SPAN_SECTIONS)
    effects = tuple(Effect(k, x) for k, x in TWO_SPAN_SECTIONS)
    table = {}
    for n in N_MODES:
        beam = modal_beam(_structure([15.0, 15.0], n_modes=n))
        res = simulate_crossing(
            force, beam, Crossing(speed_kmh), effects=load_effects(beam, effects), detail=False
        )
        table[n] = res.effect_daf[:, 0, 0]
    static = res.static_extreme
    dynamic = np.where(static > 0, ref.max(axis=(0, 2)), ref.min(axis=(0, 2)))
    expected = dynamic / static
    with capsys.disabled():
        print(f"\n{speed_kmh:.0f} km/h  " + "  ".join(f"{k[:3]} {x:4.1f}" for k, x in TWO_SPAN_SECTIONS))
        for n, daf in table.items():
            print(f"{n:2d} modes   " + "  ".join(f"{d:9.6f}" for d in daf))
        print("reference  " + "  ".join(f"{d:9.6f}" for d in expected))
    assert static[2] < 0 and expected[2] > 1  # the pier's hogging moment: a positive DAF
    for n in N_MODES[N_MODES.index(4) :]:
        assert np.abs(table[n] - expected).max() <= 1e-3, n
    moments = [k == "moment" for k, _ in TWO_SPAN_SECTIONS]
    assert np.abs(table[6] - expected)[moments].max() <= 1e-4
    assert abs(table[4][-1] - expected[-1]) <= 2e-5  # the deflection
    assert np.abs(table[10] - table[8]).max() <= 2e-4
    # one mode alone is not enough at speed: the mode-acceleration form converges, it does not start converged
    if speed_kmh == 120.0:
        assert np.abs(table[1] - expected).max() > 1e-2


# --- the extreme between steps -------------------------------------------------------------------


@pytest.fixture(scope="module")
def three_spans():
    return modal_beam(_structure([15.0, 20.0, 15.0]))


def test_between_steps_is_the_extreme_of_the_computed_solution(truck, three_spans):
    """The tracked steps with 32 instants each against every local maximum examined at 64: the same
    extremes to 1e-5 of DAF (measured 2.1e-6), where the steps alone miss by up to 1.5e-3 here."""
    road = _road(50.0, "D", 2)
    crossing = Crossing(60.0, start_x_m=road.x0_m)
    res = simulate_crossing(truck, three_spans, crossing, road, DAMPINGS_NS_M, detail=False)
    at_steps = simulate_crossing(
        truck,
        three_spans,
        Crossing(60.0, start_x_m=road.x0_m, effect_peaks="at-steps"),
        road,
        DAMPINGS_NS_M,
        detail=False,
    )
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(interstep, "KEEP", 40)
        patch.setattr(interstep, "SUBSAMPLES", 64)
        brute = simulate_crossing(truck, three_spans, crossing, road, DAMPINGS_NS_M, detail=False)
    assert np.abs(res.effect_daf - brute.effect_daf).max() <= 1e-5
    assert np.all(brute.effect_daf >= res.effect_daf - 1e-12)
    assert np.abs(at_steps.effect_daf - brute.effect_daf).max() > 5e-4


@pytest.mark.parametrize(
    ("deck", "roughness", "seed", "speed_kmh"), [("ss", "C", 1, 120.0), ("three", "D", 2, 60.0)]
)
def test_halving_the_step_changes_a_daf_at_second_order(truck, three_spans, deck, roughness, seed, speed_kmh):
    """With the extreme between steps, what is left of a DAF's change when the step halves is the
    integrator's second-order error (the changes fall 4x a halving; the steps' own sampling did not),
    so it is below 1e-4 from a step of 5e-4 s on class C and of 2.5e-4 s on class D.  Measured: 2.2e-4,
    5.4e-5, 1.4e-5 (class C, one span, 120 km/h) and 6.9e-4, 1.7e-4, 4.3e-5 (class D, three spans,
    60 km/h) for the halvings from 1 ms; the default 1 ms step is the integrator's, not the peak's,
    limit (benchmarks/README.md)."""
    beam = Bridge() if deck == "ss" else three_spans
    road = _road(beam.deck_length_m, roughness, seed)
    dafs = []
    for dt in (1e-3, 5e-4, 2.5e-4, 1.25e-4):
        crossing = Crossing(speed_kmh, start_x_m=road.x0_m, dt_max_s=dt, effect_peaks="between-steps")
        dafs.append(simulate_crossing(truck, beam, crossing, road, DAMPINGS_NS_M, detail=False).effect_daf)
    changes = [np.abs(b - a).max() for a, b in itertools.pairwise(dafs)]
    assert changes[1] / changes[2] == pytest.approx(4.0, rel=0.25) and changes[0] / changes[1] > 2.0
    assert changes[2 if roughness == "D" else 1] <= 1e-4


# --- bfd simulate with a bridge as built ---------------------------------------------------------


def _case(bridge, **more):
    return {
        "bridge": bridge,
        "vehicle": "harris2007-5axle",
        "speed_kmh": 80.0,
        "damping_kns_m": [10.0, 20.0],
        **more,
    }


THREE_SPANS_IN = {
    "spans_m": [15.0, 20.0, 15.0],
    "supports": ["pin", "pin", "pin", "pin"],
    "flexural_rigidity_n_m2": EI_N_M2,
    "mass_per_length_kg_m": MU_KG_M,
}


def test_simulate_a_bridge_as_built(truck):
    effects = [
        {"kind": "moment", "x_m": 7.5},
        {"kind": "shear", "x_m": 15.2},
        {"kind": "deflection", "x_m": 25.0},
    ]
    out = simulate_case(_case({**THREE_SPANS_IN, "effects": effects}))
    beam = modal_beam(_structure([15.0, 20.0, 15.0]))
    np.testing.assert_allclose(out["frequencies_hz"], beam.frequencies_hz, rtol=1e-12)
    res = simulate_crossing(
        truck,
        beam,
        Crossing(80.0),
        damping_ns_m=[10e3, 20e3],
        effects=load_effects(beam, [Effect(e["kind"], e["x_m"]) for e in effects]),
    )
    assert out["m0_nm"] == res.static_extreme[0]
    for i, result in enumerate(out["results"]):
        assert [(e["kind"], e["x_m"]) for e in result["effects"]] == [(e["kind"], e["x_m"]) for e in effects]
        dafs = [e["daf"] for e in result["effects"]]
        assert dafs == pytest.approx(list(res.effect_daf[:, i, 0]), rel=1e-12)
        assert result["governing_effect"] == int(np.argmax(dafs)) and result["daf"] == max(dafs)
        for e in result["effects"]:
            assert e["daf"] == pytest.approx(e["dynamic_max"] / e["static_max"], rel=1e-12)
        assert "max_midspan_deflection_m" not in result  # three spans: no one midspan
    json.dumps(out)  # plain JSON
    defaults = simulate_case(_case(THREE_SPANS_IN))["results"][0]["effects"]
    assert [(e["kind"], e["x_m"]) for e in defaults] == [
        ("moment", 7.5),
        ("moment", 25.0),
        ("moment", 42.5),
        ("moment", 15.0),
        ("moment", 35.0),
    ]
    assert defaults[3]["static_max"] < 0 and defaults[3]["daf"] > 0


def test_simulate_a_single_span_answers_as_before_plus_its_effects(truck):
    span = {"span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}
    out = simulate_case(_case(span))
    res = simulate_crossing(truck, Bridge(), Crossing(80.0), damping_ns_m=[10e3, 20e3])
    assert out["m0_nm"] == res.m0_nm
    np.testing.assert_allclose(out["frequencies_hz"], Bridge().omega_rad_s / (2 * np.pi), rtol=1e-15)
    for i, result in enumerate(out["results"]):
        assert result["daf"] == res.daf[i, 0] and result["governing_effect"] == 0
        assert result["max_midspan_deflection_m"] == res.max_deflection_m[i, 0]
        assert result["effects"] == [
            {
                "kind": "moment",
                "x_m": 5.0,
                "static_max": res.m0_nm,
                "dynamic_max": res.midspan_moment_nm[i, :, 0].max(),
                "daf": res.daf[i, 0],
            }
        ]
    # a span's own effects, in closed form
    shear = simulate_case(_case({**span, "effects": [{"kind": "shear", "x_m": 0.0}]}))
    assert shear["m0_nm"] is None and shear["results"][0]["effects"][0]["static_max"] > 0


@pytest.mark.parametrize(
    ("change", "fragment"),
    [
        (
            {"supports": ["pin", "pin"]},
            "bridge: supports must have one support per span end, len(spans_m) + 1 = 4",
        ),
        (
            {"supports": [{"vertical_n_m": 0.0}] * 4},
            "bridge.supports: the structure is a mechanism: the deck could move up and down",
        ),
        ({"supports": ["pin", "hinge", "pin", "pin"]}, "bridge.supports.1: Input should be 'pin' or 'fixed'"),
        ({"supports": ["pin", {"vertical_n_m": -1.0}, "pin", "pin"]}, "bridge.supports.1.vertical_n_m"),
        ({"flexural_rigidity_n_m2": 0.0}, "bridge.flexural_rigidity_n_m2.0: Input should be greater than"),
        (
            {"flexural_rigidity_n_m2": [4e10, 4e10]},
            "flexural_rigidity_n_m2 must be one number or one per span (3)",
        ),
        ({"mass_per_length_kg_m": [1e4, -1.0, 1e4]}, "bridge.mass_per_length_kg_m.1"),
        ({"spans_m": [15.0, 0.0, 15.0]}, "bridge.spans_m.1"),
        (
            {"effects": [{"kind": "moment", "x_m": 50.5}]},
            "bridge.effects[0].x_m must be within the deck, 0 to 50 m",
        ),
        ({"effects": [{"kind": "torque", "x_m": 5.0}]}, "bridge.effects.0.kind"),
        ({"effects": [{"kind": "moment", "x_m": 0.0}]}, "bridge.effects[0]: the moment at x_m = 0 is zero"),
        ({"first_frequency_hz": 3.0}, "first_frequency_hz: a bridge as built takes flexural_rigidity_n_m2"),
        ({"span_m": 50.0}, "give span_m (one simply supported span) or spans_m, not both"),
    ],
)
def test_simulate_refuses_a_bad_bridge_as_built_naming_the_field(change, fragment):
    with pytest.raises(InputError) as refused:
        simulate_case(_case({**THREE_SPANS_IN, **change}))
    assert fragment in str(refused.value)
