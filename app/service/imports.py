"""Bulk import of a bridge inventory: every record validated first, as `POST
/v1/bridges` validates one bridge, every error reported with its row or feature number; nothing
stored unless all pass (or, ``partial``, the valid ones); a record whose ``external_id`` is
already a bridge's updates that bridge instead of adding another.

An update may change a bridge's name, location and speed band at any time, but its physics
(span, frequency or rigidity, mass, damping, modes) only while it has no response set: a set
computed for the old beam would otherwise answer for the new one."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from app.errors import Conflict, Invalid
from app.formats.bridge_files import MAX_ERRORS, Record
from app.formats.inputs import BridgeIn, error_field
from app.physics.beam import BridgeError
from app.service.catalog import location_columns
from app.store.tables import BridgeRow, ResponseSetRecord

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
    """What an import stored and what it refused: the details of its first `MAX_ERRORS` errors
    (in record order, then the physics refusals) and the count of all, found by validating every
    record (a record's validation reports its first error only, as ``POST /v1/bridges`` does)."""

    created: int = 0
    updated: int = 0
    errors: list[dict[str, Any]] = field(default_factory=list)
    error_count: int = 0

    def add(self, rec: Record, field_name: str, problem: str) -> None:
        self.error_count += 1
        if len(self.errors) < MAX_ERRORS:
            self.errors.append(
                {
                    rec.kind: rec.number,
                    "field": field_name,
                    "detail": f"{rec.kind} {rec.number}: {field_name}: {problem}",
                }
            )

    def add_reading_errors(self, rec: Record) -> None:
        """The record's errors from the file, of which the reader kept the file's first
        `MAX_ERRORS` (so the first ones of this result are among them)."""
        for field_name, problem in rec.errors:
            self.add(rec, field_name, problem)
        self.error_count += rec.n_errors - len(rec.errors)

    def refusal(self) -> Invalid:
        first = self.errors[0]["detail"]
        more = self.error_count - 1
        listed = "" if self.error_count <= MAX_ERRORS else f"; errors lists the first {MAX_ERRORS}"
        return Invalid(
            "body",
            f"{first}" + (f" (and {more} more errors{listed})" if more else "") + "; nothing was stored",
            errors=self.errors,
            error_count=self.error_count,
        )


def import_bridges(*, session: Session, records: list[Record], partial: bool) -> ImportResult:
    """Validate every record, then store (all, or with ``partial`` the valid ones).  Raises
    `Invalid` naming the first error (with the first `MAX_ERRORS` in its detail, and their count)
    when any record fails and ``partial`` is off: the caller's unit of work then stores nothing.

    Another import may add one of the same new external_ids between this one's look and its
    insert (the unique index refuses the second insert): the store is then run again once, seeing
    those bridges, so it updates them as a later import would; a second such collision (a third
    import at once; PostgreSQL only, SQLite's writer holds its lock by then) is a `Conflict`
    naming the external_id, with nothing stored."""
    checked = ImportResult()
    valid = _validated(records, checked)
    for attempt in (1, 2):
        result = dataclasses.replace(checked, errors=list(checked.errors))
        plan = _plan(session, valid, result)
        if result.error_count and not partial:
            raise result.refusal()
        try:
            with session.begin_nested():
                _store(session, plan, result)
            return result
        except IntegrityError:
            conflict = _collided(session, plan)
            if conflict is None:
                raise
            if attempt == 2:
                raise conflict from None
    raise AssertionError("the second attempt returns or raises")


def _validated(records: list[Record], result: ImportResult) -> list[tuple[Record, BridgeIn]]:
    """The records that pass BridgeIn's checks and the import's own (an external_id, once per
    file, a location that fits the span); the others' errors go to ``result``."""
    valid: list[tuple[Record, BridgeIn]] = []
    seen: dict[str, int] = {}
    for rec in records:
        if rec.n_errors:
            result.add_reading_errors(rec)
            continue
        try:
            data = BridgeIn.model_validate(rec.fields)
            data.to_physics()
        except ValidationError as exc:
            f, p = error_field(exc)
            result.add(rec, f or "body", p)
            continue
        except BridgeError as exc:
            result.add(rec, "body", str(exc))
            continue
        if data.external_id is None:
            result.add(rec, "external_id", "required in an import (re-imports update by it)")
        elif data.external_id in seen:
            result.add(rec, "external_id", f"also in {rec.kind} {seen[data.external_id]} of this file")
        elif data.location is not None and (problem := data.location.span_problem(data.span_m)):
            result.add(rec, "location", problem)
        else:
            seen[data.external_id] = rec.number
            valid.append((rec, data))
    return valid


@dataclass
class _Plan:
    """The valid records split into new bridges and updates of existing ones."""

    new: list[tuple[Record, BridgeIn]]
    updates: list[tuple[BridgeIn, BridgeRow]]


def _plan(session: Session, valid: list[tuple[Record, BridgeIn]], result: ImportResult) -> _Plan:
    """Which records update a bridge (by external_id, as the database holds them now) and which
    add one; an update that would change the physics of a bridge with response sets is refused
    (into ``result``)."""
    existing = _by_external_id(session, [d.external_id for _, d in valid if d.external_id])
    with_sets = _with_sets(session, [b.id for b in existing.values()])
    plan = _Plan([], [])
    for rec, data in valid:
        old = existing.get(data.external_id or "")
        if old is None:
            plan.new.append((rec, data))
            continue
        changed = [n for n in PHYSICS if getattr(old, n) != getattr(data, n)] if old.id in with_sets else []
        if changed:
            result.add(
                rec,
                changed[0],
                f"bridge {old.id} has response sets computed for {changed[0]} = "
                f"{getattr(old, changed[0])}; its physics cannot change (import it under another "
                "external_id)",
            )
        else:
            plan.updates.append((data, old))
    return plan


def _store(session: Session, plan: _Plan, result: ImportResult) -> None:
    for data, old in plan.updates:
        for name, value in _columns(data).items():
            setattr(old, name, value)
        result.updated += 1
    for _, data in plan.new:
        session.add(BridgeRow(**_columns(data)))
        result.created += 1
    session.flush()


def _collided(session: Session, plan: _Plan) -> Conflict | None:
    """The 409 of an import whose new external_ids another import added meanwhile, naming the
    first; None if none of them was (then the unique violation was something else)."""
    taken = _by_external_id(session, [d.external_id for _, d in plan.new if d.external_id])
    for rec, data in plan.new:
        if data.external_id in taken:
            return Conflict(
                f"body: {rec.kind} {rec.number}: external_id {data.external_id!r} was added by another "
                "import while this one ran; nothing was stored (send the file again: it then updates "
                "those bridges)",
                external_id=data.external_id,
            )
    return None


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
