"""API keys: the admin key from the environment (the root of trust), client and admin-role keys
in the database, stored as SHA-256 and compared in constant time; a key is shown once, when it is
created.  Database keys can be listed, revoked and given an expiry; an admin-role key is valid only
while the environment's admin key that created it is configured, so rotating BFD_ADMIN_API_KEY
revokes every admin-role key made with the old one."""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass
from datetime import UTC, datetime

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.keyhash import hash_key, is_burned
from app.store.tables import ApiKey, utcnow


@dataclass(frozen=True)
class Principal:
    """Who a request's key is.  ``key_id`` None: the environment's admin key."""

    role: str
    key_id: str | None = None
    expires_at: datetime | None = None

    @property
    def is_root(self) -> bool:
        return self.role == "admin" and self.key_id is None


def issuer_of(admin_key: str) -> str:
    """A fingerprint of an environment admin key (not the key's stored hash: a different digest,
    so the column cannot be matched against key hashes)."""
    return hashlib.sha256(b"bfd-issuer:" + admin_key.encode()).hexdigest()[:16]


def new_key() -> str:
    return "bfd_" + secrets.token_urlsafe(32)


def create_key(
    *, session: Session, name: str, role: str, issuer_admin_key: str | None, expires_at: datetime | None
) -> tuple[ApiKey, str]:
    """The stored record and the key itself (returned to the caller once, never stored).  An
    admin-role key needs the environment's admin key that issues it."""
    if role == "admin" and not issuer_admin_key:
        raise ValueError("an admin-role key needs the environment's admin key as its issuer")
    key = new_key()
    record = ApiKey(
        name=name,
        role=role,
        key_hash=hash_key(key),
        prefix=key[:10],
        expires_at=expires_at,
        issuer=issuer_of(issuer_admin_key) if role == "admin" and issuer_admin_key else None,
    )
    session.add(record)
    session.flush()
    return record, key


def authenticate(*, session: Session, key: str | None, admin_key: str | None) -> Principal | None:
    """The key's principal, or None (missing, unknown, burned, revoked, expired, or an admin-role
    key whose issuing admin key is no longer configured).  Records the use."""
    if not key or is_burned(key):
        return None
    if admin_key is not None and hmac.compare_digest(key.encode(), admin_key.encode()):
        return Principal("admin")
    digest = hash_key(key)
    record = session.scalars(
        select(ApiKey).where(ApiKey.key_hash == digest, ApiKey.revoked_at.is_(None))
    ).first()
    if record is None or not hmac.compare_digest(record.key_hash, digest):
        return None
    now = utcnow()
    expires_at = _aware(record.expires_at)
    if expires_at is not None and expires_at <= now:
        return None
    if record.role == "admin":
        if admin_key is None or record.issuer is None:
            return None
        if not hmac.compare_digest(record.issuer, issuer_of(admin_key)):
            return None
    record.last_used_at = now
    return Principal(record.role, record.id, expires_at)


def _aware(value: datetime | None) -> datetime | None:
    # SQLite hands back naive datetimes (stored as UTC)
    if value is not None and value.tzinfo is None:
        return value.replace(tzinfo=UTC)
    return value


def list_keys(*, session: Session, limit: int, offset: int) -> tuple[list[ApiKey], int]:
    total = session.scalar(select(func.count()).select_from(ApiKey)) or 0
    items = session.scalars(select(ApiKey).order_by(ApiKey.created_at, ApiKey.id).limit(limit).offset(offset))
    return list(items), total


def revoke_key(*, session: Session, key_id: str) -> ApiKey | None:
    record = session.get(ApiKey, key_id)
    if record is not None and record.revoked_at is None:
        record.revoked_at = utcnow()
    return record
