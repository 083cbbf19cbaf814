"""Stored response sets as the database holds them: a block's bytes are the bytes stored (their
SHA-256), a whole set read and checked, a set that failed its checks taken out of service."""

from __future__ import annotations

import hashlib
import hmac
import json

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from app.errors import NotFound, ServiceError
from app.physics.response_codec import (
    ResponseFormatError,
    check_block_fits,
    decode_split_block,
    response_set_from_header,
)
from app.physics.responses import ResponseSet
from app.store.tables import ResponseBlockRecord, ResponseSetRecord


def intact(data: bytes, sha256: str) -> bool:
    """The stored bytes are the bytes that were stored (the codec's own checksum then checks what
    they decode to)."""
    return hmac.compare_digest(hashlib.sha256(data).hexdigest(), sha256)


class SetTooLarge(ServiceError):
    """A stored set larger than the API may hold (made before the budget, or the budget lowered)."""


class CorruptedSet(ResponseFormatError):
    """A stored block failed its checks; ``speed_index`` names it."""

    def __init__(self, message: str, set_id: str, speed_index: int) -> None:
        super().__init__(message)
        self.set_id, self.speed_index = set_id, speed_index


def load_response_set(*, session: Session, set_id: str) -> ResponseSet:
    """A whole set from its blocks, each checked against its SHA-256, its rows as stored (int16 with
    their scale: the form the block store's files hold, so both answer alike); queries read
    blocks one at a time instead: app.store.blockstore."""
    record = session.get(ResponseSetRecord, set_id)
    if record is None:
        raise NotFound(f"response set {set_id!r} not found")
    rs = response_set_from_header(json.loads(record.header))
    for block_record in session.scalars(
        select(ResponseBlockRecord)
        .where(ResponseBlockRecord.set_id == set_id)
        .order_by(ResponseBlockRecord.speed_index)
    ):
        try:
            if not intact(block_record.data, block_record.sha256):
                raise ResponseFormatError("its bytes do not match the SHA-256 stored with them")
            block = decode_split_block(block_record.data, rs.layout.n_coarse)
            check_block_fits(rs, block)
        except ResponseFormatError as exc:
            raise CorruptedSet(
                f"response set {set_id}, speed node {block_record.speed_index}: {exc}",
                set_id,
                block_record.speed_index,
            ) from None
        rs = rs.with_block(block)
    return rs


def withdraw_set(*, session: Session, set_id: str, speed_index: int) -> None:
    """Take a set that failed its checks out of service: it is no longer complete (so no query
    uses it and a new precompute request makes a new set), and the bad block is deleted."""
    record = session.get(ResponseSetRecord, set_id)
    if record is None:
        return
    record.complete = False
    session.execute(
        delete(ResponseBlockRecord).where(
            ResponseBlockRecord.set_id == set_id, ResponseBlockRecord.speed_index == speed_index
        )
    )
