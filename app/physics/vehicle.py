"""Vehicle models assembled from elements: rigid bodies, hitches, axles, suspensions, road contacts.

Sign convention (the whole physics package uses it):
  * vertical displacements and forces are positive DOWNWARD (as in the paper), measured from the
    static equilibrium on a smooth rigid road; pitch angles are positive when a point behind the
    body's reference point moves down (a point a distance ``d`` behind moves by ``+d * theta``);
  * longitudinal positions on the vehicle (``position_m``) are distances BEHIND the front road
    contact (axle 1), so they are >= 0;
  * road elevation is positive UP, so it enters the tyre force with a minus sign relative to the
    paper's eq. (4): a contact's dynamic force on the road is
    ``F_D = k_t * (y_point - y_b + r) + c_t * d/dt(y_point - y_b + r)``.

Degrees of freedom, in order: for each body in declaration order its own bounce (only for a body
that is not hitched) and its own pitch (only for a body with a pitch inertia), then one hop DOF per
axle.  For the paper's truck that is ``(y_T, theta_T, theta_S, y_1 .. y_5)`` as in physics notes §1.

Every matrix follows from energy: a body contributes ``m b b^T + I p p^T`` to M (``b``, ``p`` are the
rows that map the DOFs to its bounce at the reference point and its pitch), a spring ``k r r^T`` to K
and a damper ``c r r^T`` to C (``r`` maps the DOFs to the element's extension), and the fifth wheel's
longitudinal coupling (A2)-(A3) contributes ``mu_h l l^T`` with ``l = a1 theta_parent - a2 theta_child``
(physics notes §1, sign as in the paper's mass matrix).  Nothing is typed in matrix entry by entry.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY_M_S2 = 9.81


class VehicleError(ValueError):
    """A vehicle description that cannot be assembled; the message names the element or field."""


@dataclass(frozen=True)
class RigidBody:
    """A rigid body in the pitch plane; ``pitch_inertia_kg_m2=None`` makes it a point mass (bounce only)."""

    name: str
    mass_kg: float
    position_m: float
    pitch_inertia_kg_m2: float | None = None


@dataclass(frozen=True)
class Hitch:
    """A fifth wheel: ``child``'s bounce is tied to ``parent``'s point at ``position_m`` (eq. A1).

    ``height_offsets_m = (a1, a2)`` adds the longitudinal-constraint inertia of (A2)-(A3).
    """

    parent: str
    child: str
    position_m: float
    height_offsets_m: tuple[float, float] | None = None


@dataclass(frozen=True)
class Axle:
    """An unsprung mass with its own hop DOF; its road contact and suspension sit at ``position_m``."""

    name: str
    mass_kg: float
    position_m: float


@dataclass(frozen=True)
class Suspension:
    """Linear spring and viscous damper between ``body``'s point above ``axle`` and the axle."""

    name: str
    body: str
    axle: str
    stiffness_n_m: float
    damping_ns_m: float


@dataclass(frozen=True)
class RoadContact:
    """Spring (and damper) from an axle, or from a body's point, to the road surface below it.

    A tyre is a contact on an axle.  A contact on a body (the sprung mass has no axle) puts its
    spring and damper straight onto the deck at the moving contact point; the damper then sees the
    deck's total velocity there, convective term ``v * dy_b/dx`` included.
    """

    name: str
    on: str
    position_m: float
    stiffness_n_m: float
    damping_ns_m: float = 0.0


@dataclass(frozen=True)
class VehicleSpec:
    """The elements of a vehicle and which damper is the controllable one (``c_b``)."""

    name: str
    bodies: tuple[RigidBody, ...]
    axles: tuple[Axle, ...]
    suspensions: tuple[Suspension, ...]
    contacts: tuple[RoadContact, ...]
    controlled_damper: str
    hitches: tuple[Hitch, ...] = ()
    load_sharing: tuple[tuple[str, ...], ...] = ()
    ride_point: tuple[str, float] | None = None


