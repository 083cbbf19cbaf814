"""The road profile type, and the limits every profile input is held to (JSON, CSV and ERD alike).

Sign convention: elevation is positive UP, in metres; x is positive in the direction of travel, in
metres, with x = 0 at the start of the bridge deck (the approach has negative x). A profile is a
set of elevations ``r_k`` at the uniform knots ``x_k = x0 + k*dx``, read between the knots as the
piecewise-linear interpolant and outside them as flat (first / last value): the one road kernel of
:mod:`app.physics.road`.

The limits (one place for every format; `check_sample_count`, `check_extent`, `check_elevations`):
at most `MAX_PROFILE_SAMPLES` samples, the first within `MAX_PROFILE_OFFSET_M` of the deck, at most
`MAX_PROFILE_LENGTH_M` long, samples at most `MAX_PROFILE_SPACING_M` apart, and elevations within
+-`MAX_ABS_ELEVATION_M` of the datum.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from app.physics import road

FloatArray = npt.NDArray[np.float64]

MAX_PROFILE_SAMPLES = 1_000_000
"""Most samples an uploaded or sent profile may have, in any format (10 km every 10 mm)."""
# a profile is resampled to 0.1 m knots for a simulation: bounding its extent bounds that work
MAX_PROFILE_LENGTH_M = 10_000.0
"""Longest profile accepted, m."""
MAX_PROFILE_OFFSET_M = 10_000.0
"""Furthest from the deck (either way) a profile's first sample may lie, m."""
# a sample spacing above this would describe no road texture the truck responds to
MAX_PROFILE_SPACING_M = 10.0
"""Widest sample spacing accepted, m."""
# Elevations are relative to a datum near the road surface; beyond this they are absolute levels
# or the wrong unit.
MAX_ABS_ELEVATION_M = 1.0
"""Largest |elevation| accepted, m."""


class ProfileError(ValueError):
    """An invalid road profile or profile input; the message names the field and the fix."""


def require(ok: bool, message: str) -> None:
    """ProfileError(message) unless ``ok``."""
    if not ok:
        raise ProfileError(message)


def positive(value: float, name: str) -> float:
    """``value`` as a float, or ProfileError naming ``name`` unless it is a finite real > 0."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    require(ok and math.isfinite(value) and value > 0, f"{name} must be > 0, got {value!r}")
    return float(value)


def finite(value: float, name: str) -> float:
    """``value`` as a float, or ProfileError naming ``name`` unless it is a finite real."""
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
    require(ok and math.isfinite(value), f"{name} must be a finite number, got {value!r}")
    return float(value)


def check_elevations(elevation_m: npt.ArrayLike, where: Callable[[int], str]) -> None:
    """The elevation rule of every profile format (JSON, CSV, ERD): ``|elevation| <= 1 m``.

    ``where(i)`` names sample i in the message (a CSV or ERD line, a JSON index).  Larger values are
    absolute levels or the wrong unit.
    """
    e = np.asarray(elevation_m, dtype=np.float64)
    bad = np.flatnonzero(~(np.abs(e) <= MAX_ABS_ELEVATION_M))
    if bad.size:
        i = int(bad[0])
        raise ProfileError(
            f"{where(i)}: elevation {float(e[i])} m is absurd for a road profile "
            f"(|elevation| must be <= {MAX_ABS_ELEVATION_M:g} m): give metres relative to a "
            "datum near the road, not absolute levels or millimetres"
        )


def check_sample_count(n_samples: int, what: str) -> None:
    """ProfileError if a profile would have more than `MAX_PROFILE_SAMPLES` samples."""
    require(
        n_samples <= MAX_PROFILE_SAMPLES,
        f"{what}: {n_samples} samples; at most {MAX_PROFILE_SAMPLES} are accepted",
    )


def check_extent(x0_m: float, dx_m: float, n_samples: int) -> None:
    """ProfileError unless the profile starts within 10 km of the deck, is at most 10 km long and
    its samples are at most 10 m apart (every format: JSON, CSV and ERD call this)."""
    require(
        0 < dx_m <= MAX_PROFILE_SPACING_M,
        f"the samples are {dx_m:g} m apart; at most {MAX_PROFILE_SPACING_M:g} m is accepted",
    )
    require(
        abs(x0_m) <= MAX_PROFILE_OFFSET_M,
        f"x0_m must be within {MAX_PROFILE_OFFSET_M:g} m of the deck, got {x0_m:g}",
    )
    length = (n_samples - 1) * dx_m
    require(
        length <= MAX_PROFILE_LENGTH_M,
        f"the profile is {length:g} m long; at most {MAX_PROFILE_LENGTH_M:g} m is accepted",
    )


def uniform_count(span_m: float, dx_m: float, what: str) -> int:
    """Knots ``0, dx, ..`` up to ``span_m`` (to 1e-9 of a spacing), refused above
    `MAX_PROFILE_SAMPLES` before anything is allocated: a tiny spacing would otherwise ask for
    petabytes (and an overflowing ratio for an infinite count)."""
    steps = float(span_m) / float(dx_m) + 1e-9  # Python floats: an overflow is inf, not a warning
    require(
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
        object.__setattr__(self, "x0_m", finite(self.x0_m, "profile.x0_m"))
        object.__setattr__(self, "dx_m", positive(self.dx_m, "profile.dx_m"))
        try:
            elevation = np.array(self.elevation_m, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ProfileError(f"profile.elevation_m must be an array of numbers: {exc}") from None
        require(
            elevation.ndim == 1,
            f"profile.elevation_m must be 1-D, got shape {elevation.shape}",
        )
        require(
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

    def elevation_at(self, x_m: npt.ArrayLike) -> FloatArray:
        """Elevation of the piecewise-linear interpolant, flat outside the samples
        (`app.physics.road.elevation_at`).

        Parameters
        ----------
        x_m : array_like
            Positions, m (any shape).

        Returns
        -------
        ndarray
            Elevation, m, same shape as ``x_m``; the first (last) sample's value before (after) the
            profile. At a knot (to `app.physics.road.KNOT_TOL` of a spacing) it is that sample
            exactly.
        """
        try:
            return road.elevation_at(x_m, self.x0_m, self.dx_m, self.elevation_m)
        except ValueError as exc:
            raise ProfileError(str(exc)) from None

    def slope_at(self, x_m: npt.ArrayLike) -> FloatArray:
        """Slope d(elevation)/dx of the piecewise-linear interpolant, dimensionless
        (`app.physics.road.slope_at`).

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
        try:
            return road.slope_at(x_m, self.x0_m, self.dx_m, self.elevation_m)
        except ValueError as exc:
            raise ProfileError(str(exc)) from None
