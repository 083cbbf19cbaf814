"""The gate: a request is authenticated, rate-limited and held to its route's
body limit from its headers alone, before a byte of its body is read.  Called as raw ASGI, so the
test sees exactly how often the app asked for the body."""

import asyncio
import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.api.main import create_app
from app.settings import Settings

ADMIN = "admin-key-for-gate-tests-0123456"
MiB = 2**20


class Exchange:
    """One request through the ASGI app: the status, the body, and how many body reads it took."""

    def __init__(self, app, method, path, headers, body=b"", chunk=64 * 1024, declare_length=True):
        self.app, self.method, self.path = app, method, path
        self.headers = {k.lower(): v for k, v in headers.items()}
        if declare_length:
            self.headers["content-length"] = str(len(body))
        self.chunks = [body[i : i + chunk] for i in range(0, len(body), chunk)] or [b""]
        self.reads = 0
        self.status = None
        self.sent = b""

    async def _receive(self):
        self.reads += 1
        if self.chunks:
            part = self.chunks.pop(0)
            return {"type": "http.request", "body": part, "more_body": bool(self.chunks)}
        await asyncio.sleep(3600)  # the client waits for the answer

    async def _send(self, message):
        if message["type"] == "http.response.start":
            self.status = message["status"]
        elif message["type"] == "http.response.body":
            self.sent += message.get("body", b"")

    def run(self) -> "Exchange":
        scope = {
            "type": "http",
            "asgi": {"version": "3.0"},
            "http_version": "1.1",
            "method": self.method,
            "scheme": "http",
            "path": self.path,
            "raw_path": self.path.encode(),
            "query_string": b"",
            "root_path": "",
            "headers": [(k.encode(), v.encode()) for k, v in self.headers.items()],
            "client": ("203.0.113.7", 40000),
            "server": ("testserver", 80),
        }
        asyncio.run(asyncio.wait_for(self.app(scope, self._receive, self._send), 60))
        return self

    @property
    def detail(self) -> str:
        return json.loads(self.sent)["detail"]


@pytest.fixture
def app(db_url):
    return create_app(Settings(database_url=db_url, admin_api_key=ADMIN, rate_limit_per_s=0))


@pytest.fixture
def client_key(app):
    with TestClient(app) as api:
        r = api.post("/v1/api-keys", headers={"X-API-Key": ADMIN}, json={"name": "c"})
        assert r.status_code == 201
        return r.json()["key"]


