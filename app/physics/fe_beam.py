"""Euler-Bernoulli beam finite elements for a bridge as built, and its modes.

Degrees of freedom: at each node, in order of x, the deflection ``w`` [m], positive DOWNWARD, then
the rotation ``theta = dw/dx`` [rad]; node k owns DOFs ``2k`` and ``2k + 1``.  A support's rigid DOFs
are eliminated (``FeModel.free_dofs`` lists the rest); its finite stiffnesses are springs on the
diagonal.  The mesh is :mod:`app.physics.mesh`'s rule; support nodes sit exactly at the supports.

Element of length h, local coordinate ``s`` in [0, h], ``xi = s / h``, element DOFs
``(w_1, theta_1, w_2, theta_2)``: cubic Hermite shape functions

    N1 = 1 - 3 xi^2 + 2 xi^3    N2 = h xi (1 - xi)^2    N3 = 3 xi^2 - 2 xi^3    N4 = h xi^2 (xi - 1)

(the exact static solutions of EI w'''' = 0), so ``K_e = int EI N'' N''^T ds`` and the consistent
mass ``M_e = int m N N^T ds`` are the textbook matrices written in ``element_stiffness`` and
``element_mass``.  Within an element, w and its derivatives are those of ``N(s) . u_e``, exactly.

Modes.  ``K phi = omega^2 M phi`` is solved for the lowest n_modes (``scipy.linalg.eigh``, as
``M phi = omega^-2 K phi`` for the low modes' accuracy: ``modal_beam``), and each mode is scaled
so that ``phi_j^T M phi_j = modal_mass_kg``, half the deck's mass: for one span pinned at both
ends that makes ``phi_j = sin(j pi x / L)``, the modes and modal mass (``mu L / 2``) of
:class:`app.physics.beam.Bridge`, so the crossing's equation ``m_b (q'' + 2 zeta omega q' +
omega^2 q) = Phi^T F`` holds unchanged with ``m_b = modal_mass_kg`` and q in metres of the same
scale.  Sign: the first node (from the deck start) whose deflection exceeds 1e-3 of the mode's
largest moves down.  Modes of equal frequency (two equal spans either side of a fixed support)
are any orthogonal pair of their plane, as LAPACK returns them: the crossing sums all modes, so
its answers do not depend on the pair unless n_modes splits it.

Cost: built once per structure and cached (``fe_model``, ``modal_beam``, ``static_model``).  For
15 + 20 + 15 m, EI 4.8654e10 N m^2, 18358 kg/m, the modal build takes 6 ms with 6 modes (166
elements, 330 free DOFs) and 12 ms with 8-10 modes (223-230 elements, ~450 free DOFs), median of 7
on the shared 2-core development machine under load; the influence vectors and modal coefficients
of the default effects add under 1 ms, and 10,001 load positions of 5 lines cost ~1.5 ms.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, eigh

from app.physics.beam import BridgeError
from app.physics.mesh import node_positions_m
from app.physics.structure import Structure

SIGN_THRESHOLD = 1e-3


def hermite(s_m: np.ndarray, length_m: np.ndarray, order: int) -> np.ndarray:
    """The ``order``-th x-derivative (0-3) of ``(N1, N2, N3, N4)`` at local ``s_m`` in elements of
    ``length_m``; shape ``s.shape + (4,)``."""
    s, h = np.broadcast_arrays(np.asarray(s_m, dtype=float), np.asarray(length_m, dtype=float))
    xi = s / h
    one = np.ones_like(xi)
    if order == 0:
        rows = [
            1 - 3 * xi**2 + 2 * xi**3,
            h * xi * (1 - xi) ** 2,
            3 * xi**2 - 2 * xi**3,
            h * xi**2 * (xi - 1),
        ]
    elif order == 1:
        rows = [6 * xi * (xi - 1) / h, (1 - xi) * (1 - 3 * xi), 6 * xi * (1 - xi) / h, xi * (3 * xi - 2)]
    elif order == 2:
        rows = [(12 * xi - 6) / h**2, (6 * xi - 4) / h, (6 - 12 * xi) / h**2, (6 * xi - 2) / h]
    elif order == 3:
        rows = [12 / h**3 * one, 6 / h**2 * one, -12 / h**3 * one, 6 / h**2 * one]
    else:
        raise ValueError(f"order must be 0..3, got {order}")
    return np.stack(rows, axis=-1)


def element_stiffness(ei_n_m2: np.ndarray, length_m: np.ndarray) -> np.ndarray:
    """``K_e`` (..., 4, 4) [N/m, N/rad, N m/rad] of Hermite elements."""
    h = np.asarray(length_m, dtype=float)[..., None, None]
    pattern = np.array([[12, 6, -12, 6], [6, 4, -6, 2], [-12, -6, 12, -6], [6, 2, -6, 4]], dtype=float)
    powers = np.array([0, 1, 0, 1])  # the rotation DOFs carry a length each
    scale = h ** (powers[:, None] + powers[None, :])
    return np.asarray(ei_n_m2, dtype=float)[..., None, None] / h**3 * pattern * scale


def element_mass(mass_kg_m: np.ndarray, length_m: np.ndarray) -> np.ndarray:
    """Consistent ``M_e`` (..., 4, 4) [kg, kg m, kg m^2] of Hermite elements."""
    h = np.asarray(length_m, dtype=float)[..., None, None]
    pattern = np.array(
        [[156, 22, 54, -13], [22, 4, 13, -3], [54, 13, 156, -22], [-13, -3, -22, 4]], dtype=float
    )
    powers = np.array([0, 1, 0, 1])
    scale = h ** (powers[:, None] + powers[None, :])
    return np.asarray(mass_kg_m, dtype=float)[..., None, None] * h / 420.0 * pattern * scale


@dataclass(frozen=True, eq=False)
class FeModel:
    """The assembled, constrained beam: nodes, element properties, free DOFs, K and M on them."""

    structure: Structure
    node_x_m: np.ndarray  # (n_nodes,)
    element_ei_n_m2: np.ndarray  # (n_elements,)
    element_mass_kg_m: np.ndarray  # (n_elements,)
    free_dofs: np.ndarray  # (n_free,) indices of the 2 n_nodes DOFs left free
    stiffness: np.ndarray  # (n_free, n_free)
    mass: np.ndarray  # (n_free, n_free)
    stiffness_factor: tuple[np.ndarray, bool]  # scipy's Cholesky factor of ``stiffness``

    @property
    def n_elements(self) -> int:
        return len(self.node_x_m) - 1

    @property
    def n_dofs(self) -> int:
        return 2 * len(self.node_x_m)

    @property
    def element_length_m(self) -> np.ndarray:
        return np.diff(self.node_x_m)

    @property
    def deck_length_m(self) -> float:
        return float(self.node_x_m[-1])

    def expand(self, free_vectors: np.ndarray) -> np.ndarray:
        """Vectors on the free DOFs (n_free, k) as vectors on all DOFs (n_dofs, k), zero where held."""
        full = np.zeros((self.n_dofs, *free_vectors.shape[1:]))
        full[self.free_dofs] = free_vectors
        return full

    def locate(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The element holding each x and the local s [m] in it.  A node belongs to the element on
        its right (the deck's end to the last element), so a derivative that jumps at a node is
        taken from the right there."""
        x = np.asarray(x_m, dtype=float)
        element = np.clip(np.searchsorted(self.node_x_m, x, side="right") - 1, 0, self.n_elements - 1)
        return element, x - self.node_x_m[element]

    def interpolate(self, vectors: np.ndarray, x_m: np.ndarray, order: int) -> np.ndarray:
        """The ``order``-th x-derivative at ``x_m`` of full-DOF vectors (n_dofs, k) through the
        Hermite shape functions; shape ``x.shape + (k,)``, zero off the deck."""
        x = np.asarray(x_m, dtype=float)
        flat = x.ravel()
        element, s = self.locate(flat)
        n = hermite(s, self.element_length_m[element], order)  # (p, 4)
        dofs = 2 * element[:, None] + np.arange(4)  # (p, 4)
        values = np.einsum("pi,pik->pk", n, vectors[dofs])
        on = (flat >= 0.0) & (flat <= self.deck_length_m)
        return np.where(on[:, None], values, 0.0).reshape((*x.shape, vectors.shape[1]))


