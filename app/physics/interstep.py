"""An effect's extreme between time steps: the deck-phase integrator's own solution within a step.

The deck step (`app.physics.coupling.deck_transition`) holds the contact coupling and forcing per
unit mass, ``g = M^-1 f - J x``, first-order over each step and integrates the rest exactly.  So
within the step k -> k+1 the state it stands for is, at ``tau = theta dt``,

    x(tau) = e^{A0 tau} x_k + int_0^tau e^{A0 s} B [g_k + (g_{k+1} - g_k) (tau - s) / dt] ds
           = Ad(tau) x_k + Ga(tau) g_k + theta Gb(tau) (g_{k+1} - g_k)  (+ Ga(tau) u_c)

with ``Ad``, ``Ga``, ``Gb`` those of `base_transition` over ``tau`` (``Gb(tau)`` weights by
``(tau - s) / tau``) and ``u_c`` the contact dampers' road-rate forcing, constant over the step;
at ``theta = 1`` it is the step's own ``x_{k+1}``.  From that state an effect follows as at a
step: contact forces with the contacts where they are then, modal inertia, mode-acceleration form.

The sampled history misses an extreme by up to ``E'' dt^2 / 8`` where the effect is smooth, and
by first-order amounts where it is not: where a contact crosses a break of the effect's line (its
section, a support, a deck end) a moment kinks and a shear jumps, and an extreme sits there or is
a one-sided limit there.  So within each step examined the effect is evaluated at `SUBSAMPLES`
even instants and just before and after every such crossing.

Which steps: a `PeakTracker` keeps, as the deck phase runs, the `KEEP` largest local maxima of
each effect history (signed by its static extreme, so that the dynamic extreme is a maximum) with
the states at the step before, at and after each; `refine_extremes` then examines the step on
either side of each.  Cost: one matrix exponential per damping and instant of the even ones and
one per crossing, and a few hundred effect evaluations per damping and road column.
"""

from __future__ import annotations

import numpy as np

from app.physics.coupling import (
    CoupledSystem,
    RoadInput,
    base_transition,
    contact_forces,
    effect_values,
    modal_inertia,
)
from app.physics.effects import LoadEffects

# local maxima kept per effect, damping and column: a later one wins only if its sampled value is
# within the between-step gain (below 1e-3 of the static extreme on rough roads) of the best
KEEP = 3
# even instants per step examined: leaves (1/32)^2 of the sampling error of a smooth peak (on a
# class D road, 2e-6 of DAF from an exhaustive search where 8 left 4e-5; tests/test_fe_crossing.py)
SUBSAMPLES = 32
# just before / after a crossing, in steps: far above the positions' round-off, far below any scale
_SIDE = 1e-9


class PeakTracker:
    """The `KEEP` largest local maxima of each signed effect history (E, D, R) seen so far, with
    the states (2n,) at the step before, at and after each (``around``, (E, KEEP, D, R, 3, 2n))."""

    def __init__(
        self, sign: np.ndarray, entry_step: int, entry_state: np.ndarray, keep: int | None = None
    ) -> None:
        n_e = sign.shape[0]
        n_d, n_state, n_cols = entry_state.shape
        keep = KEEP if keep is None else keep
        self.keep = keep
        self.sign = np.asarray(sign, dtype=float)[:, None, None, None]
        self.value = np.full((n_e, keep, n_d, n_cols), -np.inf)
        self.step = np.zeros((n_e, keep, n_d, n_cols), dtype=int)
        self.around = np.zeros((n_e, keep, n_d, n_cols, 3, n_state))
        # the tail of the history seen: a virtual step before the deck phase, then its first step,
        # where every effect is zero (the beam at rest, no contact on the deck)
        self._steps = np.array([entry_step - 1, entry_step])
        virtual = np.full((n_e, 1, n_d, n_cols), -np.inf)
        self._values = np.concatenate([virtual, np.zeros((n_e, 1, n_d, n_cols))], axis=1)
        self._states = np.stack([np.zeros_like(entry_state), entry_state])

    def add(self, steps: np.ndarray, values: np.ndarray, states: np.ndarray) -> None:
        """Effects (E, c, D, R) and states (c, D, 2n, R) at the next ``steps`` (c,)."""
        v = np.concatenate([self._values, self.sign * values], axis=1)
        st = np.concatenate([self._states, states])
        sp = np.concatenate([self._steps, steps])
        self._merge(sp, v, st)
        self._steps, self._values, self._states = sp[-2:], v[:, -2:], st[-2:]

    def finish(self) -> None:
        """Take the last step too (its right neighbour is past the end)."""
        n_e, _, n_d, n_cols = self._values.shape
        self.add(
            self._steps[-1:] + 1,
            np.full((n_e, 1, n_d, n_cols), -np.inf),
            np.zeros_like(self._states[-1:]),
        )

    def _merge(self, sp: np.ndarray, v: np.ndarray, st: np.ndarray) -> None:
        mid = v[:, 1:-1]
        is_max = (mid >= v[:, :-2]) & (mid >= v[:, 2:]) & np.isfinite(mid)
        cand = np.where(is_max, mid, -np.inf)  # (E, W - 2, D, R)
        k = min(self.keep, cand.shape[1])
        idx = np.argpartition(-cand, k - 1, axis=1)[:, :k]
        n_d, n_cols = v.shape[2], v.shape[3]
        d = np.arange(n_d)[None, None, :, None]
        r = np.arange(n_cols)[None, None, None, :]
        around = np.stack([st[idx + o, d, :, r] for o in range(3)], axis=-2)  # (E, k, D, R, 3, 2n)
        values = np.concatenate([self.value, np.take_along_axis(cand, idx, 1)], axis=1)
        steps = np.concatenate([self.step, sp[idx + 1]], axis=1)
        arounds = np.concatenate([self.around, around], axis=1)
        best = np.argpartition(-values, self.keep - 1, axis=1)[:, : self.keep]
        self.value = np.take_along_axis(values, best, 1)
        self.step = np.take_along_axis(steps, best, 1)
        self.around = np.take_along_axis(arounds, best[..., None, None], 1)


