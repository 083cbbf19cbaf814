"""Unit-ramp response sets: what the DAE method precomputes per bridge, vehicle and grid (notes §4).

For one speed and damping the midspan moment is linear in the road (see :mod:`app.physics.crossing`):

    M(t) = M_f(t) + sum_k s_k dM_unit(k, t)                                        (18)

over the ramps k = 0..K-1 at the knots ``x_k = -approach + 0.1 k`` up to the deck's end.  A response
set stores, for a grid of speeds and dampings, what (18) needs, in a form that is exact by linearity
and time invariance (up to the integrator's error) and far smaller than K full histories:

* Entry states.  While every contact is on the rigid approach the vehicle is time-invariant, so the
  vehicle state at deck entry (step ``n_e``) due to ramp k is the state ``n_e - k S`` steps after it
  was reached of the response to the ramp at the first knot (S = time steps per knot): ONE
  vehicle-only run gives the entry state ``e_k`` of every approach ramp.  A ramp that the last contact
  has fully passed by entry leaves a uniform fall ``h`` of the road ahead, which moves the vehicle
  rigidly by ``h u`` (``K_v u = 0``, ``A u = 1``) with no force, so its entry state is counted
  relative to that translation and the road after it is flat.
* Deck phase.  ``dM_unit(k) = Psi e_k + D_k``: ``Psi`` (rows, 2nv) is the deck-phase response to a
  unit vehicle state at entry on a flat road without static loads, and ``D_k`` the deck-phase
  response to ramp k with the vehicle at rest at entry, non-zero only for the "direct" ramps that
  some contact still has ahead at entry (from one vehicle length before the deck to its end).
  For the paper's truck that is 204 direct columns instead of 600 ramps, and no run over the
  approach per ramp.
* Rows.  The max of (18) is taken over the deck-phase steps.  Steps where the static moment is at
  least ``window_fraction`` of M0 are kept at every time step (every peak measured sits where it
  is at least 0.61 M0: benchmarks/dae_rows.py); outside that window only the steps at knots are kept, so a
  query can tell when a peak outside the window might have been missed.
* Grid.  Speeds are nodes uniform in ``log v`` (1.16 % apart by default: 0.69 km/h at 60 km/h,
  1.39 km/h at 120 km/h), interpolated with cubic Lagrange weights at fixed positions of the rows.
  The error comes from the phase ``omega d / v`` of oscillations excited a distance d earlier,
  whose sensitivity to speed falls as ``1/v^2``, so nodes uniform in slowness ``1/v`` looked
  natural; but the amplitudes grow with speed (and peak where axle spacings match the bridge's
  period), so nodes uniform in slowness left the worst errors at the top of the range, and
  uniform 1 km/h nodes left them at the bottom.  Geometric spacing sits between the two
  (benchmarks/README.md).  Dampings are
  Chebyshev-Lobatto nodes in ``theta = c/(c + c_ref)``: the controllable damper is a rank-one term
  of C, so for a time-invariant system each frequency's response is a Moebius function of c.  Its
  pole moves with frequency, so one ``c_ref`` is a heuristic, but a measured one: 7 nodes in theta
  give 1.5e-4 where 11 nodes in c give 1e-3 (benchmarks/dae_damping_nodes.py).

All moments are stored divided by M0, so that (18) over the rows directly gives DAE.  Every array of a
speed node (a "block") is computed independently, so blocks can be computed by different workers.
"""

from __future__ import annotations

import functools
import hashlib
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, overload

import numpy as np

from app.physics.beam import Bridge, max_static_midspan_moment_nm, static_midspan_moment_nm
from app.physics.crossing import (
    CoupledSystem,
    Crossing,
    TimeGrid,
    _chunk_steps,
    base_transition,
    run_approach,
    run_deck,
    time_grid,
)
from app.physics.ramps import H_UNIT_M, UnitRampRoad
from app.physics.road import KNOT_SPACING_M
from app.physics.rowdot import add_rows, add_stencil_rows, query_vectors
from app.physics.vehicle import VehicleModel

# Speeds and dampings a response set may span: the physics is valid outside, but a set is a product
# promise ("tested to these accuracies"), so its grid is kept to what has been measured.
SPEED_LIMITS_KMH = (5.0, 200.0)
DAMPING_LIMITS_KNS_M = (0.5, 200.0)


class ResponseError(ValueError):
    """An invalid response-set grid or a query it cannot answer; the message names the field."""


class QueryError(ResponseError):
    """A query that a set cannot answer because of one of the query's inputs.  ``argument`` is the
    name of that input, as the query functions name their parameters (``profile``, ``speed_kmh``,
    ``speed_uncertainty_kmh``, ``passive_damping_kns_m``, ``damping_kns_m``)."""

    def __init__(self, argument: str, message: str) -> None:
        super().__init__(message)
        self.argument = argument