def assemble(structure: Structure, elements_per_span: tuple[int, ...]) -> FeModel:
    """Assemble and constrain the structure on a mesh of ``elements_per_span`` even elements a span."""
    counts = elements_per_span
    x = node_positions_m(structure.spans_m, counts)
    span_of_element = np.repeat(np.arange(len(counts)), counts)
    ei = np.asarray(structure.flexural_rigidity_n_m2)[span_of_element]
    mu = np.asarray(structure.mass_per_length_kg_m)[span_of_element]
    lengths = np.diff(x)
    n_dofs = 2 * len(x)
    dofs = 2 * np.arange(len(lengths))[:, None] + np.arange(4)
    K = np.zeros((n_dofs, n_dofs))
    M = np.zeros((n_dofs, n_dofs))
    np.add.at(K, (dofs[:, :, None], dofs[:, None, :]), element_stiffness(ei, lengths))
    np.add.at(M, (dofs[:, :, None], dofs[:, None, :]), element_mass(mu, lengths))
    support_nodes = np.concatenate([[0], np.cumsum(counts)])
    held = []
    for node, support in zip(support_nodes, structure.supports, strict=True):
        for dof, k in ((2 * node, support.vertical_n_m), (2 * node + 1, support.rotational_nm_per_rad)):
            if math.isinf(k):
                held.append(dof)
            else:
                K[dof, dof] += k
    free = np.setdiff1d(np.arange(n_dofs), held)
    K, M = K[np.ix_(free, free)], M[np.ix_(free, free)]
    try:
        factor = cho_factor(K)
    except LinAlgError as error:  # the structure's own check passed: a numerically singular one
        raise BridgeError("bridge.supports: the structure is (numerically) a mechanism") from error
    for array in (x, ei, mu, free, K, M, factor[0]):
        array.flags.writeable = False
    return FeModel(structure, x, ei, mu, free, K, M, factor)


