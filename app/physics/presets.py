"""Vehicle presets: the paper's 5-axle truck, the moving-oscillator benchmark and two more.

Each preset is a frozen dataclass of named parameters (SI units in the names) with defaults, and a
function turning it into a :class:`~app.physics.vehicle.VehicleSpec`.  ``build_vehicle(preset,
parameters)`` overrides any subset of the parameters; an unknown or non-finite one is an error that
names it.  Positions are distances behind the front road contact (see ``vehicle`` module docstring).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from app.physics.vehicle import (
    Axle,
    Hitch,
    RigidBody,
    RoadContact,
    Suspension,
    VehicleError,
    VehicleModel,
    VehicleSpec,
    assemble,
)


@dataclass(frozen=True)
class Harris2007FiveAxle:
    """Table 1 of Harris, OBrien & Gonzalez: tractor + tridem semi-trailer, 8 DOF (notes §1)."""

    m_T_kg: float = 4500.0
    m_S_kg: float = 31450.0
    m1_kg: float = 700.0
    m2_kg: float = 1100.0
    m3_kg: float = 750.0
    m4_kg: float = 750.0
    m5_kg: float = 750.0
    I_T_kg_m2: float = 4604.0
    I_S_kg_m2: float = 16302.0
    k1_n_m: float = 400e3
    k2_n_m: float = 1000e3
    k3_n_m: float = 750e3
    k4_n_m: float = 750e3
    k5_n_m: float = 750e3
    c1_ns_m: float = 10e3
    c2_ns_m: float = 10e3  # the controllable drive-axle damper c_b; this is its passive setting
    c3_ns_m: float = 10e3
    c4_ns_m: float = 10e3
    c5_ns_m: float = 10e3
    kt1_n_m: float = 1750e3
    kt2_n_m: float = 3500e3
    kt3_n_m: float = 3500e3
    kt4_n_m: float = 3500e3
    kt5_n_m: float = 3500e3
    a1_m: float = -0.13
    a2_m: float = 1.10
    b1_m: float = 0.50
    b2_m: float = 2.50
    b3_m: float = 1.30
    b4_m: float = 2.40
    b5_m: float = 3.50
    b6_m: float = 4.15
    b7_m: float = 2.15

    def spec(self) -> VehicleSpec:
        tractor_cg = self.b1_m
        hitch = tractor_cg + self.b7_m
        trailer_cg = hitch + self.b6_m
        x = {
            1: 0.0,
            2: tractor_cg + self.b2_m,
            3: trailer_cg + self.b3_m,
            4: trailer_cg + self.b4_m,
            5: trailer_cg + self.b5_m,
        }
        p = dataclasses.asdict(self)
        body_of = {1: "tractor", 2: "tractor", 3: "trailer", 4: "trailer", 5: "trailer"}
        return VehicleSpec(
            name="harris2007-5axle",
            bodies=(
                RigidBody("tractor", self.m_T_kg, tractor_cg, self.I_T_kg_m2),
                RigidBody("trailer", self.m_S_kg, trailer_cg, self.I_S_kg_m2),
            ),
            hitches=(Hitch("tractor", "trailer", hitch, (self.a1_m, self.a2_m)),),
            axles=tuple(Axle(f"axle{i}", p[f"m{i}_kg"], x[i]) for i in range(1, 6)),
            suspensions=tuple(
                Suspension(f"suspension{i}", body_of[i], f"axle{i}", p[f"k{i}_n_m"], p[f"c{i}_ns_m"])
                for i in range(1, 6)
            ),
            contacts=tuple(RoadContact(f"tyre{i}", f"axle{i}", x[i], p[f"kt{i}_n_m"]) for i in range(1, 6)),
            controlled_damper="suspension2",
            # the tridem shares its load equally (paper §3.1), which makes the statics determinate
            load_sharing=(("suspension3", "suspension4", "suspension5"),),
            ride_point=("tractor", tractor_cg),
        )


@dataclass(frozen=True)
class SprungMass:
    """One mass on a spring and damper straight onto the road: the moving-oscillator benchmark.

    With ``stiffness_n_m = 0`` and ``damping_ns_m = 0`` it is a constant moving force ``m g``.
    """

    mass_kg: float = 5750.0
    stiffness_n_m: float = 1.595e6
    damping_ns_m: float = 0.0

    def spec(self) -> VehicleSpec:
        return VehicleSpec(
            name="sprung-mass",
            bodies=(RigidBody("mass", self.mass_kg, 0.0),),
            axles=(),
            suspensions=(),
            contacts=(RoadContact("contact", "mass", 0.0, self.stiffness_n_m, self.damping_ns_m),),
            controlled_damper="contact",
        )


@dataclass(frozen=True)
class QuarterCar:
    """Body on a suspension on an axle on a tyre (2 DOF); body ~1.4 Hz, axle hop ~10 Hz."""

    body_mass_kg: float = 4000.0
    axle_mass_kg: float = 500.0
    suspension_stiffness_n_m: float = 400e3
    suspension_damping_ns_m: float = 10e3
    tyre_stiffness_n_m: float = 1750e3

    def spec(self) -> VehicleSpec:
        return VehicleSpec(
            name="quarter-car",
            bodies=(RigidBody("body", self.body_mass_kg, 0.0),),
            axles=(Axle("axle", self.axle_mass_kg, 0.0),),
            suspensions=(
                Suspension(
                    "suspension",
                    "body",
                    "axle",
                    self.suspension_stiffness_n_m,
                    self.suspension_damping_ns_m,
                ),
            ),
            contacts=(RoadContact("tyre", "axle", 0.0, self.tyre_stiffness_n_m),),
            controlled_damper="suspension",
        )


@dataclass(frozen=True)
class TwoAxleRigid:
    """A two-axle rigid truck (4 DOF: body bounce and pitch, two axle hops), about 18 t.

    Representative values, not from the paper; the rear (drive) axle damper is the controllable one.
    """

    body_mass_kg: float = 14000.0
    body_pitch_inertia_kg_m2: float = 60000.0
    front_axle_mass_kg: float = 700.0
    rear_axle_mass_kg: float = 1000.0
    wheelbase_m: float = 5.0
    cg_behind_front_axle_m: float = 3.0
    front_suspension_stiffness_n_m: float = 400e3
    rear_suspension_stiffness_n_m: float = 1000e3
    front_suspension_damping_ns_m: float = 10e3
    rear_suspension_damping_ns_m: float = 10e3
    front_tyre_stiffness_n_m: float = 1750e3
    rear_tyre_stiffness_n_m: float = 3500e3

    def spec(self) -> VehicleSpec:
        rear = self.wheelbase_m
        return VehicleSpec(
            name="two-axle-rigid",
            bodies=(
                RigidBody(
                    "body",
                    self.body_mass_kg,
                    self.cg_behind_front_axle_m,
                    self.body_pitch_inertia_kg_m2,
                ),
            ),
            axles=(
                Axle("front_axle", self.front_axle_mass_kg, 0.0),
                Axle("rear_axle", self.rear_axle_mass_kg, rear),
            ),
            suspensions=(
                Suspension(
                    "front_suspension",
                    "body",
                    "front_axle",
                    self.front_suspension_stiffness_n_m,
                    self.front_suspension_damping_ns_m,
                ),
                Suspension(
                    "rear_suspension",
                    "body",
                    "rear_axle",
                    self.rear_suspension_stiffness_n_m,
                    self.rear_suspension_damping_ns_m,
                ),
            ),
            contacts=(
                RoadContact("front_tyre", "front_axle", 0.0, self.front_tyre_stiffness_n_m),
                RoadContact("rear_tyre", "rear_axle", rear, self.rear_tyre_stiffness_n_m),
            ),
            controlled_damper="rear_suspension",
        )


PRESETS: dict[str, type[Any]] = {
    "harris2007-5axle": Harris2007FiveAxle,
    "sprung-mass": SprungMass,
    "quarter-car": QuarterCar,
    "two-axle-rigid": TwoAxleRigid,
}

PRESET_DESCRIPTIONS: dict[str, str] = {
    name: (cls.__doc__ or "").strip().splitlines()[0] for name, cls in PRESETS.items()
}


def preset_parameters(preset: str) -> dict[str, float]:
    """The default parameters of a preset, by name."""
    return dataclasses.asdict(_preset_class(preset)())


def _preset_class(preset: str) -> Callable[..., Any]:
    if preset not in PRESETS:
        raise VehicleError(f"vehicle.preset: unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    return PRESETS[preset]


def build_vehicle(preset: str, parameters: Mapping[str, float] | None = None) -> VehicleModel:
    """Assemble a preset with any of its parameters overridden."""
    cls = _preset_class(preset)
    known = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    overrides: dict[str, float] = {}
    for key, value in (parameters or {}).items():
        if key not in known:
            raise VehicleError(
                f"vehicle.parameters.{key}: not a parameter of {preset!r}; known: {', '.join(sorted(known))}"
            )
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise VehicleError(f"vehicle.parameters.{key}: must be a finite number, got {value!r}")
        overrides[key] = float(value)
    return assemble(cls(**overrides).spec())
