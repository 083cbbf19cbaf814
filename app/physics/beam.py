"""Simply supported Euler-Bernoulli beam by modal superposition, eq. (6)-(9), and its static moments.

Deflection ``y_b`` is positive DOWNWARD; x runs from 0 (deck start) to ``span_m`` (deck end).
Mode shapes are ``phi_j(x) = sin(j pi x / L)``, j = 1..n, so the modal equation (7) is that of a
single-degree-of-freedom oscillator with modal mass ``mu L / 2``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


class BridgeError(ValueError):
    """An invalid bridge description; the message names the field."""


@dataclass(frozen=True)
class Bridge:
    """Beam parameters; give ``first_frequency_hz`` (eq. 9 gives EI from it) or ``flexural_rigidity_n_m2``."""

    span_m: float = 10.0
    mass_per_length_kg_m: float = 17125.0
    damping_ratio: float = 0.015
    n_modes: int = 6
    first_frequency_hz: float | None = 10.0
    flexural_rigidity_n_m2: float | None = None

    @classmethod
    def from_attributes(cls, source: object) -> Bridge:
        """The beam described by any object with these fields as attributes (a stored row, a
        validated request): the one list of a bridge's physical parameters is this class's."""
        return cls(**{f.name: getattr(source, f.name) for f in fields(cls)})

    def __post_init__(self) -> None:
        def check(ok: bool, message: str) -> None:
            if not ok:
                raise BridgeError(message)

        check(
            np.isfinite(self.span_m) and self.span_m > 0,
            f"bridge.span_m must be > 0, got {self.span_m}",
        )
        check(
            np.isfinite(self.mass_per_length_kg_m) and self.mass_per_length_kg_m > 0,
            f"bridge.mass_per_length_kg_m must be > 0, got {self.mass_per_length_kg_m}",
        )
        check(
            np.isfinite(self.damping_ratio) and 0 <= self.damping_ratio < 1,
            f"bridge.damping_ratio must be in [0, 1), got {self.damping_ratio}",
        )
        check(1 <= self.n_modes <= 5000, f"bridge.n_modes must be in 1..5000, got {self.n_modes}")
        given = (self.first_frequency_hz is not None) + (self.flexural_rigidity_n_m2 is not None)
        check(given == 1, "bridge: give exactly one of first_frequency_hz and flexural_rigidity_n_m2")
        for name in ("first_frequency_hz", "flexural_rigidity_n_m2"):
            value = getattr(self, name)
            check(
                value is None or (np.isfinite(value) and value > 0),
                f"bridge.{name} must be > 0, got {value}",
            )

    @property
    def omega1_rad_s(self) -> float:
        """First circular frequency, eq. (9): ``(pi/L)^2 sqrt(EI/mu)``."""
        if self.first_frequency_hz is not None:
            return 2.0 * np.pi * self.first_frequency_hz
        assert self.flexural_rigidity_n_m2 is not None
        return float(
            (np.pi / self.span_m) ** 2 * np.sqrt(self.flexural_rigidity_n_m2 / self.mass_per_length_kg_m)
        )

    @property
    def flexural_rigidity(self) -> float:
        """EI [N m^2], from eq. (9) when the first frequency is given."""
        return float(self.mass_per_length_kg_m * (self.omega1_rad_s * (self.span_m / np.pi) ** 2) ** 2)

    @property
    def deck_length_m(self) -> float:
        """The span: the deck from its start (x = 0) to its end."""
        return self.span_m

    @property
    def mode_numbers(self) -> np.ndarray:
        return np.arange(1, self.n_modes + 1)

    @property
    def omega_rad_s(self) -> np.ndarray:
        """Modal circular frequencies, eq. (8): ``omega_j = j^2 omega_1``."""
        return self.mode_numbers.astype(float) ** 2 * self.omega1_rad_s

    @property
    def modal_mass_kg(self) -> float:
        """``mu L / 2``: the modal mass for ``phi_j = sin(j pi x/L)`` (eq. 7 times it)."""
        return 0.5 * self.mass_per_length_kg_m * self.span_m

    def mode_shapes(self, x_m: np.ndarray) -> np.ndarray:
        """``phi_j(x)``, shape ``x.shape + (n_modes,)``; zero off the deck (the eps_i of eq. 8)."""
        x = np.asarray(x_m, dtype=float)[..., None]
        on = (x >= 0.0) & (x <= self.span_m)
        return np.where(on, np.sin(self.mode_numbers * np.pi * x / self.span_m), 0.0)

    def mode_slopes(self, x_m: np.ndarray) -> np.ndarray:
        """``d phi_j/dx`` [1/m], zero off the deck."""
        x = np.asarray(x_m, dtype=float)[..., None]
        on = (x >= 0.0) & (x <= self.span_m)
        k = self.mode_numbers * np.pi / self.span_m
        return np.where(on, k * np.cos(k * x), 0.0)

    def moment_coefficients(self, x_m: float) -> np.ndarray:
        """``mu (L/(j pi))^2 sin(j pi x/L)``: the weights of ``q'' + 2 zeta omega q'`` in eq. (12')."""
        j = self.mode_numbers
        return (
            self.mass_per_length_kg_m
            * (self.span_m / (j * np.pi)) ** 2
            * np.sin(j * np.pi * x_m / self.span_m)
        )


def influence_moment(span_m: float, x_m: float, load_x_m: np.ndarray) -> np.ndarray:
    """Static moment at ``x_m`` per unit load at ``load_x_m`` (eq. 11's G); zero off the deck."""
    a = np.asarray(load_x_m, dtype=float)
    g = np.where(x_m <= a, x_m * (span_m - a) / span_m, a * (span_m - x_m) / span_m)
    return np.where((a >= 0.0) & (a <= span_m), g, 0.0)


def static_midspan_moment_nm(
    span_m: float, loads_n: np.ndarray, offsets_m: np.ndarray, front_x_m: np.ndarray
) -> np.ndarray:
    """Midspan moment [N m] of static loads at ``front_x_m - offsets_m`` (one value per front position)."""
    x = np.asarray(front_x_m, dtype=float)[..., None] - np.asarray(offsets_m)
    return (influence_moment(span_m, 0.5 * span_m, x) * np.asarray(loads_n)).sum(axis=-1)


def max_static_midspan_moment_nm(span_m: float, loads_n: np.ndarray, offsets_m: np.ndarray) -> float:
    """M0 of eq. (13): the exact maximum over all vehicle positions of the static midspan moment.

    The moment is piecewise linear in the vehicle position, with kinks where a load passes x = 0,
    L/2 or L, so its maximum is at one of those positions: evaluate them all.
    """
    offsets = np.asarray(offsets_m, dtype=float)
    candidates = (np.array([0.0, 0.5 * span_m, span_m])[:, None] + offsets[None, :]).ravel()
    return float(static_midspan_moment_nm(span_m, loads_n, offsets, candidates).max())
