"""The coupled vehicle-beam system of a crossing: its matrices, the exact step of its uncoupled
part, and the contact forces and load effects at given instants.

Conventions are those of :mod:`app.physics.vehicle` and :mod:`app.physics.beam`: vertical
displacements and forces positive DOWN, road elevation positive UP, x along the direction of travel
with the deck on ``0 <= x <= L``.  The coupled DOFs are ``z = (y, q)``: the vehicle DOFs in the
vehicle's order, then the modal coordinates q_1..q_n of eq. (6).  The beam is any `ModalDeck`:
today's simply supported `Bridge` (sines) or a bridge as built's `ModalBeam`; both scale their
modes to one modal mass ``m_b``.

Equations.  With contact rows ``A`` (contact displacement = ``A y``), contact springs ``kc`` and
dampers ``cc``, ``Phi_ij = phi_j(x_i)`` and ``Phi'_ij = phi_j'(x_i)`` (zero off the deck: the eps_i
of eq. 8), the deck under contact i moves by ``(Phi q)_i`` and, seen from the moving contact, at
the velocity ``(Phi q' + v Phi' q)_i`` (the convective term).  A contact's force on the deck is
(eq. 4-5)

    F = F_S + kc (A y - Phi q + r) + cc (A y' - Phi q' - v Phi' q + v r')

and the equations of motion are the vehicle's ``M y'' + C_v y' + K_v y + A^T (F - F_S) = 0`` and the
beam's modal equations (7) multiplied by the modal mass:
``m_b (q'' + 2 zeta omega q' + omega^2 q) = Phi^T F``.  Collecting terms gives
``M z'' + C(t) z' + K(t) z = f(t)`` with

    K = [[K_v + A^T kc A,  -A^T (kc Phi + v cc Phi')], [-Phi^T kc A,  K_b + Phi^T (kc Phi + v cc Phi')]]
    C = [[C_v + A^T cc A,  -A^T cc Phi],               [-Phi^T cc A,  C_b + Phi^T cc Phi]]
    f = [-A^T g;  Phi^T (w F_S + g)],   g = kc r + v cc r'

where ``w`` is 1 for a column that carries the static loads and 0 for a column that only carries a
road input (a unit-ramp response): the system is linear, so responses to columns superpose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.linalg import expm

from app.physics.effects import LoadEffects
from app.physics.vehicle import VehicleModel


class ModalDeck(Protocol):
    """What the crossing needs of a beam: modes scaled to one modal mass, zero off the deck."""

    @property
    def deck_length_m(self) -> float: ...

    @property
    def n_modes(self) -> int: ...

    @property
    def omega_rad_s(self) -> np.ndarray: ...

    @property
    def damping_ratio(self) -> float: ...

    @property
    def modal_mass_kg(self) -> float: ...

    def mode_shapes(self, x_m: np.ndarray) -> np.ndarray: ...

    def mode_slopes(self, x_m: np.ndarray) -> np.ndarray: ...


class RoadInput(Protocol):
    """Road columns of one integration: elevation (up) and slope under given positions."""

    @property
    def static_weight(self) -> np.ndarray:
        """(R,) 1 for a column that carries the static axle loads, 0 for a pure road input."""
        ...

    def at(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Elevation [m] and slope [-] at ``x_m``, each of shape ``x_m.shape + (R,)``."""
        ...