@functools.lru_cache(maxsize=32)
def fe_model(structure: Structure) -> FeModel:
    """The structure on the mesh of :mod:`app.physics.mesh`'s rule, for its modes (cached)."""
    return assemble(structure, structure.elements_per_span)


@functools.lru_cache(maxsize=32)
def static_model(structure: Structure) -> FeModel:
    """The structure with one element a span, for static solutions (cached).

    Hermite elements solve point loads exactly on any mesh (``app.physics.influence``), and the
    coarsest is the best conditioned: on 108 elements of a 10 m span its moment influence line
    carried 2e-10 of round-off, on this one 2e-15.
    """
    return assemble(structure, (1,) * len(structure.spans_m))


@dataclass(frozen=True, eq=False)
class ModalBeam:
    """The lowest n_modes of a structure: circular frequencies and full-DOF mode vectors scaled to
    ``modal_mass_kg`` (module docstring).  Shapes and derivatives follow :class:`app.physics.beam.Bridge`:
    ``x.shape + (n_modes,)``, zero off the deck."""

    model: FeModel
    omega_rad_s: np.ndarray  # (n_modes,)
    modes: np.ndarray  # (n_dofs, n_modes)
    modal_mass_kg: float

    @property
    def structure(self) -> Structure:
        return self.model.structure

    @property
    def n_modes(self) -> int:
        return len(self.omega_rad_s)

    @property
    def damping_ratio(self) -> float:
        return self.structure.damping_ratio

    @property
    def deck_length_m(self) -> float:
        return self.model.deck_length_m

    @property
    def frequencies_hz(self) -> np.ndarray:
        return self.omega_rad_s / (2.0 * np.pi)

    def mode_shapes(self, x_m: np.ndarray) -> np.ndarray:
        """``phi_j(x)`` [m per unit q]."""
        return self.model.interpolate(self.modes, x_m, 0)

    def mode_slopes(self, x_m: np.ndarray) -> np.ndarray:
        """``d phi_j / dx`` [1/m per unit q]."""
        return self.model.interpolate(self.modes, x_m, 1)

    def mode_curvatures(self, x_m: np.ndarray) -> np.ndarray:
        """``d^2 phi_j / dx^2`` [1/m^2]; a mode's moment is ``-EI`` times it (sagging positive).
        Linear within an element, so it converges as h^2, not as the frequencies do."""
        return self.model.interpolate(self.modes, x_m, 2)

    def mode_third_derivatives(self, x_m: np.ndarray) -> np.ndarray:
        """``d^3 phi_j / dx^3`` [1/m^3]; a mode's shear is ``-EI`` times it.  Constant within an element."""
        return self.model.interpolate(self.modes, x_m, 3)


@functools.lru_cache(maxsize=32)
def modal_beam(structure: Structure) -> ModalBeam:
    """The structure's lowest ``structure.n_modes`` modes (cached per structure; cost: module docstring)."""
    model = fe_model(structure)
    n = structure.n_modes
    # M v = (1 / omega^2) K v, the largest n: eigh's error is eps times the largest eigenvalue, so
    # this way round it is 1/omega_1^2 and the low modes come out to round-off (1e-10 for a 10 m
    # span's mode 1); K v = omega^2 M v put eps omega_max^2 on them (2e-7 on 128 elements, worse as
    # the mesh is refined).
    size = len(model.free_dofs)
    inverse, vectors = eigh(model.mass, model.stiffness, subset_by_index=[size - n, size - 1])
    inverse, vectors = inverse[::-1], vectors[:, ::-1]
    if inverse[-1] <= 0.0:
        raise BridgeError("bridge.supports: the structure is (numerically) a mechanism")
    modal_mass = 0.5 * float(np.dot(structure.spans_m, structure.mass_per_length_kg_m))
    modes = model.expand(vectors * np.sqrt(modal_mass / inverse))  # v^T M v = 1/omega^2 from eigh
    deflections = modes[0::2]
    big = np.abs(deflections) > SIGN_THRESHOLD * np.abs(deflections).max(axis=0)
    first = np.argmax(big, axis=0)
    modes *= np.sign(deflections[first, np.arange(n)])
    omega = 1.0 / np.sqrt(inverse)
    for array in (omega, modes):
        array.flags.writeable = False
    return ModalBeam(model, omega, modes, modal_mass)