@dataclass(frozen=True)
class ResponseGrid:
    """What a response set covers, and how finely: the choices, not the computed numbers.

    The defaults are the required range (60-120 km/h, 5-45 kNs/m, 50 m approach) at the resolution
    measured in benchmarks/README.md to meet its accuracy targets.
    """

    speed_min_kmh: float = 60.0
    speed_max_kmh: float = 120.0
    n_speeds: int = 61
    damping_min_kns_m: float = 5.0
    damping_max_kns_m: float = 45.0
    n_dampings: int = 7
    damping_scale_kns_m: float = 10.0
    approach_m: float = 50.0
    dt_max_s: float = 1e-3
    window_fraction: float = 0.3
    moment_form: Literal["mode-acceleration", "paper"] = "mode-acceleration"

    def __post_init__(self) -> None:
        def need(ok: bool, message: str) -> None:
            if not ok:
                raise ResponseError(message)

        lo, hi = SPEED_LIMITS_KMH
        for name in ("speed_min_kmh", "speed_max_kmh"):
            value = getattr(self, name)
            need(math.isfinite(value) and lo <= value <= hi, f"{name} must be in [{lo}, {hi}], got {value}")
        need(
            self.speed_min_kmh < self.speed_max_kmh,
            f"speed_min_kmh must be < speed_max_kmh, got {self.speed_min_kmh} and {self.speed_max_kmh}",
        )
        lo, hi = DAMPING_LIMITS_KNS_M
        for name in ("damping_min_kns_m", "damping_max_kns_m"):
            value = getattr(self, name)
            need(math.isfinite(value) and lo <= value <= hi, f"{name} must be in [{lo}, {hi}], got {value}")
        need(
            self.damping_min_kns_m < self.damping_max_kns_m,
            "damping_min_kns_m must be < damping_max_kns_m, "
            f"got {self.damping_min_kns_m} and {self.damping_max_kns_m}",
        )
        need(2 <= self.n_speeds <= 400, f"n_speeds must be in 2..400, got {self.n_speeds}")
        need(2 <= self.n_dampings <= 64, f"n_dampings must be in 2..64, got {self.n_dampings}")
        need(
            math.isfinite(self.damping_scale_kns_m) and self.damping_scale_kns_m > 0,
            f"damping_scale_kns_m must be > 0, got {self.damping_scale_kns_m}",
        )
        need(
            math.isfinite(self.approach_m) and 0 <= self.approach_m <= 1000,
            f"approach_m must be in [0, 1000], got {self.approach_m}",
        )
        need(
            abs(self.approach_m / KNOT_SPACING_M - round(self.approach_m / KNOT_SPACING_M)) < 1e-9,
            f"approach_m must be a multiple of the {KNOT_SPACING_M} m knot spacing, got {self.approach_m}",
        )
        need(
            math.isfinite(self.dt_max_s) and 1e-5 <= self.dt_max_s <= 0.01,
            f"dt_max_s must be in [1e-5, 0.01] s, got {self.dt_max_s}",
        )
        need(
            math.isfinite(self.window_fraction) and 0 <= self.window_fraction < 1,
            f"window_fraction must be in [0, 1), got {self.window_fraction}",
        )
        need(
            self.moment_form in ("mode-acceleration", "paper"),
            f"moment_form must be 'mode-acceleration' or 'paper', got {self.moment_form!r}",
        )

    @property
    def start_x_m(self) -> float:
        return -self.approach_m

    @property
    def substeps(self) -> int:
        """Time steps per 0.1 m knot, the same at every speed so that all speeds share one position
        grid (set by the slowest speed and ``dt_max_s``)."""
        v_min = self.speed_min_kmh / 3.6
        return max(1, math.ceil(KNOT_SPACING_M / (v_min * self.dt_max_s) - 1e-9))

    def speed_nodes_kmh(self) -> np.ndarray:
        """Speeds uniform in log(speed), ascending, both ends included (see the module docstring)."""
        nodes = np.geomspace(self.speed_min_kmh, self.speed_max_kmh, self.n_speeds)
        nodes[0], nodes[-1] = self.speed_min_kmh, self.speed_max_kmh
        return nodes

    def theta(self, damping_kns_m: np.ndarray | float) -> np.ndarray:
        """The interpolation variable ``theta = c/(c + c_ref)`` (see module docstring)."""
        c = np.asarray(damping_kns_m, dtype=float)
        return c / (c + self.damping_scale_kns_m)

    def theta_nodes(self) -> np.ndarray:
        """Chebyshev-Lobatto nodes in theta over the damping range, ascending, both ends included."""
        a, b = self.theta(self.damping_min_kns_m), self.theta(self.damping_max_kns_m)
        t = -np.cos(np.pi * np.arange(self.n_dampings) / (self.n_dampings - 1))
        return a + (b - a) * (t + 1.0) / 2.0

    def damping_nodes_kns_m(self) -> np.ndarray:
        theta = self.theta_nodes()
        nodes = self.damping_scale_kns_m * theta / (1.0 - theta)
        nodes[0], nodes[-1] = self.damping_min_kns_m, self.damping_max_kns_m
        return nodes

    def crossing(self, speed_kmh: float) -> Crossing:
        """The crossing whose time grid the set uses at ``speed_kmh``: a full simulation with it is
        directly comparable with the set's DAE (same start, same steps)."""
        v = speed_kmh / 3.6
        return Crossing(
            speed_kmh,
            start_x_m=self.start_x_m,
            dt_max_s=KNOT_SPACING_M / (self.substeps * v),
            moment_form=self.moment_form,
        )

    def as_dict(self) -> dict[str, float | int | str]:
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


