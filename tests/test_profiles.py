"""Tests of the road modules (app.physics.road, profile, resample, synthesis, ramps) and the file
parsers of app.formats.profile_files, against closed forms and independent computations."""

from __future__ import annotations

import itertools
import os
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pytest
from scipy import signal

from app.formats.profile_files import parse_csv_profile, parse_erd_profile
from app.physics.profile import ProfileError, RoadProfile
from app.physics.ramps import H_UNIT_M, profile_from_ramps, unit_ramp_coefficients, unit_ramp_elevation_m
from app.physics.resample import (
    moving_average,
    moving_average_window,
    prepare_profile,
    profile_from_samples,
    resample,
)
from app.physics.road import KNOT_SPACING_M
from app.physics.synthesis import (
    ISO8608_CLASSES_M3,
    N0_CYCLES_M,
    iso8608_psd_m3,
    roughness_m3,
    synthesize_profile,
)

# --- shared helpers ---------------------------------------------------------------------------

# Seven log-spaced bands across 0.02..2 cycle/m, each a little under an octave (ratio 10^(2/7)).
BAND_EDGES_CYCLES_M = np.geomspace(0.02, 2.0, 8)
WELCH_SEGMENT = 8192


def welch_psd_m3(profile: RoadProfile) -> tuple[np.ndarray, np.ndarray]:
    """One-sided displacement PSD, m^3, of the profile's elevations (fs = 1/dx)."""
    n, psd = signal.welch(profile.elevation_m, fs=1.0 / profile.dx_m, nperseg=WELCH_SEGMENT)
    return n, psd


