"""The vehicle assembled from elements, checked against the notes and independent derivations."""

import numpy as np
import pytest
from scipy.linalg import eigh

from app.physics.presets import PRESETS, build_vehicle, preset_parameters
from app.physics.vehicle import GRAVITY_M_S2, VehicleError, natural_frequencies_hz

# Table 1 symbols, typed in here again so the test does not read the code's own numbers
mT, mS, m1, m2, m3 = 4500.0, 31450.0, 700.0, 1100.0, 750.0
IT, IS = 4604.0, 16302.0
k = [400e3, 1000e3, 750e3, 750e3, 750e3]
kt = [1750e3, 3500e3, 3500e3, 3500e3, 3500e3]
a1, a2, b1, b2, b3, b4, b5, b6, b7 = -0.13, 1.10, 0.50, 2.50, 1.30, 2.40, 3.50, 4.15, 2.15


def test_static_axle_loads_match_the_paper(truck):
    loads_kg = truck.static_contact_force_n / GRAVITY_M_S2
    np.testing.assert_allclose(loads_kg, [5794.4, 12029.2, 7392.1, 7392.1, 7392.1], atol=0.1)
    assert loads_kg.sum() == pytest.approx(40000.0, abs=1e-6)


def test_static_loads_by_hand_moments(truck):
    # trailer: moments about the hitch, tridem resultant at its centroid (equal sharing)
    tridem_sprung = mS * b6 / (b6 + (b3 + b4 + b5) / 3)
    hitch = mS - tridem_sprung
    # tractor: moments about axle 2
    front_sprung = (mT * b2 + hitch * (b2 - b7)) / (b1 + b2)
    rear_sprung = mT + hitch - front_sprung
    expected = np.array([front_sprung + m1, rear_sprung + m2] + [tridem_sprung / 3 + m3] * 3)
    np.testing.assert_allclose(truck.static_contact_force_n / GRAVITY_M_S2, expected, rtol=1e-12)


def test_mass_matrix_is_the_notes_matrix(truck):
    mu_h = (mS + 3 * m3) * (mT + m1 + m2) / (mT + mS + m1 + m2 + 3 * m3)
    expected = np.zeros((8, 8))
    expected[0, :3] = [mT + mS, b7 * mS, b6 * mS]
    expected[1, 1:3] = [IT + b7**2 * mS + mu_h * a1**2, b6 * b7 * mS - mu_h * a1 * a2]
    expected[2, 2] = IS + b6**2 * mS + mu_h * a2**2
    expected = np.triu(expected) + np.triu(expected, 1).T
    expected[3:, 3:] = np.diag([m1, m2, m3, m3, m3])
    np.testing.assert_allclose(truck.mass, expected, rtol=1e-12)


def _potential_energy(q):
    """Suspension and tyre springs, each extension written out from the geometry of Fig. 1."""
    yT, thT, thS, y1, y2, y3, y4, y5 = q
    yW = yT + b7 * thT
    body = [yT - b1 * thT, yT + b2 * thT] + [yW + (b6 + b) * thS for b in (b3, b4, b5)]
    axles = [y1, y2, y3, y4, y5]
    return 0.5 * sum(ki * (ya - yb) ** 2 for ki, ya, yb in zip(k, axles, body, strict=True)) + 0.5 * sum(
        kti * ya**2 for kti, ya in zip(kt, axles, strict=True)
    )


def _hessian(f, n, h=1e-3):
    # f is quadratic, so central differences are exact up to rounding
    H = np.zeros((n, n))
    E = np.eye(n) * h
    for i in range(n):
        for j in range(n):
            H[i, j] = (f(E[i] + E[j]) - f(E[i] - E[j]) - f(-E[i] + E[j]) + f(-E[i] - E[j])) / (4 * h * h)
    return H