@dataclass(frozen=True, eq=False)
class ResponseLayout:
    """Where things sit in a set's arrays; follows from the vehicle, bridge and grid alone.

    Rows are deck-phase time steps (front contact at ``row_front_x_m``), ``in_window`` marks those
    kept at every step.  The first ``n_coarse`` rows, in step order, are the coarse rows (the steps
    at which the front contact is on a knot); the other rows follow in step order, so a query can
    evaluate the coarse rows first and then only the fine rows near a peak (:mod:`app.physics.dae`).
    Ramps ``0..n_ramps-1`` start at ``ramp_x_m``; the last ``n_direct`` of them have direct columns.
    Columns of a block's ``moment`` are ``[smooth road, 2nv entry-state components, n_direct direct
    ramps]``.
    """

    substeps: int
    step_m: float
    n_entry: int
    n_steps: int
    row_steps: np.ndarray
    row_front_x_m: np.ndarray
    in_window: np.ndarray
    ramp_x_m: np.ndarray
    n_direct: int
    n_state: int
    rigid_translation: np.ndarray
    n_coarse: int

    @property
    def n_ramps(self) -> int:
        return int(self.ramp_x_m.shape[0])

    @property
    def n_rows(self) -> int:
        return int(self.row_steps.shape[0])

    @property
    def n_columns(self) -> int:
        return 1 + self.n_state + self.n_direct

    @property
    def n_far(self) -> int:
        return self.n_ramps - self.n_direct

    @property
    def profile_end_m(self) -> float:
        """The last knot a profile must reach: the end of the last ramp."""
        return float(self.ramp_x_m[-1] + KNOT_SPACING_M)

    def fine_intervals(self) -> np.ndarray:
        """For each fine row, the coarse interval it lies in: i for a step between coarse rows i
        and i + 1 (coarse rows are in step order)."""
        coarse = self.row_steps[: self.n_coarse]
        return np.searchsorted(coarse, self.row_steps[self.n_coarse :]) - 1

    def entry_lags(self) -> np.ndarray:
        """Steps from each ramp's first contact to deck entry; negative for ramps not yet reached."""
        return self.n_entry - self.substeps * np.arange(self.n_ramps)


def rigid_translation(vehicle: VehicleModel) -> np.ndarray:
    """``u`` with ``K_v u = 0`` and ``A u = 1``: the static response to a uniform unit fall of the
    road, solved as such (``(K_v + A^T k_c A) u = A^T k_c 1``) so no DOF meaning is assumed."""
    A, kc = vehicle.contact_rows, vehicle.contact_stiffness_n_m
    u, *_ = np.linalg.lstsq(vehicle.rigid_road_stiffness(), A.T @ kc, rcond=None)
    return u


