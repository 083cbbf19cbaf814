"""A bridge as built: continuous spans on pins, fixed ends or elastic bearings.

The deck runs from x = 0 at the first support to x = sum(spans_m) at the last; support i sits at
the running sum of the first i spans.  Deflection is positive DOWNWARD, rotation is ``dw/dx``.

A support is a pair of stiffnesses, vertical [N/m] and rotational [N m/rad]; ``inf`` holds that
degree of freedom rigidly (``PIN = (inf, 0)``, ``FIXED = (inf, inf)``), a finite value is a spring
(an elastic bearing), zero leaves it free.

A structure is refused when it is a mechanism: its stiffness after the constraints would be
singular.  With every span's EI > 0 the only zero-energy motions of the beam itself are the rigid
ones, ``w = a + b x`` (Hermite elements reproduce them exactly, and continuity of w and w' makes a
piecewise-linear motion linear), so the constrained stiffness is singular exactly when some rigid
motion is left free by the rigid supports and costs no spring energy.  That is a 2 x 2 question,
answered here without a mesh: the rigid motions the rigid supports allow (a null space), then the
smallest eigenvalue of the springs' energy on them against the beam's own stiffness scale.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.linalg import null_space

from app.physics.beam import BridgeError
from app.physics.mesh import elements_per_span, free_dof_count

MAX_SPANS = 6
# A rigid motion the springs resist with less than this fraction of min(EI) / L_deck^3 is refused
# as (nearly) a mechanism: its frequency drowns in the round-off of the beam's own stiffness, whose
# rigid-body null space is only exact to eps EI / h^3.  Measured on a 20 m span on two bearings of
# r EI / L^3 (89 elements), against the exact frequency equation: bounce mode off by 7e-10 at
# r = 1, 1.6e-5 at r = 1e-3, 7e-4 at r = 1e-6, 9 % at r = 1e-8; the error grows about as the
# cube of the element count, so at 1e-2 and the mesh's cap (240 elements) it stays near 3e-5.
# Real bearings are r = 10 .. 1e4.
RIGID_MOTION_RELATIVE_STIFFNESS = 1e-2


@dataclass(frozen=True)
class Support:
    """A support's stiffnesses, vertical [N/m] and rotational [N m/rad]; ``inf`` is rigid."""

    vertical_n_m: float
    rotational_nm_per_rad: float

    @property
    def kind(self) -> Literal["pin", "fixed", "bearing"]:
        if math.isinf(self.vertical_n_m) and self.rotational_nm_per_rad == 0.0:
            return "pin"
        if math.isinf(self.vertical_n_m) and math.isinf(self.rotational_nm_per_rad):
            return "fixed"
        return "bearing"


PIN = Support(math.inf, 0.0)
FIXED = Support(math.inf, math.inf)
SupportLike = Literal["pin", "fixed"] | Support


def as_support(value: SupportLike, field: str) -> Support:
    """``"pin"``, ``"fixed"`` or a :class:`Support` as a :class:`Support`; ``field`` names it in errors."""
    if isinstance(value, Support):
        return value
    if value == "pin":
        return PIN
    if value == "fixed":
        return FIXED
    raise BridgeError(f'{field} must be "pin", "fixed" or an elastic bearing, got {value!r}')


