"""API keys: the admin key from the environment, client (and further admin) keys in the database,
stored as SHA-256 and compared in constant time; a key is shown once, when it is created."""

from __future__ import annotations

import hashlib
import hmac
import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import ApiKey, utcnow

ROLES = ("client", "admin")

# SHA-256 of keys that were published and must never be accepted again, whatever the configuration.
# The first: the admin key that commit ac22b3a put into git as .bfd/admin-key (every clone of the
# repository served it until it was removed).
BURNED_KEY_SHA256 = frozenset({"387704ae76adbd719fde00f9db4ea85ab9d7f4027ea2b178efea8129ec798a00"})


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def is_burned(key: str) -> bool:
    return hash_key(key) in BURNED_KEY_SHA256


def new_key() -> str:
    return "bfd_" + secrets.token_urlsafe(32)


def create_key(*, session: Session, name: str, role: str) -> tuple[ApiKey, str]:
    """The stored record and the key itself (returned to the caller once, never stored)."""
    key = new_key()
    record = ApiKey(name=name, role=role, key_hash=hash_key(key), prefix=key[:10])
    session.add(record)
    session.flush()
    return record, key


def role_of(*, session: Session, key: str | None, admin_key: str | None) -> str | None:
    """``"admin"``, ``"client"`` or None (unknown, revoked or missing key)."""
    if not key or is_burned(key):
        return None
    if admin_key is not None and hmac.compare_digest(key.encode(), admin_key.encode()):
        return "admin"
    digest = hash_key(key)
    record = session.scalars(
        select(ApiKey).where(ApiKey.key_hash == digest, ApiKey.revoked_at.is_(None))
    ).first()
    if record is None or not hmac.compare_digest(record.key_hash, digest):
        return None
    return record.role


def revoke_key(*, session: Session, key_id: str) -> ApiKey | None:
    record = session.get(ApiKey, key_id)
    if record is not None and record.revoked_at is None:
        record.revoked_at = utcnow()
    return record