def response_layout(vehicle: VehicleModel, bridge: Bridge, grid: ResponseGrid) -> ResponseLayout:
    """The set's rows, ramps and columns (see `ResponseLayout`)."""
    tg = time_grid(vehicle, bridge, grid.crossing(grid.speed_min_kmh))
    x_front = tg.front_x_m
    deck = np.arange(tg.n_entry + 1, tg.n_steps + 1)
    m0 = max_static_midspan_moment_nm(bridge.span_m, vehicle.static_contact_force_n, vehicle.contact_offset_m)
    static = static_midspan_moment_nm(
        bridge.span_m, vehicle.static_contact_force_n, vehicle.contact_offset_m, x_front[deck]
    )
    window = static >= grid.window_fraction * m0 - 1e-9 * m0
    offset = deck - (tg.n_entry + 1)
    at_knot = offset % grid.substeps == 0
    keep = window | at_knot
    # the knot rows come first in the row order: the coarse stage of a query (app.physics.dae)
    order = np.concatenate([np.flatnonzero(at_knot), np.flatnonzero(keep & ~at_knot)])
    n_ramps = math.ceil((bridge.span_m + grid.approach_m) / KNOT_SPACING_M - 1e-9)
    ramp_x = grid.start_x_m + KNOT_SPACING_M * np.arange(n_ramps)
    entry_x = float(x_front[tg.n_entry])
    # a ramp is "far" once the last contact is past its end at entry
    far = ramp_x + KNOT_SPACING_M <= entry_x - vehicle.length_m + 1e-9
    return ResponseLayout(
        substeps=grid.substeps,
        step_m=KNOT_SPACING_M / grid.substeps,
        n_entry=tg.n_entry,
        n_steps=tg.n_steps,
        row_steps=deck[order],
        row_front_x_m=x_front[deck[order]],
        in_window=window[order],
        n_coarse=int(at_knot.sum()),
        ramp_x_m=ramp_x,
        n_direct=int(n_ramps - far.sum()),
        n_state=2 * vehicle.n_dof,
        rigid_translation=rigid_translation(vehicle),
    )


@dataclass(frozen=True, eq=False)
class ResponseBlock:
    """The arrays of one speed node, for all damping nodes (P of them).

    ``moment`` (P, rows, columns) float32: deck-phase moment / M0 per column (see `ResponseLayout`);
    ``entry`` (P, ramps, 2nv) float32: each ramp's vehicle state at entry (rigid part removed for
    far ramps, zero for ramps not reached), in m and m/s (radians for pitch DOFs) per unit ramp.
    Both are held as a query reads them, ``by_row`` (rows, P, columns) and ``entry_by_ramp``
    (ramps, P, 2nv), C-contiguous (`app.physics.rowdot`, `query_vector`); ``moment`` and ``entry``
    are views of them.
    """

    speed_index: int
    speed_kmh: float
    moment: np.ndarray
    entry: np.ndarray
    by_row: np.ndarray = field(init=False, repr=False)
    entry_by_ramp: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name, held in (("moment", "by_row"), ("entry", "entry_by_ramp")):
            first = np.ascontiguousarray(np.asarray(getattr(self, name)).transpose(1, 0, 2))
            object.__setattr__(self, held, first)
            object.__setattr__(self, name, first.transpose(1, 0, 2))

    @property
    def moment_shape(self) -> tuple[int, int, int]:
        p, r, c = self.moment.shape
        return p, r, c

    def add_rows(
        self,
        starts: np.ndarray,
        stops: np.ndarray,
        z: np.ndarray,
        weight: float,
        out: np.ndarray,
        offset: int = 0,
    ) -> None:
        """``out[:, offset:] += weight * moment[:, rows] @ z`` per damping node, rows the ranges
        ``starts[i]:stops[i]`` in order, z (P, columns) float32 from `query_vector`, out (P, n)
        float64: the sum of (18) over the columns at these rows (`app.physics.rowdot`)."""
        _add_block_rows(self, starts, stops, z, weight, out, offset)

    @property
    def row_arrays(self) -> tuple[np.ndarray, ...]:
        """The arrays that hold the rows, in row order (`row_ranges` indexes them)."""
        return (self.by_row,)

    def split_rows(self, n_coarse: int) -> tuple[np.ndarray, np.ndarray]:
        """The coarse rows and the fine rows, row-major C-contiguous views (as `SplitBlock`'s)."""
        return self.by_row[:n_coarse], self.by_row[n_coarse:]

    def row_ranges(
        self, starts: np.ndarray, stops: np.ndarray
    ) -> list[tuple[int, np.ndarray, np.ndarray, int]]:
        """Where the ranges' rows are: (index into `row_arrays`, starts, stops, offset into the
        result).  The same for every block of a set's kind and layout, so a stencil asks once."""
        return [(0, starts, stops, 0)]

    def query_vector(self, s: np.ndarray, n_far: int, n_reached: int) -> np.ndarray:
        """(P, columns) float32: ``[1, E^T s, s_direct]`` of (18) for ramp scale factors ``s``
        (float32), the first ``n_far`` ramps far, those from ``n_reached`` on not reached at
        entry (`stencil_vectors` of this block alone, without its zeros)."""
        return stencil_vectors([self], s, n_far, n_reached)[0, :, : self.by_row.shape[2]]

    def rows_dot(self, rows: slice, z: np.ndarray) -> np.ndarray:
        """(P, n) float32: ``moment[:, rows] @ z`` per damping node, rows a contiguous slice."""
        return _rows_dot(self, rows, z)


