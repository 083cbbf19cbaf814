"""The load effects a crossing reports: their static influence lines, their mode-acceleration
weights and their static extremes over every position of a vehicle's static loads.

Signs are those of :mod:`app.physics.influence` (loads and deflection positive DOWNWARD): a
moment is sagging positive (hogging over a support negative), a shear the upward force on the
part left of the section, a deflection downward positive.

Every effect is computed in the mode-acceleration form of eq. (12'),

    E(t) = sum_i F_i(t) E(x_i(t)) - sum_j c_j (q_j'' + 2 zeta omega_j q_j')

with ``E(a)`` the effect per unit load at ``a`` (its influence line) and ``c_j`` the effect of
mode j's inertia load (``modal_coefficients``).  For a deflection that is the modal sum
``sum_j phi_j(x) q_j`` plus the static deflection of the modes left out, so it too is exact at a
crawl whatever the number of modes.

Two sources of the same data, one shape (`LoadEffects`): a simply supported `Bridge` in closed
form (eq. 11's line and its x-derivative, the textbook deflection line, and ``c_j`` from the
sines), and a bridge as built through its finite-element model (:mod:`app.physics.influence`).
For one pinned span they agree to the FE model's accuracy (tests/test_fe_crossing.py).

Static extremes.  Each line is a cubic in the load position between its breaks (the supports,
and its section, where a moment line kinks and a shear line jumps), so the static effect of a
vehicle, ``S(p) = sum_i P_i E(p - o_i)``, is a cubic in the front position p between the points
``p = break + o_i``.  `static_extremes` fits that cubic on each piece from four evaluations, takes
its stationary points, and compares them with the effect evaluated at every break (and, for a
shear, the one-sided limits there): the exact extreme to round-off, with no position grid.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from app.physics.beam import Bridge, BridgeError, influence_moment
from app.physics.fe_beam import ModalBeam
from app.physics.influence import (
    SUPPORT_SNAP_RELATIVE,
    Effect,
    check_effects,
    default_effects,
    influence_model,
    modal_coefficients,
)
from app.physics.structure import Structure

# An effect whose line is below this fraction of its scale everywhere (a moment at a pinned end,
# a deflection over a rigid support) is zero under any load: its DAF would be 0/0.
ZERO_LINE_RELATIVE = 1e-9
# Evaluation points of each piece's cubic, on [0, 1]: Chebyshev points of the first kind, so the
# 4 x 4 fit is well conditioned (its condition number is ~20).
_FIT_POINTS = 0.5 - 0.5 * np.cos((2 * np.arange(4) + 1) * np.pi / 8)
# A piece whose fitted curvature terms are below this fraction of its values is linear (a simply
# supported span's moment and shear lines): its stationary "points" are round-off, not extremes.
_LINEAR_RELATIVE = 1e-9


@dataclass(frozen=True, eq=False)
class LoadEffects:
    """Effects of one bridge: ``lines(a)`` gives each per unit downward load at ``a`` [m], shape
    ``a.shape + (n_effects,)``, zero off the deck; ``coefficients`` (n_effects, n_modes) are the
    weights ``c_j`` of ``q_j'' + 2 zeta omega_j q_j'`` (module docstring); ``breaks_m`` are the
    positions where a line may lose smoothness (the supports and every effect's section)."""

    effects: tuple[Effect, ...]
    lines: Callable[[np.ndarray], np.ndarray]
    coefficients: np.ndarray
    breaks_m: np.ndarray
    deck_length_m: float

    @property
    def n_effects(self) -> int:
        return len(self.effects)

    @property
    def jumps(self) -> np.ndarray:
        """(n_effects,) True for an effect whose line jumps at its section (a shear)."""
        return np.array([e.kind == "shear" for e in self.effects])

    def first_moment(self) -> int | None:
        """Index of the first moment effect (the one whose static extreme is M0), or None."""
        return next((k for k, e in enumerate(self.effects) if e.kind == "moment"), None)


def load_effects(deck: Bridge | ModalBeam, effects: Sequence[Effect] | None = None) -> LoadEffects:
    """The effects of ``deck`` (default: `default_effects`), in closed form for a `Bridge`."""
    if isinstance(deck, Bridge):
        return bridge_effects(deck, effects)
    return structure_effects(deck.structure, effects)


def structure_effects(structure: Structure, effects: Sequence[Effect] | None = None) -> LoadEffects:
    """A bridge as built's effects through its finite-element model (:mod:`app.physics.influence`)."""
    chosen = default_effects(structure) if effects is None else tuple(effects)
    model = influence_model(structure, chosen)  # checks kinds and sections
    breaks = np.unique(np.concatenate([structure.support_x_m, model.section_x_m]))
    out = LoadEffects(
        chosen,
        model.lines,
        modal_coefficients(structure, chosen),
        breaks,
        structure.deck_length_m,
    )
    _refuse_zero_lines(out, min(structure.flexural_rigidity_n_m2))
    return out


def bridge_effects(bridge: Bridge, effects: Sequence[Effect] | None = None) -> LoadEffects:
    """A simply supported span's effects in closed form (default: its midspan moment, eq. 13's)."""
    span = bridge.span_m
    chosen = (Effect("moment", 0.5 * span),) if effects is None else tuple(effects)
    check_effects(bridge, chosen)
    x = np.array([_snap_to_ends(span, e.x_m) for e in chosen])
    ei = bridge.flexural_rigidity
    j = bridge.mode_numbers
    rows = []
    for effect, xe in zip(chosen, x, strict=True):
        if effect.kind == "moment":
            rows.append(bridge.moment_coefficients(float(xe)))
        elif effect.kind == "shear":  # d/dx of the moment's: the shear line is the moment line's slope
            rows.append(bridge.mass_per_length_kg_m * (span / (j * np.pi)) * np.cos(j * np.pi * xe / span))
        else:  # the deflection of mode j's inertia load m phi_j is phi_j / omega_j^2
            rows.append(np.sin(j * np.pi * xe / span) / bridge.omega_rad_s**2)
    kinds = tuple(e.kind for e in chosen)

    def lines(load_x_m: np.ndarray) -> np.ndarray:
        return _simple_span_lines(span, ei, kinds, x, load_x_m)

    coefficients = np.array(rows).reshape(len(chosen), bridge.n_modes)
    coefficients.flags.writeable = False
    breaks = np.unique(np.concatenate([[0.0, span], x]))
    out = LoadEffects(chosen, lines, coefficients, breaks, span)
    _refuse_zero_lines(out, ei)
    return out


def _snap_to_ends(span_m: float, x_m: float) -> float:
    for end in (0.0, span_m):
        if abs(x_m - end) <= SUPPORT_SNAP_RELATIVE * span_m:
            return end
    return float(x_m)


def _simple_span_lines(
    span_m: float, ei_n_m2: float, kinds: tuple[str, ...], section_x_m: np.ndarray, load_x_m: np.ndarray
) -> np.ndarray:
    """Influence lines of a simply supported span (app.physics.influence's conventions): eq. 11's
    moment, its x-derivative the shear (section at x + 0, at x - 0 at the deck's end; a load at
    the section counts as left of it, except at the deck's end), the textbook deflection line."""
    a = np.asarray(load_x_m, dtype=float)
    on = (a >= 0.0) & (a <= span_m)
    out = np.empty((*a.shape, len(kinds)))
    for k, (kind, x) in enumerate(zip(kinds, section_x_m, strict=True)):
        x = float(x)
        if kind == "moment":
            out[..., k] = influence_moment(span_m, x, a)
            continue
        if kind == "shear":
            left = (a < x) | ((a == x) & (x != span_m))
            line = np.where(left, -a / span_m, (span_m - a) / span_m)
        else:
            near, far = np.minimum(a, x), np.maximum(a, x)
            b = span_m - far
            line = b * near * (span_m**2 - b**2 - near**2) / (6.0 * ei_n_m2 * span_m)
        out[..., k] = np.where(on, line, 0.0)
    return out


def _refuse_zero_lines(effects: LoadEffects, ei_n_m2: float) -> None:
    length = effects.deck_length_m
    probe = np.unique(np.concatenate([np.linspace(0.0, length, 401), effects.breaks_m]))
    peak = np.abs(effects.lines(probe)).max(axis=0)
    for k, effect in enumerate(effects.effects):
        scale = {"moment": length, "shear": 1.0, "deflection": length**3 / ei_n_m2}[effect.kind]
        if not peak[k] > ZERO_LINE_RELATIVE * scale:
            raise BridgeError(
                f"bridge.effects[{k}]: the {effect.kind} at x_m = {effect.x_m:g} is zero under any "
                "load (a moment at a pinned end, a deflection over a rigid support); choose another section"
            )


def static_effects(
    effects: LoadEffects, loads_n: np.ndarray, offsets_m: np.ndarray, front_x_m: np.ndarray
) -> np.ndarray:
    """The effects of static loads ``loads_n`` at ``front_x_m - offsets_m``: ``front.shape + (E,)``."""
    x = np.asarray(front_x_m, dtype=float)[..., None] - np.asarray(offsets_m, dtype=float)
    return (effects.lines(x) * np.asarray(loads_n, dtype=float)[:, None]).sum(axis=-2)


def static_extremes(effects: LoadEffects, loads_n: np.ndarray, offsets_m: np.ndarray) -> np.ndarray:
    """Each effect's static extreme over all front positions (module docstring), (n_effects,):
    the maximum, or the minimum where that is larger in magnitude (a hogging moment's)."""
    offsets = np.asarray(offsets_m, dtype=float)
    breaks = np.unique((effects.breaks_m[:, None] + offsets[None, :]).ravel())
    lo, width = breaks[:-1], np.diff(breaks)
    fit_at = lo[:, None] + width[:, None] * _FIT_POINTS  # (pieces, 4)
    values = static_effects(effects, loads_n, offsets, fit_at)  # (pieces, 4, E)
    vander = _FIT_POINTS[:, None] ** np.arange(4)  # value at u = sum_k c_k u^k
    c = np.einsum("kp,wpe->wke", np.linalg.inv(vander), values)  # (pieces, 4, E)
    candidates = [static_effects(effects, loads_n, offsets, breaks)]  # (B, E)
    # stationary points in (0, 1): c1 + 2 c2 u + 3 c3 u^2 = 0
    A, B, C = 3.0 * c[:, 3], 2.0 * c[:, 2], c[:, 1]
    size = np.abs(values).max(axis=1) + np.finfo(float).tiny
    curved = (np.abs(c[:, 2]) + np.abs(c[:, 3])) > _LINEAR_RELATIVE * size
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = np.sqrt(np.where(B**2 - 4 * A * C >= 0, B**2 - 4 * A * C, np.nan))
        quadratic = np.abs(A) > _LINEAR_RELATIVE * size
        roots = [
            np.where(quadratic, (-B + disc) / (2 * A), -C / B),
            np.where(quadratic, (-B - disc) / (2 * A), np.nan),
        ]
    for u in roots:
        inside = curved & (u > 0.0) & (u < 1.0)
        at = np.where(inside, u, 0.5)
        cubic = c[:, 0] + at * (c[:, 1] + at * (c[:, 2] + at * c[:, 3]))
        candidates.append(np.where(inside, cubic, np.nan))
    if effects.jumps.any():  # a shear's line jumps at its section: the extreme may be a one-sided limit
        ends = [c[:, 0], c.sum(axis=1)]
        candidates.extend(np.where(effects.jumps, end, np.nan) for end in ends)
    table = np.concatenate(candidates, axis=0)
    high, low = np.nanmax(table, axis=0), np.nanmin(table, axis=0)
    return np.where(high >= -low, high, low)
