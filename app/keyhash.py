"""The digest API keys are stored and compared by, and the keys that were published: the settings
refuse such a key as the admin key, the key store refuses it as any key."""

from __future__ import annotations

import hashlib

# SHA-256 of keys that were published and must never be accepted again, whatever the configuration.
# The first: the admin key that commit ac22b3a put into git as .bfd/admin-key (every clone of the
# repository served it until it was removed).
BURNED_KEY_SHA256 = frozenset({"387704ae76adbd719fde00f9db4ea85ab9d7f4027ea2b178efea8129ec798a00"})


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def is_burned(key: str) -> bool:
    return hash_key(key) in BURNED_KEY_SHA256
