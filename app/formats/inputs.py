"""The contract's shared JSON shapes (Bridge, Vehicle, Profile) as pydantic models, and their
conversion to the physics package's objects.  Used by the command line and, later, the API."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    field_validator,
    model_validator,
)

from app.formats.geo import distance_m
from app.physics.beam import Bridge
from app.physics.fe_beam import ModalBeam, modal_beam
from app.physics.influence import Effect
from app.physics.presets import PRESETS, build_vehicle
from app.physics.profile import (
    MAX_PROFILE_SAMPLES,
    MAX_PROFILE_SPACING_M,
    RoadProfile,
    check_elevations,
    check_extent,
)
from app.physics.resample import prepare_profile
from app.physics.road import KNOT_SPACING_M
from app.physics.structure import MAX_SPANS, Structure, Support
from app.physics.vehicle import VehicleModel

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
# printable names and plain ids: PostgreSQL refuses NUL in text, and nobody means a control character
Name = Annotated[str, Field(min_length=1, max_length=200, pattern=r"^[^\x00-\x1f\x7f]+$")]
ID_PATTERN = r"^[A-Za-z0-9_.:-]{1,100}$"
Identifier = Annotated[str, Field(pattern=ID_PATTERN)]


# unknown fields in one body beyond which they are one error, not one each: pydantic makes an error
# per unknown field, and 95,000 of them in a 1 MiB body held the event loop 0.5 s
MAX_UNKNOWN_FIELDS = 16


class Body(BaseModel):
    """What a client sends: strict types and no field but the model's own; many unknown fields
    are one error naming a few of them."""

    model_config = ConfigDict(extra="forbid", strict=True)

    @model_validator(mode="before")
    @classmethod
    def _not_many_unknown(cls, data: Any) -> Any:
        if isinstance(data, dict) and len(data) > MAX_UNKNOWN_FIELDS:
            known = set(cls.model_fields) | {f.alias for f in cls.model_fields.values() if f.alias}
            unknown = [k for k in data if k not in known]
            if len(unknown) > MAX_UNKNOWN_FIELDS:
                shown = ", ".join(repr(k)[:40] for k in unknown[:3])
                raise ValueError(
                    f"{len(unknown)} unknown fields (e.g. {shown}); the known ones: {sorted(known)}"
                )
        return data


def _numbers(values: Any) -> Any:
    """A list of finite numbers as is, else one error for the first item that is not: pydantic
    makes an error per bad item, and 200,000 of them in a 1 MiB body held the event loop 1.4 s."""
    if isinstance(values, list):
        for i, v in enumerate(values):
            kind = type(v)
            if kind is int or (kind is float and math.isfinite(v)):
                continue  # an int too large for a float is pydantic's own error, one per such item
            raise ValueError(f"sample {i} must be a finite number, got {str(v)[:40]!r}")
    return values


# the speeds a response set may cover (app.service.precompute.SPEED_RANGE_KMH)
Speed = Annotated[float, Field(ge=10, le=200, allow_inf_nan=False)]


class Range(Body):
    model_config = ConfigDict(extra="forbid", strict=True)

    min: float
    max: float

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if not self.min < self.max:
            raise ValueError(f"min must be < max, got {self.min} and {self.max}")
        return self


class SpeedRange(Range):
    min: Speed
    max: Speed


# an owner's inventory number: printable, no space at either end
ExternalId = Annotated[
    str,
    Field(min_length=1, max_length=100, pattern=r"^[^\x00-\x20\x7f](?:[^\x00-\x1f\x7f]*[^\x00-\x20\x7f])?$"),
]
Latitude = Annotated[float, Field(ge=-90, le=90, allow_inf_nan=False)]
Longitude = Annotated[float, Field(ge=-180, le=180, allow_inf_nan=False)]


class BridgeLocation(Body):
    """Where the deck is: WGS84 degrees of its two ends, start first (the direction of travel a
    response set assumes), and the road it carries."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={
            "examples": [
                {
                    "start_lat": 52.5126,
                    "start_lon": 6.0943,
                    "end_lat": 52.5127,
                    "end_lon": 6.0944,
                    "road": "A28",
                }
            ]
        },
    )

    start_lat: Latitude
    start_lon: Longitude
    end_lat: Latitude
    end_lon: Longitude
    road: Name | None = None

    def span_problem(self, span_m: float) -> str | None:
        """Why the ends are not a plausible ``span_m`` apart (within 10 m or half the span, as
        surveyed ends and GPS allow), or None."""
        d = float(distance_m(self.start_lat, self.start_lon, self.end_lat, self.end_lon))
        slack = max(10.0, 0.5 * span_m)
        lo, hi = max(1.0, span_m - slack), span_m + slack
        if lo <= d <= hi:
            return None
        return (
            f"the deck's ends are {d:.1f} m apart, not a plausible {span_m:g} m span (between "
            f"{lo:.0f} and {hi:.0f} m); check the coordinates' order (latitude, longitude) and sign"
        )


