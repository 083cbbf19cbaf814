"""The finite-element beam of a bridge as built (app/physics/structure.py, fe_beam.py, influence.py)
against closed forms written here: the simply supported span of app/physics/beam.py, the
frequencies of two-span, clamped and cantilever beams, the three-moment equation for continuous
beams with unequal spans and EI, the exact frequency equation of a beam on two end springs, and
the refusals of structures that are not one."""

import math

import numpy as np
import pytest
from scipy.linalg import eigh
from scipy.optimize import brentq

from app.physics.beam import Bridge, BridgeError, influence_moment
from app.physics.fe_beam import assemble, fe_model, modal_beam
from app.physics.influence import Effect, default_effects, influence_lines, modal_coefficients
from app.physics.structure import FIXED, PIN, Structure, Support

EI_N_M2 = 4.8654e10
MU_KG_M = 18358.0


def _structure(spans_m, supports, ei=EI_N_M2, mu=MU_KG_M, n_modes=6):
    return Structure.build(
        spans_m=spans_m,
        supports=supports,
        flexural_rigidity_n_m2=ei,
        mass_per_length_kg_m=mu,
        n_modes=n_modes,
    )


def _wave(span_m, ei=EI_N_M2, mu=MU_KG_M):
    """omega = beta^2 / L^2 sqrt(EI / mu): the factor of beta^2."""
    return math.sqrt(ei / mu) / span_m**2


def _root(f, lo, hi):
    return brentq(f, lo, hi, xtol=1e-14, rtol=1e-15)


# --- one span pinned at both ends against app/physics/beam.py's closed form ----------------------


@pytest.fixture(scope="module")
def simple():
    bridge = Bridge()  # the paper's 10 m span, 10 Hz, 17125 kg/m, 6 modes
    structure = _structure([bridge.span_m], ["pin", "pin"], ei=bridge.flexural_rigidity, mu=17125.0)
    return bridge, structure, modal_beam(structure)


def test_simple_span_frequencies_are_the_closed_form_ones(simple):
    bridge, _, modal = simple
    j = np.arange(1, 7)
    expected = j**2 * (np.pi / 10.0) ** 2 * math.sqrt(bridge.flexural_rigidity / 17125.0)
    np.testing.assert_allclose(modal.omega_rad_s, expected, rtol=1e-6)
    np.testing.assert_allclose(modal.frequencies_hz[0], 10.0, rtol=1e-6)


def test_simple_span_modes_are_the_sines_at_the_fe_normalisation(simple):
    """phi^T M phi = modal_mass_kg, so the sines of unit amplitude (modal mass mu L / 2) are scaled
    by sqrt(modal_mass_kg / (mu L / 2)); the first deflection off the support is downward."""
    _, _, modal = simple
    x = np.linspace(-0.5, 10.5, 2203)
    k = np.arange(1, 7) * np.pi / 10.0
    scale = math.sqrt(modal.modal_mass_kg / (0.5 * 17125.0 * 10.0))
    on = ((x >= 0) & (x <= 10.0))[:, None]
    shapes = np.where(on, scale * np.sin(k * x[:, None]), 0.0)
    slopes = np.where(on, scale * k * np.cos(k * x[:, None]), 0.0)
    assert modal.mode_shapes(x).shape == (2203, 6)
    np.testing.assert_allclose(modal.mode_shapes(x), shapes, rtol=0, atol=1e-6 * scale)
    # the cubic's slope converges as h^3: 2.5e-5 of k on this mesh
    np.testing.assert_allclose(modal.mode_slopes(x) / (scale * k), slopes / (scale * k), rtol=0, atol=1e-4)
    assert modal.mode_shapes(np.array([[2.0, 3.0]])).shape == (1, 2, 6)


def test_simple_span_curvature_and_third_derivative(simple):
    _, _, modal = simple
    nodes = modal.model.node_x_m
    middles = 0.5 * (nodes[1:] + nodes[:-1])
    k = np.arange(1, 7) * np.pi / 10.0
    # linear and constant within an element: h^2 at best; 9e-4 of k^2 and 5e-4 of k^3 at the middles
    curvature = modal.mode_curvatures(middles) / k**2
    np.testing.assert_allclose(curvature, -np.sin(k * middles[:, None]), rtol=0, atol=5e-3)
    third = modal.mode_third_derivatives(middles) / k**3
    np.testing.assert_allclose(third, -np.cos(k * middles[:, None]), rtol=0, atol=2e-3)


