"""API keys: listed without the key or its hash, revoked (401 at once in the
revoking process, within the key cache's lifetime in every other), given an expiry; only the
environment's admin key makes admin-role keys, and rotating it revokes them."""

from datetime import UTC, datetime, timedelta, timezone

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import insert, select, update

from app.api.gate import KEY_CACHE_S
from app.api.main import create_app
from app.keyhash import hash_key
from app.settings import Settings
from app.store.db import session_scope
from app.store.migrate import upgrade
from app.store.tables import ApiKey

ADMIN = "admin-key-for-key-tests-0123456"
OTHER_ADMIN = "rotated-admin-key-for-key-tests-0123"


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _api(db_url, admin=ADMIN):
    app = create_app(Settings(database_url=db_url, admin_api_key=admin, rate_limit_per_s=0))
    clock = FakeClock()
    app.state.keys.clock = clock
    return TestClient(app), clock


def _create(api, key=ADMIN, **body):
    r = api.post("/v1/api-keys", headers={"X-API-Key": key}, json={"name": "k", **body})
    assert r.status_code == 201, r.text
    return r.json()


def _status(api, key):
    return api.get("/v1/bridges", headers={"X-API-Key": key}).status_code


def test_keys_are_listed_without_the_key_or_its_hash(db_url):
    api, _ = _api(db_url)
    with api:
        made = [_create(api, name=f"fleet-{i}") for i in range(3)]
        assert _status(api, made[0]["key"]) == 200  # used: last_used_at is set
        r = api.get("/v1/api-keys", headers={"X-API-Key": ADMIN})
        assert r.status_code == 200
        page = r.json()
        assert page["total"] == 3 and [k["name"] for k in page["items"]] == ["fleet-0", "fleet-1", "fleet-2"]
        for item, created in zip(page["items"], made, strict=True):
            assert set(item) == {
                "id",
                "name",
                "role",
                "prefix",
                "created_at",
                "last_used_at",
                "expires_at",
                "revoked_at",
            }
            assert created["key"].startswith(item["prefix"]) and len(item["prefix"]) < 12
            assert created["key"] not in r.text and hash_key(created["key"]) not in r.text
        assert page["items"][0]["last_used_at"] is not None and page["items"][1]["last_used_at"] is None
        # paginated
        second = api.get("/v1/api-keys?limit=1&offset=1", headers={"X-API-Key": ADMIN}).json()
        assert [k["name"] for k in second["items"]] == ["fleet-1"]
        # a client key cannot list them
        assert api.get("/v1/api-keys", headers={"X-API-Key": made[0]["key"]}).status_code == 403


def test_a_revoked_key_is_refused_at_once_here_and_within_the_cache_lifetime_elsewhere(db_url):
    here, _ = _api(db_url)
    elsewhere, clock = _api(db_url)  # another API process: its own key cache
    with here, elsewhere:
        made = _create(here)
        key = made["key"]
        assert _status(here, key) == 200 and _status(elsewhere, key) == 200  # both remember it now
        r = here.delete(f"/v1/api-keys/{made['id']}", headers={"X-API-Key": ADMIN})
        assert r.status_code == 204 and r.content == b""
        assert _status(here, key) == 401
        # the other process may answer from memory until its cache entry ends, never after
        clock.now += KEY_CACHE_S - 0.5
        assert _status(elsewhere, key) == 200
        clock.now += 1.0
        r = elsewhere.get("/v1/bridges", headers={"X-API-Key": key})
        assert r.status_code == 401 and "revoked" in r.json()["detail"]
        listed = here.get("/v1/api-keys", headers={"X-API-Key": ADMIN}).json()["items"]
        assert listed[0]["revoked_at"] is not None
        # unknown and twice
        assert here.delete("/v1/api-keys/key_00000000", headers={"X-API-Key": ADMIN}).status_code == 404
        assert here.delete(f"/v1/api-keys/{made['id']}", headers={"X-API-Key": ADMIN}).status_code == 204
        assert (
            here.delete(f"/v1/api-keys/{made['id']}", headers={"X-API-Key": made["key"]}).status_code == 401
        )


def test_keys_expire(db_url):
    api, clock = _api(db_url)
    with api:
        made = _create(api, ttl_s=3600)
        expires = datetime.fromisoformat(made["expires_at"])
        # 10 s for the request that made it: a slow, loaded machine takes far less
        assert timedelta(seconds=3590) < expires - datetime.now(UTC) <= timedelta(seconds=3600)
        assert _status(api, made["key"]) == 200
        # the hour passes (in the database: the clock the key's expiry is read against)
        with session_scope(db_url) as session:
            session.execute(
                update(ApiKey)
                .where(ApiKey.id == made["id"])
                .values(expires_at=datetime.now(UTC) - timedelta(seconds=1))
            )
        clock.now += KEY_CACHE_S + 0.1
        r = api.get("/v1/bridges", headers={"X-API-Key": made["key"]})
        assert r.status_code == 401 and "expired" in r.json()["detail"]
        # an explicit time, which must carry a zone and lie ahead
        later = (datetime.now(UTC) + timedelta(days=2)).isoformat()
        assert _create(api, expires_at=later)["expires_at"] is not None
        for bad, field in (
            ({"expires_at": "2020-01-01T00:00:00Z"}, "future"),
            ({"expires_at": "2099-01-01T00:00:00"}, "time zone"),
            ({"expires_at": later, "ttl_s": 600}, "not both"),
            ({"ttl_s": 5}, "ttl_s"),
        ):
            r = api.post("/v1/api-keys", headers={"X-API-Key": ADMIN}, json={"name": "k", **bad})
            assert r.status_code == 422 and field in r.json()["detail"], (bad, r.text)