def band_means(n: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Mean of ``values`` over the Welch bins in each band."""
    return np.array(
        [values[(n >= lo) & (n < hi)].mean() for lo, hi in itertools.pairwise(BAND_EDGES_CYCLES_M)]
    )


def discrete_moving_average_gain(n_cycles_m: np.ndarray, window: int, dx_m: float) -> np.ndarray:
    """|H| of a centred W-sample mean at spacing d: sin(pi n W d) / (W sin(pi n d))."""
    return np.abs(np.sin(np.pi * n_cycles_m * window * dx_m) / (window * np.sin(np.pi * n_cycles_m * dx_m)))


def unfiltered(
    length_m: float, *, seed: int, waviness: float = 2.0, roughness: str | float = "C"
) -> RoadProfile:
    # synthesis_dx_m = dx_m: band-limited to the output Nyquist, so no aliasing enters the check.
    return synthesize_profile(
        length_m,
        roughness=roughness,
        seed=seed,
        waviness=waviness,
        dx_m=0.1,
        synthesis_dx_m=0.1,
        filter_base_m=None,
    )


# --- ISO 8608 synthesis -------------------------------------------------------------------------

# Tolerance on band-mean PSD / target. Over 200 seeds (20 km, 8192-sample Welch segments) that
# ratio had a standard deviation of 1.7 % in the lowest band (fewest components) falling to 0.25 %
# in the top band, and no mean bias above 0.4 %; the mean of 3 seeds (as the tests use) never
# deviated by more than 2.9 % in 66 trials. 4 % is about 4 sigma of a 3-seed mean at the bottom.
# A wrong amplitude factor (sqrt 2 -> 41 %), a one-sided/two-sided mix-up (100 %) or a slope
# error of 0.05 in w (about 13 % at the band ends) all fail it.
PSD_BAND_TOL = 0.04


@pytest.mark.parametrize("waviness", [2.0, 3.0])
def test_synthesised_psd_follows_iso8608_in_bands(waviness: float) -> None:
    gd = ISO8608_CLASSES_M3["C"]
    ratios = []
    for seed in (11, 12, 13):
        n, psd = welch_psd_m3(unfiltered(20_000.0, seed=seed, waviness=waviness))
        target = iso8608_psd_m3(n[1:], gd, waviness)
        ratios.append(band_means(n[1:], psd[1:]) / band_means(n[1:], target))
    ratio = np.mean(ratios, axis=0)
    np.testing.assert_allclose(ratio, 1.0, rtol=0, atol=PSD_BAND_TOL)


@pytest.mark.parametrize("waviness", [1.5, 2.0, 3.0])
def test_fitted_waviness_matches(waviness: float) -> None:
    # Log-log fit of band-mean PSD against band-centre frequency; over 100 seeds the fitted
    # exponent scattered with sigma 0.003 (largest error 0.009), so +-0.02 is about 6 sigma.
    n, psd = welch_psd_m3(unfiltered(20_000.0, seed=5, waviness=waviness, roughness=1e-5))
    centres = np.sqrt(BAND_EDGES_CYCLES_M[:-1] * BAND_EDGES_CYCLES_M[1:])
    # Band means of a power law sit above its value at the band's geometric centre; undo that so
    # the fit sees the power law itself.
    target = iso8608_psd_m3(n[1:], 1e-5, waviness)
    at_centre = (
        band_means(n[1:], psd[1:]) / band_means(n[1:], target) * iso8608_psd_m3(centres, 1e-5, waviness)
    )
    fitted = -np.polyfit(np.log(centres), np.log(at_centre), 1)[0]
    assert fitted == pytest.approx(waviness, abs=0.02)


@pytest.mark.parametrize("waviness", [2.0, 3.0])
def test_variance_equals_integral_of_target_psd(waviness: float) -> None:
    # 202 500 samples at 0.1 m is a 5-smooth record length, so the returned profile is exactly one
    # period of the synthesis record. Its amplitudes are deterministic (only the phases are random),
    # so by Parseval its variance is sum_k G(n_k) dn over n_min <= n_k <= Nyquist whatever the seed.
    # That sum differs from the integral only where the grid n_k = k/L starts: by at most
    # (w - 1) dn / (2 n_min) = 0.5 % for w = 3 (dn = 4.9e-5, n_min = 0.01), so rtol 1 %.
    gd, n_min, n_max, w = 256e-6, 0.01, 5.0, waviness
    length_m = (202_500 - 1) * 0.1
    variances = [np.var(unfiltered(length_m, seed=seed, waviness=w).elevation_m) for seed in (3, 4)]
    if w == 2.0:
        expected = gd * N0_CYCLES_M**2 * (1.0 / n_min - 1.0 / n_max)
    else:
        expected = gd * N0_CYCLES_M**w * (n_min ** (1 - w) - n_max ** (1 - w)) / (w - 1)
    assert variances[0] == pytest.approx(expected, rel=0.01)
    assert variances[1] == pytest.approx(variances[0], rel=1e-6)


def test_filter_ratio_follows_discrete_moving_average_transfer() -> None:
    # Same seed, so the same phases: Welch filtered / unfiltered, bin by bin, is |H|^2 up to the
    # Welch window's leakage, which over 50 seeds never exceeded 0.8 % for n <= 2.5 cycle/m (where
    # |H|^2 >= 0.09 for both windows below). Tolerance 2 %.
    for dx_m in (0.02, 0.1):
        # At 0.1 m the window is 3 samples, whose |H|^2 differs from the continuous
        # sinc^2(n * 0.3) by 14 % at 2 cycle/m: this checks the discrete window, not the limit.
        kwargs: dict[str, Any] = {"roughness": "B", "seed": 21, "dx_m": dx_m, "synthesis_dx_m": dx_m}
        raw = synthesize_profile(2_000.0, filter_base_m=None, **kwargs)
        enveloped = synthesize_profile(2_000.0, filter_base_m=0.3, **kwargs)
        n, psd_raw = welch_psd_m3(raw)
        _, psd_env = welch_psd_m3(enveloped)
        band = (n >= 0.02) & (n <= 2.5)
        window = moving_average_window(dx_m, 0.3)
        assert window == {0.02: 15, 0.1: 3}[dx_m]
        expected = discrete_moving_average_gain(n[band], window, dx_m) ** 2
        np.testing.assert_allclose(psd_env[band] / psd_raw[band], expected, rtol=0.02)


def test_default_profile_follows_enveloped_target() -> None:
    # Default path: synthesised at 0.02 m, 0.3 m moving average, point-sampled at 0.1 m. After the
    # filter, what aliases from above 5 cycle/m is < 1 % of the band power, so the band means
    # follow G_d |H|^2 with the unfiltered statistics (3-seed means over 60 seeds: largest
    # deviation 1.9 %).
    gd = ISO8608_CLASSES_M3["C"]
    ratios = []
    for seed in (31, 32, 33):
        profile = synthesize_profile(20_000.0, roughness="C", seed=seed)
        assert profile.dx_m == KNOT_SPACING_M
        n, psd = welch_psd_m3(profile)
        target = iso8608_psd_m3(n[1:], gd) * discrete_moving_average_gain(n[1:], 15, 0.02) ** 2
        ratios.append(band_means(n[1:], psd[1:]) / band_means(n[1:], target))
    np.testing.assert_allclose(np.mean(ratios, axis=0), 1.0, rtol=0, atol=PSD_BAND_TOL)


def test_unfiltered_default_spacing_aliases_as_point_sampling_predicts() -> None:
    # Synthesised to 25 cycle/m and point-sampled at 0.1 m, the PSD at n is the sum of the target at
    # every alias n + m*10 cycle/m inside the synthesis band: an independent closed form for the
    # resampling. The check is in the top two bands (0.54..2 cycle/m), where aliasing adds 3..11 %
    # and a single 5 km record scatters little (over 100 seeds: sigma 0.8 %, worst 2.0 %).
    profile = synthesize_profile(5_000.0, roughness="C", seed=41, filter_base_m=None)
    n, psd = welch_psd_m3(profile)
    n, psd = n[1:], psd[1:]
    fs = 1.0 / profile.dx_m
    aliases = np.abs(n[:, None] + fs * np.arange(-3, 4)[None, :])
    inside = (aliases >= 0.01) & (aliases <= 25.0)
    folded = np.where(inside, iso8608_psd_m3(np.maximum(aliases, 1e-9), 256e-6), 0.0).sum(axis=1)
    ratio = band_means(n, psd) / band_means(n, folded)
    np.testing.assert_allclose(ratio[-2:], 1.0, rtol=0, atol=PSD_BAND_TOL)
    top = (n >= 1.5) & (n < 2.0)
    assert folded[top].mean() / iso8608_psd_m3(n[top], 256e-6).mean() > 1.08


def test_synthesis_is_the_documented_sum_of_cosines() -> None:
    # 100 samples at 0.1 m is a 5-smooth, even record: n_k = k/10 cycle/m, k = 0..50, the last
    # being the Nyquist frequency 5 cycle/m. Rebuild the profile as the explicit sum
    # sum_k A_k cos(2 pi n_k (x - x0) + phi_k), A_k = sqrt(2 G_d(n_k) dn), with one phase per grid
    # frequency from default_rng(seed): this checks the inverse-FFT scaling bin by bin.
    seed, gd, dx, n_samples = 9, 64e-6, 0.1, 100
    profile = synthesize_profile(
        (n_samples - 1) * dx,
        roughness=gd,
        seed=seed,
        x0_m=-4.0,
        dx_m=dx,
        synthesis_dx_m=dx,
        filter_base_m=None,
    )
    dn = 1.0 / (n_samples * dx)
    n_k = dn * np.arange(n_samples // 2 + 1)
    phase = np.random.default_rng(seed).uniform(0.0, 2.0 * np.pi, size=n_k.size)
    amplitude = np.zeros_like(n_k)
    amplitude[1:] = np.sqrt(2.0 * iso8608_psd_m3(n_k[1:], gd) * dn)  # n_min = 0.01 < n_1 = 0.1
    x_rel = profile.x_m - profile.x0_m
    expected = (amplitude * np.cos(2.0 * np.pi * n_k * x_rel[:, None] + phase)).sum(axis=1)
    np.testing.assert_allclose(profile.elevation_m, expected, rtol=0, atol=1e-15)


def test_synthesis_geometry_and_raw_elevations() -> None:
    profile = synthesize_profile(123.45, roughness="B", seed=1, x0_m=-60.0)
    assert profile.x0_m == -60.0
    assert profile.dx_m == KNOT_SPACING_M
    # Covers the length: ends at or just past x0 + length.
    assert profile.end_m >= -60.0 + 123.45 - 1e-9
    assert profile.end_m < -60.0 + 123.45 + KNOT_SPACING_M
    assert profile.elevation_m[0] != 0.0  # raw, not offset to start at zero
    assert not profile.elevation_m.flags.writeable


def test_same_seed_same_profile_and_different_seed_different() -> None:
    a = synthesize_profile(200.0, roughness="C", seed=7)
    b = synthesize_profile(200.0, roughness="C", seed=7)
    c = synthesize_profile(200.0, roughness="C", seed=8)
    np.testing.assert_array_equal(a.elevation_m, b.elevation_m)
    assert np.max(np.abs(a.elevation_m - c.elevation_m)) > 1e-4


def test_roughness_classes_and_explicit_value() -> None:
    expected = {"A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6, "E": 4096e-6}
    expected |= {"F": 16384e-6, "G": 65536e-6, "H": 262144e-6}
    assert ISO8608_CLASSES_M3 == expected
    for letter, value in expected.items():
        assert roughness_m3(letter) == value
        assert roughness_m3(letter.lower()) == value
    assert roughness_m3(32e-6) == 32e-6
    # Same seed, same phases: class C by letter and by value are identical, and class D
    # (4x G_d) is exactly twice the elevation of class C (amplitudes go as sqrt(G_d)).
    by_letter = synthesize_profile(100.0, roughness="c", seed=3)
    by_value = synthesize_profile(100.0, roughness=256e-6, seed=3)
    class_d = synthesize_profile(100.0, roughness="D", seed=3)
    np.testing.assert_array_equal(by_letter.elevation_m, by_value.elevation_m)
    np.testing.assert_allclose(class_d.elevation_m, 2.0 * by_letter.elevation_m, rtol=1e-12)


@pytest.mark.parametrize("bad", ["I", "", "class B", -1e-6, 0.0, float("nan"), True])
def test_bad_roughness_is_rejected(bad: object) -> None:
    with pytest.raises(ProfileError, match="roughness"):
        roughness_m3(bad)  # type: ignore[arg-type]


def test_iso8608_psd_closed_form() -> None:
    assert iso8608_psd_m3(0.1, 64e-6) == pytest.approx(64e-6)
    np.testing.assert_allclose(iso8608_psd_m3([0.2, 1.0], 64e-6), [16e-6, 0.64e-6])
    assert iso8608_psd_m3(1.0, 64e-6, waviness=3.0) == pytest.approx(64e-9)
    with pytest.raises(ProfileError, match="n_cycles_m"):
        iso8608_psd_m3([0.0, 1.0], 64e-6)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"length_m": -1.0}, "length_m"),
        ({"dx_m": 0.0}, "dx_m"),
        ({"synthesis_dx_m": -0.02}, "synthesis_dx_m"),
        ({"filter_base_m": 0.0}, "filter_base_m"),
        ({"n_min_cycles_m": 30.0}, "n_min_cycles_m"),
        ({"seed": -1}, "seed"),
        ({"length_m": 1e9}, "length_m"),
    ],
)
def test_synthesis_rejects_bad_parameters(kwargs: dict[str, Any], field: str) -> None:
    arguments: dict[str, Any] = {"length_m": 100.0, "roughness": "A", "seed": 0} | kwargs
    with pytest.raises(ProfileError, match=field):
        synthesize_profile(**arguments)


# --- RoadProfile, interpolation, slopes -------------------------------------------------------


@pytest.fixture
def four_knots() -> RoadProfile:
    # Knots at -0.2, -0.1, 0.0, 0.1 m; segment slopes 0.01, 0.02, -0.01.
    return RoadProfile(x0_m=-0.2, dx_m=0.1, elevation_m=np.array([0.0, 1e-3, 3e-3, 2e-3]))


def test_elevation_at_hand_values(four_knots: RoadProfile) -> None:
    x = np.array([-1.0, -0.2, -0.15, -0.1, -0.05, 0.0, 0.05, 0.1, 5.0])
    expected = [0.0, 0.0, 0.5e-3, 1e-3, 2e-3, 3e-3, 2.5e-3, 2e-3, 2e-3]
    np.testing.assert_allclose(four_knots.elevation_at(x), expected, rtol=0, atol=1e-15)
    assert four_knots.elevation_at(x.reshape(3, 3)).shape == (3, 3)
    np.testing.assert_allclose(four_knots.x_m, [-0.2, -0.1, 0.0, 0.1], atol=1e-15)
    assert four_knots.end_m == pytest.approx(0.1)


def test_slope_at_hand_values(four_knots: RoadProfile) -> None:
    # Inside segments: the segment slope. At interior knots: the mean of the two neighbours.
    # At end knots: half the one segment's slope (the mean with the flat extension). Outside: 0.
    x = np.array([-1.0, -0.2, -0.15, -0.1, -0.05, 0.0, 0.05, 0.1, 0.12, 5.0])
    expected = [0.0, 0.005, 0.01, 0.015, 0.02, 0.005, -0.01, -0.005, 0.0, 0.0]
    np.testing.assert_allclose(four_knots.slope_at(x), expected, rtol=0, atol=1e-14)
    # A knot position carrying round-off (0.1*3 - 0.2 = 0.10000000000000003) is still that knot.
    assert four_knots.slope_at(0.1 * 3 - 0.2) == pytest.approx(-0.005)
    assert four_knots.slope_at(0.1 * 2 - 0.2) == pytest.approx(0.005)


def test_slope_integrates_to_elevation_change() -> None:
    # Between knots the slope is the derivative of elevation_at: check by finite differences at
    # random non-knot points of a random profile.
    rng = np.random.default_rng(0)
    profile = RoadProfile(x0_m=-5.0, dx_m=0.1, elevation_m=rng.normal(0, 1e-3, 101))
    x = rng.uniform(-5.0, 5.0, 200)
    x = x[np.abs((x + 5.0) / 0.1 - np.rint((x + 5.0) / 0.1)) > 1e-3]
    h = 1e-6
    numeric = (profile.elevation_at(x + h) - profile.elevation_at(x - h)) / (2 * h)
    np.testing.assert_allclose(profile.slope_at(x), numeric, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"dx_m": -0.1}, r"profile\.dx_m must be > 0, got -0\.1"),
        ({"dx_m": float("nan")}, r"profile\.dx_m"),
        ({"x0_m": float("inf")}, r"profile\.x0_m"),
        ({"elevation_m": [1e-3]}, r"profile\.elevation_m must have at least 2"),
        ({"elevation_m": [[0.0, 1.0]]}, r"profile\.elevation_m must be 1-D"),
        ({"elevation_m": [0.0, np.nan, 1.0]}, r"profile\.elevation_m\[1\] must be finite"),
    ],
)
def test_road_profile_validation(kwargs: dict[str, Any], message: str) -> None:
    arguments: dict[str, Any] = {"x0_m": 0.0, "dx_m": 0.1, "elevation_m": [0.0, 1e-3]} | kwargs
    with pytest.raises(ProfileError, match=message):
        RoadProfile(**arguments)


def test_road_profile_copies_and_freezes_elevations() -> None:
    source = np.array([0.0, 1e-3, 2e-3])
    profile = RoadProfile(x0_m=0.0, dx_m=0.1, elevation_m=source)
    source[0] = 5.0
    assert profile.elevation_m[0] == 0.0
    with pytest.raises(ValueError):
        profile.elevation_m[0] = 1.0


# --- unit ramps -------------------------------------------------------------------------------


def test_unit_ramp_coefficients_round_trip_and_sign() -> None:
    rng = np.random.default_rng(1)
    profile = RoadProfile(x0_m=-20.0, dx_m=0.1, elevation_m=rng.normal(0, 2e-3, 301))
    s = unit_ramp_coefficients(profile)
    assert s.shape == (300,)
    np.testing.assert_allclose(s, -np.diff(profile.elevation_m) / H_UNIT_M, rtol=1e-14)
    rebuilt = profile_from_ramps(profile.x0_m, profile.dx_m, profile.elevation_m[0], s)
    np.testing.assert_allclose(rebuilt.elevation_m, profile.elevation_m, rtol=0, atol=1e-15)
    assert rebuilt.x0_m == profile.x0_m and rebuilt.dx_m == profile.dx_m
    # A fall of exactly one unit ramp over a knot is s = +1.
    fall = RoadProfile(x0_m=0.0, dx_m=0.1, elevation_m=np.array([0.0, -H_UNIT_M, -H_UNIT_M]))
    np.testing.assert_allclose(unit_ramp_coefficients(fall), [1.0, 0.0], atol=1e-12)


def test_unit_ramp_elevation_shape() -> None:
    x = np.array([-1.0, 2.0, 2.05, 2.1, 3.0])
    np.testing.assert_allclose(
        unit_ramp_elevation_m(x, knot_x_m=2.0),
        [0.0, 0.0, -0.5 * H_UNIT_M, -H_UNIT_M, -H_UNIT_M],
        atol=1e-18,
    )


def test_superposed_unit_ramps_equal_linear_interpolant_off_knots() -> None:
    # r(x) = r0 + sum_k s_k ramp_k(x) (physics notes section 4) at arbitrary x, including the
    # approach before the first knot and beyond the last one.
    rng = np.random.default_rng(2)
    profile = RoadProfile(x0_m=-10.0, dx_m=0.1, elevation_m=rng.normal(0, 3e-3, 201))
    s = unit_ramp_coefficients(profile)
    knots = profile.x_m[:-1]
    x = rng.uniform(-12.0, 12.0, 500)
    ramps = unit_ramp_elevation_m(x[:, None], knots[None, :])
    superposed = profile.elevation_m[0] + ramps @ s
    np.testing.assert_allclose(superposed, profile.elevation_at(x), rtol=0, atol=1e-12)


# --- moving average, resampling, preparation --------------------------------------------------


def test_moving_average_window_is_nearest_odd() -> None:
    assert moving_average_window(0.1, 0.3) == 3
    assert moving_average_window(0.02, 0.3) == 15
    assert moving_average_window(0.025, 0.3) == 13  # 12 -> ties up
    assert moving_average_window(0.15, 0.3) == 3  # 2 -> ties up
    assert moving_average_window(0.25, 0.3) == 1


def test_moving_average_of_linear_ramp_unchanged_inside_and_nearest_at_edges() -> None:
    profile = RoadProfile(x0_m=-1.0, dx_m=0.02, elevation_m=1e-3 * np.arange(100))
    filtered = moving_average(profile, 0.3)
    assert (filtered.x0_m, filtered.dx_m, filtered.elevation_m.size) == (-1.0, 0.02, 100)
    half = 7
    np.testing.assert_allclose(
        filtered.elevation_m[half:-half], profile.elevation_m[half:-half], rtol=0, atol=1e-15
    )
    # Edge padded with the edge value: the first output averages 8 copies of r_0 and r_1..r_7.
    r = profile.elevation_m
    assert filtered.elevation_m[0] == pytest.approx((8 * r[0] + r[1:8].sum()) / 15)
    assert filtered.elevation_m[-1] == pytest.approx((8 * r[-1] + r[-8:-1].sum()) / 15)


def test_moving_average_spreads_a_spike() -> None:
    elevation = np.zeros(30)
    elevation[10] = 1e-3
    filtered = moving_average(RoadProfile(0.0, 0.1, elevation), base_m=0.5)
    expected = np.zeros(30)
    expected[8:13] = 1e-3 / 5
    np.testing.assert_allclose(filtered.elevation_m, expected, rtol=0, atol=1e-18)


def test_moving_average_with_window_one_is_identity() -> None:
    profile = RoadProfile(0.0, 0.25, np.array([0.0, 1e-3, 0.0]))
    assert moving_average(profile, 0.3) is profile


def test_resample_identity_and_linear_exactness() -> None:
    rng = np.random.default_rng(3)
    profile = RoadProfile(x0_m=-3.0, dx_m=0.1, elevation_m=rng.normal(0, 1e-3, 61))
    same = resample(profile, 0.1)
    np.testing.assert_array_equal(same.elevation_m, profile.elevation_m)
    assert same.x0_m == profile.x0_m and same.dx_m == profile.dx_m
    # Linear interpolation reproduces a linear profile at any new spacing.
    line = RoadProfile(x0_m=-3.0, dx_m=0.1, elevation_m=2e-3 * (np.arange(61) * 0.1))
    fine = resample(line, 0.03)
    assert fine.elevation_m.size == int(np.floor(6.0 / 0.03 + 1e-9)) + 1
    np.testing.assert_allclose(fine.elevation_m, 2e-3 * (fine.x_m + 3.0), rtol=0, atol=1e-15)
    with pytest.raises(ProfileError, match="dx_m"):
        resample(line, 7.0)


def test_prepare_profile_filters_fine_and_skips_coarse() -> None:
    rng = np.random.default_rng(4)
    fine = RoadProfile(x0_m=-50.0, dx_m=0.025, elevation_m=rng.normal(0, 1e-3, 4001))
    prepared = prepare_profile(fine)
    expected = resample(moving_average(fine, 0.3), 0.1)
    assert prepared.dx_m == 0.1 and prepared.x0_m == -50.0
    np.testing.assert_array_equal(prepared.elevation_m, expected.elevation_m)
    # A 0.5 m survey is coarser than the 0.3 m base: resampled only.
    coarse = RoadProfile(x0_m=-50.0, dx_m=0.5, elevation_m=rng.normal(0, 1e-3, 201))
    np.testing.assert_array_equal(prepare_profile(coarse).elevation_m, resample(coarse).elevation_m)
    unfiltered_fine = prepare_profile(fine, filter_base_m=None)
    np.testing.assert_array_equal(unfiltered_fine.elevation_m, resample(fine).elevation_m)


def test_profile_from_samples_uniform_and_nonuniform() -> None:
    x = -2.0 + 0.1 * np.arange(21)
    e = 1e-3 * np.sin(x)
    uniform = profile_from_samples(x, e)
    np.testing.assert_array_equal(uniform.elevation_m, e)
    assert uniform.dx_m == pytest.approx(0.1, rel=1e-12) and uniform.x0_m == -2.0
    # Non-uniform: median spacing 0.1; the grid stops at the last whole step.
    xs = np.array([0.0, 0.1, 0.2, 0.35, 0.45, 0.55, 0.62])
    es = 1e-3 * xs  # linear, so interpolation is exact
    grid = profile_from_samples(xs, es)
    assert grid.dx_m == pytest.approx(0.1) and grid.elevation_m.size == 7
    np.testing.assert_allclose(grid.elevation_m, 1e-3 * grid.x_m, rtol=0, atol=1e-16)


@pytest.mark.parametrize(
    ("x", "e", "message"),
    [
        ([0.0, 0.1], [0.0], "same length"),
        ([0.0], [0.0], "at least 2"),
        ([0.0, np.inf], [0.0, 0.0], r"x_m\[1\] must be finite"),
        ([0.0, 0.1], [0.0, np.nan], r"elevation_m\[1\] must be finite"),
        ([0.0, 0.1, 0.1], [0.0, 0.0, 0.0], r"x_m\[2\] = 0\.1 after x_m\[1\] = 0\.1"),
        ([0.0, 0.2, 0.1], [0.0, 0.0, 0.0], r"strictly increasing: x_m\[2\]"),
    ],
)
def test_profile_from_samples_rejects(x: list, e: list, message: str) -> None:
    with pytest.raises(ProfileError, match=message):
        profile_from_samples(x, e)


# --- CSV --------------------------------------------------------------------------------------


def test_csv_with_header_comments_and_separators() -> None:
    text = """# surveyed 2024-05-02, left wheel path
x_m, elevation_m

-0.2, 0.000   # start of approach
-0.1, 0.001
0.0,0.003
0.1 , 0.002
"""
    profile = parse_csv_profile(text)
    assert profile.x0_m == pytest.approx(-0.2) and profile.dx_m == pytest.approx(0.1)
    np.testing.assert_allclose(profile.elevation_m, [0.0, 1e-3, 3e-3, 2e-3])
    whitespace = parse_csv_profile("x elevation\n0.0\t0.001\n0.5   0.002\n1.0 0.0\n")
    np.testing.assert_allclose(whitespace.elevation_m, [1e-3, 2e-3, 0.0])
    semicolons = parse_csv_profile("x;z\n0;0,001\n0,5;-0,002\n1.0;0.0\n")
    np.testing.assert_allclose(semicolons.elevation_m, [1e-3, -2e-3, 0.0])
    assert semicolons.dx_m == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("x,e\n0,0\n0.1,nan\n", r"csv line 3: elevation must be a finite number"),
        ("0,0\ninf,0.001\n", r"csv line 2: x must be a finite number"),
        ("0,0\n0.1,0\n0.1,0.001\n", r"csv line 3: x must be strictly increasing \(0\.1 after 0\.1\)"),
        ("0,0\n# note\n0.2,0\n0.1,0.001\n", r"csv line 4: x must be strictly increasing \(0\.1 after 0\.2\)"),
        ("x,e\n0,0\n", r"at least 2 data points"),
        ("", r"no data rows"),
        ("# only a comment\n\n", r"no data rows"),
        ("x,e\n0,0\n0.1,abc\n", r"csv line 3: expected two numbers"),
        ("0,0\n0.1,0,5\n", r"csv line 2: expected 2 columns"),
        ("0,0\n0.1,12.5\n", r"csv line 2: elevation 12\.5 m is absurd"),
        ("x,e\nstill a header\n0,0\n", r"csv line 2"),
    ],
)
def test_csv_errors_name_the_line(text: str, message: str) -> None:
    with pytest.raises(ProfileError, match=message):
        parse_csv_profile(text)


# --- ERD --------------------------------------------------------------------------------------


def erd_text(
    rows: np.ndarray,
    *,
    interval: str = "0.0250",
    units: str = "mm",
    xunits: str = "m",
    counts: tuple[str, str] | None = None,
) -> str:
    """An ERD file laid out like a real LTPP export (see parse_erd_profile's docstring)."""
    rows = np.atleast_2d(rows)
    nchan, npts = counts if counts else (str(rows.shape[1]), str(rows.shape[0]))
    header = [
        "ERDFILEV2.00",
        f"{nchan:>7},{npts:>7},     -1,      1,      5,{interval:>13},     -1,",
        "TITLE   BFD test profile: left and right wheel paths",
        "UNITSNAM" + "".join(f"{units:<8}" for _ in range(rows.shape[1])),
        f"XUNITS  {xunits}",
        "DATE    02/May/2024",
        "",
        "END",
    ]
    data = [" ".join(f"{v:.10g}" for v in row) for row in rows]
    return "\n".join(header + data) + "\n"


@pytest.mark.parametrize(
    ("units", "xunits", "interval", "scale_m", "dx_m"),
    [
        ("mm", "m", "0.0250", 1e-3, 0.025),
        ("m", "m", "0.1000", 1.0, 0.1),
        ("in", "ft", "0.2500", 0.0254, 0.0762),
        ("inches", "feet", "0.5", 0.0254, 0.1524),
        ("MM", "M", "0.0250", 1e-3, 0.025),
    ],
)
def test_erd_round_trip_to_metres(
    units: str, xunits: str, interval: str, scale_m: float, dx_m: float
) -> None:
    rng = np.random.default_rng(6)
    left_right = rng.normal(0, 2.0, (40, 2)) * (1e-3 if units.lower() == "m" else 1.0)
    text = erd_text(left_right, interval=interval, units=units, xunits=xunits)
    profile = parse_erd_profile(text)
    assert profile.x0_m == 0.0
    assert profile.dx_m == pytest.approx(dx_m, rel=1e-12)
    # First channel only, converted to metres.
    # 10 significant digits in the file.
    np.testing.assert_allclose(profile.elevation_m, left_right[:, 0] * scale_m, rtol=1e-9)


def test_erd_single_channel_and_wrapped_records() -> None:
    # One value per line for one channel (as some exporters write it), and a record wrapped over
    # two lines for two channels: values are read as records of NCHAN in order.
    single = erd_text(np.array([[1.0], [2.0], [3.0]]))
    np.testing.assert_allclose(parse_erd_profile(single).elevation_m, [1e-3, 2e-3, 3e-3])
    wrapped = erd_text(np.array([[1.0, 9.0], [2.0, 9.0]])).replace("\n1 9\n", "\n1\n9\n")
    np.testing.assert_allclose(parse_erd_profile(wrapped).elevation_m, [1e-3, 2e-3])


GOOD_ROWS = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (erd_text(GOOD_ROWS).replace("END\n", ""), r"no END line"),
        (
            erd_text(GOOD_ROWS).replace("ERDFILEV2.00", "PROFILE v1"),
            r"erd line 1: expected the ERD identifier",
        ),
        (
            erd_text(GOOD_ROWS, counts=("two", "3")),
            r"erd line 2: field 1 \(channel count NCHAN\) must be a whole number",
        ),
        (erd_text(GOOD_ROWS, counts=("2", "3.5")), r"field 2 \(record count NPTS\) must be a whole number"),
        (erd_text(GOOD_ROWS, counts=("2", "0")), r"field 2 \(record count NPTS\) must be >= 1"),
        (
            erd_text(GOOD_ROWS, counts=("2", "4")),
            r"declares 2 channel\(s\) x 4 records = 8 values, but 6 follow END",
        ),
        (erd_text(GOOD_ROWS, interval="0.0"), r"field 6 \(sample interval\) must be > 0"),
        (erd_text(GOOD_ROWS, interval="abc"), r"field 6 \(sample interval\) must be a number"),
        (erd_text(GOOD_ROWS, units="furlong"), r"unknown UNITSNAM unit 'furlong'"),
        (erd_text(GOOD_ROWS, xunits="s"), r"unknown XUNITS unit 's'"),
        (erd_text(GOOD_ROWS).replace("XUNITS  m\n", ""), r"no XUNITS line"),
        (erd_text(GOOD_ROWS).replace("UNITSNAMmm      mm      \n", ""), r"no UNITSNAM line"),
        ("ERDFILEV2.00\n 1, 3, -1, 1, 5\nEND\n1\n2\n3\n", r"erd line 2: expected at least 6"),
        (erd_text(GOOD_ROWS).split("END")[0] + "END\n", r"but 0 follow END \(binary ERD data"),
        # Line 9 is the first record: 1 ERDFILEV2.00, 2 counts, 3-6 keywords, 7 blank, 8 END.
        (erd_text(GOOD_ROWS).replace("\n3 4\n", "\nx.y 4\n"), r"erd line 10: 'x\.y' is not a number"),
        (erd_text(GOOD_ROWS).replace("\n3 4\n", "\nnan 4\n"), r"erd line 10: values must be finite"),
        ("", r"erd: the file is empty"),
    ],
)
def test_erd_broken_files(text: str, message: str) -> None:
    with pytest.raises(ProfileError, match=message):
        parse_erd_profile(text)