def test_simple_span_moment_influence_line_is_eq_11(simple):
    bridge, structure, _ = simple
    loads = np.concatenate([np.linspace(-1.0, 11.0, 1201), [0.0, 5.0, 10.0, 3.3, 7.77]])
    for x in (5.0, 3.3, 0.1, 7.77, 9.95):
        line = influence_lines(structure, [Effect("moment", x)], loads)[:, 0]
        np.testing.assert_allclose(line, influence_moment(10.0, x, loads), rtol=0, atol=1e-10 * 2.5)


def test_simple_span_deflection_and_shear_lines():
    """w(x, a) = b x (L^2 - b^2 - x^2) / (6 EI L) for x <= a, b = L - a (mirrored for x >= a), and
    the shear at x + 0: (L - a)/L for a load right of x, -a/L for one at or left of x."""
    L = 12.0
    structure = _structure([L], ["pin", "pin"])
    a = np.linspace(0.0, L, 997)
    for x in (3.0, 6.0, 11.0):
        b = L - a
        left_part = b * x * (L**2 - b**2 - x**2) / (6 * EI_N_M2 * L)
        xr = L - x
        right_part = a * xr * (L**2 - a**2 - xr**2) / (6 * EI_N_M2 * L)
        expected = np.where(x <= a, left_part, right_part)
        line = influence_lines(structure, [Effect("deflection", x)], a)[:, 0]
        np.testing.assert_allclose(line, expected, rtol=0, atol=1e-10 * np.abs(expected).max())
        shear = influence_lines(structure, [Effect("shear", x)], np.array([x - 0.5, x, x + 0.5, L]))[:, 0]
        np.testing.assert_allclose(shear, [-(x - 0.5) / L, -x / L, (L - x - 0.5) / L, 0.0], atol=1e-12)
    # at the deck's end the section is at L - 0: a load on the end support is right of it
    end = influence_lines(structure, [Effect("shear", L)], np.array([0.0, 3.0, L - 1e-9, L]))[:, 0]
    np.testing.assert_allclose(end, [0.0, -3.0 / L, -(L - 1e-9) / L, 0.0], atol=1e-12)
    start = influence_lines(structure, [Effect("shear", 0.0)], np.array([0.0, 1e-9, 3.0, L]))[:, 0]
    np.testing.assert_allclose(start, [0.0, (L - 1e-9) / L, (L - 3.0) / L, 0.0], atol=1e-12)


def test_simple_span_modal_coefficients_are_those_of_eq_12(simple):
    """c_j(x) = mu (L / (j pi))^2 sin(j pi x / L) for the sines (modal mass mu L / 2)."""
    _, structure, modal = simple
    scale = math.sqrt(modal.modal_mass_kg / (0.5 * 17125.0 * 10.0))
    j = np.arange(1, 7)
    for x in (5.0, 3.3, 1.0):
        c = modal_coefficients(structure, (Effect("moment", x),))[0]
        expected = scale * 17125.0 * (10.0 / (j * np.pi)) ** 2 * np.sin(j * np.pi * x / 10.0)
        np.testing.assert_allclose(c, expected, rtol=0, atol=1e-8 * np.abs(expected).max())


# --- frequencies of other one- and two-span beams --------------------------------------------------


def test_two_equal_spans_frequencies():
    """Mode 1: each span as a simply supported one, (pi / L)^2 sqrt(EI / m); mode 2: each as a
    clamped-pinned one, beta = 3.9266 (tan beta = tanh beta), 15.4182 / L^2 sqrt(EI / m)."""
    L = 18.0
    modal = modal_beam(_structure([L, L], ["pin", "pin", "pin"]))
    beta2 = _root(lambda b: math.tan(b) - math.tanh(b), 3.5, 4.5)
    assert abs(beta2**2 - 15.4182) < 1e-4
    np.testing.assert_allclose(modal.omega_rad_s[:2], [math.pi**2 * _wave(L), 15.4182 * _wave(L)], rtol=1e-4)
    np.testing.assert_allclose(modal.omega_rad_s[:2], [math.pi**2 * _wave(L), beta2**2 * _wave(L)], rtol=1e-6)