@dataclass(frozen=True, eq=False)
class VehicleModel:
    """Assembled linear vehicle; matrices in SI units (kg, kg m^2, N/m, N s/m) over ``dof_names``.

    ``damping_fixed + c_b * damping_unit`` is the suspension damping matrix for a controllable
    damping ``c_b`` [N s/m]; likewise ``contact_damping_fixed + c_b * contact_damping_unit`` for the
    contacts (non-zero only when the controllable damper is a road contact, as for a sprung mass).
    """

    name: str
    dof_names: tuple[str, ...]
    mass: np.ndarray
    stiffness: np.ndarray
    damping_fixed: np.ndarray
    damping_unit: np.ndarray
    contact_names: tuple[str, ...]
    contact_rows: np.ndarray
    contact_offset_m: np.ndarray
    contact_stiffness_n_m: np.ndarray
    contact_damping_fixed: np.ndarray
    contact_damping_unit: np.ndarray
    static_contact_force_n: np.ndarray
    ride_row: np.ndarray
    passive_damping_ns_m: float
    controlled_damper: str

    @property
    def n_dof(self) -> int:
        return len(self.dof_names)

    @property
    def n_contacts(self) -> int:
        return len(self.contact_names)

    @property
    def length_m(self) -> float:
        """Distance from the front to the rear road contact."""
        return float(self.contact_offset_m[-1])

    @property
    def total_mass_kg(self) -> float:
        return float(self.static_contact_force_n.sum() / GRAVITY_M_S2)

    def suspension_damping(self, damping_ns_m: np.ndarray | float) -> np.ndarray:
        """(D, n, n) suspension damping matrices for controllable damping values [N s/m]."""
        c = np.atleast_1d(np.asarray(damping_ns_m, dtype=float))
        return self.damping_fixed[None] + c[:, None, None] * self.damping_unit[None]

    def contact_damping(self, damping_ns_m: np.ndarray | float) -> np.ndarray:
        """(D, n_contacts) contact damping coefficients [N s/m]."""
        c = np.atleast_1d(np.asarray(damping_ns_m, dtype=float))
        return self.contact_damping_fixed[None] + c[:, None] * self.contact_damping_unit[None]

    def rigid_road_stiffness(self) -> np.ndarray:
        """K of the vehicle standing on a rigid road: suspension plus contact springs."""
        A = self.contact_rows
        return self.stiffness + A.T @ (self.contact_stiffness_n_m[:, None] * A)

    def rigid_road_damping(self, damping_ns_m: float) -> np.ndarray:
        A = self.contact_rows
        cc = self.contact_damping(damping_ns_m)[0]
        return self.suspension_damping(damping_ns_m)[0] + A.T @ (cc[:, None] * A)


def natural_frequencies_hz(model: VehicleModel) -> np.ndarray:
    """Undamped natural frequencies [Hz] on a rigid road, ascending (generalised eigenproblem K, M)."""
    from scipy.linalg import eigh

    eigenvalues = eigh(model.rigid_road_stiffness(), model.mass, eigvals_only=True)
    return np.sqrt(np.clip(eigenvalues, 0.0, None)) / (2.0 * np.pi)


def _require(condition: bool, message: str) -> None:
    if not condition:
        raise VehicleError(message)


def _validate(spec: VehicleSpec) -> None:
    names = [b.name for b in spec.bodies] + [a.name for a in spec.axles]
    _require(len(set(names)) == len(names), f"vehicle {spec.name!r}: body and axle names must be unique")
    _require(len(spec.bodies) > 0, f"vehicle {spec.name!r}: needs at least one body")
    _require(len(spec.contacts) > 0, f"vehicle {spec.name!r}: needs at least one road contact")
    for b in spec.bodies:
        _require(b.mass_kg > 0, f"{b.name}.mass_kg must be > 0, got {b.mass_kg}")
        _require(
            b.pitch_inertia_kg_m2 is None or b.pitch_inertia_kg_m2 > 0,
            f"{b.name}.pitch_inertia_kg_m2 must be > 0, got {b.pitch_inertia_kg_m2}",
        )
    for a in spec.axles:
        _require(a.mass_kg > 0, f"{a.name}.mass_kg must be > 0, got {a.mass_kg}")
    for s in spec.suspensions:
        _require(s.stiffness_n_m >= 0, f"{s.name}.stiffness_n_m must be >= 0, got {s.stiffness_n_m}")
        _require(s.damping_ns_m >= 0, f"{s.name}.damping_ns_m must be >= 0, got {s.damping_ns_m}")
    for c in spec.contacts:
        _require(c.stiffness_n_m >= 0, f"{c.name}.stiffness_n_m must be >= 0, got {c.stiffness_n_m}")
        _require(c.damping_ns_m >= 0, f"{c.name}.damping_ns_m must be >= 0, got {c.damping_ns_m}")
    values = (
        [b.mass_kg for b in spec.bodies]
        + [a.mass_kg for a in spec.axles]
        + [c.position_m for c in spec.contacts]
    )
    _require(all(np.isfinite(values)), f"vehicle {spec.name!r}: every parameter must be finite")


