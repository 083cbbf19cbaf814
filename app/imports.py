"""Bulk import of a bridge inventory (issue 15): every record validated first, as `POST
/v1/bridges` validates one bridge, every error reported with its row or feature number; nothing
stored unless all pass (or, ``partial``, the valid ones); a record whose ``external_id`` is
already a bridge's updates that bridge instead of adding another.

An update may change a bridge's name, location and speed band at any time, but its physics
(span, frequency or rigidity, mass, damping, modes) only while it has no response set: a set
computed for the old beam would otherwise answer for the new one."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.bridge_files import Record
from app.catalog import location_columns
from app.errors import Invalid
from app.inputs import BridgeIn, error_field
from app.models import BridgeRow, ResponseSetRecord
from app.physics.beam import BridgeError

PHYSICS = (
    "span_m",
    "first_frequency_hz",
    "flexural_rigidity_n_m2",
    "mass_per_length_kg_m",
    "damping_ratio",
    "n_modes",
)


@dataclass
class ImportResult:
    created: int = 0
    updated: int = 0
    errors: list[dict[str, Any]] = field(default_factory=list)


def _error(rec: Record, field_name: str, problem: str) -> dict[str, Any]:
    return {
        rec.kind: rec.number,
        "field": field_name,
        "detail": f"{rec.kind} {rec.number}: {field_name}: {problem}",
    }


def import_bridges(*, session: Session, records: list[Record], partial: bool) -> ImportResult:
    """Validate every record, then store (all, or with ``partial`` the valid ones).  Raises
    `Invalid` naming the first error (with the whole list in its detail) when any record fails and
    ``partial`` is off: the caller's unit of work then stores nothing."""
    result = ImportResult()
    valid: list[tuple[Record, BridgeIn]] = []
    seen: dict[str, int] = {}
    for rec in records:
        errors = [_error(rec, f, p) for f, p in rec.errors]
        data = None
        if not errors:
            try:
                data = BridgeIn.model_validate(rec.fields)
                data.to_physics()
            except ValidationError as exc:
                f, p = error_field(exc)
                errors.append(_error(rec, f or "body", p))
            except BridgeError as exc:
                errors.append(_error(rec, "body", str(exc)))
        if data is not None and not errors:
            if data.external_id is None:
                errors.append(_error(rec, "external_id", "required in an import (re-imports update by it)"))
            elif data.external_id in seen:
                errors.append(
                    _error(rec, "external_id", f"also in {rec.kind} {seen[data.external_id]} of this file")
                )
            elif data.location is not None and (problem := data.location.span_problem(data.span_m)):
                errors.append(_error(rec, "location", problem))
        if errors:
            result.errors.extend(errors)
            continue
        assert data is not None and data.external_id is not None
        seen[data.external_id] = rec.number
        valid.append((rec, data))
    existing = _by_external_id(session, [d.external_id for _, d in valid if d.external_id])
    with_sets = _with_sets(session, [b.id for b in existing.values()])
    for rec, data in list(valid):
        old = existing.get(data.external_id or "")
        if old is not None and old.id in with_sets:
            changed = [n for n in PHYSICS if getattr(old, n) != getattr(data, n)]
            if changed:
                result.errors.append(
                    _error(
                        rec,
                        changed[0],
                        f"bridge {old.id} has response sets computed for {changed[0]} = "
                        f"{getattr(old, changed[0])}; its physics cannot change (import it under another "
                        "external_id)",
                    )
                )
                valid.remove((rec, data))
    if result.errors and not partial:
        first = result.errors[0]["detail"]
        more = len(result.errors) - 1
        raise Invalid(
            "body",
            f"{first}" + (f" (and {more} more errors)" if more else "") + "; nothing was stored",
            errors=result.errors,
        )
    for _, data in valid:
        columns = _columns(data)
        old = existing.get(data.external_id or "")
        if old is None:
            session.add(BridgeRow(**columns))
            result.created += 1
        else:
            for name, value in columns.items():
                setattr(old, name, value)
            result.updated += 1
    session.flush()
    return result


def _columns(data: BridgeIn) -> dict[str, Any]:
    band = data.speed_band_kmh
    return {
        **data.model_dump(exclude={"speed_band_kmh", "location"}),
        **location_columns(data.location),
        "speed_min_kmh": band.min if band else None,
        "speed_max_kmh": band.max if band else None,
    }


def _by_external_id(session: Session, ids: list[str]) -> dict[str, BridgeRow]:
    out: dict[str, BridgeRow] = {}
    for start in range(0, len(ids), 500):  # bounded IN lists
        chunk = ids[start : start + 500]
        rows = session.scalars(select(BridgeRow).where(BridgeRow.external_id.in_(chunk)))
        out.update({str(b.external_id): b for b in rows})
    return out


def _with_sets(session: Session, bridge_ids: list[str]) -> set[str]:
    out: set[str] = set()
    for start in range(0, len(bridge_ids), 500):
        chunk = bridge_ids[start : start + 500]
        out.update(
            session.scalars(select(ResponseSetRecord.bridge_id).where(ResponseSetRecord.bridge_id.in_(chunk)))
        )
    return out