def refine_extremes(
    system: CoupledSystem,
    effects: LoadEffects,
    road: RoadInput,
    front_x_m: np.ndarray,
    dt_s: float,
    n_entry: int,
    tracker: PeakTracker,
    moment_form: str,
) -> np.ndarray:
    """The largest signed effect (E, D, R) found between the steps next to the tracked maxima
    (module docstring); -inf where no step was tracked.  Every effect is evaluated at every
    instant examined, so each effect's extreme also sees the others' steps."""
    n_steps = len(front_x_m) - 1
    n_e, _, n_d, n_cols = tracker.value.shape
    best = np.full((n_d, n_cols, n_e), -np.inf)
    tracked = np.isfinite(tracker.value)
    e_i, k_i, d_i, r_i = np.nonzero(tracked)
    n = tracker.step[tracked]
    around = tracker.around[tracked]  # (C, 3, 2n)
    starts, dampings, columns, before, after = [], [], [], [], []
    for side, ok in ((0, n - 1 >= n_entry), (1, n + 1 <= n_steps)):
        starts.append((n - 1 + side)[ok])
        dampings.append(d_i[ok])
        columns.append(r_i[ok])
        before.append(around[ok, side])
        after.append(around[ok, side + 1])
    a = np.concatenate(starts)
    d_all, r_all = np.concatenate(dampings), np.concatenate(columns)
    xa_all, xb_all = np.concatenate(before), np.concatenate(after)
    # one interval per (start, damping, column): the effects are evaluated together
    _, unique = np.unique(np.stack([a, d_all, r_all]), axis=1, return_index=True)
    sign = tracker.sign[:, 0, 0, 0]
    step_m = float(front_x_m[1] - front_x_m[0])
    offsets = system.vehicle.contact_offset_m
    breaks = np.unique(np.concatenate([effects.breaks_m, [0.0, effects.deck_length_m]]))
    theta_even = np.arange(1, SUBSAMPLES) / SUBSAMPLES
    for d in np.unique(d_all[unique]):
        mine = unique[d_all[unique] == d]
        sub = CoupledSystem(system.vehicle, system.bridge, system.speed_m_s, system.damping_ns_m[d : d + 1])
        start, col = a[mine], r_all[mine]
        g_a, g_b, u_c = _forcing(sub, road, front_x_m, dt_s, start, col, xa_all[mine], xb_all[mine])
        # instants: the even ones, and each crossing of a break by a contact within the step
        theta_x = (breaks[None, :, None] + offsets[None, None, :] - front_x_m[start][:, None, None]) / step_m
        # a crossing at a step too: the step's sample sees only one side of a jump there
        inside = (theta_x >= 0.0) & (theta_x <= 1.0)
        which, _, _ = np.nonzero(inside)
        theta_x = theta_x[inside]
        n_i, n_even = len(mine), len(theta_even)
        interval = np.concatenate([np.repeat(np.arange(n_i), n_even), which])
        theta = np.concatenate([np.tile(theta_even, n_i), theta_x])
        # on a uniform grid the crossings fall at few distinct fractions of a step: one map each
        fractions, map_of = np.unique(
            np.round(np.concatenate([theta_even, theta_x]), 12), return_inverse=True
        )
        Ad, Ga, Gb = base_transition(sub, fractions * dt_s)
        xa, gab = xa_all[mine], g_a + u_c
        even = map_of[:n_even]  # every interval at every even instant: broadcast, not gathered
        at_even = (
            Ad[even][None] @ xa[:, None, :, None]
            + Ga[even][None] @ gab[:, None, :, None]
            + theta_even[None, :, None, None] * (Gb[even][None] @ (g_b - g_a)[:, None, :, None])
        )
        cross = map_of[n_even:]
        at_cross = (
            Ad[cross] @ xa[which][..., None]
            + Ga[cross] @ gab[which][..., None]
            + theta_x[:, None, None] * (Gb[cross] @ (g_b - g_a)[which][..., None])
        )
        state = np.concatenate([at_even.reshape(n_i * n_even, -1), at_cross[..., 0]])
        # a crossing's state, seen with the contacts just before and just after it
        crossing = np.arange(len(theta)) >= n_i * len(theta_even)
        seen = np.concatenate([theta, theta[crossing] - _SIDE, theta[crossing] + _SIDE])
        at = np.concatenate([np.arange(len(theta)), np.flatnonzero(crossing), np.flatnonzero(crossing)])
        front = front_x_m[start][interval[at]] + seen * step_m
        values = _effects_at(sub, effects, road, front, col[interval[at]], state[at], moment_form)
        np.maximum.at(best, (np.full(len(at), d), col[interval[at]]), values * sign)
    return best.transpose(2, 0, 1)