def test_stiffness_from_independent_potential_energy(truck):
    K_expected = _hessian(_potential_energy, 8)
    K = truck.rigid_road_stiffness()
    np.testing.assert_allclose(K, K_expected, rtol=1e-8, atol=1e-3)
    # the surviving first row of (A7): suspension springs only
    row = [
        sum(k),
        -b1 * k[0] + b2 * k[1] + b7 * sum(k[2:]),
        sum((b6 + b) * kk for b, kk in zip((b3, b4, b5), k[2:], strict=True)),
    ]
    np.testing.assert_allclose(truck.stiffness[0], row + [-kk for kk in k], rtol=1e-12)


def test_matrices_symmetric_positive_definite(truck):
    for name, mat in (
        ("M", truck.mass),
        ("K", truck.rigid_road_stiffness()),
        ("C", truck.rigid_road_damping(10e3)),
    ):
        np.testing.assert_allclose(mat, mat.T, rtol=0, atol=1e-9 * np.abs(mat).max(), err_msg=name)
        smallest = np.linalg.eigvalsh(mat).min() / np.abs(mat).max()
        if name == "C":  # five dampers on eight DOFs: positive semi-definite, rank 5
            assert smallest > -1e-12 and np.linalg.matrix_rank(mat) == 5
        else:
            assert smallest > 1e-9, name


def test_natural_frequencies(truck):
    f = natural_frequencies_hz(truck)
    # independent: the generalised eigenproblem of the hand-derived K and the notes' M
    mu_h = (mS + 3 * m3) * (mT + m1 + m2) / 40000.0
    M = np.diag([0, 0, 0, m1, m2, m3, m3, m3]).astype(float)
    M[:3, :3] = [
        [mT + mS, b7 * mS, b6 * mS],
        [b7 * mS, IT + b7**2 * mS + mu_h * a1**2, b6 * b7 * mS - mu_h * a1 * a2],
        [b6 * mS, b6 * b7 * mS - mu_h * a1 * a2, IS + b6**2 * mS + mu_h * a2**2],
    ]
    f_expected = np.sqrt(eigh(_hessian(_potential_energy, 8), M, eigvals_only=True)) / (2 * np.pi)
    message = "vehicle natural frequencies [Hz]: " + ", ".join(f"{x:.3f}" for x in f)
    np.testing.assert_allclose(f, f_expected, rtol=1e-8, err_msg=message)
    # the notes: about 1.4 and 1.6 Hz (body), about 4.5 Hz (pitch, small I_S), 8.8-12.1 Hz (axle hop)
    np.testing.assert_allclose(f[:3], [1.4, 1.6, 4.5], rtol=0.03, err_msg=message)
    assert 8.8 <= f[3] and f[-1] <= 12.15, message
    print(message)


def _modes(M, K, C):
    """Frequencies [Hz], damping ratios and eigenvectors (displacement part) of the damped system."""
    n = M.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    lam, V = np.linalg.eig(A)
    keep = lam.imag > 0
    lam, V = lam[keep], V[:n, keep]
    return np.abs(lam) / (2 * np.pi), -lam.real / np.abs(lam), V


def test_drive_axle_damping_ratio_range(truck):
    """The notes: the drive-axle hop damping ratio runs from about 5 % at 5 kNs/m to 50 % at 45."""
    found = {}
    for c in (5e3, 45e3):
        f, zeta, V = _modes(truck.mass, truck.rigid_road_stiffness(), truck.rigid_road_damping(c))
        participation = np.abs(V[4]) / np.abs(V).max(axis=0)  # DOF 4 is the drive-axle hop
        drive = participation > 0.9
        found[c] = (f[drive], zeta[drive])
    # 5 kNs/m: one clean drive-axle hop mode near 10.4 Hz, lightly damped
    f5, z5 = found[5e3]
    assert len(f5) == 1 and 10.0 < f5[0] < 10.8 and z5[0] == pytest.approx(0.05, abs=0.01), found
    # 45 kNs/m: the hop couples with the trailer pitch mode; the hop-like one near 8.7 Hz has ~50 %
    f45, z45 = found[45e3]
    assert z45.max() == pytest.approx(0.5, abs=0.05), found