class BridgeIn(Body):
    """A simply supported beam bridge (physics notes §2), with an owner's inventory number and its
    place if known."""

    model_config = ConfigDict(extra="forbid", strict=True)

    name: Name = "bridge"
    external_id: ExternalId | None = Field(
        None, description="the owner's inventory number, unique in this deployment", examples=["NL-28-0142"]
    )
    location: BridgeLocation | None = None
    # bounds wide enough for any road bridge, narrow enough that the modes stay computable
    span_m: float = Field(ge=1, le=200, allow_inf_nan=False, examples=[10.0])
    first_frequency_hz: float | None = Field(None, ge=0.1, le=1000, allow_inf_nan=False, examples=[10.0])
    flexural_rigidity_n_m2: float | None = Field(None, ge=1e5, le=1e14, allow_inf_nan=False)
    mass_per_length_kg_m: float = Field(ge=100, le=1e6, allow_inf_nan=False, examples=[17125.0])
    damping_ratio: float = Field(0.015, ge=0, lt=1, allow_inf_nan=False)
    n_modes: int = Field(6, ge=1, le=100)
    speed_band_kmh: SpeedRange | None = Field(
        None, description="the road's speeds (e.g. up to its posted limit): the default range of a precompute"
    )

    @model_validator(mode="after")
    def _one_stiffness(self) -> BridgeIn:
        if (self.first_frequency_hz is None) == (self.flexural_rigidity_n_m2 is None):
            raise ValueError("give exactly one of first_frequency_hz and flexural_rigidity_n_m2")
        return self

    def to_physics(self) -> Bridge:
        return Bridge.from_attributes(self)


# the bounds of BridgeIn's span, EI and mass, for each span of a bridge as built
SpanLength = Annotated[float, Field(ge=1, le=200, allow_inf_nan=False)]
FlexuralRigidity = Annotated[float, Field(ge=1e5, le=1e14, allow_inf_nan=False)]
MassPerLength = Annotated[float, Field(ge=100, le=1e6, allow_inf_nan=False)]
BearingStiffness = Annotated[float, Field(ge=0, le=1e15, allow_inf_nan=False)]


def _one_or_per_span(value: Any) -> Any:
    """One number as a list of it: a per-span field's single value applies to every span (the
    list's errors then name item 0, not pydantic's union members)."""
    return [value] if type(value) in (int, float) else value


PerSpan = BeforeValidator(_one_or_per_span)
# effects one crossing reports: each is one more history of the whole crossing
MAX_EFFECTS = 24


class EffectIn(Body):
    """A load effect at ``x_m`` from the deck's start: moment (sagging positive), shear, or
    deflection (downward positive)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    kind: Literal["moment", "shear", "deflection"]
    x_m: float = Field(allow_inf_nan=False)

    def to_physics(self) -> Effect:
        return Effect(self.kind, self.x_m)


Effects = Annotated[list[EffectIn], Field(min_length=1, max_length=MAX_EFFECTS)]


class BearingIn(Body):
    """An elastic bearing: vertical [N/m] and rotational [N m/rad] stiffness, 0 for free."""

    model_config = ConfigDict(extra="forbid", strict=True)

    vertical_n_m: BearingStiffness
    rotational_nm_per_rad: BearingStiffness = 0.0

    def to_physics(self) -> Support:
        return Support(self.vertical_n_m, self.rotational_nm_per_rad)


def _support_form(value: Any) -> str:
    return SUPPORT_NAME_TAG if isinstance(value, str) else SUPPORT_BEARING_TAG


SUPPORT_NAME_TAG, SUPPORT_BEARING_TAG = "support-name", "support-bearing"
SupportItem = Annotated[
    Annotated[Literal["pin", "fixed"], Tag(SUPPORT_NAME_TAG)]
    | Annotated[BearingIn, Tag(SUPPORT_BEARING_TAG)],
    Discriminator(_support_form),
]


class SpanIn(BridgeIn):
    """`bfd simulate`'s simply supported span: a `BridgeIn` with, optionally, its load effects."""

    effects: Effects | None = None

    @property
    def deck_length_m(self) -> float:
        return self.span_m

    def to_deck(self) -> Bridge:
        return self.to_physics()

    def effect_list(self) -> tuple[Effect, ...] | None:
        return None if self.effects is None else tuple(e.to_physics() for e in self.effects)