def _forcing(
    sub: CoupledSystem,
    road: RoadInput,
    front_x_m: np.ndarray,
    dt_s: float,
    start: np.ndarray,
    col: np.ndarray,
    xa: np.ndarray,
    xb: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``g = M^-1 f - J x`` at both ends of each step (I, n), and the dampers' ``u_c`` (I, n)."""
    veh = sub.vehicle
    n_i = len(start)
    x = np.concatenate([front_x_m[start], front_x_m[start + 1]])[:, None] - veh.contact_offset_m
    minv = np.linalg.inv(sub.mass())
    dK, dC, B, b = sub.matrices(x)
    J = (minv @ np.concatenate([dK, dC], axis=-1))[:, 0]  # (2I, n, 2n)
    rows = np.arange(2 * n_i)
    both = np.concatenate([col, col])
    r = road.at(x)[0][rows, :, both]  # (2I, nc)
    kc = veh.contact_stiffness_n_m
    f = (B @ (kc * r)[..., None])[..., 0] + b * road.static_weight[both][:, None]
    g = (minv @ f[..., None])[..., 0] - (J @ np.concatenate([xa, xb])[..., None])[..., 0]
    cc = sub.contact_damping[0]
    u_c = np.zeros((n_i, sub.n))
    if cc.any():
        rate = (r[n_i:] - r[:n_i]) / dt_s
        mid = 0.5 * (B[:n_i] + B[n_i:]) * cc
        u_c = (minv @ (mid @ rate[..., None]))[..., 0]
    return g[:n_i], g[n_i:], u_c


def _effects_at(
    sub: CoupledSystem,
    effects: LoadEffects,
    road: RoadInput,
    front_x_m: np.ndarray,
    col: np.ndarray,
    state: np.ndarray,
    moment_form: str,
) -> np.ndarray:
    """Every effect (P, E) at P instants given by the front position, road column and state."""
    veh, n = sub.vehicle, sub.n
    x = front_x_m[:, None] - veh.contact_offset_m  # (P, nc)
    elevation, slope = road.at(x)
    rows = np.arange(len(col))
    r, s = elevation[rows, :, col][..., None], slope[rows, :, col][..., None]  # (P, nc, 1)
    z, zd = state[:, None, :n, None], state[:, None, n:, None]  # (P, 1, n, 1)
    static = road.static_weight[col][:, None, None, None] * veh.static_contact_force_n[None, None, :, None]
    force, _, phi = contact_forces(sub, x, r, s, z, zd, static, sub.contact_damping[None])
    inertia = modal_inertia(sub, phi, force, z, zd, moment_form)
    return effect_values(effects, x, force, inertia)[:, 0, :, 0]