def test_clamped_and_cantilever_frequencies():
    """cos b cosh b = 1 (clamped-clamped, 22.3733 / L^2 sqrt(EI/m)) and cos b cosh b = -1 (cantilever)."""
    L = 25.0
    clamped = modal_beam(_structure([L], ["fixed", "fixed"], n_modes=3))
    cc = [_root(lambda b: math.cos(b) * math.cosh(b) - 1, lo, lo + 2) for lo in (4.0, 7.0, 10.5)]
    assert abs(cc[0] ** 2 - 22.3733) < 1e-4
    np.testing.assert_allclose(clamped.omega_rad_s[0], 22.3733 * _wave(L), rtol=1e-4)
    np.testing.assert_allclose(clamped.omega_rad_s, np.square(cc) * _wave(L), rtol=1e-6)
    cantilever = modal_beam(_structure([L], ["fixed", Support(0.0, 0.0)], n_modes=3))
    cl = [_root(lambda b: math.cos(b) * math.cosh(b) + 1, lo, lo + 2) for lo in (1.0, 4.0, 7.0)]
    np.testing.assert_allclose(cantilever.omega_rad_s, np.square(cl) * _wave(L), rtol=1e-6)


def test_element_rule_resolves_the_last_mode():
    """Mode n_modes on the code's own mesh is within 1e-6 of the same on a mesh twice as fine."""
    structure = _structure([15.0, 20.0, 15.0], ["pin"] * 4, n_modes=10)
    counts = structure.elements_per_span
    assert sum(counts) <= 240
    own = modal_beam(structure).omega_rad_s
    fine = assemble(structure, tuple(2 * c for c in counts))
    size = len(fine.free_dofs)
    inverse = eigh(fine.mass, fine.stiffness, eigvals_only=True, subset_by_index=[size - 10, size - 1])
    np.testing.assert_allclose(own, 1 / np.sqrt(inverse[::-1]), rtol=1e-6)


# --- continuous beams against the three-moment equation ------------------------------------------


def _three_moment_lines(spans, eis, load_x):
    """Support moments (n_loads, n_spans + 1) of a continuous beam pinned at every support under a
    unit downward load, by Clapeyron's equation at each interior support k:
    M_{k-1} f_k + 2 M_k (f_k + f_{k+1}) + M_{k+1} f_{k+1} = -6 (theta terms),  f = L / EI,
    with a load at a from its span's left end (b = L - a) adding a (L^2 - a^2) / (L EI) for the
    support to its right and b (L^2 - b^2) / (L EI) for the one to its left."""
    spans, eis = np.asarray(spans), np.asarray(eis)
    ends = np.concatenate([[0.0], np.cumsum(spans)])
    n = len(spans)
    f = spans / eis
    A = np.zeros((n - 1, n - 1))
    for k in range(1, n):
        A[k - 1, k - 1] = 2 * (f[k - 1] + f[k])
        if k > 1:
            A[k - 1, k - 2] = f[k - 1]
        if k < n - 1:
            A[k - 1, k] = f[k]
    moments = np.zeros((len(load_x), n + 1))
    for p, x in enumerate(load_x):
        i = min(int(np.searchsorted(ends, x, side="right")) - 1, n - 1)
        L, a = spans[i], x - ends[i]
        b = L - a
        rhs = np.zeros(n - 1)
        if i >= 1:  # support i is the span's left end
            rhs[i - 1] -= b * (L**2 - b**2) / (L * eis[i])
        if i + 1 <= n - 1:  # support i + 1 is its right end
            rhs[i] -= a * (L**2 - a**2) / (L * eis[i])
        moments[p, 1:n] = np.linalg.solve(A, rhs)
    return moments


def _span_effects(spans, moments, load_x, span, s):
    """Moment at s in span ``span`` and shear just right of its left support, from support moments."""
    ends = np.concatenate([[0.0], np.cumsum(spans)])
    L = spans[span]
    a = load_x - ends[span]
    inside = (a >= 0) & (a <= L)
    simple = np.where(inside, np.where(s <= a, s * (L - a) / L, a * (L - s) / L), 0.0)
    m_left, m_right = moments[:, span], moments[:, span + 1]
    moment = simple + m_left * (1 - s / L) + m_right * s / L
    simple_shear = np.where(inside & (a > 0), (L - a) / L, 0.0)  # a load at the support is left of x + 0
    shear = simple_shear + (m_right - m_left) / L
    return moment, shear