class StructureIn(Body):
    """A bridge as built (contract, "Bridges as built"): continuous spans from the deck's start,
    one support per span end, EI and mass for every span or one for all, and its load effects
    (default: the moment at each span's middle, each interior support and each fixed end)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    name: Name = "bridge"
    spans_m: list[SpanLength] = Field(min_length=1, max_length=MAX_SPANS, examples=[[15.0, 20.0, 15.0]])
    supports: list[SupportItem] = Field(examples=[["pin", "pin", "pin", "pin"]])
    flexural_rigidity_n_m2: Annotated[list[FlexuralRigidity], PerSpan] = Field(
        min_length=1, max_length=MAX_SPANS, description="one value for every span, or one per span"
    )
    mass_per_length_kg_m: Annotated[list[MassPerLength], PerSpan] = Field(
        min_length=1, max_length=MAX_SPANS, description="one value for every span, or one per span"
    )
    damping_ratio: float = Field(0.015, ge=0, lt=1, allow_inf_nan=False)
    n_modes: int = Field(6, ge=1, le=100)
    effects: Effects | None = None

    @model_validator(mode="before")
    @classmethod
    def _no_first_frequency(cls, data: Any) -> Any:
        if isinstance(data, dict) and "first_frequency_hz" in data:
            raise ValueError(
                "first_frequency_hz: a bridge as built takes flexural_rigidity_n_m2 (its frequencies "
                "follow from the model); first_frequency_hz is for one simply supported span_m"
            )
        if isinstance(data, dict) and "span_m" in data:
            raise ValueError("give span_m (one simply supported span) or spans_m, not both")
        return data

    @model_validator(mode="after")
    def _one_per_span(self) -> StructureIn:
        n_spans = len(self.spans_m)
        if len(self.supports) != n_spans + 1:
            raise ValueError(
                f"supports must have one support per span end, len(spans_m) + 1 = {n_spans + 1}, "
                f"got {len(self.supports)}"
            )
        for name in ("flexural_rigidity_n_m2", "mass_per_length_kg_m"):
            value = getattr(self, name)
            if len(value) not in (1, n_spans):
                raise ValueError(f"{name} must be one number or one per span ({n_spans}), got {len(value)}")
        return self

    @property
    def deck_length_m(self) -> float:
        return float(sum(self.spans_m))

    def to_structure(self) -> Structure:
        """The physics' structure; refuses a mechanism (`app.physics.structure`), naming the field."""
        return Structure.build(
            spans_m=self.spans_m,
            supports=[s if isinstance(s, str) else s.to_physics() for s in self.supports],
            flexural_rigidity_n_m2=self._per_span(self.flexural_rigidity_n_m2),
            mass_per_length_kg_m=self._per_span(self.mass_per_length_kg_m),
            damping_ratio=self.damping_ratio,
            n_modes=self.n_modes,
        )

    def _per_span(self, values: list[float]) -> list[float]:
        return values * len(self.spans_m) if len(values) == 1 else values

    def to_deck(self) -> ModalBeam:
        return modal_beam(self.to_structure())

    def effect_list(self) -> tuple[Effect, ...] | None:
        return None if self.effects is None else tuple(e.to_physics() for e in self.effects)


def _bridge_form(value: Any) -> str:
    if isinstance(value, dict):
        return STRUCTURE_TAG if "spans_m" in value else SPAN_TAG
    return STRUCTURE_TAG if isinstance(value, StructureIn) else SPAN_TAG


# the two forms of `bfd simulate`'s bridge
SPAN_TAG, STRUCTURE_TAG = "span-bridge", "structure-bridge"
# a tagged union's tags are left out of an error's field name (no field's name has a hyphen)
UNION_TAGS = frozenset({SPAN_TAG, STRUCTURE_TAG, SUPPORT_NAME_TAG, SUPPORT_BEARING_TAG})
SimulateBridge = Annotated[
    Annotated[SpanIn, Tag(SPAN_TAG)] | Annotated[StructureIn, Tag(STRUCTURE_TAG)],
    Discriminator(_bridge_form),
]


