"""Profiles onto the method's knots: tyre-enveloping filter, resampling, uniform grids from samples.

Sign convention and knots as in :mod:`app.physics.profile`. Measured profiles arrive as
elevations at some spacing; the method needs them at 0.1 m knots (physics notes section 3), after
a moving average over 0.3 m for tyre enveloping (Sayers & Karamihas, UMTRI report 96-19, 1996; the
paper's ref. [26]): `prepare_profile`.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from app.physics.profile import (
    ProfileError,
    RoadProfile,
    check_sample_count,
    positive,
    require,
    uniform_count,
)
from app.physics.road import KNOT_SPACING_M


def moving_average_window(dx_m: float, base_m: float) -> int:
    """Moving-average window, samples: the odd number nearest ``base_m/dx_m`` (ties round up)."""
    q = positive(base_m, "base_m") / positive(dx_m, "dx_m")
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
    dx = positive(dx_m, "dx_m")
    if abs(dx - profile.dx_m) <= 1e-12 * profile.dx_m:
        return profile
    span = profile.end_m - profile.x0_m
    count = uniform_count(span, dx, "dx_m")
    require(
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
    require(x.ndim == 1, f"x_m must be 1-D, got shape {x.shape}")
    require(e.ndim == 1, f"elevation_m must be 1-D, got shape {e.shape}")
    require(
        x.size == e.size,
        f"x_m and elevation_m must have the same length, got {x.size} and {e.size}",
    )
    require(x.size >= 2, f"x_m must have at least 2 samples, got {x.size}")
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
    count = uniform_count(x[-1] - x[0], spacing, "x_m (uneven, resampled at its median spacing)")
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
