"""Static influence lines of a bridge as built: a linear effect per unit downward load at ``a``.

Effects and signs (deflection and loads positive DOWNWARD, x from the deck start):
  * ``deflection`` at x [m/N]: ``w(x)``;
  * ``moment`` at x [N m/N]: ``M = -EI w''``, sagging positive (hogging over a support is negative);
  * ``shear`` at x [N/N]: ``V = dM/dx = -EI w'''``, the upward force on the part left of the section
    (just right of a simply supported span's left support it is that support's reaction).
Where an effect jumps (shear at a load or a support, moment at a support with rotational
stiffness), the section is at ``x + 0``, just to its right, except at the deck's end, where it is at
``x - 0``; a load exactly at the section is then on the section's left, except at the deck's end.

Method (Mueller-Breslau, in finite elements).  A unit load at ``a`` inside element ``e_a`` is the
consistent nodal load ``f(a) = N(a)`` on that element's DOFs, and ``K u = f`` gives the EXACT nodal
displacements (the Hermite functions are exact homogeneous solutions, and ``N(a)`` are the
fixed-end forces of the load).  An effect is linear in the section's element DOFs, ``g . u`` with
``g = c N^(k)(x)`` (k = 0, 2, 3; c = 1, -EI, -EI), so its influence line is ``g^T K^-1 f(a) = z . N(a)``
with ``z = K^-1 g``: the Hermite interpolation of one solved vector.  That is exact wherever the
section's element holds no load; when the load is in the section's element, the exact field there
is the Hermite field of the nodal values plus the element's fixed-fixed response to the load,
which is added in closed form (for a unit load at t in an element of length h, b = h - t, at s):

    M_ff = -N2(t) + N1(t) s - (s - t) [load left of s]       (fixed-end moment, reaction, statics)
    V_ff = N1(t) - [load left of s]
    w_ff = b^2 s^2 (3 t h - (3 t + b) s) / (6 EI h^3) for s <= t, mirrored for s >= t

So the lines are exact for Euler-Bernoulli beams to round-off, whatever the mesh; they are solved
on ``fe_beam.static_model``'s, one element a span, the best conditioned (2e-15 of a 10 m span's
moment line, against 2e-10 on 108 elements).
"""

from __future__ import annotations

import functools
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.linalg import cho_solve

from app.physics.beam import Bridge, BridgeError
from app.physics.fe_beam import FeModel, hermite, modal_beam, static_model
from app.physics.structure import Structure

EffectKind = Literal["moment", "shear", "deflection"]
EFFECT_KINDS: tuple[EffectKind, ...] = ("moment", "shear", "deflection")
# A section this close to a support (relative to the deck length) is at the support: x_m = 15.0
# must mean the support at 15 m even when the spans' sum rounds differently.
SUPPORT_SNAP_RELATIVE = 1e-9


@dataclass(frozen=True)
class Effect:
    """A linear load effect at a section ``x_m`` [m] from the deck start."""

    kind: EffectKind
    x_m: float


def default_effects(structure: Structure) -> tuple[Effect, ...]:
    """The moment at each span's middle, then over each interior support, then at each fixed end.

    Midspans first, so that a single pinned span's first effect is its midspan moment, the M0 of
    eq. (13).
    """
    x = structure.support_x_m
    middles = [Effect("moment", float(x[i] + 0.5 * span)) for i, span in enumerate(structure.spans_m)]
    interior = [Effect("moment", float(v)) for v in x[1:-1]]
    ends = [Effect("moment", float(x[i])) for i in (0, -1) if structure.supports[i].kind == "fixed"]
    return tuple(middles + interior + ends)


@dataclass(frozen=True, eq=False)
class InfluenceModel:
    """Solved influence vectors of some effects on one structure; :meth:`lines` evaluates them."""

    model: FeModel
    effects: tuple[Effect, ...]
    section_x_m: np.ndarray  # (n_effects,) after snapping to supports
    shapes: np.ndarray  # (n_dofs, n_effects): z = K^-1 g per effect, on all DOFs

    def lines(self, load_x_m: np.ndarray) -> np.ndarray:
        """The effects per unit downward load at ``load_x_m`` [m], shape ``load.shape + (n_effects,)``;
        zero for a load off the deck."""
        model = self.model
        a = np.asarray(load_x_m, dtype=float)
        flat = a.ravel()
        values = model.interpolate(self.shapes, flat, 0)  # (p, n_effects), zero off the deck
        load_element, t = model.locate(flat)
        on = (flat >= 0.0) & (flat <= model.deck_length_m)
        section_element, s_all = model.locate(self.section_x_m)
        for j, effect in enumerate(self.effects):
            same = on & (load_element == section_element[j])
            if not same.any():
                continue
            e = section_element[j]
            h, ei, s, tj = model.element_length_m[e], model.element_ei_n_m2[e], s_all[j], t[same]
            x = self.section_x_m[j]
            at_end = x == model.deck_length_m
            left = (flat[same] < x) | ((flat[same] == x) & (not at_end))
            n = hermite(tj, h, 0)
            if effect.kind == "moment":
                values[same, j] += -n[:, 1] + n[:, 0] * s - (s - tj) * left
            elif effect.kind == "shear":
                values[same, j] += n[:, 0] - left
            else:
                values[same, j] += _fixed_fixed_deflection(s, tj, h) / ei
        return values.reshape((*a.shape, len(self.effects)))