@dataclass(frozen=True, eq=False)
class CoupledSystem:
    """The matrices of the coupled system for one vehicle, bridge, speed and set of dampings."""

    vehicle: VehicleModel
    bridge: ModalDeck
    speed_m_s: float
    damping_ns_m: np.ndarray  # (D,)

    @property
    def nv(self) -> int:
        return self.vehicle.n_dof

    @property
    def nb(self) -> int:
        return self.bridge.n_modes

    @property
    def n(self) -> int:
        return self.nv + self.nb

    @property
    def contact_damping(self) -> np.ndarray:
        return self.vehicle.contact_damping(self.damping_ns_m)  # (D, nc)

    def mass(self) -> np.ndarray:
        m = np.zeros((self.n, self.n))
        m[: self.nv, : self.nv] = self.vehicle.mass
        m[self.nv :, self.nv :] = self.bridge.modal_mass_kg * np.eye(self.nb)
        return m

    def base_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """K0 (n, n) and C0 (D, n, n): the vehicle on a rigid road beside the unloaded beam."""
        veh, br, nv = self.vehicle, self.bridge, self.nv
        A, cc = veh.contact_rows, self.contact_damping
        K0 = np.zeros((self.n, self.n))
        K0[:nv, :nv] = veh.rigid_road_stiffness()
        K0[nv:, nv:] = np.diag(br.modal_mass_kg * br.omega_rad_s**2)
        C0 = np.zeros((cc.shape[0], self.n, self.n))
        C0[:, :nv, :nv] = veh.suspension_damping(self.damping_ns_m) + np.einsum("ki,dk,kj->dij", A, cc, A)
        C0[:, nv:, nv:] = np.diag(br.modal_mass_kg * 2.0 * br.damping_ratio * br.omega_rad_s)
        return K0, C0

    def matrices(self, contact_x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The deck-contact terms ``K - K0``, ``C - C0`` (c, D, n, n), the road-force map B (c, n, nc)
        and the static-load vector b (c, n).

        ``contact_x_m`` is (c, nc): contact positions at c instants (see module docstring).
        """
        veh, v, nv = self.vehicle, self.speed_m_s, self.nv
        A, kc, cc = veh.contact_rows, veh.contact_stiffness_n_m, self.contact_damping
        phi = self.bridge.mode_shapes(contact_x_m)  # (c, nc, nb)
        dphi = self.bridge.mode_slopes(contact_x_m)
        c_steps = contact_x_m.shape[0]
        K = np.zeros((c_steps, cc.shape[0], self.n, self.n))
        C = np.zeros_like(K)
        kphi = kc[:, None] * phi  # (c, nc, nb)
        cphi = np.einsum("dk,ckj->cdkj", cc, phi)
        cdphi = np.einsum("dk,ckj->cdkj", cc, dphi)
        K[:, :, :nv, nv:] -= np.einsum("ki,ckj->cij", A, kphi)[:, None] + v * np.einsum(
            "ki,cdkj->cdij", A, cdphi
        )
        K[:, :, nv:, :nv] -= np.einsum("cki,kj->cij", kphi, A)[:, None]
        K[:, :, nv:, nv:] += np.einsum("cki,ckj->cij", phi, kphi)[:, None] + v * np.einsum(
            "cki,cdkj->cdij", phi, cdphi
        )
        C[:, :, :nv, nv:] -= np.einsum("ki,cdkj->cdij", A, cphi)
        C[:, :, nv:, :nv] -= np.einsum("cdki,kj->cdij", cphi, A)
        C[:, :, nv:, nv:] += np.einsum("cki,cdkj->cdij", phi, cphi)
        B = np.concatenate([np.broadcast_to(-A.T, (c_steps, nv, A.shape[0])), np.swapaxes(phi, 1, 2)], axis=1)
        b = np.concatenate(
            [np.zeros((c_steps, nv)), np.einsum("ckj,k->cj", phi, veh.static_contact_force_n)],
            axis=1,
        )
        return K, C, B, b


def base_transition(
    system: CoupledSystem, dt_s: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact one-step map of the uncoupled system (vehicle on a rigid road, beam unloaded).

    In first-order form ``x = (z, z')``, ``x' = A0 x + [0; I] u`` with
    ``A0 = [[0, I], [-M^-1 K0, -M^-1 C0]]`` (``K0``, ``C0``: vehicle on a rigid road and free beam,
    block-diagonal) and ``u`` a forcing per unit mass.  For ``u`` linear over a step (first-order
    hold) the exponential of ``[[A0 dt, B dt, 0], [0, 0, I], [0, 0, 0]]`` holds ``Ad = e^{A0 dt}``,
    ``Ga = int_0^dt e^{A0 s} ds B`` and ``Gb = int_0^dt e^{A0 s} (dt - s)/dt ds B`` in its first block
    row, and ``x_{n+1} = Ad x_n + (Ga - Gb) u_n + Gb u_{n+1}`` exactly; a ``u`` constant over the
    step (zero-order hold) adds ``Ga u``.  Returns ``Ad`` (D, 2n, 2n), ``Ga``, ``Gb`` (D, 2n, n); for
    ``dt_s`` an array of step lengths (T,) and a system of one damping value, (T, 2n, 2n) and
    (T, 2n, n): the maps over parts of a step (app.physics.interstep).
    """
    n = system.n
    minv = np.linalg.inv(system.mass())
    K0, C0 = system.base_matrices()
    dt = np.asarray(dt_s, dtype=float)[..., None, None]
    size = 4 * n
    Z = np.zeros((*np.broadcast_shapes(C0.shape[:-2], dt.shape[:-2]), size, size))
    Z[:, :n, n : 2 * n] = np.eye(n) * dt
    Z[:, n : 2 * n, :n] = -(minv @ K0) * dt
    Z[:, n : 2 * n, n : 2 * n] = -(minv @ C0) * dt
    Z[:, n : 2 * n, 2 * n : 3 * n] = np.eye(n) * dt
    Z[:, 2 * n : 3 * n, 3 * n :] = np.eye(n)
    E = expm(Z)
    return E[:, : 2 * n, : 2 * n], E[:, : 2 * n, 2 * n : 3 * n], E[:, : 2 * n, 3 * n :]


def deck_coupling(
    system: CoupledSystem,
    base: tuple[np.ndarray, np.ndarray, np.ndarray],
    contact_x_m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The contact coupling of the steps ``k -> k+1`` over the instants 0..c of ``contact_x_m``
    (c+1, nc): ``J = M^-1 [K - K0, C - C0]`` (c+1, D, n, 2n) and ``Gb Y`` (c, D, 2n, n) with
    ``Y = (I + J_{k+1} Gb)^-1``, so that ``(I + Gb J_{k+1})^-1 u = u - Gb Y J_{k+1} u`` (Woodbury: an
    n x n inverse instead of 2n x 2n; see `deck_transition`); and the per-instant road-force map B
    (c+1, n, nc) and static-load vector b (c+1, n) of ``CoupledSystem.matrices``."""
    n = system.n
    Gb = base[2]
    minv = np.linalg.inv(system.mass())
    dK, dC, B, b = system.matrices(contact_x_m)
    J = minv @ np.concatenate([dK, dC], axis=-1)  # (c+1, D, n, 2n)
    GbY = Gb @ np.linalg.inv(np.eye(n) + J[1:] @ Gb)  # (c, D, 2n, n)
    return J, GbY, B, b


def deck_transition(
    system: CoupledSystem,
    base: tuple[np.ndarray, np.ndarray, np.ndarray],
    contact_x_m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One-step maps ``k -> k+1`` over the instants 0..c of ``contact_x_m`` (c+1, nc).

    The coupled system is the uncoupled one plus the contact terms of the contacts on the deck:
    ``x' = A0 x + [0; I] (M^-1 f - J x)`` with ``J = M^-1 [K - K0, C - C0]``.  Treating the whole
    bracket as a first-order-hold forcing over each step (exponential time differencing with the
    trapezoidal rule, implicit in ``x_{k+1}``):

        (I + Gb J_{k+1}) x_{k+1} = (Ad - (Ga - Gb) J_k) x_k + (Ga - Gb) M^-1 f_k + Gb M^-1 f_{k+1}

    The beam's modes and the vehicle's own dynamics are integrated exactly; only the contact
    coupling is interpolated, so there is no phase drift of the higher beam modes (Newmark's
    average-acceleration rule needed a step 8 times smaller for the same DAF accuracy).
    Returns ``T`` (c, D, 2n, 2n), the force maps ``E``, ``F`` (c, D, 2n, n) for ``f_k`` and ``f_{k+1}``,
    ``H`` (c, D, 2n, n) for a forcing constant over the step, and the per-instant road-force map B
    (c+1, n, nc) and static-load vector b (c+1, n) of ``CoupledSystem.matrices``.
    """
    n = system.n
    Ad, Ga, Gb = base
    minv = np.linalg.inv(system.mass())
    J, GbY, B, b = deck_coupling(system, base, contact_x_m)
    Gab = Ga - Gb
    Jn = J[1:]
    X_T = Ad - Gab @ J[:-1]
    X_f = np.concatenate([Gab @ minv, Gb @ minv, Ga @ minv], axis=-1)  # (D, 2n, 3n)
    T = X_T - GbY @ (Jn @ X_T)
    maps = X_f - GbY @ (Jn @ X_f)
    E, F, H = maps[..., :n], maps[..., n : 2 * n], maps[..., 2 * n :]
    return T, E, F, H, B, b


def contact_forces(
    system: CoupledSystem,
    x_m: np.ndarray,
    r: np.ndarray,
    slope: np.ndarray,
    z: np.ndarray,
    zd: np.ndarray,
    static_force_n: np.ndarray,
    contact_damping: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each contact's force on the deck and its part about the static load, at c instants (eq. 4-5).

    ``x_m`` (c, nc) contact positions; ``r``, ``slope`` (c, nc, R) the road under them; ``z``, ``zd``
    (c, D, n, R) the coupled state; ``static_force_n`` (..., nc, R) the static loads each column
    carries; ``contact_damping`` (c or 1, D, nc).  Returns the total and dynamic forces (c, D, nc, R)
    and the mode shapes under the contacts (c, nc, nb)."""
    veh, nv = system.vehicle, system.nv
    A, kc, v = veh.contact_rows, veh.contact_stiffness_n_m, system.speed_m_s
    q, qd = z[:, :, nv:], zd[:, :, nv:]
    phi, dphi = system.bridge.mode_shapes(x_m), system.bridge.mode_slopes(x_m)
    deck_disp = phi[:, None] @ q
    deck_vel = phi[:, None] @ qd + v * (dphi[:, None] @ q)
    dynamic = kc[None, None, :, None] * (A @ z[:, :, :nv] - deck_disp + r[:, None]) + contact_damping[
        ..., None
    ] * (A @ zd[:, :, :nv] - deck_vel + v * slope[:, None])
    return static_force_n + dynamic, dynamic, phi


def modal_inertia(
    system: CoupledSystem, phi: np.ndarray, force: np.ndarray, z: np.ndarray, zd: np.ndarray, moment_form: str
) -> np.ndarray:
    """``q'' + 2 zeta omega q'`` (``q''`` alone for ``moment_form="paper"``), (c, D, nb, R): the
    modal accelerations from the equations of motion, the contact forces written out in full."""
    br, nv = system.bridge, system.nv
    q, qd = z[:, :, nv:], zd[:, :, nv:]
    mb = br.modal_mass_kg
    omega, zeta = br.omega_rad_s[None, None, :, None], br.damping_ratio
    qdd = (np.swapaxes(phi, 1, 2)[:, None] @ force) / mb - 2.0 * zeta * omega * qd - omega**2 * q
    return qdd if moment_form == "paper" else qdd + 2.0 * zeta * omega * qd


def effect_values(
    effects: LoadEffects, x_m: np.ndarray, force: np.ndarray, inertia: np.ndarray
) -> np.ndarray:
    """The effects in the mode-acceleration form (app.physics.effects), (c, D, E, R), from the
    contact positions (c, nc), forces (c, D, nc, R) and ``modal_inertia`` (c, D, nb, R)."""
    lines = np.swapaxes(effects.lines(x_m), 1, 2)[:, None]  # (c, 1, E, nc)
    return lines @ force - effects.coefficients @ inertia