@dataclass(frozen=True, eq=False)
class SplitBlock:
    """A block as a host's cache file holds it (app.store.blockstore): the ``coarse`` rows (n_coarse, P,
    columns), which every query reads whole, and the ``fine`` rows (rows - n_coarse, P, columns),
    of which a query reads ~80 of ~700, both row-major (as `ResponseBlock.by_row`) with the
    database's values: int16 with a float32 ``scale`` (P, columns) per damping node and column
    (float32 rows and ones for a float32 set); ``entry_by_ramp`` (ramps, P, 2nv) as in
    `ResponseBlock`.  The scale goes into the query's vector,
    ``(q s) z = q (s z)``, so the rows are never decoded: the file is the stored block's size and
    the values are the database's own."""

    speed_index: int
    speed_kmh: float
    coarse: np.ndarray
    fine: np.ndarray
    scale: np.ndarray
    entry_by_ramp: np.ndarray

    @property
    def entry(self) -> np.ndarray:
        """(P, ramps, 2nv): as `ResponseBlock.entry` (a view)."""
        return self.entry_by_ramp.transpose(1, 0, 2)

    @property
    def moment_shape(self) -> tuple[int, int, int]:
        nc, p, c = self.coarse.shape
        return p, nc + self.fine.shape[0], c

    def add_rows(
        self,
        starts: np.ndarray,
        stops: np.ndarray,
        z: np.ndarray,
        weight: float,
        out: np.ndarray,
        offset: int = 0,
    ) -> None:
        """As `ResponseBlock.add_rows` (z from `query_vector`: the scale folded in), the ranges in
        row order, none straddling the coarse and the fine rows."""
        _add_block_rows(self, starts, stops, z, weight, out, offset)

    @property
    def row_arrays(self) -> tuple[np.ndarray, ...]:
        """As `ResponseBlock.row_arrays`: the coarse rows, then the fine ones."""
        return (self.coarse, self.fine)

    def split_rows(self, n_coarse: int) -> tuple[np.ndarray, np.ndarray]:
        """As `ResponseBlock.split_rows` (``n_coarse`` is the block's own)."""
        return self.coarse, self.fine

    def row_ranges(
        self, starts: np.ndarray, stops: np.ndarray
    ) -> list[tuple[int, np.ndarray, np.ndarray, int]]:
        """As `ResponseBlock.row_ranges`: the coarse ranges in the coarse array, the others (in
        row order after them) in the fine one."""
        n_coarse = self.coarse.shape[0]
        if not len(starts):
            return []
        # a query reads its coarse rows, then its fine rows: no split to look for
        if stops[-1] <= n_coarse:
            return [(0, starts, stops, 0)]
        if starts[0] >= n_coarse:
            return [(1, starts - n_coarse, stops - n_coarse, 0)]
        k = int(np.searchsorted(starts, n_coarse))  # the ranges of coarse rows
        if stops[k - 1] > n_coarse:
            raise ValueError("a row range straddles the coarse and fine rows")
        done = int((stops[:k] - starts[:k]).sum())
        return [(0, starts[:k], stops[:k], 0), (1, starts[k:] - n_coarse, stops[k:] - n_coarse, done)]

    def query_vector(self, s: np.ndarray, n_far: int, n_reached: int) -> np.ndarray:
        """As `ResponseBlock.query_vector`, times the rows' scale: ``(q s) z = q (s z)``."""
        return stencil_vectors([self], s, n_far, n_reached)[0, :, : self.coarse.shape[2]]

    def rows_dot(self, rows: slice, z: np.ndarray) -> np.ndarray:
        """As `ResponseBlock.rows_dot`."""
        return _rows_dot(self, rows, np.multiply(self.scale, z, dtype=np.float32))


def _padded(blocks: Sequence[ResponseBlock | SplitBlock]) -> list[ResponseBlock | SplitBlock]:
    if not 1 <= len(blocks) <= 4:
        raise ValueError(f"a stencil has 1 to 4 blocks, got {len(blocks)}")
    return [*blocks, *[blocks[-1]] * (4 - len(blocks))]


def stencil_vectors(
    blocks: Sequence[ResponseBlock | SplitBlock], s: np.ndarray, n_far: int, n_reached: int
) -> np.ndarray:
    """(len(blocks), P, `app.physics.rowdot.vector_width`) float32: per block of a stencil of 1-4
    the vector ``[1, E^T s, s_direct]`` of (18), zeros after it, for ramp scale factors ``s``
    (ramps,) float32, times the rows' scale when they are stored as int16 (a split block's): what
    `add_rows` multiplies the stored rows by.  Ramps from ``n_reached`` on have zero entry states
    (no axle has reached them at entry) and are not read.  The entry products of all the blocks in one loop
    (`app.physics.rowdot.entry_products`, a block alone padded with itself), so a node's vector
    has the same bits in a stencil and alone."""
    padded = _padded(blocks)
    z = query_vectors(
        [block.entry_by_ramp for block in padded],
        [block.scale if isinstance(block, SplitBlock) else _ones(block.by_row.shape[1:]) for block in padded],
        s,
        n_far,
        n_reached,
    )
    return z[: len(blocks)]