class VehicleIn(Body):
    """A preset with any of its parameters overridden (SI units, names as the preset defines)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    preset: str = Field(examples=["sprung-mass"])
    parameters: dict[str, FiniteFloat] = Field(default_factory=dict)

    @field_validator("preset")
    @classmethod
    def _known(cls, value: str) -> str:
        if value not in PRESETS:
            raise ValueError(f"unknown preset {value!r}; known: {', '.join(PRESETS)}")
        return value

    def to_physics(self) -> VehicleModel:
        return build_vehicle(self.preset, self.parameters)


def vehicle_from_json(value: str | VehicleIn) -> VehicleModel:
    return build_vehicle(value) if isinstance(value, str) else value.to_physics()


class ProfileIn(Body):
    """Road elevation (up positive) at ``x0_m + k*dx_m``; any spacing, resampled to 0.1 m knots."""

    model_config = ConfigDict(extra="forbid", strict=True)

    x0_m: float = Field(allow_inf_nan=False, examples=[-50.0])
    dx_m: float = Field(gt=0, le=MAX_PROFILE_SPACING_M, allow_inf_nan=False, examples=[0.1])
    elevation_m: Annotated[list[FiniteFloat], BeforeValidator(_numbers)] = Field(
        min_length=2, max_length=MAX_PROFILE_SAMPLES
    )

    @field_validator("elevation_m")
    @classmethod
    def _plausible(cls, values: list[float]) -> list[float]:
        check_elevations(values, lambda i: f"sample {i}")  # as the CSV and ERD readers do
        return values

    @model_validator(mode="after")
    def _extent(self) -> ProfileIn:
        check_extent(self.x0_m, self.dx_m, len(self.elevation_m))
        return self

    def raw(self) -> RoadProfile:
        """The profile as sent (its own spacing)."""
        return RoadProfile(self.x0_m, self.dx_m, np.asarray(self.elevation_m))

    def to_knots(self, filter_base_m: float | None = None) -> RoadProfile:
        raw = RoadProfile(self.x0_m, self.dx_m, np.asarray(self.elevation_m))
        return prepare_profile(raw, dx_m=KNOT_SPACING_M, filter_base_m=filter_base_m)


class SimulateIn(Body):
    """The input of ``bfd simulate``."""

    model_config = ConfigDict(extra="forbid", strict=True)

    bridge: SimulateBridge
    vehicle: str | VehicleIn
    speed_kmh: float = Field(gt=0, le=300, allow_inf_nan=False)
    damping_kns_m: list[Annotated[float, Field(ge=0, le=1000, allow_inf_nan=False)]] | None = Field(
        None, min_length=1, max_length=100
    )
    profile: ProfileIn | None = None
    tyre_filter_m: float | None = Field(
        None,
        gt=0,
        le=2,
        allow_inf_nan=False,
        description="moving-average base applied to the profile; none by default",
    )
    dt_max_s: float | None = Field(None, gt=0, le=0.01, allow_inf_nan=False)

    @field_validator("vehicle")
    @classmethod
    def _known_preset(cls, value: str | VehicleIn) -> str | VehicleIn:
        if isinstance(value, str) and value not in PRESETS:
            raise ValueError(f"unknown preset {value!r}; known: {', '.join(PRESETS)}")
        return value

    @model_validator(mode="after")
    def _profile_covers_the_deck(self) -> SimulateIn:
        p = self.profile
        if p is not None:
            if p.x0_m > 0:
                raise ValueError(
                    f"profile.x0_m must be <= 0 (the vehicle starts on the approach), got {p.x0_m}"
                )
            end = p.x0_m + p.dx_m * (len(p.elevation_m) - 1)
            deck_m = self.bridge.deck_length_m
            if end < deck_m - 1e-9:
                raise ValueError(f"profile ends at x = {end:.3f} m; it must cover the deck to x = {deck_m} m")
        return self


def error_field(exc: ValidationError) -> tuple[str, str]:
    """The field of the first validation error ("" for the whole input) and the reason."""
    err = exc.errors()[0]
    loc = ".".join(
        str(part)
        for part in err["loc"]
        if not str(part).startswith("function-after") and part not in UNION_TAGS
    )
    message = err["msg"].removeprefix("Value error, ")
    value = err.get("input")
    shown = "" if isinstance(value, dict | list) or err["type"] == "missing" else f" (got {_short(value)})"
    return loc, message + shown


def first_error(exc: ValidationError) -> str:
    """One line naming the field of the first validation error and the reason."""
    loc, problem = error_field(exc)
    return f"{loc}: {problem}" if loc else problem


def _short(value: Any) -> str:
    text = repr(value)
    if isinstance(value, float) and not math.isfinite(value):
        text = str(value)
    return text if len(text) <= 60 else text[:57] + "..."