def test_a_cached_key_ends_with_its_expiry_not_the_cache_lifetime(db_url):
    api, clock = _api(db_url)
    with api:
        made = _create(api, ttl_s=3600)
        assert _status(api, made["key"]) == 200
        # the cache holds it for KEY_CACHE_S, but not past the key's own end
        cache = api.app.state.keys
        digest = hash_key(made["key"])
        principal = cache.get(digest)
        assert principal is not None and principal.expires_at is not None
        soon = datetime.now(UTC) + timedelta(seconds=2)
        cache.put(digest, type(principal)(principal.role, principal.key_id, soon))
        clock.now += 1.0
        assert cache.get(digest) is not None
        clock.now += 3.0
        assert cache.get(digest) is None


def test_only_the_environment_admin_key_makes_admin_keys_and_rotating_it_revokes_them(db_url):
    api, _ = _api(db_url)
    with api:
        admin2 = _create(api, role="admin")["key"]
        assert _status(api, admin2) == 200
        # an admin-role key may make client keys, not admin keys
        r = api.post("/v1/api-keys", headers={"X-API-Key": admin2}, json={"name": "x", "role": "admin"})
        assert r.status_code == 403 and "environment" in r.json()["detail"]
        client = _create(api, key=admin2)["key"]
        assert _status(api, client) == 200
    # BFD_ADMIN_API_KEY rotated: the admin-role key made with the old one is dead, the client key lives
    rotated, _ = _api(db_url, admin=OTHER_ADMIN)
    with rotated:
        assert _status(rotated, admin2) == 401
        assert _status(rotated, ADMIN) == 401
        assert _status(rotated, client) == 200
        assert _status(rotated, OTHER_ADMIN) == 200


def test_admin_keys_from_before_the_migration_are_refused(empty_db_url):
    """Made before keys recorded their issuer, so possibly with the published key: refused."""
    upgrade(empty_db_url, "0001")
    with session_scope(empty_db_url) as session:
        for role, key in (
            ("admin", "bfd_old-admin-key-0123456789"),
            ("client", "bfd_old-client-key-0123456789"),
        ):
            session.execute(
                insert(ApiKey.__table__).values(
                    id=f"key_{role}",
                    name=role,
                    role=role,
                    key_hash=hash_key(key),
                    prefix=key[:10],
                    created_at=datetime.now(UTC),
                )
            )
    upgrade(empty_db_url)
    with session_scope(empty_db_url) as session:
        assert session.scalars(select(ApiKey.issuer)).all() == [None, None]
    api, _ = _api(empty_db_url)
    with api:
        assert _status(api, "bfd_old-admin-key-0123456789") == 401
        assert _status(api, "bfd_old-client-key-0123456789") == 200


@pytest.mark.parametrize("role", ["client", "admin"])
def test_a_new_key_works_at_once(db_url, role):
    api, _ = _api(db_url)
    with api:
        made = _create(api, role=role)
        assert made["role"] == role and made["revoked_at"] is None and made["expires_at"] is None
        assert _status(api, made["key"]) == 200


def test_an_expiry_with_an_offset_is_kept_as_the_same_instant(db_url):
    """SQLite keeps no offset: stored as given, -12:00 made a key 12 h younger (found by review)."""
    api, clock = _api(db_url)
    with api:
        at = datetime.now(UTC) + timedelta(hours=1)
        for zone in (timezone(timedelta(hours=-12)), timezone(timedelta(hours=14))):
            made = _create(api, expires_at=at.astimezone(zone).isoformat())
            assert _status(api, made["key"]) == 200  # not expired 11 h early
            listed = {
                k["id"]: k for k in api.get("/v1/api-keys", headers={"X-API-Key": ADMIN}).json()["items"]
            }
            assert datetime.fromisoformat(listed[made["id"]]["expires_at"]) == at.replace(
                microsecond=at.microsecond
            )
        # refused: past ten years (PostgreSQL cannot hold year 10000), and numbers
        for bad in (
            "9999-12-31T23:59:59-14:00",
            (at + timedelta(days=3660)).isoformat(),
            1893456000,
            "1893456000",
        ):
            r = api.post("/v1/api-keys", headers={"X-API-Key": ADMIN}, json={"name": "k", "expires_at": bad})
            assert r.status_code == 422 and "expires_at" in r.json()["detail"], (bad, r.text)
        assert api.get("/v1/api-keys", headers={"X-API-Key": ADMIN}).status_code == 200