@pytest.mark.parametrize(
    "spans, eis",
    [([15.0, 22.0], [4.8654e10, 4.8654e10]), ([12.0, 20.0, 15.0], [4.0e10, 6.5e10, 5.0e10])],
    ids=["two-spans", "three-spans-unequal-ei"],
)
def test_continuous_beam_lines_match_three_moment_equation(spans, eis):
    structure = _structure(spans, ["pin"] * (len(spans) + 1), ei=eis)
    ends = np.concatenate([[0.0], np.cumsum(spans)])
    loads = np.unique(np.concatenate([np.linspace(0.0, ends[-1], 1501), ends, ends[:-1] + 0.37]))
    moments = _three_moment_lines(spans, eis, loads)
    effects, expected = [], []
    for k in range(1, len(spans)):
        effects.append(Effect("moment", float(ends[k])))
        expected.append(moments[:, k])
    for i, L in enumerate(spans):
        moment, shear = _span_effects(spans, moments, loads, i, 0.5 * L)
        effects.append(Effect("moment", float(ends[i] + 0.5 * L)))
        expected.append(moment)
        _, shear = _span_effects(spans, moments, loads, i, 0.0)
        effects.append(Effect("shear", float(ends[i])))
        expected.append(shear)
    lines = influence_lines(structure, effects, loads)
    for j, effect in enumerate(effects):
        scale = np.abs(expected[j]).max()
        np.testing.assert_allclose(lines[:, j], expected[j], rtol=0, atol=1e-8 * scale, err_msg=str(effect))


def test_a_section_given_at_a_support_is_at_the_support():
    """10.4 + 12.3 = 22.700000000000003 in floating point: a shear "at 22.7" is the one just right of
    the support there, not just left of it (which would differ by the support's reaction)."""
    spans = [10.4, 12.3, 10.0]
    structure = _structure(spans, ["pin"] * 4)
    support = float(structure.support_x_m[2])
    assert support > 22.7
    loads = np.linspace(0.0, sum(spans), 601)
    given = influence_lines(structure, [Effect("shear", 22.7), Effect("moment", 22.7)], loads)
    exact = influence_lines(structure, [Effect("shear", support), Effect("moment", support)], loads)
    np.testing.assert_array_equal(given, exact)
    moments = _three_moment_lines(spans, [EI_N_M2] * 3, loads)
    _, shear = _span_effects(spans, moments, loads, 2, 0.0)
    np.testing.assert_allclose(given[:, 0], shear, rtol=0, atol=1e-8)


def test_extreme_hogging_of_a_load_crossing_two_equal_spans():
    """M over the middle support = -a (L^2 - a^2) / (4 L^2) for a load a from an end support,
    least at a = L / sqrt 3: -L / (6 sqrt 3) = -0.0962 L."""
    L = 20.0
    structure = _structure([L, L], ["pin", "pin", "pin"])
    at_support = [Effect("moment", L)]
    extreme = influence_lines(structure, at_support, np.array([L / math.sqrt(3), 2 * L - L / math.sqrt(3)]))[
        :, 0
    ]
    np.testing.assert_allclose(extreme, -L / (6 * math.sqrt(3)), rtol=1e-8)
    assert abs(-1 / (6 * math.sqrt(3)) + 0.0962) < 1e-4
    a = np.linspace(0.0, L, 4001)
    np.testing.assert_allclose(
        influence_lines(structure, at_support, a)[:, 0],
        -a * (L**2 - a**2) / (4 * L**2),
        rtol=0,
        atol=1e-8 * L,
    )


# --- elastic bearings --------------------------------------------------------------------------