def assemble(spec: VehicleSpec) -> VehicleModel:
    """Build M, K, C, the contact kinematics and the static contact loads from a spec."""
    _validate(spec)
    bodies = {b.name: b for b in spec.bodies}
    axles = {a.name: a for a in spec.axles}
    hitch_of = {h.child: h for h in spec.hitches}
    for h in spec.hitches:
        _require(h.parent in bodies, f"hitch: unknown parent body {h.parent!r}")
        _require(h.child in bodies, f"hitch: unknown child body {h.child!r}")

    dof_names: list[str] = []
    for b in spec.bodies:
        if b.name not in hitch_of:
            dof_names.append(f"{b.name}.bounce")
        if b.pitch_inertia_kg_m2 is not None:
            dof_names.append(f"{b.name}.pitch")
    dof_names += [f"{a.name}.hop" for a in spec.axles]
    n = len(dof_names)
    index = {name: i for i, name in enumerate(dof_names)}

    def unit(name: str) -> np.ndarray:
        row = np.zeros(n)
        row[index[name]] = 1.0
        return row

    # Each body's (bounce at its reference point, pitch) as rows over the DOFs; a hitched child's
    # bounce follows from the parent's point at the hitch (A1), so parents must come first.
    bounce: dict[str, np.ndarray] = {}
    pitch: dict[str, np.ndarray] = {}

    def point(body: str, position_m: float) -> np.ndarray:
        return bounce[body] + (position_m - bodies[body].position_m) * pitch[body]

    for b in spec.bodies:
        pitch[b.name] = unit(f"{b.name}.pitch") if b.pitch_inertia_kg_m2 is not None else np.zeros(n)
        if b.name in hitch_of:
            h = hitch_of[b.name]
            _require(h.parent in bounce, f"hitch: parent {h.parent!r} must be declared before {b.name!r}")
            bounce[b.name] = point(h.parent, h.position_m) + (b.position_m - h.position_m) * pitch[b.name]
        else:
            bounce[b.name] = unit(f"{b.name}.bounce")

    mass = np.zeros((n, n))
    for b in spec.bodies:
        mass += b.mass_kg * np.outer(bounce[b.name], bounce[b.name])
        if b.pitch_inertia_kg_m2 is not None:
            mass += b.pitch_inertia_kg_m2 * np.outer(pitch[b.name], pitch[b.name])
    for a in spec.axles:
        mass += a.mass_kg * np.outer(unit(f"{a.name}.hop"), unit(f"{a.name}.hop"))

    suspended_on = {s.axle: s.body for s in spec.suspensions}
    for h in spec.hitches:
        if h.height_offsets_m is None:
            continue
        a1, a2 = h.height_offsets_m
        child_unit = bodies[h.child].mass_kg + sum(
            a.mass_kg for a in spec.axles if suspended_on.get(a.name) == h.child
        )
        total = sum(b.mass_kg for b in spec.bodies) + sum(a.mass_kg for a in spec.axles)
        parent_unit = total - child_unit
        mu_h = parent_unit * child_unit / total  # m6 m7 / (m6 + m7) of (A3)
        row = a1 * pitch[h.parent] - a2 * pitch[h.child]
        mass += mu_h * np.outer(row, row)

    controlled = spec.controlled_damper
    names = [s.name for s in spec.suspensions] + [c.name for c in spec.contacts]
    _require(
        controlled in names,
        f"vehicle {spec.name!r}: controlled_damper {controlled!r} is not a suspension or contact",
    )

    stiffness = np.zeros((n, n))
    damping_fixed = np.zeros((n, n))
    damping_unit = np.zeros((n, n))
    passive = 0.0
    for s in spec.suspensions:
        _require(s.body in bodies, f"{s.name}: unknown body {s.body!r}")
        _require(s.axle in axles, f"{s.name}: unknown axle {s.axle!r}")
        r = unit(f"{s.axle}.hop") - point(s.body, axles[s.axle].position_m)
        stiffness += s.stiffness_n_m * np.outer(r, r)
        if s.name == controlled:
            damping_unit += np.outer(r, r)
            passive = s.damping_ns_m
        else:
            damping_fixed += s.damping_ns_m * np.outer(r, r)

    contacts = sorted(spec.contacts, key=lambda c: c.position_m)
    front = contacts[0].position_m
    rows = []
    for c in contacts:
        if c.on in axles:
            _require(
                abs(c.position_m - axles[c.on].position_m) < 1e-12,
                f"{c.name}: a tyre must sit at its axle's position_m",
            )
            rows.append(unit(f"{c.on}.hop"))
        elif c.on in bodies:
            rows.append(point(c.on, c.position_m))
        else:
            raise VehicleError(f"{c.name}: unknown axle or body {c.on!r}")
    contact_damping_fixed = np.array([0.0 if c.name == controlled else c.damping_ns_m for c in contacts])
    contact_damping_unit = np.array([1.0 if c.name == controlled else 0.0 for c in contacts])
    passive = next((c.damping_ns_m for c in contacts if c.name == controlled), passive)

    if spec.ride_point is None:
        ride_row = bounce[spec.bodies[0].name]
    else:
        body, position_m = spec.ride_point
        _require(body in bodies, f"ride_point: unknown body {body!r}")
        ride_row = point(body, position_m)

    return VehicleModel(
        name=spec.name,
        dof_names=tuple(dof_names),
        mass=mass,
        stiffness=stiffness,
        damping_fixed=damping_fixed,
        damping_unit=damping_unit,
        contact_names=tuple(c.name for c in contacts),
        contact_rows=np.array(rows),
        contact_offset_m=np.array([c.position_m - front for c in contacts]),
        contact_stiffness_n_m=np.array([c.stiffness_n_m for c in contacts]),
        contact_damping_fixed=contact_damping_fixed,
        contact_damping_unit=contact_damping_unit,
        static_contact_force_n=static_contact_loads_n(spec, [c.name for c in contacts]),
        ride_row=ride_row,
        passive_damping_ns_m=float(passive),
        controlled_damper=controlled,
    )