@functools.lru_cache(maxsize=16)
def _ones(shape: tuple[int, int]) -> np.ndarray:
    """The scale of rows stored as computed (float32), read-only."""
    ones = np.ones(shape, dtype=np.float32)
    ones.flags.writeable = False
    return ones


def stencil_add_rows(
    blocks: Sequence[ResponseBlock | SplitBlock],
    weights: np.ndarray,
    z: np.ndarray,
    starts: np.ndarray,
    stops: np.ndarray,
    out: np.ndarray,
) -> None:
    """``out += sum over the blocks of weight x add_rows``, z from `stencil_vectors`, the ranges
    in row order; a stencil of 2-4 blocks read side by side (`app.physics.rowdot`)."""
    if len(blocks) == 1:
        blocks[0].add_rows(starts, stops, z[0], float(weights[0]), out)
        return
    padded = _padded(blocks)
    w = np.zeros(4)
    w[: len(blocks)] = weights
    zs = np.concatenate([z, np.repeat(z[-1:], 4 - len(blocks), axis=0)]) if len(blocks) < 4 else z
    # the blocks of a set are of one kind and layout: the first one's ranges serve all four
    for part, a, b, offset in padded[0].row_ranges(starts, stops):
        if len(a):
            four = tuple(block.row_arrays[part] for block in padded)
            add_stencil_rows(four, zs, w, a, b, out, offset)


def _add_block_rows(
    block: ResponseBlock | SplitBlock,
    starts: np.ndarray,
    stops: np.ndarray,
    z: np.ndarray,
    weight: float,
    out: np.ndarray,
    offset: int,
) -> None:
    arrays = block.row_arrays
    for part, a, b, at in block.row_ranges(starts, stops):
        if len(a):
            add_rows(arrays[part], z, weight, a, b, out, offset + at)


def _rows_dot(block: ResponseBlock | SplitBlock, rows: slice, z: np.ndarray) -> np.ndarray:
    """``rows_dot`` with z for the rows as stored."""
    p, n_rows, _ = block.moment_shape
    start, stop, step = rows.indices(n_rows)
    if step != 1:
        raise ValueError("rows must be a contiguous slice")
    stop = max(start, stop)
    n_coarse = block.coarse.shape[0] if isinstance(block, SplitBlock) else stop
    # a split block's coarse and fine rows are two arrays: one range each side of n_coarse
    cuts = sorted({start, min(max(n_coarse, start), stop), stop})
    starts, stops = np.array(cuts[:-1], dtype=np.int64), np.array(cuts[1:], dtype=np.int64)
    out = np.zeros((p, stop - start))
    block.add_rows(starts, stops, np.asarray(z, dtype=np.float32), 1.0, out)
    return out.astype(np.float32)


AnyBlock = ResponseBlock | SplitBlock


def block_nbytes_held(block: AnyBlock) -> int:
    """Bytes of a block's arrays as held (a split block's rows as stored)."""
    if isinstance(block, SplitBlock):
        return block.coarse.nbytes + block.fine.nbytes + block.scale.nbytes + block.entry_by_ramp.nbytes
    return block.by_row.nbytes + block.entry_by_ramp.nbytes


