"""Synthetic roads: ISO 8608 random profiles, and potholes and steps added to a profile.

Sign convention and knots as in :mod:`app.physics.profile` (elevation positive UP, x along the
direction of travel, x = 0 at the start of the deck).

Random profiles follow the ISO 8608 / BS 7853 displacement PSD ``G_d(n) = G_d(n0) (n/n0)^-w`` with
n0 = 0.1 cycle/m (paper eq. (14)), then a moving average over 0.3 m for tyre enveloping (Sayers &
Karamihas, UMTRI report 96-19, 1996; the paper's ref. [26]; see :mod:`app.physics.resample`).
"""

from __future__ import annotations

import math
import numbers

import numpy as np
import numpy.typing as npt

from app.physics.profile import FloatArray, RoadProfile, finite, positive, require
from app.physics.resample import moving_average
from app.physics.road import KNOT_SPACING_M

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

# Largest synthesis record, samples (2**24 float64 = 128 MiB): bounds what one request can allocate.
_MAX_SYNTHESIS_SAMPLES = 2**24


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
    gd = positive(gd_n0_m3, "gd_n0_m3")
    w = finite(waviness, "waviness")
    n = np.asarray(n_cycles_m, dtype=np.float64)
    require(bool(np.all(n > 0)), "n_cycles_m must be > 0 (the PSD is singular at n = 0)")
    return np.asarray(gd * (n / N0_CYCLES_M) ** (-w))


def roughness_m3(roughness: str | float) -> float:
    """``G_d(n0)``, m^3, from an ISO 8608 class letter ("A".."H", any case) or a positive value."""
    if isinstance(roughness, str):
        key = roughness.strip().upper()
        require(
            key in ISO8608_CLASSES_M3,
            f"roughness must be an ISO 8608 class A..H or a G_d(n0) in m^3, got {roughness!r}",
        )
        return ISO8608_CLASSES_M3[key]
    ok = isinstance(roughness, numbers.Real) and not isinstance(roughness, bool)
    require(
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
    w = finite(waviness, "waviness")
    length = positive(length_m, "length_m")
    x0 = finite(x0_m, "x0_m")
    dx = positive(dx_m, "dx_m")
    sdx = positive(synthesis_dx_m, "synthesis_dx_m")
    n_min = positive(n_min_cycles_m, "n_min_cycles_m")
    nyquist = 0.5 / sdx
    require(
        n_min < nyquist,
        f"n_min_cycles_m must be below the synthesis Nyquist frequency {nyquist} cycle/m, got {n_min}",
    )
    if filter_base_m is not None:
        positive(filter_base_m, "filter_base_m")
    require(
        isinstance(seed, numbers.Integral) and not isinstance(seed, bool) and int(seed) >= 0,
        f"seed must be a non-negative integer, got {seed!r}",
    )

    n_out = math.ceil(length / dx - 1e-9) + 1
    n_syn = math.ceil((n_out - 1) * dx / sdx - 1e-9) + 1
    require(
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
    length = positive(length_m, "length_m")
    require(
        length >= 2 * profile.dx_m,
        f"length_m must be at least two sample spacings ({2 * profile.dx_m:g} m) for the dip to be "
        f"sampled, got {length_m}",
    )
    x = profile.x_m
    inside = (x >= x_m) & (x <= x_m + length)
    dip = np.where(inside, 0.5 * (1.0 - np.cos(2.0 * np.pi * (x - x_m) / length)), 0.0)
    return RoadProfile(profile.x0_m, profile.dx_m, profile.elevation_m - finite(depth_m, "depth_m") * dip)


def with_step(profile: RoadProfile, x_m: float, height_m: float) -> RoadProfile:
    """The profile with a step of ``height_m`` (> 0 up) at ``x_m``, e.g. a deck joint: every sample at
    or after ``x_m`` is raised, so on the knots the step is a ramp over one spacing."""
    x = profile.x_m
    return RoadProfile(
        profile.x0_m, profile.dx_m, profile.elevation_m + finite(height_m, "height_m") * (x >= x_m - 1e-9)
    )
