"""Bridge inventory files: CSV with one bridge a row, or GeoJSON with a Feature per
bridge, read into plain field dicts for `app.service.imports` to validate.  Input, not physics: each
record keeps its number (a CSV row counts from 1 after the header; a feature from 1), and a value
that cannot be read is that record's error, named by its field, so every error of a file is
reported at once."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from typing import Any

from app.errors import Invalid
from app.formats.json_input import read_json

COLUMNS = (
    "external_id",
    "name",
    "span_m",
    "first_frequency_hz",
    "mass_per_length_kg_m",
    "damping_ratio",
    "n_modes",
    "start_lat",
    "start_lon",
    "end_lat",
    "end_lon",
    "road",
)
FLOATS = {"span_m", "first_frequency_hz", "mass_per_length_kg_m", "damping_ratio"}
INTEGERS = {"n_modes"}
LOCATION = ("start_lat", "start_lon", "end_lat", "end_lon")
MAX_RECORDS = 10_000
# an import reports the details of its first errors only, and counts the rest: 300 unknown
# properties on each of 10,000 features made a 224 MB answer
MAX_ERRORS = 100


@dataclass
class Record:
    """One bridge of a file: its number there (``row`` in a CSV, ``feature`` in GeoJSON), its
    fields as BridgeIn takes them, the errors found while reading it (those among the file's first
    `MAX_ERRORS`), and how many there were in all."""

    kind: str
    number: int
    fields: dict[str, Any]
    errors: list[tuple[str, str]] = field(default_factory=list)
    n_errors: int = 0


class _Kept:
    """The details of a file's first `MAX_ERRORS` reading errors, kept on their records; the
    others are only counted (a record's `n_errors`), so what is parsed stays small however many
    errors a file holds."""

    def __init__(self) -> None:
        self.room = MAX_ERRORS

    def trim(self, rec: Record) -> Record:
        rec.n_errors = len(rec.errors)
        del rec.errors[self.room :]
        self.room -= len(rec.errors)
        return rec


def parse_bridges(content_type: str, text: str) -> list[Record]:
    kind = content_type.split(";")[0].strip().lower()
    if kind == "text/csv":
        return _csv(text)
    if kind in ("application/geo+json", "application/json"):
        return _geojson(text)
    raise ValueError(kind)


def _record(kind: str, number: int, raw: dict[str, Any], numbers_as_text: bool) -> Record:
    rec = Record(kind, number, {})
    location: dict[str, Any] = {}
    for name, value in raw.items():
        if value is None or (isinstance(value, str) and value.strip() == "" and name != "name"):
            continue  # absent: BridgeIn's default, or no location
        if numbers_as_text and (name in FLOATS or name in INTEGERS or name in LOCATION):
            try:
                value = int(value) if name in INTEGERS else float(value)
            except ValueError:
                rec.errors.append((name, f"not a number (got {str(value)[:40]!r})"))
                continue
        if name in LOCATION:
            location[name] = value
        elif name == "road":
            location["road"] = value
        else:
            rec.fields[name] = value
    given = [n for n in LOCATION if n in location]
    if given and len(given) < len(LOCATION):
        missing = [n for n in LOCATION if n not in location]
        rec.errors.append((missing[0], f"give all four of {', '.join(LOCATION)} or none"))
    elif given:
        rec.fields["location"] = location
    elif "road" in location:
        rec.errors.append(("road", "a road needs the deck's ends (start_lat, start_lon, end_lat, end_lon)"))
    return rec


def _csv(text: str) -> list[Record]:
    reader = csv.reader(io.StringIO(text.lstrip("\ufeff")))
    try:
        header = [h.strip() for h in next(reader)]
    except StopIteration:
        raise Invalid("body", "an empty file: the first line must be the header") from None
    except csv.Error as exc:
        raise Invalid("body", f"line 1: {exc}") from None
    if tuple(header) != COLUMNS:
        unknown = [h for h in header if h not in COLUMNS]
        missing = [c for c in COLUMNS if c not in header]
        what = (f"unknown {', '.join(unknown)}; " if unknown else "") + (
            f"missing {', '.join(missing)}; " if missing else ""
        )
        got = ",".join(header)[:200]
        raise Invalid(
            "body", f"the header must be {','.join(COLUMNS)} ({what or 'in that order; '}got {got})"
        )
    records: list[Record] = []
    kept = _Kept()
    try:
        for number, row in enumerate(reader, start=1):
            if not any(cell.strip() for cell in row):
                continue  # blank lines
            if len(records) >= MAX_RECORDS:
                raise Invalid("body", f"more than {MAX_RECORDS} bridges; split the file")
            if len(row) != len(COLUMNS):
                rec = Record("row", number, {}, [("body", f"{len(row)} fields, not {len(COLUMNS)}")])
            else:
                rec = _record("row", number, dict(zip(COLUMNS, (c.strip() for c in row), strict=True)), True)
            records.append(kept.trim(rec))
    except csv.Error as exc:
        raise Invalid("body", f"line {reader.line_num}: {exc}") from None
    return records


def _geojson(text: str) -> list[Record]:
    doc = read_json(text)
    if (
        not isinstance(doc, dict)
        or doc.get("type") != "FeatureCollection"
        or not isinstance(doc.get("features"), list)
    ):
        raise Invalid("body", 'a GeoJSON FeatureCollection: {"type": "FeatureCollection", "features": [...]}')
    features = doc["features"]
    if len(features) > MAX_RECORDS:
        raise Invalid("body", f"more than {MAX_RECORDS} bridges; split the file")
    records = []
    kept = _Kept()
    for number, feature in enumerate(features, start=1):
        records.append(kept.trim(_feature(number, feature)))
    return records


def _feature(number: int, feature: Any) -> Record:
    if not isinstance(feature, dict) or feature.get("type") != "Feature":
        return Record("feature", number, {}, [("body", "not a GeoJSON Feature")])
    props = feature.get("properties") or {}
    if not isinstance(props, dict):
        return Record("feature", number, {}, [("properties", "must be an object")])
    # the columns looked up, not the properties walked: a feature may carry thousands
    raw = {k: props[k] for k in COLUMNS if k in props and k not in LOCATION}
    unknown = sorted(set(props).difference(COLUMNS))
    geometry = feature.get("geometry")
    problems: list[tuple[str, str]] = [(u, "not a bridge field") for u in unknown]
    if geometry is not None:
        coords = geometry.get("coordinates") if isinstance(geometry, dict) else None
        ok = (
            isinstance(geometry, dict)
            and geometry.get("type") == "LineString"
            and isinstance(coords, list)
            and len(coords) >= 2
            and all(isinstance(c, list) and len(c) >= 2 for c in (coords[0], coords[-1]))
        )
        if not ok or not isinstance(coords, list):
            problems.append(
                ("geometry", "a LineString of the deck, [[lon, lat], ..., [lon, lat]], start first")
            )
        else:
            (lon0, lat0), (lon1, lat1) = coords[0][:2], coords[-1][:2]
            raw.update(start_lat=lat0, start_lon=lon0, end_lat=lat1, end_lon=lon1)
    rec = _record("feature", number, raw, False)
    rec.errors[:0] = problems
    return rec