class _DeckColumns:
    """Road input of a block's deck run: the smooth road with the static loads, 2nv flat columns
    that carry the entry-state responses, then the direct ramps."""

    def __init__(self, ramps: UnitRampRoad, n_flat: int) -> None:
        self.ramps = ramps
        self.n_flat = n_flat
        self.static_weight = np.r_[1.0, np.zeros(n_flat + ramps.n_ramps)]

    def at(self, x_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        elevation, slope = self.ramps.at(x_m)
        flat = np.zeros((*elevation.shape[:-1], 1 + self.n_flat))
        return np.concatenate([flat, elevation], -1), np.concatenate([flat, slope], -1)


def compute_block(
    vehicle: VehicleModel, bridge: Bridge, grid: ResponseGrid, speed_index: int
) -> ResponseBlock:
    """One speed node's arrays: one vehicle-only run of one ramp over the approach, then one
    batched deck-phase run of ``1 + 2nv + n_direct`` columns for all damping nodes."""
    layout = response_layout(vehicle, bridge, grid)
    speed = float(grid.speed_nodes_kmh()[speed_index])
    crossing = grid.crossing(speed)
    tg = time_grid(vehicle, bridge, crossing)
    _check_same_positions(tg, layout)
    dampings = grid.damping_nodes_kns_m() * 1e3
    n_d, nv, ns = dampings.shape[0], vehicle.n_dof, layout.n_state
    system = CoupledSystem(vehicle, bridge, crossing.speed_m_s, dampings)
    base = base_transition(system, tg.dt_s)
    m0 = max_static_midspan_moment_nm(bridge.span_m, vehicle.static_contact_force_n, vehicle.contact_offset_m)

    one_ramp = UnitRampRoad(grid.start_x_m, KNOT_SPACING_M, 1)
    history = {"state": np.zeros((tg.n_entry + 1, n_d, ns, 1))}
    run_approach(system, tg, one_ramp, base, history)
    lags = layout.entry_lags()
    reached = lags >= 0
    entry = np.zeros((n_d, layout.n_ramps, ns))
    entry[:, reached] = history["state"][lags[reached], :, :, 0].transpose(1, 0, 2)
    entry[:, : layout.n_far, :nv] -= H_UNIT_M * layout.rigid_translation

    direct = UnitRampRoad(float(layout.ramp_x_m[layout.n_far]), KNOT_SPACING_M, layout.n_direct)
    road = _DeckColumns(direct, ns)
    start_state = np.zeros((n_d, ns, layout.n_columns))
    start_state[:, :, 1 : 1 + ns] = np.eye(ns)
    n_t = tg.n_steps + 1
    sink = {
        "moment": np.zeros((n_t, n_d, layout.n_columns)),
        "deflection": np.zeros((n_t, n_d, layout.n_columns)),
    }
    run_deck(system, tg, road, base, start_state, sink, moment_form=grid.moment_form)
    moment = sink["moment"][layout.row_steps].transpose(1, 0, 2) / m0
    return ResponseBlock(speed_index, speed, moment.astype(np.float32), entry.astype(np.float32))


def block_nbytes(layout: ResponseLayout, grid: ResponseGrid) -> int:
    """Bytes of one decoded block: its float32 ``moment`` and ``entry`` (see `ResponseBlock`)."""
    per_damping = layout.n_rows * layout.n_columns + layout.n_ramps * layout.n_state
    return 4 * grid.n_dampings * per_damping


# What `compute_block` holds at its peak, as a sum of its arrays: the deck run's float64 moment and
# deflection histories over every step, the approach's state history, and the larger of the row
# selection at the end (two float64 copies) and one chunk's temporaries in `run_deck` (about five
# arrays of a chunk's state history).  Measured with tracemalloc on seven grids and bridges (the
# default grid's 127 MiB; slower speeds, a 300 m approach, a 40 m span, 20 modes, 12 dampings):
# within -2 % .. +6 % of the real peak.
_CHUNK_TEMPORARIES = 5


def block_peak_bytes(
    vehicle: VehicleModel, bridge: Bridge, layout: ResponseLayout, grid: ResponseGrid
) -> int:
    """Peak memory of computing one block with `compute_block`, bytes (an estimate)."""
    n_d, n_cols = grid.n_dampings, layout.n_columns
    n_state = 2 * (vehicle.n_dof + bridge.n_modes)
    histories = 2 * 8 * (layout.n_steps + 1) * n_d * n_cols
    approach = 8 * (layout.n_entry + 1) * n_d * layout.n_state
    selection = 2 * 8 * layout.n_rows * n_d * n_cols
    chunk = _CHUNK_TEMPORARIES * 8 * (_chunk_steps(n_d, n_state, n_cols) + 1) * n_d * n_state * n_cols
    return histories + approach + max(selection, chunk)


def block_products(vehicle: VehicleModel, bridge: Bridge, layout: ResponseLayout, grid: ResponseGrid) -> int:
    """The work of one block in multiply-adds of its deck run's state products, ``(2n)^2`` per step,
    damping and column: the bulk of its time (the approach runs one column of the vehicle alone)."""
    n_state = 2 * (vehicle.n_dof + bridge.n_modes)
    return (layout.n_steps - layout.n_entry) * grid.n_dampings * layout.n_columns * n_state**2


def _check_same_positions(tg: TimeGrid, layout: ResponseLayout) -> None:
    if tg.n_entry != layout.n_entry or tg.n_steps != layout.n_steps:
        raise AssertionError("speed nodes must share one position grid")  # by construction of substeps


def fingerprint(vehicle: VehicleModel, bridge: Bridge) -> str:
    """SHA-256 over everything of the vehicle and bridge that enters a response set, so a set is
    never applied to a model it was not computed for."""
    h = hashlib.sha256()
    for a in (
        vehicle.mass,
        vehicle.stiffness,
        vehicle.damping_fixed,
        vehicle.damping_unit,
        vehicle.contact_rows,
        vehicle.contact_offset_m,
        vehicle.contact_stiffness_n_m,
        vehicle.contact_damping_fixed,
        vehicle.contact_damping_unit,
        vehicle.static_contact_force_n,
    ):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    h.update(
        repr(
            (
                bridge.span_m,
                bridge.mass_per_length_kg_m,
                bridge.damping_ratio,
                bridge.n_modes,
                bridge.flexural_rigidity,
            )
        ).encode()
    )
    return h.hexdigest()


class BlockSource(Sequence[AnyBlock], ABC):
    """The blocks of a complete set, each fetched when first read (a query reads the 1-4 of its
    speed stencil, not all of them): what a store outside the physics provides
    (app.store.blockstore).  ``source[i]`` is speed node i's block."""

    @abstractmethod
    def block(self, speed_index: int) -> AnyBlock: ...

    def __len__(self) -> int:
        return self.n_speeds

    @property
    @abstractmethod
    def n_speeds(self) -> int: ...

    @overload
    def __getitem__(self, index: int) -> AnyBlock: ...
    @overload
    def __getitem__(self, index: slice) -> Sequence[AnyBlock]: ...
    def __getitem__(self, index: int | slice) -> AnyBlock | Sequence[AnyBlock]:
        if isinstance(index, slice):
            return [self.block(i) for i in range(*index.indices(self.n_speeds))]
        if not -self.n_speeds <= index < self.n_speeds:
            raise IndexError(index)
        return self.block(index % self.n_speeds)


@dataclass(frozen=True, eq=False)
class ResponseSet:
    """A complete (or partly filled) response set: grid, layout, M0 and one block per speed node.

    ``blocks`` is a tuple (None where a node is not computed yet), or a `BlockSource` of a complete
    set whose blocks are read when needed."""

    grid: ResponseGrid
    layout: ResponseLayout
    m0_nm: float
    vehicle_name: str
    model_fingerprint: str
    blocks: tuple[AnyBlock | None, ...] | BlockSource
    # query helpers derived from the grid and layout (app.physics.dae), computed once per set
    _cache: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def complete(self) -> bool:
        return not self.missing_speed_indices()

    def missing_speed_indices(self) -> list[int]:
        if isinstance(self.blocks, BlockSource):
            return []  # complete by construction: read on demand, not looked through
        # every query asks; the blocks are a tuple, so the answer is kept with the tuple it is for
        # (a set made by dataclasses.replace may share this one's cache)
        if not isinstance(self.blocks, tuple):
            return [i for i, b in enumerate(self.blocks) if b is None]
        kept = self._cache.get("missing")
        if kept is None or kept[0] is not self.blocks:
            missing = [i for i, b in enumerate(self.blocks) if b is None]
            kept = self._cache["missing"] = (self.blocks, missing)
        return list(kept[1])

    def with_blocks(self, blocks: BlockSource) -> ResponseSet:
        """This set (its query helpers shared) reading its blocks from ``blocks``."""
        return ResponseSet(
            self.grid, self.layout, self.m0_nm, self.vehicle_name, self.model_fingerprint, blocks, self._cache
        )

    def with_block(self, block: AnyBlock) -> ResponseSet:
        if isinstance(self.blocks, BlockSource):
            raise TypeError("a set read from a block source is complete: nothing to add")
        blocks = list(self.blocks)
        blocks[block.speed_index] = block
        return ResponseSet(
            self.grid, self.layout, self.m0_nm, self.vehicle_name, self.model_fingerprint, tuple(blocks)
        )

    @property
    def nbytes(self) -> int:
        """Bytes of the blocks held (0 for a block source: its store counts its own)."""
        if isinstance(self.blocks, BlockSource):
            return 0
        return sum(block_nbytes_held(b) for b in self.blocks if b is not None)


def empty_response_set(vehicle: VehicleModel, bridge: Bridge, grid: ResponseGrid) -> ResponseSet:
    m0 = max_static_midspan_moment_nm(bridge.span_m, vehicle.static_contact_force_n, vehicle.contact_offset_m)
    return ResponseSet(
        grid=grid,
        layout=response_layout(vehicle, bridge, grid),
        m0_nm=m0,
        vehicle_name=vehicle.name,
        model_fingerprint=fingerprint(vehicle, bridge),
        blocks=(None,) * grid.n_speeds,
    )


def compute_response_set(vehicle: VehicleModel, bridge: Bridge, grid: ResponseGrid) -> ResponseSet:
    """Every block, one after another (workers compute blocks in parallel instead)."""
    rs = empty_response_set(vehicle, bridge, grid)
    for i in range(grid.n_speeds):
        rs = rs.with_block(compute_block(vehicle, bridge, grid, i))
    return rs