def test_stiff_bearings_converge_to_pins():
    """The bearings' compliance adds to the beam's: the difference from pins falls as 1/k.  At
    1e14 N/m it is still 1.3e-6 in the first frequency and 2.7e-5 in the sixth on this bridge (a
    20 m span deflects 3.4e-9 m/N under a central load, a 1e14 N/m bearing 1e-14 m/N), so the check
    at 1e-6 is at 1e16, and 1e14 shows the first-order trend."""
    spans = [15.0, 20.0, 15.0]
    pinned = _structure(spans, ["pin"] * 4)
    effects = (*default_effects(pinned), Effect("shear", 15.0), Effect("deflection", 25.0))
    loads = np.linspace(0.0, 50.0, 801)
    pin_omega = modal_beam(pinned).omega_rad_s
    pin_lines = influence_lines(pinned, effects, loads)
    scale = np.abs(pin_lines).max(axis=0)
    differences = {}
    for k in (1e14, 1e16):
        stiff = _structure(spans, [Support(k, 0.0)] * 4)
        omega = modal_beam(stiff).omega_rad_s
        lines = influence_lines(stiff, effects, loads)
        differences[k] = (omega / pin_omega - 1, np.abs(lines - pin_lines).max(axis=0) / scale)
    assert np.abs(differences[1e16][0]).max() < 1e-6
    assert differences[1e16][1].max() < 1e-6
    np.testing.assert_allclose(differences[1e14][0], 100 * differences[1e16][0], rtol=1e-2)
    np.testing.assert_allclose(differences[1e14][1], 100 * differences[1e16][1], rtol=1e-2)
    assert (differences[1e14][0] < 0).all()  # softer supports, lower frequencies


def _spring_beam_roots(L, ei, k, n):
    """beta L of a free-free beam on two end springs k: w'' = 0 at both ends, EI w''' = -k w at
    x = 0 and EI w''' = k w at x = L, with w = A cos + B sin + C cosh + D sinh (beta x)."""

    def det(bl):
        kap = k * L**3 / (ei * bl**3)
        c, s, ch, sh = math.cos(bl), math.sin(bl), math.cosh(bl), math.sinh(bl)
        rows = [
            [-1, 0, 1, 0],
            [kap, -1, kap, 1],
            [-c / ch, -s / ch, 1, sh / ch],
            [(-s + kap * c) / ch, (c + kap * s) / ch, -sh / ch + kap, -1 + kap * sh / ch],
        ]
        return np.linalg.det(np.array(rows))

    grid = np.geomspace(1e-2, 14.0, 3000)
    values = [det(g) for g in grid]
    roots = [_root(det, grid[i], grid[i + 1]) for i in range(len(grid) - 1) if values[i] * values[i + 1] < 0]
    return np.array(roots[:n])


@pytest.mark.parametrize("relative_stiffness", [1e4, 1.0, 0.05])
def test_beam_on_two_springs_matches_its_frequency_equation(relative_stiffness):
    """Bounce, pitch and two bending modes of a 20 m span on bearings of r EI / L^3 (free rotation);
    at r = 0.05 the first two are nearly those of a rigid beam, 2k/(mL) and 6k/(mL)."""
    L = 20.0
    k = relative_stiffness * EI_N_M2 / L**3
    modal = modal_beam(_structure([L], [Support(k, 0.0), Support(k, 0.0)], n_modes=4))
    expected = _spring_beam_roots(L, EI_N_M2, k, 4) ** 2 * _wave(L)
    np.testing.assert_allclose(modal.omega_rad_s, expected, rtol=1e-6)
    if relative_stiffness < 1:
        rigid = np.sqrt(np.array([2.0, 6.0]) * k / (MU_KG_M * L))
        np.testing.assert_allclose(modal.omega_rad_s[:2], rigid, rtol=2e-3)


# --- effects and refusals ------------------------------------------------------------------------


def test_default_effects():
    structure = _structure([15.0, 20.0, 15.0], ["pin"] * 4)
    assert default_effects(structure) == tuple(Effect("moment", x) for x in (7.5, 25.0, 42.5, 15.0, 35.0))
    fixed = _structure([10.0, 12.0], [FIXED, PIN, "fixed"])
    assert default_effects(fixed) == tuple(Effect("moment", x) for x in (5.0, 16.0, 10.0, 0.0, 22.0))
    lines = influence_lines(fixed, default_effects(fixed), np.linspace(0.0, 22.0, 221))
    assert (lines[:, 2] <= 1e-12).all()  # hogging over the support for a load anywhere
    assert (lines[:, 3:].min(axis=0) < -1.0).all()  # and at each fixed end for a load beside it