def static_contact_loads_n(spec: VehicleSpec, contact_order: list[str]) -> np.ndarray:
    """Static road-contact loads [N] from the statics of the rigid bodies (not from K).

    Unknowns are one load per suspension or direct contact (one per load-sharing group, shared
    equally: the paper's tridem) and one vertical force per hitch; equations are force and moment
    balance of every body.  The vehicle must then be statically determinate, as the paper's truck
    is once its tridem shares load equally; an axle adds its own weight to its suspension's load.
    """
    bodies = {b.name: b for b in spec.bodies}
    axles = {a.name: a for a in spec.axles}
    # supports: (body, position on the body, group index); a group is one unknown
    group_of: dict[str, int] = {}
    for g, members in enumerate(spec.load_sharing):
        for m in members:
            _require(m not in group_of, f"load_sharing: {m!r} is in two groups")
            group_of[m] = g
    supports: list[tuple[str, str, float]] = [
        (s.name, s.body, axles[s.axle].position_m) for s in spec.suspensions
    ] + [(c.name, c.on, c.position_m) for c in spec.contacts if c.on in bodies]
    for m in group_of:
        _require(m in {s[0] for s in supports}, f"load_sharing: unknown suspension {m!r}")
    unknown_of: dict[str, int] = {}
    n_unknowns = len(spec.load_sharing)
    for name, _, _ in supports:
        if name in group_of:
            unknown_of[name] = group_of[name]
        else:
            unknown_of[name] = n_unknowns
            n_unknowns += 1
    group_size = {g: len(members) for g, members in enumerate(spec.load_sharing)}
    hitch_unknown = {h.child: n_unknowns + i for i, h in enumerate(spec.hitches)}
    n_unknowns += len(spec.hitches)

    rows: list[np.ndarray] = []
    rhs: list[float] = []
    for b in spec.bodies:
        force = np.zeros(n_unknowns)
        moment = np.zeros(n_unknowns)  # about the body's reference point, positive rearward lever
        for name, body, position in supports:
            if body != b.name:
                continue
            share = 1.0 / group_size[group_of[name]] if name in group_of else 1.0
            force[unknown_of[name]] += share
            moment[unknown_of[name]] += share * (position - b.position_m)
        for h in spec.hitches:
            sign = 1.0 if h.child == b.name else -1.0 if h.parent == b.name else 0.0
            force[hitch_unknown[h.child]] += sign
            moment[hitch_unknown[h.child]] += sign * (h.position_m - b.position_m)
        rows.append(force)
        rhs.append(b.mass_kg * GRAVITY_M_S2)
        if b.pitch_inertia_kg_m2 is not None:
            rows.append(moment)
            rhs.append(0.0)
    A = np.array(rows)
    _require(
        A.shape[0] == n_unknowns and np.linalg.matrix_rank(A) == n_unknowns,
        f"vehicle {spec.name!r}: static loads are not determinate from statics "
        f"({A.shape[0]} equations, {n_unknowns} unknown support loads); "
        "declare load_sharing groups for multi-axle groups",
    )
    loads = np.linalg.solve(A, np.array(rhs))

    contact_load: dict[str, float] = {}
    for c in spec.contacts:
        if c.on in axles:
            axle = axles[c.on]
            suspension = [s for s in spec.suspensions if s.axle == c.on]
            _require(len(suspension) == 1, f"axle {c.on!r} needs exactly one suspension")
            s = suspension[0]
            share = 1.0 / group_size[group_of[s.name]] if s.name in group_of else 1.0
            contact_load[c.name] = share * loads[unknown_of[s.name]] + axle.mass_kg * GRAVITY_M_S2
        else:
            contact_load[c.name] = loads[unknown_of[c.name]]
    result = np.array([contact_load[name] for name in contact_order])
    _require(
        bool(np.all(result > 0)),
        f"vehicle {spec.name!r}: a static contact load is not positive ({result.round(1)} N): "
        "the vehicle would tip over",
    )
    return result