NESTED = b"[" + b"[]," * (10 * MiB // 3) + b"[]]"  # the costliest JSON to parse per byte


@pytest.mark.parametrize(
    "path", ["/v1/bridges/br_0123/optimal-damping", "/v1/bridges", "/v1/bridges/br_0123/profile"]
)
def test_no_key_or_an_unknown_one_is_refused_before_the_body_is_read(app, path):
    method = "PUT" if path.endswith("profile") else "POST"
    for headers in ({}, {"X-API-Key": "bfd_not-a-key-at-all"}):
        ex = Exchange(app, method, path, {"content-type": "application/json", **headers}, NESTED).run()
        assert ex.status == 401 and ex.reads == 0, (headers, ex.status, ex.reads)
        assert "X-API-Key" in ex.detail or "unknown" in ex.detail
    # chunked (no Content-Length) is no way round it
    ex = Exchange(app, method, path, {}, NESTED, declare_length=False).run()
    assert ex.status == 401 and ex.reads == 0


def test_a_client_key_on_an_admin_route_is_refused_before_the_body_is_read(app, client_key):
    ex = Exchange(
        app,
        "PUT",
        "/v1/bridges/br_0123/profile",
        {"x-api-key": client_key, "content-type": "text/csv"},
        NESTED,
    ).run()
    assert ex.status == 403 and ex.reads == 0 and "admin" in ex.detail


def test_json_routes_take_small_bodies_and_only_profile_uploads_large_ones(app, client_key, db_url):
    two_mib = b" " * (2 * MiB)
    small = app.state.settings.max_json_body_bytes
    assert small == MiB
    # declared: refused from the header
    ex = Exchange(
        app, "POST", "/v1/bridges/br_0123/optimal-damping", {"x-api-key": client_key}, two_mib
    ).run()
    assert ex.status == 413 and ex.reads == 0 and str(small) in ex.detail
    # chunked: refused as soon as the count passes the limit, not after the whole body
    ex = Exchange(
        app,
        "POST",
        "/v1/bridges/br_0123/optimal-damping",
        {"x-api-key": client_key},
        two_mib,
        declare_length=False,
    ).run()
    assert ex.status == 413 and ex.reads == small // (64 * 1024) + 1
    # an admin's bridge (with or without a first profile) is a JSON route too
    ex = Exchange(app, "POST", "/v1/bridges", {"x-api-key": ADMIN}, two_mib).run()
    assert ex.status == 413 and ex.reads == 0
    # a 2 MiB CSV profile is an upload: read, parsed and stored
    with TestClient(app) as api:
        bridge = api.post(
            "/v1/bridges",
            headers={"X-API-Key": ADMIN},
            json={"name": "b", "span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0},
        ).json()["id"]
        n = 120_000
        z = np.random.default_rng(3).normal(0, 1e-3, n)
        csv = "x_m,elevation_m\n" + "".join(f"{-50 + 0.004 * i:.3f},{z[i]:.9f}\n" for i in range(n))
        assert len(csv) > 2 * MiB
        r = api.put(
            f"/v1/bridges/{bridge}/profile",
            headers={"X-API-Key": ADMIN, "Content-Type": "text/csv"},
            content=csv.encode(),
        )
        assert r.status_code == 200, r.text
        assert r.json()["n_samples"] > 0 and r.json()["x0_m"] == pytest.approx(-50.0)
        # over the large limit: refused from the header
        big = app.state.settings.max_body_bytes
        ex = Exchange(
            app, "PUT", f"/v1/bridges/{bridge}/profile", {"x-api-key": ADMIN}, b" " * (big + 1)
        ).run()
        assert ex.status == 413 and ex.reads == 0 and str(big) in ex.detail


def test_the_rate_limit_is_applied_before_the_body_is_read(db_url, client_key):
    # a request costs 1 token and one per 16 KiB of its declared body, capped at the route's limit:
    # NESTED (10 MiB) to a 1 MiB route costs 1 + 64 tokens
    app = create_app(
        Settings(database_url=db_url, admin_api_key=ADMIN, rate_limit_per_s=1, rate_limit_burst=131)
    )
    app.state.rate.clock = lambda: 1000.0  # time stands still: no token comes back
    headers = {"x-api-key": client_key, "content-type": "application/json"}
    statuses = []
    for _ in range(3):
        ex = Exchange(app, "POST", "/v1/bridges/br_0123/optimal-damping", headers, NESTED).run()
        statuses.append((ex.status, ex.reads))
    # two pass the gate (then their bodies are refused unread as too large for the route), the
    # third is over the key's budget and never read
    assert statuses == [(413, 0), (413, 0), (429, 0)]
    # a small body costs little: 1 + 2 tokens for 32 KiB
    small = b" " * (32 * 1024)
    app = create_app(
        Settings(database_url=db_url, admin_api_key=ADMIN, rate_limit_per_s=1, rate_limit_burst=9)
    )
    app.state.rate.clock = lambda: 1000.0
    codes = [
        Exchange(app, "POST", "/v1/bridges/br_0123/optimal-damping", headers, small).run().status
        for _ in range(4)
    ]
    assert codes == [422, 422, 422, 429]  # 3 x 3 tokens of 9


def test_public_paths_need_no_key_and_read_no_body(app):
    for path in ("/healthz", "/openapi.json", "/docs"):
        ex = Exchange(app, "GET", path, {}).run()
        assert ex.status == 200, path
    # an unknown path is a 404, not a 401, and its body is not read either; a large one is
    # refused from its header like any other
    ex = Exchange(app, "POST", "/v1/nothing-here", {}, b"[]" * 100).run()
    assert ex.status == 404 and ex.reads == 0
    ex = Exchange(app, "POST", "/v1/nothing-here", {}, NESTED).run()
    assert ex.status == 413 and ex.reads == 0


@pytest.mark.parametrize("trusted", [True, False])
def test_behind_a_trusted_proxy_unknown_keys_are_throttled_per_forwarded_client(db_url, trusted):
    proxy = "203.0.113.7"  # Exchange's peer address
    app = create_app(
        Settings(
            database_url=db_url,
            admin_api_key=ADMIN,
            rate_limit_per_s=1,
            rate_limit_burst=2,
            trusted_proxies=proxy if trusted else "",
        )
    )
    app.state.rate.clock = lambda: 1000.0

    def guess(client: str) -> int:
        headers = {"x-api-key": "bfd_guess", "x-forwarded-for": client}
        return Exchange(app, "GET", "/v1/bridges", headers).run().status

    first = [guess("198.51.100.1") for _ in range(3)]
    other = guess("198.51.100.2")
    assert first == [401, 401, 429]
    # through a trusted proxy each client has its own bucket; otherwise the header is not believed
    # and every request counts against the proxy's address
    assert other == (401 if trusted else 429)


def test_requests_weigh_what_they_cost_against_the_keys_budget(db_url, client_key):
    """A verify counts as 50 plain requests, a robust query as 10 (app.api.compute)."""
    app = create_app(
        Settings(database_url=db_url, admin_api_key=ADMIN, rate_limit_per_s=1, rate_limit_burst=60)
    )
    app.state.rate.clock = lambda: 1000.0
    headers = {"X-API-Key": client_key}
    ask = {"vehicle_id": "harris2007-5axle", "speed_kmh": 81.0}
    with TestClient(app) as api:
        # a verify takes 50 of the 60 tokens (the unknown bridge is then a 404)...
        assert api.post("/v1/bridges/br_0123/verify", headers=headers, json=ask).status_code == 404
        # ... so a second does not fit, while a plain query still does
        second = api.post("/v1/bridges/br_0123/verify", headers=headers, json=ask)
        assert second.status_code == 429 and second.headers["Retry-After"] == "40"
        query = api.post("/v1/bridges/br_0123/optimal-damping", headers=headers, json=ask)
        assert query.status_code == 404  # 9 tokens left
        robust = api.post(
            "/v1/bridges/br_0123/optimal-damping", headers=headers, json={**ask, "speed_uncertainty_kmh": 3.0}
        )
        assert robust.status_code == 429 and "robust" in robust.json()["detail"]
        for _ in range(8):  # the 8 plain ones that are left
            assert (
                api.post("/v1/bridges/br_0123/optimal-damping", headers=headers, json=ask).status_code == 404
            )
        assert api.post("/v1/bridges/br_0123/optimal-damping", headers=headers, json=ask).status_code == 429


def test_a_429_is_held_back_but_never_past_its_retry_after(db_url, client_key):
    """A client that retries at once on many connections costs one answer per hold, not
    thousands a second (benchmarks/abuse.py)."""
    import time

    def timed_refusal(rate_per_s, hold_s):
        app = create_app(
            Settings(
                database_url=db_url,
                admin_api_key=ADMIN,
                rate_limit_per_s=rate_per_s,
                rate_limit_burst=1,
                rate_limit_hold_s=hold_s,
            )
        )
        app.state.rate.clock = lambda: 1000.0
        assert Exchange(app, "GET", "/v1/bridges", {"x-api-key": client_key}).run().status == 200
        t = time.monotonic()
        ex = Exchange(app, "GET", "/v1/bridges", {"x-api-key": client_key}).run()
        return ex.status, time.monotonic() - t

    # a lower bound first (a slower machine only adds to it); then held 10 ms where the wrong
    # hold would be 20 s, so 5 s is far above a slow, loaded machine's request
    status, took = timed_refusal(rate_per_s=0.1, hold_s=0.3)  # Retry-After 10 s: held 0.3 s
    assert status == 429 and took >= 0.3
    status, took = timed_refusal(rate_per_s=100.0, hold_s=20.0)  # the next token in 10 ms
    assert status == 429 and took < 5.0


def test_two_key_headers_are_refused(app, client_key):
    headers = [("x-api-key", ADMIN), ("x-api-key", client_key)]
    scope_headers = [(k.encode(), v.encode()) for k, v in headers]

    async def run():
        sent = []

        async def receive():
            return {"type": "http.request", "body": b"", "more_body": False}

        async def send(message):
            sent.append(message)

        scope = {
            "type": "http",
            "asgi": {"version": "3.0"},
            "http_version": "1.1",
            "method": "GET",
            "scheme": "http",
            "path": "/v1/bridges",
            "raw_path": b"/v1/bridges",
            "query_string": b"",
            "root_path": "",
            "headers": scope_headers,
            "client": ("203.0.113.7", 40000),
            "server": ("testserver", 80),
        }
        await app(scope, receive, send)
        return sent

    sent = asyncio.run(run())
    assert sent[0]["status"] == 400 and b"one X-API-Key header" in sent[1]["body"]


def test_an_upload_cut_off_mid_body_is_dropped_quietly(app, caplog):
    """The admin's client gave up: nothing stored, no traceback (a 499 nobody reads)."""

    async def run():
        sent, parts = [], [{"type": "http.request", "body": b"x,z\n0,0\n", "more_body": True}]

        async def receive():
            return parts.pop(0) if parts else {"type": "http.disconnect"}

        async def send(message):
            sent.append(message)

        scope = {
            "type": "http",
            "asgi": {"version": "3.0"},
            "http_version": "1.1",
            "method": "PUT",
            "scheme": "http",
            "path": "/v1/bridges/br_0123/profile",
            "raw_path": b"/v1/bridges/br_0123/profile",
            "query_string": b"",
            "root_path": "",
            "headers": [(b"x-api-key", ADMIN.encode()), (b"content-type", b"text/csv")],
            "client": ("203.0.113.7", 40000),
            "server": ("testserver", 80),
        }
        await app(scope, receive, send)
        return sent

    sent = asyncio.run(run())
    assert sent[0]["status"] == 499
    assert "Traceback" not in caplog.text and "Exception in ASGI application" not in caplog.text


def test_a_revoked_key_is_not_remembered_by_a_lookup_that_began_before(app):
    from app.api.gate import KeyCache
    from app.service.keys import Principal

    cache = KeyCache(10.0, clock=lambda: 1000.0)
    cache.forget_key("key_1")  # revoked here ...
    cache.put("digest", Principal("client", "key_1"))  # ... while a lookup was under way
    assert cache.get("digest") is None
    cache.put("other", Principal("client", "key_2"))
    assert cache.get("other") == Principal("client", "key_2")


def test_the_app_freezes_what_it_imported_so_json_parsing_does_not_walk_it(db_url):
    import gc

    with TestClient(create_app(Settings(database_url=db_url, admin_api_key=ADMIN))):
        assert gc.get_freeze_count() > 10_000


def test_a_verify_too_costly_to_run_is_refused_before_it_runs(db_url):
    app = create_app(Settings(database_url=db_url, admin_api_key=ADMIN, rate_limit_per_s=0))
    paper = {"name": "b", "span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}
    with TestClient(app) as api:
        bridge = api.post("/v1/bridges", headers={"X-API-Key": ADMIN}, json=paper).json()["id"]
        far = {"x0_m": -1000.0, "dx_m": 0.5, "elevation_m": [0.0] * 2100}
        worst = {
            "vehicle_id": "harris2007-5axle",
            "speed_kmh": 10.0,
            "profile": far,
            "damping_kns_m": list(range(5, 46)),
        }
        r = api.post(f"/v1/bridges/{bridge}/verify", headers={"X-API-Key": ADMIN}, json=worst)
        assert r.status_code == 422 and "BFD_VERIFY_MAX_S" in r.json()["detail"], r.text
        assert "damping_kns_m" in r.json()["detail"] and "speed_kmh" in r.json()["detail"]
        # the usual verify (9 dampings at highway speed over a short approach) is well inside
        near = {"x0_m": -20.0, "dx_m": 0.5, "elevation_m": [0.0] * 81}
        ok = api.post(
            f"/v1/bridges/{bridge}/verify",
            headers={"X-API-Key": ADMIN},
            json={"vehicle_id": "harris2007-5axle", "speed_kmh": 80.0, "profile": near},
        )
        assert ok.status_code == 200, ok.text


def test_a_robust_query_costs_in_proportion_to_its_speed_band(db_url, client_key):
    """A band of +/-30 km/h reads every node of a set and ~240 band speeds: it costs six times a
    +/-5 one (10 tokens per 5 km/h), alone or as a batch item; a flat 10 let one key's flood of
    wide bands take another key's p99 from 8 to 186 ms."""
    app = create_app(
        Settings(database_url=db_url, admin_api_key=ADMIN, rate_limit_per_s=1, rate_limit_burst=60)
    )
    app.state.rate.clock = lambda: 1000.0
    headers = {"X-API-Key": client_key}
    ask = {"vehicle_id": "harris2007-5axle", "speed_kmh": 81.0}
    with TestClient(app) as api:
        wide = {**ask, "speed_uncertainty_kmh": 30.0}
        assert api.post("/v1/bridges/br_0123/optimal-damping", headers=headers, json=wide).status_code == 404
        after = api.post("/v1/bridges/br_0123/optimal-damping", headers=headers, json=ask)
        assert after.status_code == 429  # the 60 tokens of the bucket were the wide band's
    app.state.rate.clock = lambda: 2000.0  # full again
    with TestClient(app) as api:
        items = [{"bridge_id": "br_0123", "speed_kmh": 81.0, "speed_uncertainty_kmh": 15.0}]  # 30 tokens
        batch = {"vehicle_id": "harris2007-5axle", "items": items * 2}
        assert api.post("/v1/optimal-damping", headers=headers, json=batch).status_code == 200
        assert api.post("/v1/bridges/br_0123/optimal-damping", headers=headers, json=ask).status_code == 429


def test_routes_without_a_key_are_throttled_per_client_address(db_url):
    """The schema, the docs and /healthz need no key; a flood of them from one address took a
    client's query from p99 8 to 35 ms, so they share the address's budget with key guesses."""
    app = create_app(
        Settings(database_url=db_url, admin_api_key=ADMIN, rate_limit_per_s=1, rate_limit_burst=2)
    )
    app.state.rate.clock = lambda: 1000.0
    with (
        TestClient(app, client=("198.51.100.1", 5000)) as one,
        TestClient(app, client=("198.51.100.2", 5000)) as two,
    ):
        assert [one.get(path).status_code for path in ("/healthz", "/openapi.json", "/healthz")] == [
            200,
            200,
            429,
        ]
        assert two.get("/healthz").status_code == 200  # another address has its own
