"""Road profiles: ISO 8608 synthesis, tyre-enveloping filter, resampling, unit ramps, file readers.

Sign convention: elevation is positive UP, in metres; x is positive in the direction of travel, in
metres, with x = 0 at the start of the bridge deck (the approach has negative x). A profile is a
set of elevations ``r_k`` at the uniform knots ``x_k = x0 + k*dx``, read between the knots as the
piecewise-linear interpolant and outside them as flat (first / last value).

The method (physics notes section 4; paper section 4, eq. (16)-(17)) writes the profile on 0.1 m
knots as a sum of unit ramps, each a fall of ``h_unit = 0.001 m`` over one knot spacing:

    r(x) = r_0 + sum_k s_k * ramp_k(x),    s_k = (r_k - r_{k+1}) / h_unit,

so ``s_k > 0`` where the road falls over segment k.

Random profiles follow the ISO 8608 / BS 7853 displacement PSD ``G_d(n) = G_d(n0) (n/n0)^-w`` with
n0 = 0.1 cycle/m (paper eq. (14)), then a moving average over 0.3 m for tyre enveloping (Sayers &
Karamihas, UMTRI report 96-19, 1996; the paper's ref. [26]).
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

H_UNIT_M = 1e-3
"""Unit ramp height (paper section 4: a fall of 0.001 m over 0.1 m)."""
KNOT_SPACING_M = 0.1
"""Knot spacing of the unit-ramp method."""
N0_CYCLES_M = 0.1
"""ISO 8608 reference spatial frequency, cycle/m."""
ISO8608_CLASSES_M3: dict[str, float] = {
    "A": 16e-6,
    "B": 64e-6,
    "C": 256e-6,
    "D": 1024e-6,
    "E": 4096e-6,
    "F": 16384e-6,
    "G": 65536e-6,
    "H": 262144e-6,
}
"""ISO 8608 class geometric means of ``G_d(n0)``, m^3. Treat as read-only."""

# Knot positions are computed as x0 + k*dx by callers; a point within this fraction of a spacing
# of a knot is that knot, so round-off does not flip a slope to one side of it.
_KNOT_TOL = 1e-9
# Largest synthesis record, samples (2**24 float64 = 128 MiB): bounds what one request can allocate.
_MAX_SYNTHESIS_SAMPLES = 2**24
# Elevations are relative to a datum near the road surface; beyond this they are absolute levels
# or the wrong unit.
_MAX_ABS_ELEVATION_M = 1.0
MAX_PROFILE_SAMPLES = 1_000_000
"""Most samples an uploaded or sent profile may have, in any format (10 km every 10 mm)."""

FloatArray = npt.NDArray[np.float64]


class ProfileError(ValueError):
    """An invalid road profile or profile input; the message names the field and the fix."""


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ProfileError(message)


def _positive(value: float, name: str) -> float:
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    _require(ok and math.isfinite(value) and value > 0, f"{name} must be > 0, got {value!r}")
    return float(value)


def _finite(value: float, name: str) -> float:
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    _require(ok and math.isfinite(value), f"{name} must be a finite number, got {value!r}")
    return float(value)


def check_elevations(elevation_m: npt.ArrayLike, where: Callable[[int], str]) -> None:
    """The elevation rule of every profile format (JSON, CSV, ERD): ``|elevation| <= 1 m``.

    ``where(i)`` names sample i in the message (a CSV or ERD line, a JSON index).  Larger values are
    absolute levels or the wrong unit.
    """
    e = np.asarray(elevation_m, dtype=np.float64)
    bad = np.flatnonzero(~(np.abs(e) <= _MAX_ABS_ELEVATION_M))
    if bad.size:
        i = int(bad[0])
        raise ProfileError(
            f"{where(i)}: elevation {float(e[i])} m is absurd for a road profile "
            f"(|elevation| must be <= {_MAX_ABS_ELEVATION_M:g} m): give metres relative to a "
            "datum near the road, not absolute levels or millimetres"
        )


def check_sample_count(n_samples: int, what: str) -> None:
    """ProfileError if a profile would have more than `MAX_PROFILE_SAMPLES` samples."""
    _require(
        n_samples <= MAX_PROFILE_SAMPLES,
        f"{what}: {n_samples} samples; at most {MAX_PROFILE_SAMPLES} are accepted",
    )


def _uniform_count(span_m: float, dx_m: float, what: str) -> int:
    """Knots ``0, dx, ..`` up to ``span_m`` (to 1e-9 of a spacing), refused above
    `MAX_PROFILE_SAMPLES` before anything is allocated: a tiny spacing would otherwise ask for
    petabytes (and an overflowing ratio for an infinite count)."""
    steps = float(span_m) / float(dx_m) + 1e-9  # Python floats: an overflow is inf, not a warning
    _require(
        steps < MAX_PROFILE_SAMPLES,
        f"{what}: {span_m:g} m at a spacing of {dx_m:g} m needs {steps:.3g} samples; at most "
        f"{MAX_PROFILE_SAMPLES} are accepted (a coarser spacing or a shorter profile)",
    )
    return math.floor(steps) + 1


@dataclass(frozen=True, eq=False)
class RoadProfile:
    """Elevations at uniformly spaced knots.

    Attributes
    ----------
    x0_m : float
        Position of the first sample, m (x = 0 at the start of the deck).
    dx_m : float
        Uniform spacing, m, > 0.
    elevation_m : ndarray, shape (K,)
        Elevation (positive up) at ``x0_m + k*dx_m``, m; K >= 2, finite. Any array-like is
        accepted; it is stored as a read-only float64 copy.

    Equality is identity (``eq=False``): elementwise array comparison has no single truth value.
    """

    x0_m: float
    dx_m: float
    elevation_m: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "x0_m", _finite(self.x0_m, "profile.x0_m"))
        object.__setattr__(self, "dx_m", _positive(self.dx_m, "profile.dx_m"))
        try:
            elevation = np.array(self.elevation_m, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ProfileError(f"profile.elevation_m must be an array of numbers: {exc}") from None
        _require(
            elevation.ndim == 1,
            f"profile.elevation_m must be 1-D, got shape {elevation.shape}",
        )
        _require(
            elevation.size >= 2,
            f"profile.elevation_m must have at least 2 samples, got {elevation.size}",
        )
        bad = np.flatnonzero(~np.isfinite(elevation))
        if bad.size:
            raise ProfileError(f"profile.elevation_m[{bad[0]}] must be finite, got {elevation[bad[0]]}")
        elevation.setflags(write=False)
        object.__setattr__(self, "elevation_m", elevation)

    @property
    def x_m(self) -> FloatArray:
        """Sample positions ``x0 + k*dx``, m."""
        return self.x0_m + self.dx_m * np.arange(self.elevation_m.size, dtype=np.float64)

    @property
    def end_m(self) -> float:
        """Position of the last sample, m."""
        return self.x0_m + self.dx_m * (self.elevation_m.size - 1)

    def _knot_coordinate(self, x_m: npt.ArrayLike) -> FloatArray:
        """``(x - x0)/dx``, snapped to the nearest integer within ``_KNOT_TOL``."""
        u = (np.asarray(x_m, dtype=np.float64) - self.x0_m) / self.dx_m
        _require(bool(np.all(np.isfinite(u))), "x_m must be finite positions in metres")
        nearest = np.rint(u)
        return np.where(np.abs(u - nearest) <= _KNOT_TOL, nearest, u)

    def elevation_at(self, x_m: npt.ArrayLike) -> FloatArray:
        """Elevation of the piecewise-linear interpolant, flat outside the samples.

        Parameters
        ----------
        x_m : array_like
            Positions, m (any shape).

        Returns
        -------
        ndarray
            Elevation, m, same shape as ``x_m``; the first (last) sample's value before (after) the
            profile. At a knot it is that sample exactly.
        """
        r = self.elevation_m
        u = np.clip(self._knot_coordinate(x_m), 0.0, r.size - 1.0)
        k = np.minimum(np.floor(u).astype(np.intp), r.size - 2)
        t = u - k
        # (1-t)*r_k + t*r_{k+1} returns r_{k+1} exactly at t = 1 (the last knot).
        return np.asarray((1.0 - t) * r[k] + t * r[k + 1])

    def slope_at(self, x_m: npt.ArrayLike) -> FloatArray:
        """Slope d(elevation)/dx of the piecewise-linear interpolant, dimensionless.

        Parameters
        ----------
        x_m : array_like
            Positions, m (any shape).

        Returns
        -------
        ndarray
            Slope, same shape as ``x_m``: the segment slope inside a segment, the mean of the two
            adjoining segment slopes at an interior knot, 0 outside the profile, and half the one
            segment's slope at an end knot (the mean with the flat extension).
        """
        r = self.elevation_m
        # Segment slopes padded with the flat extension's zero on each side: entry j+1 is segment j.
        padded = np.concatenate(([0.0], np.diff(r) / self.dx_m, [0.0]))
        # Clipped to one spacing beyond each end before the integer cast: further out is also flat.
        u = np.clip(self._knot_coordinate(x_m), -1.0, float(r.size))
        segment = np.clip(np.floor(u).astype(np.intp) + 1, 0, r.size)
        knot = np.clip(u, 0, r.size - 1).astype(np.intp)
        at_knot = (u == np.rint(u)) & (u >= 0) & (u <= r.size - 1)
        mean_at_knot = 0.5 * (padded[knot] + padded[knot + 1])
        return np.asarray(np.where(at_knot, mean_at_knot, padded[segment]))


def iso8608_psd_m3(n_cycles_m: npt.ArrayLike, gd_n0_m3: float, waviness: float = 2.0) -> FloatArray:
    """ISO 8608 displacement PSD ``G_d(n) = G_d(n0) (n/n0)^-w`` (paper eq. (14)).

    Parameters
    ----------
    n_cycles_m : array_like
        Spatial frequency, cycle/m, > 0.
    gd_n0_m3 : float
        ``G_d(n0)`` at n0 = 0.1 cycle/m, m^3 (= m^2 per cycle/m).
    waviness : float
        Exponent w (ISO 8608: 2).

    Returns
    -------
    ndarray
        One-sided PSD, m^3, same shape as ``n_cycles_m``.
    """
    gd = _positive(gd_n0_m3, "gd_n0_m3")
    w = _finite(waviness, "waviness")
    n = np.asarray(n_cycles_m, dtype=np.float64)
    _require(bool(np.all(n > 0)), "n_cycles_m must be > 0 (the PSD is singular at n = 0)")
    return np.asarray(gd * (n / N0_CYCLES_M) ** (-w))


def roughness_m3(roughness: str | float) -> float:
    """``G_d(n0)``, m^3, from an ISO 8608 class letter ("A".."H", any case) or a positive value."""
    if isinstance(roughness, str):
        key = roughness.strip().upper()
        _require(
            key in ISO8608_CLASSES_M3,
            f"roughness must be an ISO 8608 class A..H or a G_d(n0) in m^3, got {roughness!r}",
        )
        return ISO8608_CLASSES_M3[key]
    ok = isinstance(roughness, numbers.Real) and not isinstance(roughness, bool)
    _require(
        ok and math.isfinite(roughness) and roughness > 0,
        f"roughness must be an ISO 8608 class A..H or a G_d(n0) > 0 in m^3, got {roughness!r}",
    )
    return float(roughness)


def _next_5_smooth(n: int) -> int:
    """Smallest 2^a 3^b 5^c >= n."""
    best = 1 << max(0, (n - 1).bit_length())
    power5 = 1
    while power5 < best:
        power35 = power5
        while power35 < best:
            # Smallest power of two taking power35 to >= n.
            candidate = power35 << max(0, (-(-n // power35) - 1).bit_length())
            best = min(best, candidate)
            power35 *= 3
        power5 *= 5
    return best


def synthesize_profile(
    length_m: float,
    *,
    roughness: str | float,
    seed: int,
    waviness: float = 2.0,
    x0_m: float = 0.0,
    dx_m: float = KNOT_SPACING_M,
    n_min_cycles_m: float = 0.01,
    filter_base_m: float | None = 0.3,
    synthesis_dx_m: float = 0.02,
) -> RoadProfile:
    """Random ISO 8608 profile: cosines with random phases, tyre-enveloped, sampled at ``dx_m``.

    The record of N samples at ``synthesis_dx_m`` (N the smallest 5-smooth number covering the
    length) is periodic with length ``L = N*synthesis_dx_m``; its frequency grid is ``n_k = k/L``.
    Component k has amplitude ``A_k = sqrt(2 G_d(n_k) dn)`` (dn = 1/L) for
    ``n_min <= n_k <=`` the Nyquist frequency ``1/(2 synthesis_dx_m)``, zero otherwise, and a
    phase uniform on [0, 2 pi) drawn from ``np.random.default_rng(seed)``, one per grid frequency;
    for a given length and synthesis spacing the seed thus fixes the phases whatever the
    roughness, waviness, band or filter. The sum of cosines is evaluated at the samples by one
    inverse real FFT.

    Parameters
    ----------
    length_m : float
        Length to cover, m; the returned profile ends at or just past ``x0_m + length_m``.
    roughness : str or float
        ISO 8608 class "A".."H" or ``G_d(n0)`` in m^3 (see `roughness_m3`).
    seed : int
        Seed (>= 0) of the phase generator.
    waviness : float
        PSD exponent w.
    x0_m : float
        Position of the first sample, m.
    dx_m : float
        Spacing of the returned profile, m.
    n_min_cycles_m : float
        Lowest spatial frequency synthesised, cycle/m (longer waves are left out).
    filter_base_m : float or None
        Base length of the tyre-enveloping moving average, m; None for no filter.
    synthesis_dx_m : float
        Spacing at which the profile is synthesised and filtered, m.

    Returns
    -------
    RoadProfile
        Raw elevations (zero mean over the synthesis record, no offset removed).

    Notes
    -----
    Sampling at ``dx_m`` is point sampling: without the filter, content between ``1/(2 dx_m)``
    and ``1/(2 synthesis_dx_m)`` aliases into the band below (about +11 % at 2 cycle/m for
    0.02 -> 0.1 m, w = 2). The 0.3 m filter removes nearly all of it; for an unfiltered
    band-limited profile pass ``synthesis_dx_m=dx_m``.
    """
    gd = roughness_m3(roughness)
    w = _finite(waviness, "waviness")
    length = _positive(length_m, "length_m")
    x0 = _finite(x0_m, "x0_m")
    dx = _positive(dx_m, "dx_m")
    sdx = _positive(synthesis_dx_m, "synthesis_dx_m")
    n_min = _positive(n_min_cycles_m, "n_min_cycles_m")
    nyquist = 0.5 / sdx
    _require(
        n_min < nyquist,
        f"n_min_cycles_m must be below the synthesis Nyquist frequency {nyquist} cycle/m, got {n_min}",
    )
    if filter_base_m is not None:
        _positive(filter_base_m, "filter_base_m")
    _require(
        isinstance(seed, numbers.Integral) and not isinstance(seed, bool) and int(seed) >= 0,
        f"seed must be a non-negative integer, got {seed!r}",
    )

    n_out = math.ceil(length / dx - 1e-9) + 1
    n_syn = math.ceil((n_out - 1) * dx / sdx - 1e-9) + 1
    _require(
        n_syn <= _MAX_SYNTHESIS_SAMPLES,
        f"length_m / synthesis_dx_m needs {n_syn} samples, at most {_MAX_SYNTHESIS_SAMPLES}; "
        "shorten length_m or coarsen synthesis_dx_m",
    )
    # A 5-smooth record length keeps the FFT fast: a length with a large prime factor (1 000 001 =
    # 101 * 9901 for 20 km at 0.02 m) is ten times slower. The extra samples are not returned.
    n_syn = _next_5_smooth(max(n_syn, 2))

    dn = 1.0 / (n_syn * sdx)
    n_k = dn * np.arange(n_syn // 2 + 1, dtype=np.float64)
    phase = np.random.default_rng(int(seed)).uniform(0.0, 2.0 * np.pi, size=n_k.size)
    # The top bin of an even record is the Nyquist frequency itself, up to round-off.
    in_band = (n_k >= n_min) & (n_k <= nyquist * (1.0 + 1e-12))
    amplitude = np.zeros_like(n_k)
    amplitude[in_band] = np.sqrt(2.0 * iso8608_psd_m3(n_k[in_band], gd, w) * dn)
    # irfft(X)[j] = (1/N) sum_k X_k exp(2 pi i k j / N) with Hermitian symmetry, so a bin strictly
    # between 0 and Nyquist contributes (2/N)|X_k| cos(2 pi n_k x_j + phi_k):
    # X_k = (N/2) A_k exp(i phi_k).
    spectrum = 0.5 * n_syn * amplitude * np.exp(1j * phase)
    if n_syn % 2 == 0:
        # The Nyquist bin is real and counted once: A cos(pi j + phi) = A cos(phi) (-1)^j.
        spectrum[-1] = n_syn * amplitude[-1] * np.cos(phase[-1])
    elevation = np.fft.irfft(spectrum, n=n_syn)

    fine = RoadProfile(x0_m=x0, dx_m=sdx, elevation_m=elevation)
    if filter_base_m is not None:
        fine = moving_average(fine, filter_base_m)
    x_out = x0 + dx * np.arange(n_out, dtype=np.float64)
    return RoadProfile(x0_m=x0, dx_m=dx, elevation_m=fine.elevation_at(x_out))


def moving_average_window(dx_m: float, base_m: float) -> int:
    """Moving-average window, samples: the odd number nearest ``base_m/dx_m`` (ties round up)."""
    q = _positive(base_m, "base_m") / _positive(dx_m, "dx_m")
    # The 1e-9 makes a tie such as 0.3/0.025 = 11.999999999999998 round up like an exact 12.
    return 2 * max(0, math.floor((q - 1.0) / 2.0 + 0.5 + 1e-9)) + 1


def moving_average(profile: RoadProfile, base_m: float = 0.3) -> RoadProfile:
    """Centred moving average over ``base_m`` (tyre enveloping, Sayers & Karamihas 1996).

    Parameters
    ----------
    profile : RoadProfile
        Profile to filter.
    base_m : float
        Base length, m. The window is `moving_average_window` samples; at 1 the profile is returned
        unchanged.

    Returns
    -------
    RoadProfile
        Same x0, dx and length. Beyond the ends the profile is padded with its end values (the same
        flat extension `RoadProfile.elevation_at` uses), so the ends are averaged with copies of
        themselves.

    Notes
    -----
    The discrete transfer function of a W-sample window at spacing d is
    ``sin(pi n W d) / (W sin(pi n d))``, which tends to ``sinc(n * base)`` as d -> 0.
    """
    window = moving_average_window(profile.dx_m, base_m)
    if window == 1:
        return profile
    half = window // 2
    padded = np.pad(profile.elevation_m, half, mode="edge")
    # A direct convolution rather than differences of a cumulative sum: no round-off that grows with
    # the record length.
    averaged = np.convolve(padded, np.full(window, 1.0 / window), mode="valid")
    return RoadProfile(x0_m=profile.x0_m, dx_m=profile.dx_m, elevation_m=averaged)


def resample(profile: RoadProfile, dx_m: float = KNOT_SPACING_M) -> RoadProfile:
    """Linear interpolation onto ``x0 + k*dx_m``, k = 0..floor((end - x0)/dx_m + 1e-9).

    Parameters
    ----------
    profile : RoadProfile
        Profile to resample (not low-pass filtered here: see `prepare_profile`).
    dx_m : float
        New spacing, m.

    Returns
    -------
    RoadProfile
        Starting at the same x0; the last sample is at or up to one ``dx_m`` short of the old end.
        The same profile object when ``dx_m`` equals its spacing (to 1e-12 relative).
    """
    dx = _positive(dx_m, "dx_m")
    if abs(dx - profile.dx_m) <= 1e-12 * profile.dx_m:
        return profile
    span = profile.end_m - profile.x0_m
    count = _uniform_count(span, dx, "dx_m")
    _require(
        count >= 2,
        f"dx_m must be at most the profile length {span} m to leave 2 samples, got {dx}",
    )
    x_new = profile.x0_m + dx * np.arange(count, dtype=np.float64)
    return RoadProfile(x0_m=profile.x0_m, dx_m=dx, elevation_m=profile.elevation_at(x_new))


def profile_from_samples(x_m: npt.ArrayLike, elevation_m: npt.ArrayLike) -> RoadProfile:
    """Profile from (x, elevation) pairs, put on a uniform grid.

    Parameters
    ----------
    x_m : array_like, shape (K,)
        Positions, m, finite and strictly increasing.
    elevation_m : array_like, shape (K,)
        Elevations (positive up), m, finite; K >= 2.

    Returns
    -------
    RoadProfile
        The samples as they are if uniformly spaced (to 1e-9 relative), else linearly interpolated
        onto ``x_0 + k*d`` with d the median spacing, k = 0..floor((x_last - x_0)/d + 1e-9).
    """
    try:
        x = np.array(x_m, dtype=np.float64)
        e = np.array(elevation_m, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ProfileError(f"x_m and elevation_m must be arrays of numbers: {exc}") from None
    _require(x.ndim == 1, f"x_m must be 1-D, got shape {x.shape}")
    _require(e.ndim == 1, f"elevation_m must be 1-D, got shape {e.shape}")
    _require(
        x.size == e.size,
        f"x_m and elevation_m must have the same length, got {x.size} and {e.size}",
    )
    _require(x.size >= 2, f"x_m must have at least 2 samples, got {x.size}")
    check_sample_count(x.size, "x_m")
    for name, values in (("x_m", x), ("elevation_m", e)):
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            raise ProfileError(f"{name}[{bad[0]}] must be finite, got {values[bad[0]]}")
    step = np.diff(x)
    bad = np.flatnonzero(step <= 0)
    if bad.size:
        i = bad[0] + 1
        raise ProfileError(
            f"x_m must be strictly increasing: x_m[{i}] = {x[i]} after x_m[{i - 1}] = {x[i - 1]}"
        )
    spacing = float(np.median(step))
    if np.max(np.abs(step - spacing)) <= 1e-9 * spacing:
        # The end-to-end mean spacing is the better estimate of a uniform grid's dx.
        return RoadProfile(x0_m=x[0], dx_m=(x[-1] - x[0]) / (x.size - 1), elevation_m=e)
    count = _uniform_count(x[-1] - x[0], spacing, "x_m (uneven, resampled at its median spacing)")
    x_new = x[0] + spacing * np.arange(count, dtype=np.float64)
    return RoadProfile(x0_m=x[0], dx_m=spacing, elevation_m=np.interp(x_new, x, e))


def prepare_profile(
    profile: RoadProfile,
    *,
    dx_m: float = KNOT_SPACING_M,
    filter_base_m: float | None = 0.3,
) -> RoadProfile:
    """What the method needs: tyre-enveloping filter at the native spacing, then knots at ``dx_m``.

    Parameters
    ----------
    profile : RoadProfile
        Measured or synthetic profile.
    dx_m : float
        Knot spacing for the unit-ramp method, m.
    filter_base_m : float or None
        Moving-average base, m; None for no filter. A profile whose native spacing is not finer
        than the base is left unfiltered: its window (`moving_average_window`) is one sample.

    Returns
    -------
    RoadProfile
        Filtered and resampled with `resample`.
    """
    if filter_base_m is not None:
        profile = moving_average(profile, filter_base_m)
    return resample(profile, dx_m)


def with_pothole(profile: RoadProfile, x_m: float, length_m: float, depth_m: float) -> RoadProfile:
    """The profile with a pothole: a cosine-shaped dip ``depth_m`` deep over ``[x_m, x_m + length_m]``
    (on the samples; its bottom is reached exactly only when a sample falls at its middle).

    Parameters
    ----------
    profile : RoadProfile
    x_m, length_m : float
        Start and length of the pothole, m (length > 0).
    depth_m : float
        Depth, m (> 0 is a dip).
    """
    length = _positive(length_m, "length_m")
    _require(
        length >= 2 * profile.dx_m,
        f"length_m must be at least two sample spacings ({2 * profile.dx_m:g} m) for the dip to be "
        f"sampled, got {length_m}",
    )
    x = profile.x_m
    inside = (x >= x_m) & (x <= x_m + length)
    dip = np.where(inside, 0.5 * (1.0 - np.cos(2.0 * np.pi * (x - x_m) / length)), 0.0)
    return RoadProfile(profile.x0_m, profile.dx_m, profile.elevation_m - _finite(depth_m, "depth_m") * dip)


def with_step(profile: RoadProfile, x_m: float, height_m: float) -> RoadProfile:
    """The profile with a step of ``height_m`` (> 0 up) at ``x_m``, e.g. a deck joint: every sample at
    or after ``x_m`` is raised, so on the knots the step is a ramp over one spacing."""
    x = profile.x_m
    return RoadProfile(
        profile.x0_m, profile.dx_m, profile.elevation_m + _finite(height_m, "height_m") * (x >= x_m - 1e-9)
    )


def unit_ramp_coefficients(profile: RoadProfile | FloatArray, h_unit_m: float = H_UNIT_M) -> FloatArray:
    """Ramp scale factors ``s_k = (r_k - r_{k+1}) / h_unit``, k = 0..K-2 (paper eq. (16)-(17)).

    Parameters
    ----------
    profile : RoadProfile or ndarray
        Profile on the method's knots (see `prepare_profile`), or its elevations (a query's hot
        path skips building the profile).
    h_unit_m : float
        Unit ramp height, m.

    Returns
    -------
    ndarray, shape (K-1,)
        Dimensionless; ``s_k > 0`` where the road falls over segment k.
    """
    h = _positive(h_unit_m, "h_unit_m")
    r = profile.elevation_m if isinstance(profile, RoadProfile) else np.asarray(profile)
    return np.asarray((r[:-1] - r[1:]) / h)


def unit_ramp_elevation_m(
    x_m: npt.ArrayLike,
    knot_x_m: npt.ArrayLike,
    dx_m: float = KNOT_SPACING_M,
    h_unit_m: float = H_UNIT_M,
) -> FloatArray:
    """Elevation of the unit ramp at ``knot_x_m``, m.

    0 before the knot, a linear fall to ``-h_unit_m`` over ``[knot_x_m, knot_x_m + dx_m]``, and
    ``-h_unit_m`` after it. ``x_m`` and ``knot_x_m`` broadcast, so ``x[:, None]`` against
    ``knots[None, :]`` gives every ramp at every position.
    """
    dx = _positive(dx_m, "dx_m")
    h = _positive(h_unit_m, "h_unit_m")
    offset = np.asarray(x_m, dtype=np.float64) - np.asarray(knot_x_m, dtype=np.float64)
    fraction = np.clip(offset / dx, 0.0, 1.0)
    return np.asarray(-h * fraction)


def profile_from_ramps(
    x0_m: float,
    dx_m: float,
    r0_m: float,
    s: npt.ArrayLike,
    *,
    h_unit_m: float = H_UNIT_M,
) -> RoadProfile:
    """Inverse of `unit_ramp_coefficients`: ``r_k = r0 - h_unit * sum_{j<k} s_j``.

    Parameters
    ----------
    x0_m, dx_m : float
        First knot and knot spacing, m.
    r0_m : float
        Elevation at the first knot, m.
    s : array_like, shape (K-1,)
        Ramp scale factors, dimensionless.
    h_unit_m : float
        Unit ramp height, m.

    Returns
    -------
    RoadProfile
        K knots.
    """
    h = _positive(h_unit_m, "h_unit_m")
    r0 = _finite(r0_m, "r0_m")
    scale = np.asarray(s, dtype=np.float64)
    _require(scale.ndim == 1 and scale.size >= 1, f"s must be 1-D with >= 1 entry, got {scale.shape}")
    elevation = r0 - h * np.concatenate(([0.0], np.cumsum(scale)))
    return RoadProfile(x0_m=x0_m, dx_m=dx_m, elevation_m=elevation)


_NUMBER_SEPARATORS = re.compile(r"[,;\s]+")


def _to_floats(fields: list[str]) -> list[float] | None:
    """The fields as floats, or None if any is not a number."""
    try:
        return [float(f) for f in fields]
    except ValueError:
        return None


def _csv_fields(line: str) -> list[str]:
    if ";" in line:
        # Semicolon-separated files come from locales whose decimal mark is the comma.
        fields = [f.strip() for f in line.split(";")]
        return [f.replace(",", ".") if "." not in f else f for f in fields if f]
    return [f for f in _NUMBER_SEPARATORS.split(line.strip()) if f]


def parse_csv_profile(text: str) -> RoadProfile:
    """Read a two-column profile: x (m), elevation (m).

    Fields are separated by commas, semicolons (then a decimal comma is accepted) or whitespace.
    ``#`` starts a comment; empty lines are skipped; the first data line may be a header (any
    non-numeric line). Every value must be finite, x strictly increasing, |elevation| <= 1 m
    (`check_elevations`), and there may be at most `MAX_PROFILE_SAMPLES` rows.

    Returns
    -------
    RoadProfile
        Via `profile_from_samples` (resampled to the median spacing if the spacing varies).

    Raises
    ------
    ProfileError
        Naming the line number of the first bad line.
    """
    line_numbers: list[int] = []
    rows: list[list[float]] = []
    header_seen = False
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        values = _to_floats(_csv_fields(line))
        if values is None:
            if not rows and not header_seen:
                header_seen = True
                continue
            raise ProfileError(
                f"csv line {number}: expected two numbers 'x, elevation' in metres, got {line!r}"
            )
        if len(values) != 2:
            raise ProfileError(
                f"csv line {number}: expected 2 columns (x, elevation), got {len(values)}: {line!r}"
            )
        for name, value in zip(("x", "elevation"), values, strict=True):
            if not math.isfinite(value):
                raise ProfileError(f"csv line {number}: {name} must be a finite number, got {value}")
        _require(
            len(rows) < MAX_PROFILE_SAMPLES,
            f"csv line {number}: more than {MAX_PROFILE_SAMPLES} data rows; at most "
            f"{MAX_PROFILE_SAMPLES} samples are accepted",
        )
        line_numbers.append(number)
        rows.append(values)
    _require(len(rows) > 0, "csv: no data rows; expected lines 'x, elevation' in metres")
    _require(len(rows) >= 2, f"csv: at least 2 data points are needed, got {len(rows)}")
    data = np.array(rows, dtype=np.float64)
    check_elevations(data[:, 1], lambda i: f"csv line {line_numbers[i]}")
    bad = np.flatnonzero(np.diff(data[:, 0]) <= 0)
    if bad.size:
        i = bad[0] + 1
        raise ProfileError(
            f"csv line {line_numbers[i]}: x must be strictly increasing ({data[i, 0]} after {data[i - 1, 0]})"
        )
    return profile_from_samples(data[:, 0], data[:, 1])


# Length units of ERD UNITSNAM / XUNITS entries, metres per unit.
_ERD_UNITS_M = {
    "m": 1.0,
    "meter": 1.0,
    "meters": 1.0,
    "metre": 1.0,
    "metres": 1.0,
    "mm": 1e-3,
    "millimeter": 1e-3,
    "millimeters": 1e-3,
    "millimetre": 1e-3,
    "millimetres": 1e-3,
    "cm": 1e-2,
    "ft": 0.3048,
    "foot": 0.3048,
    "feet": 0.3048,
    "in": 0.0254,
    "inch": 0.0254,
    "inches": 0.0254,
}


def _erd_unit(value: str, keyword: str) -> float:
    tokens = value.split()
    _require(bool(tokens), f"erd: the {keyword} line is empty; give a length unit (m, mm, ft, in)")
    unit = tokens[0].lower()
    _require(
        unit in _ERD_UNITS_M,
        f"erd: unknown {keyword} unit {tokens[0]!r}; expected one of m, mm, cm, ft, in",
    )
    return _ERD_UNITS_M[unit]


def parse_erd_profile(text: str) -> RoadProfile:
    """Read a text ERD file (UMTRI ERD format, as written by RoadRuf and ProVAL); first channel.

    Layout, from the UMTRI ERD file specification (umtri.umich.edu, "The ERD File Specification",
    and Sayers & Karamihas, "ERD file format for storage and analysis of road profiles", the
    RoadRuf Reference Manual's Appendix A, c. 1997): a text header, then the data. The header's
    three required lines are (1) the identifier ``ERDFILEV2.00``, (2) a line of comma-separated
    numbers saying how the data are stored, and (3) a closing ``END``; optional lines between
    (2) and (3) begin with an 8-character keyword. Text data follow END in the same file; binary
    data live in a separate ``.bin`` file, which this reader does not take. A real LTPP profile
    header reads::

        ERDFILEV2.00
              3,   6295,     -1,      1,      5,       0.0250,     -1,
        TITLE   LTPP SPS Section 06B410SF: Run 1
        UNITSNAMmm      mm      mm
        XUNITS  m
        END

    On line 2, field 1 is the channel count NCHAN, field 2 the record count NPTS and field 6 the
    sample interval, in XUNITS (two independent public ERD readers take fields 2 and 6 so). The
    other fields describe the storage format and are not read here. UNITSNAM gives each channel's
    unit in 8-character columns. Each text record holds one value per channel.

    Returns
    -------
    RoadProfile
        Channel 1 in metres, ``x0_m = 0`` (ERD carries no position datum: shift it to the deck
        with ``RoadProfile(x0_m=..., dx_m=p.dx_m, elevation_m=p.elevation_m)``), ``dx_m`` the
        interval converted to metres.

    Raises
    ------
    ProfileError
        A missing identifier or END, a non-numeric or non-positive count or interval, more than
        `MAX_PROFILE_SAMPLES` records, a missing or unknown unit, a non-numeric datum or an
        elevation beyond +-1 m (with its line), or a value count that does not match NCHAN x NPTS.
    """
    lines = text.splitlines()
    _require(bool(lines) and bool(text.strip()), "erd: the file is empty")
    _require(
        lines[0].strip().upper().startswith("ERDFILE"),
        f"erd line 1: expected the ERD identifier 'ERDFILEV2.00', got {lines[0].strip()[:40]!r}",
    )
    _require(len(lines) >= 2, "erd: line 2 (the NCHAN, NPTS, ..., interval line) is missing")
    fields = [f for f in re.split(r"[,\s]+", lines[1].strip()) if f]
    _require(
        len(fields) >= 6,
        "erd line 2: expected at least 6 comma-separated numbers (NCHAN, NPTS, ..., interval), "
        f"got {len(fields)}: {lines[1].strip()!r}",
    )

    def count(index: int, name: str) -> int:
        try:
            value = int(fields[index])
        except ValueError:
            raise ProfileError(
                f"erd line 2: field {index + 1} ({name}) must be a whole number, got {fields[index]!r}"
            ) from None
        _require(value >= 1, f"erd line 2: field {index + 1} ({name}) must be >= 1, got {value}")
        return value

    n_channels = count(0, "channel count NCHAN")
    n_records = count(1, "record count NPTS")
    check_sample_count(n_records, "erd line 2: field 2 (record count NPTS)")
    try:
        interval = float(fields[5])
    except ValueError:
        raise ProfileError(
            f"erd line 2: field 6 (sample interval) must be a number, got {fields[5]!r}"
        ) from None
    _require(
        math.isfinite(interval) and interval > 0,
        f"erd line 2: field 6 (sample interval) must be > 0, got {fields[5]}",
    )

    end = next((i for i in range(2, len(lines)) if lines[i].strip().upper() == "END"), None)
    _require(end is not None, "erd: the header has no END line; the data must follow a line 'END'")
    assert end is not None
    keywords: dict[str, str] = {}
    for line in lines[2:end]:
        for keyword in ("UNITSNAM", "XUNITS"):
            if line.upper().startswith(keyword):
                keywords.setdefault(keyword, line[len(keyword) :])
    for keyword, meaning in (("UNITSNAM", "elevations"), ("XUNITS", "the sample interval")):
        _require(
            keyword in keywords,
            f"erd: the header has no {keyword} line, so the unit of {meaning} is unknown; "
            f"add e.g. '{keyword:<8}m'",
        )
    elevation_unit_m = _erd_unit(keywords["UNITSNAM"], "UNITSNAM")
    x_unit_m = _erd_unit(keywords["XUNITS"], "XUNITS")

    tokens: list[str] = []
    token_lines: list[int] = []
    for number, line in enumerate(lines[end + 1 :], start=end + 2):
        found = [f for f in re.split(r"[,\s]+", line.strip()) if f]
        tokens.extend(found)
        token_lines.extend([number] * len(found))
    expected = n_channels * n_records
    if len(tokens) != expected:
        hint = "" if tokens else " (binary ERD data in a .bin file is not supported: export text)"
        raise ProfileError(
            f"erd: line 2 declares {n_channels} channel(s) x {n_records} records = "
            f"{expected} values, but {len(tokens)} follow END{hint}"
        )
    try:
        values = np.array(tokens, dtype=np.float64)
    except ValueError:
        bad = next(i for i, token in enumerate(tokens) if _to_floats([token]) is None)
        raise ProfileError(f"erd line {token_lines[bad]}: {tokens[bad]!r} is not a number") from None
    bad_values = np.flatnonzero(~np.isfinite(values))
    if bad_values.size:
        i = bad_values[0]
        raise ProfileError(f"erd line {token_lines[i]}: values must be finite, got {tokens[i]!r}")
    elevation = values.reshape(n_records, n_channels)[:, 0] * elevation_unit_m
    check_elevations(elevation, lambda i: f"erd line {token_lines[i * n_channels]}")
    return RoadProfile(x0_m=0.0, dx_m=interval * x_unit_m, elevation_m=elevation)