@dataclass(frozen=True)
class Structure:
    """Spans [m], supports (one per span end), per-span EI [N m^2] and mass [kg/m], modal damping
    ratio and number of modes.  :meth:`build` takes single values for EI and mass and support names."""

    spans_m: tuple[float, ...]
    supports: tuple[Support, ...]
    flexural_rigidity_n_m2: tuple[float, ...]
    mass_per_length_kg_m: tuple[float, ...]
    damping_ratio: float = 0.015
    n_modes: int = 6

    @classmethod
    def build(
        cls,
        *,
        spans_m: Sequence[float],
        supports: Sequence[SupportLike],
        flexural_rigidity_n_m2: float | Sequence[float],
        mass_per_length_kg_m: float | Sequence[float],
        damping_ratio: float = 0.015,
        n_modes: int = 6,
    ) -> Structure:
        """The structure with support names resolved and a single EI or mass given to every span."""
        spans = tuple(_number(v, f"bridge.spans_m[{i}]") for i, v in enumerate(spans_m))
        return cls(
            spans_m=spans,
            supports=tuple(as_support(s, f"bridge.supports[{i}]") for i, s in enumerate(supports)),
            flexural_rigidity_n_m2=_per_span(
                flexural_rigidity_n_m2, len(spans), "bridge.flexural_rigidity_n_m2"
            ),
            mass_per_length_kg_m=_per_span(mass_per_length_kg_m, len(spans), "bridge.mass_per_length_kg_m"),
            damping_ratio=damping_ratio,
            n_modes=n_modes,
        )

    def __post_init__(self) -> None:
        n_spans = len(self.spans_m)
        _check(1 <= n_spans <= MAX_SPANS, f"bridge.spans_m must have 1 to {MAX_SPANS} spans, got {n_spans}")
        for name in ("spans_m", "flexural_rigidity_n_m2", "mass_per_length_kg_m"):
            values = getattr(self, name)
            _check(
                isinstance(values, tuple),
                f"bridge.{name} must be a tuple (Structure.build takes any sequence)",
            )
            _check(
                len(values) == n_spans,
                f"bridge.{name} must have one value per span ({n_spans}), got {len(values)}",
            )
            for i, value in enumerate(values):
                _check(
                    (v := _real(value)) is not None and math.isfinite(v) and v > 0,
                    f"bridge.{name}[{i}] must be > 0, got {value!r}",
                )
        _check(
            isinstance(self.supports, tuple),
            "bridge.supports must be a tuple (Structure.build takes any sequence)",
        )
        _check(
            len(self.supports) == n_spans + 1,
            f"bridge.supports must have one support per span end, len(spans_m) + 1 = {n_spans + 1}, "
            f"got {len(self.supports)}",
        )
        for i, support in enumerate(self.supports):
            _check(isinstance(support, Support), f"bridge.supports[{i}] must be a Support, got {support!r}")
            for name in ("vertical_n_m", "rotational_nm_per_rad"):
                value = getattr(support, name)
                _check(
                    (v := _real(value)) is not None and v >= 0,  # NaN fails too
                    f"bridge.supports[{i}].{name} must be >= 0 (inf for rigid), got {value!r}",
                )
        _check(
            (v := _real(self.damping_ratio)) is not None and 0 <= v < 1,
            f"bridge.damping_ratio must be in [0, 1), got {self.damping_ratio!r}",
        )
        _check(
            isinstance(self.n_modes, numbers.Integral)
            and not isinstance(self.n_modes, bool)
            and self.n_modes >= 1,
            f"bridge.n_modes must be an integer >= 1, got {self.n_modes!r}",
        )
        self._check_not_a_mechanism()
        free = free_dof_count(sum(self.elements_per_span), self.constrained_dof_count)
        _check(
            self.n_modes <= free,
            f"bridge.n_modes must be <= {free} (the free degrees of freedom of the mesh), got {self.n_modes}",
        )

    @property
    def deck_length_m(self) -> float:
        return float(sum(self.spans_m))

    @property
    def support_x_m(self) -> np.ndarray:
        """Support positions [m] from the deck start, (len(spans_m) + 1,)."""
        return np.concatenate([[0.0], np.cumsum(self.spans_m)])

    @property
    def elements_per_span(self) -> tuple[int, ...]:
        """The mesh rule of :mod:`app.physics.mesh` for this structure."""
        return elements_per_span(
            self.spans_m, self.flexural_rigidity_n_m2, self.mass_per_length_kg_m, self.n_modes
        )

    @property
    def constrained_dof_count(self) -> int:
        return sum(math.isinf(s.vertical_n_m) + math.isinf(s.rotational_nm_per_rad) for s in self.supports)

    def _check_not_a_mechanism(self) -> None:
        """Refuse a structure that could move as a rigid body (module docstring).

        Rigid motion ``w = a + b s`` with ``s = x / L_deck`` (a, b both in metres): a rigid vertical
        support at s_i requires ``a + b s_i = 0``, a rigid rotational one ``b = 0``; a spring of
        stiffness k adds ``k (a + b s_i)^2`` or ``k_r (b / L_deck)^2`` to the energy.
        """
        length = self.deck_length_m
        s = self.support_x_m / length
        rigid_rows: list[list[float]] = []
        energy = np.zeros((2, 2))
        for s_i, support in zip(s, self.supports, strict=True):
            vertical, rotation = np.array([1.0, s_i]), np.array([0.0, 1.0])
            if math.isinf(support.vertical_n_m):
                rigid_rows.append(list(vertical))
            else:
                energy += support.vertical_n_m * np.outer(vertical, vertical)
            if math.isinf(support.rotational_nm_per_rad):
                rigid_rows.append(list(rotation))
            else:
                energy += support.rotational_nm_per_rad / length**2 * np.outer(rotation, rotation)
        allowed = null_space(np.array(rigid_rows)) if rigid_rows else np.eye(2)  # (2, d)
        if allowed.shape[1] == 0:
            return
        values, vectors = np.linalg.eigh(allowed.T @ energy @ allowed)
        beam_scale_n_m = min(self.flexural_rigidity_n_m2) / length**3
        if values[0] > RIGID_MOTION_RELATIVE_STIFFNESS * beam_scale_n_m:
            return
        a, b = allowed @ vectors[:, 0]
        if abs(b) < 1e-9 * abs(a):
            motion = "move up and down as a rigid body"
        else:
            motion = f"rotate as a rigid body about x = {-a / b * length + 0.0:.6g} m"  # + 0.0: no "-0"
        if values[0] <= 1e-12 * beam_scale_n_m:  # zero, up to the round-off of the null space
            raise BridgeError(
                f"bridge.supports: the structure is a mechanism: the deck could {motion} "
                "(give the supports enough vertical or rotational stiffness to hold it)"
            )
        raise BridgeError(
            f"bridge.supports: the structure is nearly a mechanism: the deck could {motion} against "
            f"only {values[0]:.3g} N/m of bearing stiffness, less than {RIGID_MOTION_RELATIVE_STIFFNESS:g} "
            f"min(EI) / L^3 = {RIGID_MOTION_RELATIVE_STIFFNESS * beam_scale_n_m:.3g} N/m, below which "
            "its frequency is lost in round-off"
        )


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise BridgeError(message)


def _real(value: object) -> float | None:
    """``value`` as a float if it is a real number (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    return float(value)


def _number(value: object, field: str) -> float:
    number = _real(value)
    if number is None:
        raise BridgeError(f"{field} must be a number, got {value!r}")
    return number


def _per_span(value: float | Sequence[float], n_spans: int, field: str) -> tuple[float, ...]:
    number = _real(value)
    if number is not None:
        return (number,) * n_spans
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        raise BridgeError(f"{field} must be a number or one number per span, got {value!r}")
    return tuple(_number(v, f"{field}[{i}]") for i, v in enumerate(value))
