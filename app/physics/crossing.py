"""Crossing simulation of the coupled vehicle-beam system, midspan moment (10)-(12') and DAF (13).

Conventions are those of :mod:`app.physics.vehicle` and :mod:`app.physics.beam`: vertical
displacements and forces positive DOWN, road elevation positive UP, x along the direction of travel
with the deck on ``0 <= x <= L``.  The coupled DOFs are ``z = (y, q)``: the vehicle DOFs in the
vehicle's order, then the modal coordinates q_1..q_n of eq. (6).

Equations.  With contact rows ``A`` (contact displacement = ``A y``), contact springs ``kc`` and
dampers ``cc``, ``Phi_ij = eps_i sin(j pi x_i/L)`` and ``Phi'_ij = eps_i d/dx sin(j pi x_i/L)``, the
deck under contact i moves by ``(Phi q)_i`` and, seen from the moving contact, at the velocity
``(Phi q' + v Phi' q)_i`` (the convective term).  A contact's force on the deck is (eq. 4-5)

    F = F_S + kc (A y - Phi q + r) + cc (A y' - Phi q' - v Phi' q + v r')

and the equations of motion are the vehicle's ``M y'' + C_v y' + K_v y + A^T (F - F_S) = 0`` and the
beam's modal equations (7) multiplied by the modal mass ``m_b = mu L/2``:
``m_b (q'' + 2 zeta omega q' + omega^2 q) = Phi^T F``.  Collecting terms gives
``M z'' + C(t) z' + K(t) z = f(t)`` with

    K = [[K_v + A^T kc A,  -A^T (kc Phi + v cc Phi')], [-Phi^T kc A,  K_b + Phi^T (kc Phi + v cc Phi')]]
    C = [[C_v + A^T cc A,  -A^T cc Phi],               [-Phi^T cc A,  C_b + Phi^T cc Phi]]
    f = [-A^T g;  Phi^T (w F_S + g)],   g = kc r + v cc r'

where ``w`` is 1 for a column that carries the static loads and 0 for a column that only carries a
road input (a unit-ramp response): the system is linear, so responses to columns superpose.

Integration.  While every contact is still on the rigid approach the beam is unloaded and the
vehicle is linear time-invariant with a piecewise-linear road input (the profile is linear between
0.1 m knots and the time step is a whole fraction of the time between knots), so that phase is
integrated EXACTLY with the first-order-hold discretisation (matrix exponential of an augmented
matrix, see ``base_transition``).  From then on the system is time-varying and is integrated by
exponential time differencing around the uncoupled system, implicit in the contact coupling,
written as a one-step linear map of ``(z, z')`` so that the inner loop is one batched matrix
product per time step, for all damping values and all road columns at once (see
``deck_transition``); for a few columns (a verify's one) the same step is applied to the state
without forming the map (``run_deck``'s direct form: ~1/6 of the arithmetic).

Moment.  The midspan moment uses the mode-acceleration form (10)-(12'):
``M(L/2) = sum_i F_i G(L/2, x_i) - sum_j mu (L/(j pi))^2 (q_j'' + 2 zeta omega_j q_j') sin(j pi/2)``;
``moment_form="paper"`` drops the damping term as the paper's (12) does, for comparison only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from scipy.linalg import expm

from app.physics.beam import Bridge, influence_moment, max_static_midspan_moment_nm
from app.physics.road import KNOT_SPACING_M, elevation_and_slope_at
from app.physics.vehicle import VehicleModel

# Halving it changes the DAF of the paper's truck at 120 km/h on a rough road by 3.3e-5
# (tests/test_crossing.py); on rougher roads and lower speeds by up to 6e-4 (README, the physics).
DEFAULT_DT_MAX_S = 1e-3
# Upper bound on the bytes of one chunk of state history; the loop's cost does not depend on it.
CHUNK_BYTES = 16 * 2**20
# up to this many road columns `run_deck` applies each step to the state instead of forming its
# map (a throwaway script on 2026-12-18, 7 dampings, deck phase only: direct 152 / 217 / 340 ms
# against maps 291 / 315 / 379 ms for 1 / 16 / 48 columns; benchmarks/verify_speed.py prints both
# forms' cost for a verify's one column)
DIRECT_MAX_COLUMNS = 32


class CrossingError(ValueError):
    """Invalid crossing parameters; the message names the field."""


@dataclass(frozen=True)
class Crossing:
    """One vehicle passage: speed, where the front contact starts, and the time-step bound."""

    speed_kmh: float
    start_x_m: float = 0.0
    dt_max_s: float = DEFAULT_DT_MAX_S
    knot_spacing_m: float = KNOT_SPACING_M
    moment_form: Literal["mode-acceleration", "paper"] = "mode-acceleration"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_kmh) and 0 < self.speed_kmh <= 400):
            raise CrossingError(f"speed_kmh must be in (0, 400] km/h, got {self.speed_kmh}")
        if not (math.isfinite(self.start_x_m) and self.start_x_m <= 0):
            raise CrossingError(
                f"start_x_m must be <= 0 (the vehicle starts off the deck), got {self.start_x_m}"
            )
        if not (math.isfinite(self.dt_max_s) and 0 < self.dt_max_s <= 0.1):
            raise CrossingError(f"dt_max_s must be in (0, 0.1] s, got {self.dt_max_s}")
        if self.moment_form not in ("mode-acceleration", "paper"):
            raise CrossingError(
                f"moment_form must be 'mode-acceleration' or 'paper', got {self.moment_form!r}"
            )

    @property
    def speed_m_s(self) -> float:
        return self.speed_kmh / 3.6


@dataclass(frozen=True, eq=False)
class TimeGrid:
    """Steps 0..n_steps; ``front_x_m[n]`` is the front contact's position at ``n * dt_s``.

    ``dt_s = knot_spacing / (substeps * v)``, so every knot passage of a contact whose offset is a
    multiple of ``knot_spacing / substeps`` falls on a step; ``n_entry`` is the last step at which
    every contact is still off the deck (x < 0): steps ``0..n_entry`` form the approach phase.
    """

    dt_s: float
    substeps: int
    n_steps: int
    n_entry: int
    front_x_m: np.ndarray

    @property
    def time_s(self) -> np.ndarray:
        return np.arange(self.n_steps + 1) * self.dt_s


def time_grid(vehicle: VehicleModel, bridge: Bridge, crossing: Crossing) -> TimeGrid:
    """The crossing's time grid: from the start until the last contact leaves the deck."""
    v = crossing.speed_m_s
    substeps = max(1, math.ceil(crossing.knot_spacing_m / (v * crossing.dt_max_s) - 1e-9))
    step_m = crossing.knot_spacing_m / substeps
    travel_m = bridge.span_m + vehicle.length_m - crossing.start_x_m
    n_steps = math.ceil(travel_m / step_m - 1e-9)
    # exact multiples of the step, so a contact on a knot is at the knot to rounding
    front = crossing.start_x_m + np.arange(n_steps + 1) * step_m
    n_entry = max(0, math.ceil(-crossing.start_x_m / step_m - 1e-9) - 1)
    return TimeGrid(crossing.knot_spacing_m / (substeps * v), substeps, n_steps, n_entry, front)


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
class ProfileRoad:
    """Road columns given at common uniform knots, linear in between, flat beyond both ends.

    Elevations are taken relative to each column's first knot, where the vehicle starts in static
    equilibrium (a uniform offset of the road moves the vehicle rigidly and changes no force).
    Read with the road kernel (`app.physics.road.elevation_and_slope_at`): at a knot the slope is
    the mean of its two segments, so that the trapezoidal rule sees the exact integral of the
    piecewise-constant slope.
    """

    x0_m: float
    dx_m: float
    elevation_m: np.ndarray  # (K, R)
    static_weight: np.ndarray  # (R,)

    @classmethod
    def from_arrays(
        cls, x0_m: float, dx_m: float, elevation_m: np.ndarray, *, static: bool = True
    ) -> ProfileRoad:
        e = np.asarray(elevation_m, dtype=float)
        if e.ndim == 1:
            e = e[:, None]
        e = e - e[:1]
        weight = np.full(e.shape[1], 1.0 if static else 0.0)
        return cls(float(x0_m), float(dx_m), e, weight)

    @classmethod
    def smooth(cls, x0_m: float = 0.0) -> ProfileRoad:
        return cls.from_arrays(x0_m, KNOT_SPACING_M, np.zeros((2, 1)))

    def at(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return elevation_and_slope_at(x_m, self.x0_m, self.dx_m, self.elevation_m)


@dataclass(frozen=True, eq=False)
class CoupledSystem:
    """The matrices of the coupled system for one vehicle, bridge, speed and set of dampings."""

    vehicle: VehicleModel
    bridge: Bridge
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


def base_transition(system: CoupledSystem, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact one-step map of the uncoupled system (vehicle on a rigid road, beam unloaded).

    In first-order form ``x = (z, z')``, ``x' = A0 x + [0; I] u`` with
    ``A0 = [[0, I], [-M^-1 K0, -M^-1 C0]]`` (``K0``, ``C0``: vehicle on a rigid road and free beam,
    block-diagonal) and ``u`` a forcing per unit mass.  For ``u`` linear over a step (first-order
    hold) the exponential of ``[[A0 dt, B dt, 0], [0, 0, I], [0, 0, 0]]`` holds ``Ad = e^{A0 dt}``,
    ``Ga = int_0^dt e^{A0 s} ds B`` and ``Gb = int_0^dt e^{A0 s} (dt - s)/dt ds B`` in its first block
    row, and ``x_{n+1} = Ad x_n + (Ga - Gb) u_n + Gb u_{n+1}`` exactly; a ``u`` constant over the
    step (zero-order hold) adds ``Ga u``.  Returns ``Ad`` (D, 2n, 2n), ``Ga``, ``Gb`` (D, 2n, n).
    """
    n = system.n
    minv = np.linalg.inv(system.mass())
    K0, C0 = system.base_matrices()
    n_d = C0.shape[0]
    size = 4 * n
    Z = np.zeros((n_d, size, size))
    Z[:, :n, n : 2 * n] = np.eye(n) * dt_s
    Z[:, n : 2 * n, :n] = -(minv @ K0) * dt_s
    Z[:, n : 2 * n, n : 2 * n] = -(minv @ C0) * dt_s
    Z[:, n : 2 * n, 2 * n : 3 * n] = np.eye(n) * dt_s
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


@dataclass(frozen=True, eq=False)
class CrossingResult:
    """Histories over the time grid, per damping value (D) and road column (R).

    ``midspan_moment_nm`` and ``midspan_deflection_m`` are (D, N+1, R); ``contact_force_n`` is the
    total force of each contact on the road (D, N+1, nc, R) and ``ride_acceleration_m_s2`` the
    vertical acceleration of the vehicle's ride point (D, N+1, R); both are None unless ``detail``.
    """

    grid: TimeGrid
    damping_ns_m: np.ndarray
    m0_nm: float
    midspan_moment_nm: np.ndarray
    midspan_deflection_m: np.ndarray
    contact_force_n: np.ndarray | None
    ride_acceleration_m_s2: np.ndarray | None
    static_contact_force_n: np.ndarray

    @property
    def daf(self) -> np.ndarray:
        """Eq. (13): ``max_t M(L/2, t) / M0``, (D, R)."""
        return self.midspan_moment_nm.max(axis=1) / self.m0_nm

    @property
    def max_deflection_m(self) -> np.ndarray:
        return self.midspan_deflection_m.max(axis=1)

    @property
    def rms_dynamic_contact_force_n(self) -> np.ndarray:
        """RMS over the whole run of each contact's force minus its static value, (D, nc, R)."""
        if self.contact_force_n is None:
            raise ValueError("run with detail=True for contact forces")
        dynamic = self.contact_force_n - self.static_contact_force_n[None, None, :, None]
        return np.sqrt(np.mean(dynamic**2, axis=1))

    @property
    def rms_ride_acceleration_m_s2(self) -> np.ndarray:
        """RMS over the whole run of the ride-point acceleration (tractor body), (D, R)."""
        if self.ride_acceleration_m_s2 is None:
            raise ValueError("run with detail=True for the ride acceleration")
        return np.sqrt(np.mean(self.ride_acceleration_m_s2**2, axis=1))


def _chunk_steps(n_d: int, n_state: int, n_cols: int) -> int:
    return int(max(8, min(512, CHUNK_BYTES // (8 * n_d * n_state * max(n_cols, 1) * 3))))


def _road_rate(elevation: np.ndarray, dt_s: float) -> np.ndarray:
    """dr/dt over each step, constant because r is linear between steps: (c, nc, R) from (c+1, nc, R)."""
    return np.diff(elevation, axis=0) / dt_s


def run_approach(
    system: CoupledSystem,
    grid: TimeGrid,
    road: RoadInput,
    base: tuple[np.ndarray, np.ndarray, np.ndarray],
    sink: dict[str, np.ndarray],
) -> np.ndarray:
    """Integrate the vehicle alone over steps 0..grid.n_entry, exactly (``base_transition``).

    Returns the vehicle state ``(y, y')`` at ``n_entry``, (D, 2nv, R); writes the contact forces and
    ride acceleration of every step into ``sink["force"]`` and ``sink["ride"]``, and the state itself
    into ``sink["state"]`` (n_entry+1, D, 2nv, R), when they are there (time axis first, as in
    ``run_deck``).
    """
    veh = system.vehicle
    nv, n, n_d = veh.n_dof, system.n, system.damping_ns_m.shape[0]
    n_cols = road.static_weight.shape[0]
    state = np.zeros((n_d, 2 * nv, n_cols))
    detail = "force" in sink
    if detail:
        _approach_outputs(system, grid, road, np.arange(1), state[None], sink)
    if "state" in sink:
        sink["state"][0] = state
    Ad, Ga, Gb = base
    rows = np.r_[0:nv, n : n + nv]  # the vehicle's (y, y') in the coupled state: A0 is block-diagonal
    Ad = Ad[:, rows][:, :, rows]
    minv_At = np.linalg.inv(veh.mass) @ veh.contact_rows.T  # forcing per unit mass of contact forces
    kc, cc = veh.contact_stiffness_n_m, system.contact_damping
    G_r = -((Ga - Gb)[:, rows, :nv] @ minv_At) * kc  # (D, 2nv, nc)
    G_r1 = -(Gb[:, rows, :nv] @ minv_At) * kc
    # one product per chunk: the maps of r_n, r_{n+1} and (for contact dampers) dr/dt side by side
    G = np.concatenate(
        [G_r, G_r1] + ([-(Ga[:, rows, :nv] @ minv_At) * cc[:, None, :]] if cc.any() else []), -1
    )
    offsets = veh.contact_offset_m
    chunk = _chunk_steps(n_d, 2 * nv, n_cols)
    for start in range(0, grid.n_entry, chunk):
        steps = np.arange(start, min(start + chunk, grid.n_entry) + 1)
        r, _ = road.at(grid.front_x_m[steps][:, None] - offsets)  # (c+1, nc, R)
        inputs = [r[:-1], r[1:]] + ([_road_rate(r, grid.dt_s)] if cc.any() else [])
        W = G @ np.concatenate(inputs, axis=1)[:, None]
        hist = np.empty((len(steps), n_d, 2 * nv, n_cols))
        hist[0] = state
        for k in range(len(steps) - 1):
            np.matmul(Ad, hist[k], out=hist[k + 1])
            hist[k + 1] += W[k]
        state = hist[-1]
        if detail:
            _approach_outputs(system, grid, road, steps[1:], hist[1:], sink)
        if "state" in sink:
            sink["state"][steps[1:]] = hist[1:]
    return state


def _approach_outputs(
    system: CoupledSystem,
    grid: TimeGrid,
    road: RoadInput,
    steps: np.ndarray,
    hist: np.ndarray,
    out: dict[str, np.ndarray],
) -> None:
    veh = system.vehicle
    nv = veh.n_dof
    A, kc, cc = veh.contact_rows, veh.contact_stiffness_n_m, system.contact_damping
    r, slope = road.at(grid.front_x_m[steps][:, None] - veh.contact_offset_m)
    y, yd = hist[:, :, :nv], hist[:, :, nv:]
    dynamic = kc[None, None, :, None] * (A @ y + r[:, None]) + cc[None, :, :, None] * (
        A @ yd + system.speed_m_s * slope[:, None]
    )
    K = veh.stiffness
    C = veh.suspension_damping(system.damping_ns_m)
    acc = np.linalg.inv(veh.mass) @ (-(K @ y) - C[None] @ yd - A.T @ dynamic)
    out["force"][steps] = road.static_weight * veh.static_contact_force_n[None, None, :, None] + dynamic
    out["ride"][steps] = veh.ride_row @ acc


def run_deck(
    system: CoupledSystem,
    grid: TimeGrid,
    road: RoadInput,
    base: tuple[np.ndarray, np.ndarray, np.ndarray],
    vehicle_state: np.ndarray,
    sink: dict[str, np.ndarray],
    *,
    moment_form: str = "mode-acceleration",
    form: Literal["auto", "maps", "direct"] = "auto",
) -> None:
    """Integrate the coupled system from ``grid.n_entry`` to the end (``deck_transition``), from the
    vehicle state (D, 2nv, R) with the beam at rest.  Two forms of the same step: for many road
    columns (a response set's) the one-step maps are formed once per step and applied to every
    column (``"maps"``); for a few (a verify's one) the step is applied to the state directly,
    which needs ~1/6 of the arithmetic per step and damping (``"direct"``); ``"auto"`` picks by
    `DIRECT_MAX_COLUMNS`.  Writes the histories at steps n_entry+1..n_steps
    into the arrays of ``sink`` (time axis first): ``moment`` and ``deflection`` (N+1, D, R), and when
    present ``force`` (N+1, D, nc, R) and ``ride`` (N+1, D, R).
    """
    veh = system.vehicle
    nv, n = system.nv, system.n
    n_d, n_cols = vehicle_state.shape[0], vehicle_state.shape[2]
    kc, cc = veh.contact_stiffness_n_m, system.contact_damping
    state = np.zeros((n_d, 2 * n, n_cols))
    state[:, :nv] = vehicle_state[:, :nv]
    state[:, n : n + nv] = vehicle_state[:, nv:]
    chunk = _chunk_steps(n_d, 2 * n, n_cols)
    direct = form == "direct" or (form == "auto" and n_cols <= DIRECT_MAX_COLUMNS)
    Ad, Ga, Gb = base
    Gab = Ga - Gb
    minv = np.linalg.inv(system.mass())
    for start in range(grid.n_entry, grid.n_steps, chunk):
        steps = np.arange(start, min(start + chunk, grid.n_steps) + 1)
        x = grid.front_x_m[steps][:, None] - veh.contact_offset_m  # (c+1, nc)
        r, slope = road.at(x)
        hist = np.empty((len(steps), n_d, 2 * n, n_cols))
        hist[0] = state
        if direct:
            J, GbY, B, b = deck_coupling(system, base, x)
            # what the forcing adds to the right-hand side of each step (`deck_transition`)
            f = ((B * kc) @ r)[:, None] + b[:, None, :, None] * road.static_weight  # (c+1, 1, n, R)
            P = (Gab @ minv) @ f[:-1] + (Gb @ minv) @ f[1:]
            if cc.any():
                B_mid_cc = 0.5 * (B[:-1] + B[1:])[:, None] * cc[None, :, None, :]
                P += (Ga @ minv) @ (B_mid_cc @ _road_rate(r, grid.dt_s)[:, None])
            for k in range(len(steps) - 1):
                u = Ad @ hist[k] - Gab @ (J[k] @ hist[k]) + P[k]
                np.subtract(u, GbY[k] @ (J[k + 1] @ u), out=hist[k + 1])
        else:
            T, E, F, H, B, b = deck_transition(system, base, x)
            f = ((B * kc) @ r)[:, None] + b[:, None, :, None] * road.static_weight
            W = E @ f[:-1] + F @ f[1:]
            if cc.any():  # contact dampers see dr/dt, constant over each step
                B_mid_cc = 0.5 * (B[:-1] + B[1:])[:, None] * cc[None, :, None, :]  # (c, D, n, nc)
                W += H @ (B_mid_cc @ _road_rate(r, grid.dt_s)[:, None])
            for k in range(len(steps) - 1):
                np.matmul(T[k], hist[k], out=hist[k + 1])
                hist[k + 1] += W[k]
        state = hist[-1]
        _deck_outputs(system, steps[1:], x[1:], r[1:], slope[1:], hist[1:], road, moment_form, sink)


def _deck_outputs(
    system: CoupledSystem,
    steps: np.ndarray,
    x: np.ndarray,
    r: np.ndarray,
    slope: np.ndarray,
    hist: np.ndarray,
    road: RoadInput,
    moment_form: str,
    out: dict[str, np.ndarray],
) -> None:
    veh, br = system.vehicle, system.bridge
    nv, n = system.nv, system.n
    A, kc, cc = veh.contact_rows, veh.contact_stiffness_n_m, system.contact_damping
    z, zd = hist[:, :, :n], hist[:, :, n:]
    q, qd = z[:, :, nv:], zd[:, :, nv:]
    phi, dphi = br.mode_shapes(x), br.mode_slopes(x)
    deck_disp = phi[:, None] @ q
    deck_vel = phi[:, None] @ qd + system.speed_m_s * (dphi[:, None] @ q)
    dynamic = kc[None, None, :, None] * (A @ z[:, :, :nv] - deck_disp + r[:, None]) + cc[None, :, :, None] * (
        A @ zd[:, :, :nv] - deck_vel + system.speed_m_s * slope[:, None]
    )
    force = road.static_weight * veh.static_contact_force_n[None, None, :, None] + dynamic
    # accelerations from the equations of motion, the contact forces written out in full
    mb = br.modal_mass_kg
    omega, zeta = br.omega_rad_s[None, None, :, None], br.damping_ratio
    qdd = (np.swapaxes(phi, 1, 2)[:, None] @ force) / mb - 2.0 * zeta * omega * qd - omega**2 * q
    mid = 0.5 * br.span_m
    inertia = qdd if moment_form == "paper" else qdd + 2.0 * zeta * omega * qd
    influence = influence_moment(br.span_m, mid, x)[:, None, None, :]  # (c, 1, 1, nc)
    moment = (influence @ force)[:, :, 0] - br.moment_coefficients(mid) @ inertia
    out["moment"][steps] = moment
    out["deflection"][steps] = np.sin(br.mode_numbers * np.pi / 2) @ q
    if "force" in out:
        veh_acc = np.linalg.inv(veh.mass) @ (
            -(veh.stiffness @ z[:, :, :nv])
            - veh.suspension_damping(system.damping_ns_m)[None] @ zd[:, :, :nv]
            - A.T @ dynamic
        )
        out["force"][steps] = force
        out["ride"][steps] = veh.ride_row @ veh_acc


def simulate_crossing(
    vehicle: VehicleModel,
    bridge: Bridge,
    crossing: Crossing,
    road: RoadInput | None = None,
    damping_ns_m: np.ndarray | list[float] | float | None = None,
    *,
    detail: bool = True,
) -> CrossingResult:
    """Full time-domain simulation of a crossing for several dampings and road columns at once.

    Parameters
    ----------
    vehicle, bridge : the assembled vehicle and the beam.
    crossing : speed [km/h], start position of the front contact [m] (<= 0) and time-step bound.
    road : road columns (default: one smooth-road column carrying the static loads).
    damping_ns_m : controllable damping values [N s/m] (default: the vehicle's passive value).
    detail : also keep contact forces and ride-point acceleration.
    """
    if road is None:
        road = ProfileRoad.smooth(crossing.start_x_m)
    dampings = np.atleast_1d(
        np.asarray(vehicle.passive_damping_ns_m if damping_ns_m is None else damping_ns_m, dtype=float)
    )
    if dampings.ndim != 1 or not np.all(np.isfinite(dampings)) or np.any(dampings < 0):
        raise CrossingError(f"damping values must be finite and >= 0, got {dampings}")
    grid = time_grid(vehicle, bridge, crossing)
    system = CoupledSystem(vehicle, bridge, crossing.speed_m_s, dampings)
    base = base_transition(system, grid.dt_s)
    n_t, n_d, n_cols = grid.n_steps + 1, dampings.shape[0], road.static_weight.shape[0]
    # the beam is unloaded on the approach: its moment and deflection stay exactly zero there
    sink = {"moment": np.zeros((n_t, n_d, n_cols)), "deflection": np.zeros((n_t, n_d, n_cols))}
    if detail:
        sink["force"] = np.empty((n_t, n_d, vehicle.n_contacts, n_cols))
        sink["ride"] = np.empty((n_t, n_d, n_cols))
    state = run_approach(system, grid, road, base, sink)
    run_deck(system, grid, road, base, state, sink, moment_form=crossing.moment_form)
    moment = sink["moment"].transpose(1, 0, 2)
    deflection = sink["deflection"].transpose(1, 0, 2)
    force = sink["force"].transpose(1, 0, 2, 3) if detail else None
    ride = sink["ride"].transpose(1, 0, 2) if detail else None
    m0 = max_static_midspan_moment_nm(bridge.span_m, vehicle.static_contact_force_n, vehicle.contact_offset_m)
    return CrossingResult(
        grid=grid,
        damping_ns_m=dampings,
        m0_nm=m0,
        midspan_moment_nm=moment,
        midspan_deflection_m=deflection,
        contact_force_n=force,
        ride_acceleration_m_s2=ride,
        static_contact_force_n=vehicle.static_contact_force_n,
    )
