"""The finite-element mesh rule: how many beam elements each span of a bridge as built gets.

Cubic Hermite beam elements with consistent mass overestimate a frequency whose local wavenumber
is ``k = (omega^2 m / EI)^(1/4)`` by ``(k h)^4 / 1440`` relative, ``h`` the element length (measured
on a simply supported span for modes 1-8 and 10-40 elements: the constant is 1/1440 within 1 %
down to 1/1730 at ``k h = 2.5``).  ``k h <= KH_MAX = 0.16`` resolves a frequency to 4.6e-7 and the
mode shape to about 1e-6 of its amplitude (6.5e-7 for mode 6 of a 10 m span, where 0.19 left
1.3e-6); the slopes converge as h^3 (2.5e-5 of k there), the curvatures as h^2.

The wavenumber of the structure's n-th mode is bounded before solving anything: clamping every
support only raises eigenvalues (the clamped structure is the original restricted to a subspace;
Courant's minimax), and the clamped structure is its spans as separate clamped-clamped beams, with
``omega = (beta_j / L_i)^2 sqrt(EI_i / m_i)``, ``cos(beta) cosh(beta) = 1``, ``beta_j`` within 0.018 of
``(j + 1/2) pi``.  The n-th smallest of those over all spans bounds ``omega_n``; at that frequency each
span gets ``ceil(k_i L_i / KH_MAX)`` elements, at least ``MIN_ELEMENTS_PER_SPAN``.

The total is capped at ``MAX_ELEMENTS`` (at most 2 * 241 = 482 degrees of freedom, a build of
about 12 ms); the cap binds only for many modes (a single span from n_modes = 12 on, 15 + 20 + 15 m
from 11), and then the counts are scaled down in proportion, so mode n_modes is resolved less
well: a single span's mode 20 to 3e-6, mode 40 to 5e-5 in frequency.
"""

from __future__ import annotations

import numpy as np

KH_MAX = 0.16
MIN_ELEMENTS_PER_SPAN = 4
MAX_ELEMENTS = 240
# beta_j of a clamped-clamped beam is (j + 1/2) pi + d_j with |d_j| <= 0.0176 (d_1, the largest)
_BETA_MARGIN = 0.02


def elements_per_span(
    spans_m: tuple[float, ...],
    flexural_rigidity_n_m2: tuple[float, ...],
    mass_per_length_kg_m: tuple[float, ...],
    n_modes: int,
) -> tuple[int, ...]:
    """Elements in each span so that mode ``n_modes`` is resolved to ~1e-6 in frequency (module docstring).

    All arguments are per span [m, N m^2, kg/m], already validated (positive, finite).
    """
    spans = np.asarray(spans_m, dtype=float)
    wave_speed = np.sqrt(np.asarray(flexural_rigidity_n_m2) / np.asarray(mass_per_length_kg_m))  # m^2/s
    # past the cap's DOF count the cap binds whatever the bound: no need to list more roots
    n_bound = min(n_modes, 2 * (MAX_ELEMENTS + 1))
    j = np.arange(1, n_bound + 1)
    beta = (j + 0.5) * np.pi + _BETA_MARGIN  # an upper bound on each clamped-clamped root
    omega_clamped = (beta[None, :] / spans[:, None]) ** 2 * wave_speed[:, None]  # (spans, n)
    omega_bound = np.sort(omega_clamped, axis=None)[n_bound - 1]
    k_l = np.sqrt(omega_bound / wave_speed) * spans  # k_i L_i at that frequency
    counts = np.maximum(MIN_ELEMENTS_PER_SPAN, np.ceil(k_l / KH_MAX)).astype(int)
    if counts.sum() > MAX_ELEMENTS:
        counts = np.maximum(1, np.floor(counts * (MAX_ELEMENTS / counts.sum()))).astype(int)
    return tuple(int(c) for c in counts)


def free_dof_count(n_elements: int, constrained_dofs: int) -> int:
    """Degrees of freedom left when ``constrained_dofs`` of the mesh's ``2 (n_elements + 1)`` are held."""
    return 2 * (n_elements + 1) - constrained_dofs


def node_positions_m(spans_m: tuple[float, ...], counts: tuple[int, ...]) -> np.ndarray:
    """Node x [m] from the deck start: each span divided evenly; support nodes sit exactly at the
    running sums of the spans (so a section given there is found on the node)."""
    ends = np.concatenate([[0.0], np.cumsum(spans_m)])
    inner = [ends[i] + (ends[i + 1] - ends[i]) * np.arange(1, n) / n for i, n in enumerate(counts)]
    pieces = [np.array([ends[0]])]
    for i, nodes in enumerate(inner):
        pieces.extend([nodes, np.array([ends[i + 1]])])
    return np.concatenate(pieces)
