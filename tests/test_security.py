"""Security: hashed keys compared in constant time and never logged, client keys kept
off admin endpoints, a per-key rate limit, a body size limit, CORS off unless configured, and no
start in production without an admin key."""

import hashlib
import hmac
import logging
import os
import subprocess
import sys

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import MetaData, select

from app.api.main import create_app
from app.settings import Settings
from app.store.db import get_engine

ADMIN = "admin-key-for-security-tests-0123"
PAPER = {"name": "paper", "span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}


def _client(db_url, **overrides):
    return TestClient(create_app(Settings(database_url=db_url, admin_api_key=ADMIN, **overrides)))


def _new_key(api, role="client"):
    r = api.post("/v1/api-keys", headers={"X-API-Key": ADMIN}, json={"name": "k", "role": role})
    assert r.status_code == 201, r.text
    return r.json()["key"]


def test_client_keys_reach_no_admin_endpoint(db_url):
    with _client(db_url) as api:
        key = {"X-API-Key": _new_key(api)}
        bridge_id = api.post("/v1/bridges", headers={"X-API-Key": ADMIN}, json=PAPER).json()["id"]
        job_id = "none"
        refused = []
        # every operation of the OpenAPI document, so an endpoint added later is checked too
        for path, operations in api.get("/openapi.json").json()["paths"].items():
            url = path.replace("{bridge_id}", bridge_id).replace("{job_id}", job_id)
            url = url.replace("{vehicle_id}", "harris2007-5axle")
            for method in operations:
                code = api.request(method, url, headers=key, json={}).status_code
                assert code != 401, (method, path)
                if code == 403:
                    refused.append((method.upper(), path))
        assert sorted(refused) == sorted(
            [
                ("POST", "/v1/bridges"),
                ("POST", "/v1/vehicles"),
                ("PUT", "/v1/bridges/{bridge_id}/profile"),
                ("PUT", "/v1/bridges/{bridge_id}/location"),
                ("POST", "/v1/bridges:import"),
                ("POST", "/v1/campaigns"),
                ("GET", "/v1/campaigns/{campaign_id}"),
                ("DELETE", "/v1/campaigns/{campaign_id}"),
                ("DELETE", "/v1/jobs/{job_id}"),
                ("POST", "/v1/bridges/{bridge_id}/precompute"),
                ("POST", "/v1/api-keys"),
                ("GET", "/v1/api-keys"),
                ("DELETE", "/v1/api-keys/{key_id}"),
                ("GET", "/v1/block-store"),
                ("GET", "/v1/bridges/{bridge_id}/profiles/{version}"),  # all samples: the owner's
            ]
        )
        # and the admin key passes every one of them
        for method, path in refused:
            url = path.replace("{bridge_id}", bridge_id)
            assert api.request(method, url, headers={"X-API-Key": ADMIN}, json={}).status_code not in (
                401,
                403,
            )
        # a client asking for an admin key is no way round it
        assert api.post("/v1/api-keys", headers=key, json={"name": "me", "role": "admin"}).status_code == 403


def test_keys_are_stored_hashed_and_nowhere_in_clear(db_url):
    with _client(db_url) as api:
        key = _new_key(api)
        assert api.get("/v1/bridges", headers={"X-API-Key": key}).status_code == 200
    engine = get_engine(db_url)
    meta = MetaData()
    meta.reflect(engine)
    with engine.connect() as connection:
        everything = repr([connection.execute(select(t)).all() for t in meta.sorted_tables])
    assert hashlib.sha256(key.encode()).hexdigest() in everything
    assert key not in everything and key[10:] not in everything and ADMIN not in everything


def test_keys_are_compared_in_constant_time(db_url, monkeypatch):
    compared = []
    real = hmac.compare_digest

    def spy(a, b):
        compared.append((a, b))
        return real(a, b)

    monkeypatch.setattr(hmac, "compare_digest", spy)
    with _client(db_url) as api:
        key = _new_key(api)
        compared.clear()
        api.get("/v1/bridges", headers={"X-API-Key": key})
    assert (key.encode(), ADMIN.encode()) in compared  # against the admin key
    digest = hashlib.sha256(key.encode()).hexdigest()
    assert (digest, digest) in compared  # against the stored hash


def test_keys_are_never_logged(db_url, caplog):
    caplog.set_level(logging.DEBUG)
    with _client(db_url) as api:
        key = _new_key(api)
        api.get("/v1/bridges", headers={"X-API-Key": key})
        api.get("/v1/bridges", headers={"X-API-Key": key + "x"})
        api.post("/v1/bridges", headers={"X-API-Key": key}, json=PAPER)
        settings_text = repr(api.app.state.settings) + str(api.app.state.settings)
    assert caplog.records  # something was logged at DEBUG, and none of it holds a key
    assert key not in caplog.text and ADMIN not in caplog.text
    assert ADMIN not in settings_text


def test_rate_limit_per_key_answers_429_with_retry_after(db_url):
    # 0.2/s: a token every 5 s; the limiter's clock stands still, so no token comes back
    with _client(db_url, rate_limit_per_s=0.2, rate_limit_burst=3, rate_limit_hold_s=0) as api:
        api.app.state.rate.clock = lambda: 1000.0
        a, b = _new_key(api), _new_key(api)
        page = "/v1/bridges?limit=25"  # a request of one token (a page costs one per 25 rows)
        codes = [api.get(page, headers={"X-API-Key": a}).status_code for _ in range(5)]
        assert codes[:3] == [200, 200, 200] and codes[3:] == [429, 429]
        refused = api.get(page, headers={"X-API-Key": a})
        assert refused.headers["Retry-After"] == "5" and "rate limit" in refused.json()["detail"]
        assert api.get(page, headers={"X-API-Key": b}).status_code == 200  # per key
    with _client(db_url, rate_limit_per_s=0.2, rate_limit_burst=3, rate_limit_hold_s=0) as api:
        api.app.state.rate.clock = lambda: 1000.0
        # guessing keys (or sending none) is throttled too, per client address
        guesses = [api.get("/v1/bridges", headers={"X-API-Key": f"guess-{k}"}).status_code for k in range(5)]
        assert guesses == [401, 401, 401, 429, 429]


def test_rate_limiter_refills_at_its_rate():
    from app.api.limits import RateLimiter

    # on a clock the test moves (4 tokens/s: every step below is exact in binary)
    now = [1000.0]
    limiter = RateLimiter(rate_per_s=4.0, burst=2, clock=lambda: now[0])
    assert [limiter.retry_after_s("k") for _ in range(2)] == [0.0, 0.0]
    assert limiter.retry_after_s("k") == 0.25  # the next token is a whole 1/rate away
    now[0] += 0.125
    assert limiter.retry_after_s("k") == 0.125  # half a token saved up, kept while refused
    now[0] += 0.125
    assert limiter.retry_after_s("k") == 0.0
    assert limiter.retry_after_s("other") == 0.0  # per key
    # an idle key saves up no more than the burst
    now[0] += 100.0
    assert [limiter.retry_after_s("k") for _ in range(3)] == [0.0, 0.0, 0.25]
    assert RateLimiter(rate_per_s=0.0, burst=1).retry_after_s("k") == 0.0  # 0: off


def test_bodies_over_the_limit_are_refused_and_change_nothing(db_url):
    with _client(db_url, max_body_bytes=4096) as api:
        admin = {"X-API-Key": ADMIN}
        bridge_id = api.post("/v1/bridges", headers=admin, json=PAPER).json()["id"]
        big = {"x0_m": -50.0, "dx_m": 0.1, "elevation_m": [0.0] * 2000}
        r = api.put(f"/v1/bridges/{bridge_id}/profile", headers=admin, json=big)
        assert r.status_code == 413 and "4096 bytes" in r.json()["detail"]

        def chunks():  # no Content-Length: counted as it arrives
            for _ in range(10):
                yield b"0.0,0.0\n" * 100

        r = api.put(
            f"/v1/bridges/{bridge_id}/profile",
            headers={**admin, "content-type": "text/csv"},
            content=chunks(),
        )
        assert r.status_code == 413
        shown = api.get(f"/v1/bridges/{bridge_id}", headers=admin).json()
        assert shown.get("profile") is None
        small = {"x0_m": -50.0, "dx_m": 0.1, "elevation_m": [0.0] * 100}
        assert api.put(f"/v1/bridges/{bridge_id}/profile", headers=admin, json=small).status_code == 200


def test_cors_is_off_unless_configured(db_url):
    origin = {"Origin": "https://fleet.example"}
    preflight = {**origin, "Access-Control-Request-Method": "POST"}
    with _client(db_url) as api:
        assert "access-control-allow-origin" not in api.get("/healthz", headers=origin).headers
        assert "access-control-allow-origin" not in api.options("/v1/bridges", headers=preflight).headers
    with _client(db_url, cors_origins="https://fleet.example, https://ops.example") as api:
        assert api.get("/healthz", headers=origin).headers["access-control-allow-origin"] == origin["Origin"]
        ok = api.options("/v1/bridges", headers=preflight)
        assert (
            ok.status_code == 200
            and "X-API-Key".lower() in ok.headers["access-control-allow-headers"].lower()
        )
        other = api.get("/healthz", headers={"Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in other.headers


@pytest.mark.parametrize("command", [["serve"], ["worker"], ["up"]])
def test_production_refuses_to_start_without_an_admin_key(tmp_path, command):
    env = {k: v for k, v in os.environ.items() if not k.startswith("BFD_")}
    env.update(BFD_ENV="production", BFD_DATABASE_URL=f"sqlite:///{tmp_path / 'db.sqlite3'}")
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", *command], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode != 0
    assert out.stderr.strip().count("\n") == 0 and "BFD_ADMIN_API_KEY" in out.stderr, out.stderr
    assert not (tmp_path / "db.sqlite3").exists()  # refused before touching anything
    short = {**env, "BFD_ADMIN_API_KEY": "short"}
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", *command], env=short, capture_output=True, text=True, timeout=60
    )
    assert out.returncode != 0 and "at least 16 characters" in out.stderr
    # and with a proper key production settings are accepted
    assert Settings(env="production", admin_api_key="k" * 16, database_url="sqlite://").env == "production"