def test_controlled_damper_only_changes_the_drive_axle(truck):
    d = truck.suspension_damping(np.array([5e3, 45e3]))
    diff = d[1] - d[0]
    expected = np.zeros((8, 8))
    r = np.zeros(8)
    r[4], r[0], r[1] = 1.0, -1.0, -b2  # axle 2 hop minus the tractor body above it
    expected += 40e3 * np.outer(r, r)
    np.testing.assert_allclose(diff, expected, atol=1e-6)


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_every_preset_assembles_and_stands(preset):
    v = build_vehicle(preset)
    assert np.all(v.static_contact_force_n > 0)
    np.testing.assert_allclose(v.static_contact_force_n.sum() / GRAVITY_M_S2, v.total_mass_kg)
    f = natural_frequencies_hz(v)
    assert np.all(np.isfinite(f)) and f.min() > 0.5 and f.max() < 30, f


def test_sprung_mass_frequency_is_closed_form():
    v = build_vehicle("sprung-mass", {"mass_kg": 5750, "stiffness_n_m": 1.595e6})
    assert natural_frequencies_hz(v)[0] == pytest.approx(np.sqrt(1.595e6 / 5750) / (2 * np.pi), rel=1e-12)
    assert v.static_contact_force_n[0] == pytest.approx(5750 * GRAVITY_M_S2)


def test_quarter_car_frequencies_closed_form():
    p = preset_parameters("quarter-car")
    v = build_vehicle("quarter-car")
    ms, mu, ks, kt_ = (
        p["body_mass_kg"],
        p["axle_mass_kg"],
        p["suspension_stiffness_n_m"],
        p["tyre_stiffness_n_m"],
    )
    # roots of the 2-DOF characteristic polynomial in w^2
    a, b, c = ms * mu, -(ms * (ks + kt_) + mu * ks), ks * kt_
    w2 = np.sort(np.roots([a, b, c]).real)
    np.testing.assert_allclose(natural_frequencies_hz(v), np.sqrt(w2) / (2 * np.pi), rtol=1e-10)


def test_two_axle_static_loads_by_lever_rule():
    p = preset_parameters("two-axle-rigid")
    v = build_vehicle("two-axle-rigid")
    body = p["body_mass_kg"] * GRAVITY_M_S2
    rear = body * p["cg_behind_front_axle_m"] / p["wheelbase_m"] + p["rear_axle_mass_kg"] * GRAVITY_M_S2
    front = (
        body - body * p["cg_behind_front_axle_m"] / p["wheelbase_m"] + p["front_axle_mass_kg"] * GRAVITY_M_S2
    )
    np.testing.assert_allclose(v.static_contact_force_n, [front, rear], rtol=1e-12)


def test_parameter_override_changes_the_model():
    v = build_vehicle("harris2007-5axle", {"c2_ns_m": 20e3, "m_S_kg": 20000})
    assert v.passive_damping_ns_m == 20e3
    assert v.total_mass_kg == pytest.approx(40000 - 11450)


@pytest.mark.parametrize(
    ("preset", "params", "fragment"),
    [
        ("no-such-truck", {}, "unknown preset"),
        ("sprung-mass", {"mass": 1.0}, "vehicle.parameters.mass"),
        ("sprung-mass", {"mass_kg": float("nan")}, "finite"),
        ("sprung-mass", {"mass_kg": -5.0}, "mass_kg must be > 0"),
        ("harris2007-5axle", {"b6_m": -20.0}, "tip over"),
    ],
)
def test_bad_vehicle_parameters_are_named(preset, params, fragment):
    with pytest.raises(VehicleError, match=fragment):
        build_vehicle(preset, params)