def test_fixed_end_moment_of_a_clamped_span():
    """A load at a in a span clamped at both ends: the moment at the left end is -a b^2 / L^2."""
    L = 16.0
    structure = _structure([L], ["fixed", "fixed"])
    a = np.linspace(0.0, L, 321)
    lines = influence_lines(structure, [Effect("moment", 0.0), Effect("moment", L)], a)
    b = L - a
    np.testing.assert_allclose(lines[:, 0], -a * b**2 / L**2, rtol=0, atol=1e-10 * L)
    np.testing.assert_allclose(lines[:, 1], -(a**2) * b / L**2, rtol=0, atol=1e-10 * L)


def _refusal(**changes):
    fields = dict(spans_m=[15.0, 20.0], supports=["pin", "pin", "pin"])
    fields.update(changes)
    with pytest.raises(BridgeError) as caught:
        _structure(**fields)
    return str(caught.value)


def test_mechanisms_are_refused():
    no_vertical = _refusal(supports=[Support(0.0, 1e9)] * 3)
    assert no_vertical.startswith("bridge.supports: the structure is a mechanism")
    assert "move up and down" in no_vertical
    one_pin = _refusal(spans_m=[15.0], supports=["pin", Support(0.0, 0.0)])
    assert one_pin.startswith("bridge.supports: the structure is a mechanism")
    assert "rotate as a rigid body about x = 0 m" in one_pin
    free_middle = _refusal(supports=[Support(0.0, 0.0), "pin", Support(0.0, 0.0)])
    assert "about x = 15 m" in free_middle
    nearly = _refusal(spans_m=[20.0], supports=[Support(1.0, 0.0), Support(1.0, 0.0)])
    assert nearly.startswith("bridge.supports: the structure is nearly a mechanism")
    # held by a rotational spring alone, or by a fixed end: no mechanism
    assert modal_beam(_structure([15.0], ["pin", Support(0.0, 1e11)])).omega_rad_s[0] > 0
    assert fe_model(_structure([15.0], ["fixed", Support(0.0, 0.0)])).n_elements > 0


def test_invalid_fields_are_refused_by_name():
    assert _refusal(supports=["pin", "pin"]).startswith("bridge.supports must have one support per span end")
    assert _refusal(spans_m=[15.0, -20.0]) == "bridge.spans_m[1] must be > 0, got -20.0"
    assert _refusal(spans_m=[15.0, 0.0]).startswith("bridge.spans_m[1] must be > 0")
    assert _refusal(ei=[4e10, 0.0]).startswith("bridge.flexural_rigidity_n_m2[1] must be > 0")
    assert _refusal(ei=[4e10]).startswith("bridge.flexural_rigidity_n_m2 must have one value per span (2)")
    assert _refusal(mu=-1.0).startswith("bridge.mass_per_length_kg_m[0] must be > 0")
    assert _refusal(mu=math.nan).startswith("bridge.mass_per_length_kg_m[0] must be > 0")
    assert _refusal(spans_m=[10.0] * 7, supports=["pin"] * 8).startswith(
        "bridge.spans_m must have 1 to 6 spans"
    )
    assert _refusal(n_modes=0).startswith("bridge.n_modes must be an integer >= 1")
    too_many = _refusal(n_modes=1000)
    assert too_many.startswith("bridge.n_modes must be <= ")
    assert "free degrees of freedom" in too_many
    assert _refusal(supports=["pin", "roller", "pin"]).startswith('bridge.supports[1] must be "pin", "fixed"')
    assert _refusal(supports=["pin", Support(-1.0, 0.0), "pin"]).startswith(
        "bridge.supports[1].vertical_n_m must be >= 0"
    )
    structure = _structure([15.0, 20.0], ["pin"] * 3)
    with pytest.raises(BridgeError, match=r"bridge.effects\[1\].x_m must be within the deck, 0 to 35 m"):
        influence_lines(structure, [Effect("moment", 1.0), Effect("moment", 36.0)], np.zeros(1))
    with pytest.raises(BridgeError, match=r"bridge.effects\[0\].kind"):
        influence_lines(structure, [Effect("torsion", 1.0)], np.zeros(1))  # type: ignore[arg-type]


def test_built_models_are_cached_and_read_only():
    structure = _structure([15.0, 20.0, 15.0], ["pin"] * 4)
    modal = modal_beam(structure)
    assert modal_beam(_structure([15.0, 20.0, 15.0], ["pin"] * 4)) is modal
    with pytest.raises(ValueError):
        modal.omega_rad_s[0] = 1.0
