"""Crossing simulation of the coupled vehicle-beam system: load effects, midspan moment (10)-(12')
and DAF (13).

The coupled system, its conventions and equations are in :mod:`app.physics.coupling`; the beam is
any `ModalDeck`: today's simply supported `Bridge` (closed-form sines) or a bridge as built's
`app.physics.fe_beam.ModalBeam`.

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
It is a `Bridge`'s (``midspan_moment_nm``, as stored response sets have it).

Effects.  Every crossing also gives the histories of a tuple of load effects
(:mod:`app.physics.effects`; default: a `Bridge`'s midspan moment, a structure's moments at each
span's middle, each interior support and each fixed end) in the same mode-acceleration form, each
one's static extreme over all vehicle positions, and its dynamic extreme of that sign: its DAF is
their ratio, and the largest DAF is the governing effect's.  The dynamic extreme is the largest
value at the time steps, or also between them (:mod:`app.physics.interstep`), as
``Crossing.effect_peaks`` says: by default between them for a structure, and at the steps for a
`Bridge`, whose answers (verify, reproduce, response sets) are stored and compared as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from app.physics.beam import Bridge, influence_moment, max_static_midspan_moment_nm
from app.physics.coupling import (
    CoupledSystem,
    ModalDeck,
    RoadInput,
    base_transition,
    contact_forces,
    deck_coupling,
    deck_transition,
    effect_values,
    modal_inertia,
)
from app.physics.effects import LoadEffects, load_effects, static_extremes
from app.physics.fe_beam import ModalBeam
from app.physics.influence import Effect
from app.physics.interstep import PeakTracker, refine_extremes
from app.physics.road import KNOT_SPACING_M, elevation_and_slope_at
from app.physics.vehicle import VehicleModel

__all__ = [
    "CoupledSystem",
    "Crossing",
    "CrossingError",
    "CrossingResult",
    "ModalDeck",
    "ProfileRoad",
    "RoadInput",
    "TimeGrid",
    "base_transition",
    "deck_coupling",
    "deck_transition",
    "run_approach",
    "run_deck",
    "simulate_crossing",
    "time_grid",
]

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
    # where an effect's dynamic extreme is looked for: "auto" is "between-steps" for a structure and
    # "at-steps" for a `Bridge` (module docstring)
    effect_peaks: Literal["auto", "at-steps", "between-steps"] = "auto"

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
        if self.effect_peaks not in ("auto", "at-steps", "between-steps"):
            raise CrossingError(
                f"effect_peaks must be 'auto', 'at-steps' or 'between-steps', got {self.effect_peaks!r}"
            )

    def peaks_between_steps(self, bridge: ModalDeck) -> bool:
        if self.effect_peaks == "auto":
            return not isinstance(bridge, Bridge)
        return self.effect_peaks == "between-steps"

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


def time_grid(vehicle: VehicleModel, bridge: ModalDeck, crossing: Crossing) -> TimeGrid:
    """The crossing's time grid: from the start until the last contact leaves the deck."""
    v = crossing.speed_m_s
    substeps = max(1, math.ceil(crossing.knot_spacing_m / (v * crossing.dt_max_s) - 1e-9))
    step_m = crossing.knot_spacing_m / substeps
    travel_m = bridge.deck_length_m + vehicle.length_m - crossing.start_x_m
    n_steps = math.ceil(travel_m / step_m - 1e-9)
    # exact multiples of the step, so a contact on a knot is at the knot to rounding
    front = crossing.start_x_m + np.arange(n_steps + 1) * step_m
    n_entry = max(0, math.ceil(-crossing.start_x_m / step_m - 1e-9) - 1)
    return TimeGrid(crossing.knot_spacing_m / (substeps * v), substeps, n_steps, n_entry, front)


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
class CrossingResult:
    """Histories over the time grid, per damping value (D) and road column (R).

    ``midspan_moment_nm`` (a `Bridge`'s only) and ``midspan_deflection_m`` (at the deck's middle,
    as a modal sum) are (D, N+1, R); ``contact_force_n`` is the total force of each contact on the
    road (D, N+1, nc, R) and ``ride_acceleration_m_s2`` the vertical acceleration of the vehicle's
    ride point (D, N+1, R); both are None unless ``detail``.

    ``effect_history`` (E, D, N+1, R) holds effect k's history in the midspan moment's layout, so
    whatever reads one history reads any effect's; ``static_extreme`` (E,) and ``dynamic_extreme``
    (E, D, R) are in each effect's units (N m, N or m; module docstring).  ``m0_nm`` is a `Bridge`'s
    M0 of eq. (13), and a structure's first moment effect's static extreme (NaN without one).
    """

    grid: TimeGrid
    damping_ns_m: np.ndarray
    m0_nm: float
    bridge_midspan_moment_nm: np.ndarray | None
    midspan_deflection_m: np.ndarray
    contact_force_n: np.ndarray | None
    ride_acceleration_m_s2: np.ndarray | None
    static_contact_force_n: np.ndarray
    effects: tuple[Effect, ...]
    effect_history: np.ndarray
    static_extreme: np.ndarray
    dynamic_extreme: np.ndarray

    @property
    def midspan_moment_nm(self) -> np.ndarray:
        if self.bridge_midspan_moment_nm is None:
            raise ValueError("a structure's crossing has effect histories (effect_history), not this")
        return self.bridge_midspan_moment_nm

    @property
    def daf(self) -> np.ndarray:
        """A `Bridge`'s eq. (13) at the time steps, ``max_t M(L/2, t) / M0`` (D, R), as its stored
        answers have it; a structure's `governing_daf`."""
        if self.bridge_midspan_moment_nm is None:
            return self.governing_daf
        return self.bridge_midspan_moment_nm.max(axis=1) / self.m0_nm

    @property
    def effect_daf(self) -> np.ndarray:
        """Each effect's DAF (E, D, R): its dynamic extreme of its static extreme's sign over that
        extreme, so a hogging moment's is a positive ratio like a sagging one's."""
        return self.dynamic_extreme / self.static_extreme[:, None, None]

    @property
    def governing_effect(self) -> np.ndarray:
        """(D, R) the index of the effect of the largest DAF."""
        return np.argmax(self.effect_daf, axis=0)

    @property
    def governing_daf(self) -> np.ndarray:
        return self.effect_daf.max(axis=0)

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
    effects: LoadEffects | None = None,
    peaks: PeakTracker | None = None,
) -> None:
    """Integrate the coupled system from ``grid.n_entry`` to the end (``deck_transition``), from the
    vehicle state (D, 2nv, R) with the beam at rest.  Two forms of the same step: for many road
    columns (a response set's) the one-step maps are formed once per step and applied to every
    column (``"maps"``); for a few (a verify's one) the step is applied to the state directly,
    which needs ~1/6 of the arithmetic per step and damping (``"direct"``); ``"auto"`` picks by
    `DIRECT_MAX_COLUMNS`.  Writes the histories at steps n_entry+1..n_steps
    into the arrays of ``sink`` (time axis first) that are there: ``moment`` (a `Bridge`'s) and
    ``deflection`` (N+1, D, R), ``force`` (N+1, D, nc, R) and ``ride`` (N+1, D, R), and ``effects``
    (E, N+1, D, R) of ``effects``; ``peaks`` is given each step's effects and state.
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
        _deck_outputs(system, steps[1:], x[1:], r[1:], slope[1:], hist[1:], road, moment_form, sink, effects)
        if peaks is not None:
            peaks.add(steps[1:], sink["effects"][:, steps[1:]], hist[1:])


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
    effects: LoadEffects | None = None,
) -> None:
    veh, br = system.vehicle, system.bridge
    nv, n = system.nv, system.n
    A = veh.contact_rows
    z, zd = hist[:, :, :n], hist[:, :, n:]
    q = z[:, :, nv:]
    static = road.static_weight * veh.static_contact_force_n[None, None, :, None]
    force, dynamic, phi = contact_forces(system, x, r, slope, z, zd, static, system.contact_damping[None])
    inertia = modal_inertia(system, phi, force, z, zd, moment_form)
    if "moment" in out:
        assert isinstance(br, Bridge), "the midspan moment of eq. (12') is a simply supported span's"
        mid = 0.5 * br.span_m
        influence = influence_moment(br.span_m, mid, x)[:, None, None, :]  # (c, 1, 1, nc)
        out["moment"][steps] = (influence @ force)[:, :, 0] - br.moment_coefficients(mid) @ inertia
    if "deflection" in out:
        if isinstance(br, Bridge):
            out["deflection"][steps] = np.sin(br.mode_numbers * np.pi / 2) @ q
        else:
            out["deflection"][steps] = br.mode_shapes(np.array(0.5 * br.deck_length_m)) @ q
    if "effects" in out:
        assert effects is not None, "a sink with effects needs the effects"
        out["effects"][:, steps] = effect_values(effects, x, force, inertia).transpose(2, 0, 1, 3)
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
    bridge: Bridge | ModalBeam,
    crossing: Crossing,
    road: RoadInput | None = None,
    damping_ns_m: np.ndarray | list[float] | float | None = None,
    *,
    detail: bool = True,
    effects: LoadEffects | None = None,
) -> CrossingResult:
    """Full time-domain simulation of a crossing for several dampings and road columns at once.

    Parameters
    ----------
    vehicle, bridge : the assembled vehicle and the beam (a simply supported `Bridge`, or the
        `ModalBeam` of a bridge as built).
    crossing : speed [km/h], start position of the front contact [m] (<= 0), time-step bound, and
        where effects' extremes are looked for.
    road : road columns (default: one smooth-road column carrying the static loads).
    damping_ns_m : controllable damping values [N s/m] (default: the vehicle's passive value).
    detail : also keep contact forces and ride-point acceleration.
    effects : the load effects (`app.physics.effects.load_effects`; default: the bridge's default ones).
    """
    if road is None:
        road = ProfileRoad.smooth(crossing.start_x_m)
    dampings = np.atleast_1d(
        np.asarray(vehicle.passive_damping_ns_m if damping_ns_m is None else damping_ns_m, dtype=float)
    )
    if dampings.ndim != 1 or not np.all(np.isfinite(dampings)) or np.any(dampings < 0):
        raise CrossingError(f"damping values must be finite and >= 0, got {dampings}")
    if effects is None:
        effects = load_effects(bridge)
    if effects.coefficients.shape[1] != bridge.n_modes or effects.deck_length_m != bridge.deck_length_m:
        raise CrossingError("effects: built for another bridge (its modes or deck length differ)")
    grid = time_grid(vehicle, bridge, crossing)
    system = CoupledSystem(vehicle, bridge, crossing.speed_m_s, dampings)
    base = base_transition(system, grid.dt_s)
    n_t, n_d, n_cols = grid.n_steps + 1, dampings.shape[0], road.static_weight.shape[0]
    loads, offsets = vehicle.static_contact_force_n, vehicle.contact_offset_m
    static = static_extremes(effects, loads, offsets)
    sign = np.where(static >= 0.0, 1.0, -1.0)
    # the beam is unloaded on the approach: its effects and deflection stay exactly zero there
    sink = {
        "deflection": np.zeros((n_t, n_d, n_cols)),
        "effects": np.zeros((effects.n_effects, n_t, n_d, n_cols)),
    }
    if isinstance(bridge, Bridge):
        sink["moment"] = np.zeros((n_t, n_d, n_cols))
    if detail:
        sink["force"] = np.empty((n_t, n_d, vehicle.n_contacts, n_cols))
        sink["ride"] = np.empty((n_t, n_d, n_cols))
    state = run_approach(system, grid, road, base, sink)
    peaks = None
    if crossing.peaks_between_steps(bridge):
        entry = np.zeros((n_d, 2 * system.n, n_cols))
        entry[:, : system.nv] = state[:, : system.nv]
        entry[:, system.n : system.n + system.nv] = state[:, system.nv :]
        peaks = PeakTracker(sign, grid.n_entry, entry)
    run_deck(
        system, grid, road, base, state, sink, moment_form=crossing.moment_form, effects=effects, peaks=peaks
    )
    history = sink["effects"].transpose(0, 2, 1, 3)
    dynamic = (history * sign[:, None, None, None]).max(axis=2)  # (E, D, R), signed
    if peaks is not None:
        peaks.finish()
        between = refine_extremes(
            system, effects, road, grid.front_x_m, grid.dt_s, grid.n_entry, peaks, crossing.moment_form
        )
        dynamic = np.maximum(dynamic, between)
    if isinstance(bridge, Bridge):
        moment = sink["moment"].transpose(1, 0, 2)
        m0 = max_static_midspan_moment_nm(bridge.span_m, loads, offsets)
    else:
        moment = None
        first = effects.first_moment()
        m0 = float(static[first]) if first is not None else math.nan
    return CrossingResult(
        grid=grid,
        damping_ns_m=dampings,
        m0_nm=m0,
        bridge_midspan_moment_nm=moment,
        midspan_deflection_m=sink["deflection"].transpose(1, 0, 2),
        contact_force_n=sink["force"].transpose(1, 0, 2, 3) if detail else None,
        ride_acceleration_m_s2=sink["ride"].transpose(1, 0, 2) if detail else None,
        static_contact_force_n=vehicle.static_contact_force_n,
        effects=effects.effects,
        effect_history=history,
        static_extreme=static,
        dynamic_extreme=dynamic * sign[:, None, None],
    )
