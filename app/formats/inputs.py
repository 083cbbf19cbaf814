"""The contract's shared JSON shapes (Bridge, Vehicle, Profile) as pydantic models, and their
conversion to the physics package's objects.  Used by the command line and, later, the API."""

from __future__ import annotations

import math
from typing import Annotated, Any

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from app.formats.geo import distance_m
from app.physics.beam import Bridge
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

    bridge: BridgeIn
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
            if end < self.bridge.span_m - 1e-9:
                raise ValueError(
                    f"profile ends at x = {end:.3f} m; it must cover the deck to x = {self.bridge.span_m} m"
                )
        return self


def error_field(exc: ValidationError) -> tuple[str, str]:
    """The field of the first validation error ("" for the whole input) and the reason."""
    err = exc.errors()[0]
    loc = ".".join(str(part) for part in err["loc"] if not str(part).startswith("function-after"))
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