def _fixed_fixed_deflection(s: float, t: np.ndarray, h: float) -> np.ndarray:
    """EI times the deflection at s of a fixed-fixed beam of length h under a unit load at t."""
    b = h - t
    before = b**2 * s**2 * (3 * t * h - (3 * t + b) * s)
    r = h - s  # the same formula seen from the other end
    after = t**2 * r**2 * (3 * b * h - (3 * b + t) * r)
    return np.where(s <= t, before, after) / (6.0 * h**3)


def check_effects(deck: Structure | Bridge, effects: Sequence[Effect]) -> None:
    """Refuse an effect of an unknown kind or off the deck, naming ``bridge.effects[i]``."""
    length = deck.deck_length_m
    for i, effect in enumerate(effects):
        if effect.kind not in EFFECT_KINDS:
            raise BridgeError(
                f"bridge.effects[{i}].kind must be one of {', '.join(EFFECT_KINDS)}, got {effect.kind!r}"
            )
        x = effect.x_m
        if not (isinstance(x, numbers.Real) and math.isfinite(x) and 0.0 <= x <= length):
            raise BridgeError(
                f"bridge.effects[{i}].x_m must be within the deck, 0 to {length:g} m, got {x!r}"
            )


def _snap_to_supports(structure: Structure, x_m: float) -> float:
    supports = structure.support_x_m
    nearest = int(np.argmin(np.abs(supports - x_m)))
    if abs(supports[nearest] - x_m) <= SUPPORT_SNAP_RELATIVE * structure.deck_length_m:
        return float(supports[nearest])
    return float(x_m)


@functools.lru_cache(maxsize=64)
def influence_model(structure: Structure, effects: tuple[Effect, ...]) -> InfluenceModel:
    """Solve one influence vector per effect (a back-substitution each; cached per structure and effects)."""
    check_effects(structure, effects)
    model = static_model(structure)
    x = np.array([_snap_to_supports(structure, e.x_m) for e in effects])
    element, s = model.locate(x)
    g = np.zeros((model.n_dofs, len(effects)))
    for j, effect in enumerate(effects):
        order, scale = {"deflection": (0, 1.0), "moment": (2, -1.0), "shear": (3, -1.0)}[effect.kind]
        if effect.kind != "deflection":
            scale *= model.element_ei_n_m2[element[j]]
        g[2 * element[j] + np.arange(4), j] = scale * hermite(s[j], model.element_length_m[element[j]], order)
    shapes = model.expand(cho_solve(model.stiffness_factor, g[model.free_dofs]))
    for array in (x, shapes):
        array.flags.writeable = False
    return InfluenceModel(model, effects, x, shapes)


def influence_lines(structure: Structure, effects: Sequence[Effect], load_x_m: np.ndarray) -> np.ndarray:
    """Each effect per unit downward load at ``load_x_m``: shape ``load.shape + (len(effects),)``
    (units in the module docstring)."""
    return influence_model(structure, tuple(effects)).lines(load_x_m)


# Gauss-Legendre points per interval between the modal mesh's nodes and the sections: 4 integrate
# degree 7 exactly, and a cubic influence line times a cubic mode is degree 6.
GAUSS_POINTS = 4


@functools.lru_cache(maxsize=64)
def modal_coefficients(structure: Structure, effects: tuple[Effect, ...]) -> np.ndarray:
    """``c_kj = int E_k(a) m(a) phi_j(a) da`` (n_effects, n_modes) [effect's unit x kg m per N]:
    effect k of mode j's inertia load ``m phi_j``, which is effect k of ``phi_j / omega_j^2``.

    These are the weights of ``q_j'' + 2 zeta omega_j q_j'`` in the mode-acceleration form of any
    effect, ``E = sum_i F_i E(x_i) - sum_j c_kj (q_j'' + 2 zeta omega_j q_j')`` (eq. 12' for a
    midspan moment, where ``c_j = mu (L / (j pi))^2 sin(j pi x / L)``).  Integrating the exact
    influence line against the mode converges as the modes do (1e-6), where ``-EI phi_j''`` from
    the elements' curvature would converge as h^2 (1.8e-3 for mode 6 of a 10 m span on its mesh).
    """
    modal = modal_beam(structure)
    lines = influence_model(structure, effects)
    breaks = np.unique(np.concatenate([modal.model.node_x_m, lines.section_x_m]))
    points, weights = np.polynomial.legendre.leggauss(GAUSS_POINTS)
    half = 0.5 * np.diff(breaks)[:, None]
    a = 0.5 * (breaks[:-1] + breaks[1:])[:, None] + half * points  # (intervals, GAUSS_POINTS)
    element, _ = modal.model.locate(a)
    weight = half * weights * modal.model.element_mass_kg_m[element]
    coefficients = np.einsum("ip,ipk,ipj->kj", weight, lines.lines(a), modal.mode_shapes(a))
    coefficients.flags.writeable = False
    return coefficients
