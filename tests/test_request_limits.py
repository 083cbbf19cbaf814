"""Small requests that asked for unbounded work, and the smaller holes.

Listing bridges selects no profile samples; profile uploads are bounded in samples before anything
is allocated, in every format, and share one elevation rule; a precompute request is estimated
(bytes and compute, the estimate checked against a real block) and refused above its budget or
the API's cache; concurrent profile uploads get consecutive versions; a failed job shows no
exception text; docker-compose.yml needs its secrets and keeps them from the Dask services.
On SQLite and PostgreSQL where a database is involved."""

import json
import logging
import re
import threading
import tracemalloc
from pathlib import Path

import pytest
import yaml
from fastapi.testclient import TestClient
from sqlalchemy import event, func, select

from app.api.main import create_app
from app.formats.inputs import BridgeIn
from app.formats.profile_files import parse_csv_profile, parse_erd_profile
from app.physics.beam import Bridge
from app.physics.presets import build_vehicle
from app.physics.profile import MAX_PROFILE_SAMPLES, ProfileError
from app.physics.resample import resample
from app.physics.response_codec import encode_block
from app.physics.responses import ResponseGrid, compute_block, empty_response_set
from app.physics.synthesis import synthesize_profile
from app.service.catalog import add_profile, create_bridge
from app.service.precompute import BlockTask, estimate_set, request_precompute
from app.settings import Settings
from app.store.db import get_engine, session_scope
from app.store.tables import Job, ProfileRow
from workers.runner import run
from workers.tasks import compute_block_bytes

ADMIN = "admin-key-for-request-limit-tests"
TRUCK = "harris2007-5axle"
PAPER = {"name": "paper", "span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}
SMALL_GRID = ResponseGrid(speed_min_kmh=80.0, speed_max_kmh=82.0, n_speeds=3, n_dampings=3, approach_m=10.0)
ROOT = Path(__file__).resolve().parents[1]


def _app(db_url, **settings):
    settings = Settings(database_url=db_url, admin_api_key=ADMIN, worker_poll_s=0.05, **settings)
    client = TestClient(create_app(settings))
    client.settings = settings
    return client


@pytest.fixture
def api(db_url):
    with _app(db_url) as client:
        yield client


def admin():
    return {"X-API-Key": ADMIN}


def _bridge(api) -> str:
    r = api.post("/v1/bridges", headers=admin(), json=PAPER)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _versions(db_url, bridge_id) -> list[int]:
    with session_scope(db_url) as session:
        query = select(ProfileRow.version).where(ProfileRow.bridge_id == bridge_id)
        return sorted(session.scalars(query))


# ---- GET /v1/bridges: summary columns only ----


def _statements(api, calls):
    """The SQL each call sends, captured on the engine the API's sessions use."""
    engine = get_engine(api.settings.database_url, api.settings.database_timeout_s)
    seen: list[str] = []

    def capture(_conn, _cursor, statement, *_):
        seen.append(statement.lower())

    event.listen(engine, "before_cursor_execute", capture)
    try:
        responses = [call() for call in calls]
    finally:
        event.remove(engine, "before_cursor_execute", capture)
    return responses, seen


def test_listing_bridges_selects_no_profile_samples_and_no_query_per_bridge(api):
    ids = [_bridge(api) for _ in range(4)]
    profile = synthesize_profile(23.0, roughness="C", seed=1, x0_m=-12.0)
    body = {"x0_m": profile.x0_m, "dx_m": profile.dx_m, "elevation_m": profile.elevation_m.tolist()}
    for bridge_id in ids[:3]:
        assert api.put(f"/v1/bridges/{bridge_id}/profile", headers=admin(), json=body).status_code == 200
    csv = {**admin(), "content-type": "text/csv"}
    rows = "".join(f"{-20 + 0.5 * k},0.001\n" for k in range(101))  # 0.5 m apart to x = 30 m
    r = api.put(f"/v1/bridges/{ids[0]}/profile", headers=csv, content="x,e\n" + rows)
    assert r.status_code == 200, r.text  # a second version

    from app.api.reads import bridges_page

    # a page is made in the API's read process: the same function here, where the listener sees it
    (page, one), statements = _statements(
        api,
        [
            lambda: json.loads(bridges_page(api.settings, 500, 0, None)),
            lambda: api.get(f"/v1/bridges/{ids[0]}", headers=admin()),
        ],
    )
    profile_queries = [s for s in statements if "road_profiles" in s]
    assert profile_queries, statements  # the listener saw the API's queries
    assert not [s for s in profile_queries if "elevation" in s], profile_queries
    assert len(profile_queries) == 2  # one for the whole page, one for the single bridge
    listing = api.get("/v1/bridges", headers=admin(), params={"limit": 500})
    assert listing.status_code == 200 and listing.json() == page  # what the route answers

    summaries = {b["id"]: b["profile"] for b in listing.json()["items"]}
    assert summaries[ids[0]]["version"] == 2 and summaries[ids[0]]["n_samples"] == 101
    assert summaries[ids[0]]["end_m"] == pytest.approx(30.0) and summaries[ids[0]]["source"] == "csv"
    for bridge_id in ids[1:3]:
        assert summaries[bridge_id]["version"] == 1
        assert summaries[bridge_id]["n_samples"] == profile.elevation_m.size
        assert summaries[bridge_id]["end_m"] == pytest.approx(profile.end_m)
    assert summaries[ids[3]] is None
    assert one.json()["profile"] == summaries[ids[0]]


# ---- profile uploads: bounded before allocating, one elevation rule ----

# Irregular spacing is resampled on the median spacing: 1e-12 m over 9999 m asked numpy for 80 PB
# (a MemoryError, a 500), 1e-6 m over 10 m stored 10 000 001 samples (80 MB) from 27 bytes.
PETABYTES_CSV = "x,z\n0,0\n1e-12,0\n2e-12,0\n9999,0\n"
TEN_MILLION_CSV = "x,z\n0,0\n1e-6,0\n2e-6,0\n10,0\n"


@pytest.mark.parametrize("text", [PETABYTES_CSV, TEN_MILLION_CSV, "0,0\n1e-300,0\n2e-300,0\n1e300,0\n"])
def test_uneven_csv_is_refused_before_its_grid_is_allocated(text):
    tracemalloc.start()
    try:
        with pytest.raises(ProfileError, match=rf"x_m .*at most {MAX_PROFILE_SAMPLES} are accepted"):
            parse_csv_profile(text)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 2**20  # nothing of the size of the grid was allocated


def test_resampling_to_a_tiny_spacing_is_refused_naming_dx():
    profile = synthesize_profile(20.0, roughness="B", seed=3)
    with pytest.raises(ProfileError, match=rf"dx_m: .*at most {MAX_PROFILE_SAMPLES}"):
        resample(profile, 1e-9)
    assert resample(profile, 0.05).elevation_m.size == 401  # a sane spacing still resamples


def _erd(values_mm: list[float], n_records: int | None = None) -> str:
    n = len(values_mm) if n_records is None else n_records
    data = "\n".join(f"{v}" for v in values_mm)
    return f"ERDFILEV2.00\n1, {n}, -1, 1, 5, 0.1, -1\nTITLE   test\nUNITSNAMmm\nXUNITS  m\nEND\n{data}\n"


def test_every_upload_format_is_bounded_and_named_over_the_api(api):
    assert (len(PETABYTES_CSV.encode()), len(TEN_MILLION_CSV.encode())) == (31, 27)  # as said above
    bridge_id = _bridge(api)
    put = f"/v1/bridges/{bridge_id}/profile"
    csv = {**admin(), "content-type": "text/csv"}
    erd = {**admin(), "content-type": "application/x-erd"}
    too_many = MAX_PROFILE_SAMPLES + 1
    cases = [
        (csv, TEN_MILLION_CSV, "x_m"),
        (csv, PETABYTES_CSV, "x_m"),
        # a header that declares more records than a profile may have is refused before the data
        (erd, _erd([0.0, 1.0, 0.0], n_records=20_000_000), "NPTS"),
        (admin(), None, "elevation_m"),
    ]
    for headers, text, field in cases:
        if text is None:
            r = api.put(put, headers=headers, json={"x0_m": 0, "dx_m": 0.01, "elevation_m": [0.0] * too_many})
            if r.status_code == 413:  # the JSON body limit may refuse it first: also bounded
                continue
        else:
            r = api.put(put, headers=headers, content=text)
        assert r.status_code == 422, (field, r.status_code, r.text[:300])
        detail = r.json()["detail"]
        assert field in detail and str(MAX_PROFILE_SAMPLES) in detail, detail
    assert _versions(api.settings.database_url, bridge_id) == []


def test_one_elevation_rule_for_json_csv_and_erd(api):
    bridge_id = _bridge(api)
    put = f"/v1/bridges/{bridge_id}/profile"
    csv = {**admin(), "content-type": "text/csv"}
    erd = {**admin(), "content-type": "application/x-erd"}
    rule = "(|elevation| must be <= 1 m)"
    # ERD in millimetres: 1500 mm is 1.5 m, which the ERD reader stored
    refused = [
        api.put(put, headers=erd, content=_erd([0.0, 1500.0, 0.0])),
        api.put(put, headers=admin(), json={"x0_m": 0, "dx_m": 0.1, "elevation_m": [0.0, 1.5, 0.0]}),
        api.put(put, headers=csv, content="x,e\n0,0\n0.1,1.5\n0.2,0\n"),
    ]
    assert refused[0].status_code == 422, refused[0].text
    assert "erd line 8" in refused[0].json()["detail"]  # the line of the bad record
    assert "csv line 3" in refused[2].json()["detail"]
    for r in refused:  # the same rule and words in every format
        assert r.status_code == 422 and rule in r.json()["detail"], r.text
        assert "1.5 m" in r.json()["detail"]
    assert _versions(api.settings.database_url, bridge_id) == []
    accepted = api.put(put, headers=erd, content=_erd([0.0, 999.0, -999.0, 0.0]))
    assert accepted.status_code == 200, accepted.text  # 0.999 m is within the rule
    assert parse_erd_profile(_erd([0.0, 999.0, 0.0])).elevation_m.max() == pytest.approx(0.999)


# ---- precompute: estimated before queueing, refused above the budget ----


def test_the_estimate_matches_a_real_block():
    truck, bridge = build_vehicle(TRUCK), Bridge()
    estimate = estimate_set(truck, bridge, empty_response_set(truck, bridge, SMALL_GRID))
    tracemalloc.start()
    try:
        block = compute_block(truck, bridge, SMALL_GRID, 1)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    stored = encode_block(block)  # the int16 codec, as workers/tasks.py stores blocks
    assert estimate.block_bytes == block.moment.nbytes + block.entry.nbytes  # exact: shapes only
    assert estimate.block_stored_bytes == pytest.approx(len(stored), rel=1e-3)  # the header's JSON varies
    # the peak is a sum of the arrays compute_block holds; measured within -2 % .. +6 % on 7 grids
    assert estimate.block_peak_bytes == pytest.approx(peak, rel=0.15)
    assert estimate.set_bytes == SMALL_GRID.n_speeds * estimate.block_bytes
    assert estimate.set_stored_bytes == pytest.approx(SMALL_GRID.n_speeds * len(stored), rel=1e-3)
    # the default grid's set, whose 347 MiB the README quotes, and its blocks' memory
    default = estimate_set(truck, bridge, empty_response_set(truck, bridge, ResponseGrid()))
    assert default.set_bytes / 2**20 == pytest.approx(346.5, abs=0.5)
    assert 100 < default.block_peak_bytes / 2**20 < 160 and 30 < default.cpu_s < 300


def _jobs(db_url) -> int:
    with session_scope(db_url) as session:
        return session.scalar(select(func.count(Job.id))) or 0


def test_a_precompute_over_its_budget_is_refused_naming_the_fields(api):
    bridge_id = _bridge(api)
    path = f"/v1/bridges/{bridge_id}/precompute"
    # each field within its bounds; together 9 GiB for one block (10 km/h over 1 km of approach)
    slow_and_long = {"vehicle_id": TRUCK, "speed_kmh": {"min": 10, "max": 200}, "approach_m": 1000}
    r = api.post(path, headers=admin(), json=slow_and_long)
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert "GiB" in detail and "BFD_PRECOMPUTE_MAX_BLOCK_BYTES" in detail
    assert "speed_kmh.min" in detail and "approach_m" in detail
    # blocks of a sane size, but 400 of them over 60-200 km/h: 2.2 GiB to hold
    many = {"vehicle_id": TRUCK, "speed_kmh": {"min": 60, "max": 200}, "n_speeds": 400}
    r = api.post(path, headers=admin(), json=many)
    assert r.status_code == 422, r.text
    assert "BFD_PRECOMPUTE_MAX_SET_BYTES" in r.json()["detail"] and "n_speeds" in r.json()["detail"]
    assert _jobs(api.settings.database_url) == 0  # nothing queued
    default = api.post(path, headers=admin(), json={"vehicle_id": TRUCK})
    assert default.status_code == 202, default.text  # the default grid fits the default budget
    assert _jobs(api.settings.database_url) == 1


@pytest.mark.parametrize(
    ("setting", "named"),
    [
        ({"cache_bytes": 40 * 2**20}, "BFD_CACHE_BYTES"),  # 8 default blocks are 45.5 MiB
        ({"precompute_max_cpu_s": 20.0}, "BFD_PRECOMPUTE_MAX_CPU_S"),
        ({"precompute_max_block_bytes": 64 * 2**20}, "BFD_PRECOMPUTE_MAX_BLOCK_BYTES"),
    ],
)
def test_each_budget_is_configurable_and_the_cache_bounds_the_block(db_url, setting, named):
    with _app(db_url, **setting) as api:
        r = api.post(f"/v1/bridges/{_bridge(api)}/precompute", headers=admin(), json={"vehicle_id": TRUCK})
        assert r.status_code == 422 and named in r.json()["detail"], r.text
        assert _jobs(db_url) == 0


# ---- concurrent profile uploads: consecutive versions, never a 500 ----


def test_concurrent_uploads_to_one_bridge_get_consecutive_versions(db_url):
    with session_scope(db_url) as session:
        bridge_id = create_bridge(session=session, data=BridgeIn(**PAPER)).id
    n = 8
    profile = synthesize_profile(23.0, roughness="C", seed=2, x0_m=-12.0)
    barrier = threading.Barrier(n)
    versions, errors = [], []

    def upload():
        try:
            with session_scope(db_url) as session:
                session.connection()  # each has its own connection before they all start
                barrier.wait(timeout=30)
                versions.append(
                    add_profile(session=session, bridge_id=bridge_id, profile=profile, source="json").version
                )
        except Exception as exc:  # collected: any error is a failure of the test, not of a thread
            errors.append(exc)

    threads = [threading.Thread(target=upload) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert sorted(versions) == list(range(1, n + 1))
    assert _versions(db_url, bridge_id) == list(range(1, n + 1))


# ---- a failed job's error: no exception text for clients, all of it in the log ----

SECRET_DSN = "postgresql://bfd:hunter2-secret@db.internal:5432/bfd"
SECRET_WORKER = "tcp://10.1.2.3:8786"


def leaky(task: BlockTask) -> bytes:
    if task.speed_index == 2:
        raise RuntimeError(f"could not reach {SECRET_DSN} from worker {SECRET_WORKER}")
    return compute_block_bytes(task)


def test_a_failed_jobs_error_shows_no_exception_text(api, dask_client, caplog):
    bridge_id = _bridge(api)
    with session_scope(api.settings.database_url) as session:
        job_id = request_precompute(
            session=session, bridge_id=bridge_id, vehicle_id=TRUCK, grid=SMALL_GRID
        ).id
    with caplog.at_level(logging.ERROR, logger="bfd.worker"):
        run(
            api.settings.model_copy(update={"block_retries": 1}),
            client=dask_client,
            until_idle=True,
            compute=leaky,
        )
    key = api.post("/v1/api-keys", headers=admin(), json={"name": "fleet"}).json()["key"]
    job = api.get(f"/v1/jobs/{job_id}", headers={"X-API-Key": key}).json()
    assert job["state"] == "failed"
    error = job["error"]
    for secret in (SECRET_DSN, "hunter2", SECRET_WORKER, "10.1.2.3", "RuntimeError"):
        assert secret not in error, error
    assert "block 3 of 3" in error and "after 2 attempts" in error and job_id in error
    logged = [r for r in caplog.records if r.name == "bfd.worker" and r.levelno == logging.ERROR]
    assert logged and job_id in logged[0].getMessage() and logged[0].exc_info is not None
    assert SECRET_DSN in caplog.text and SECRET_WORKER in caplog.text  # the detail, with the traceback
    assert "Traceback" in caplog.text


# ---- docker-compose.yml ----

COMPOSE_TEXT = (ROOT / "docker-compose.yml").read_text()
COMPOSE = yaml.safe_load(COMPOSE_TEXT)
SUBMITTED_CODE = ("scheduler", "dask-worker")  # Dask runs whatever code is submitted to it


def _environment(service: dict) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) if "=" in item else (item, "") for item in env)
    return {str(k): str(v) for k, v in env.items()}


def _published(service: dict) -> list[tuple[str, str]]:
    """(host address, container port) of each published port; '' is every interface."""
    out = []
    for port in service.get("ports") or []:
        if isinstance(port, dict):
            out.append((str(port.get("host_ip", "")), str(port["target"])))
            continue
        parts = str(port).rsplit(":", 2)
        out.append((parts[0] if len(parts) == 3 else "", parts[-1].split("/")[0]))
    return out


def test_compose_requires_the_database_password_and_has_no_default():
    db = _environment(COMPOSE["services"]["db"])
    assert re.fullmatch(r"\$\{POSTGRES_PASSWORD:\?[^}]+\}", db["POSTGRES_PASSWORD"]), db
    # no ${VAR:-default} or ${VAR-default} for a secret, and no literal password in a URL
    assert not re.search(r"\$\{(POSTGRES_PASSWORD|BFD_ADMIN_API_KEY):?-", COMPOSE_TEXT)
    for name, service in COMPOSE["services"].items():
        url = _environment(service).get("BFD_DATABASE_URL")
        if url is not None:
            password = re.match(r"postgresql\+psycopg://[^:@/]+:([^@]*)@", url)
            assert password and password.group(1).startswith("${POSTGRES_PASSWORD"), (name, url)


def test_compose_publishes_the_dask_dashboard_on_loopback_only():
    for name, service in COMPOSE["services"].items():
        for host, port in _published(service):
            if name != "api":  # the API is the one service meant to be reached from outside
                assert host in ("127.0.0.1", "::1", "localhost"), (name, host, port)
    assert ("127.0.0.1", "8787") in _published(COMPOSE["services"]["scheduler"]) or not _published(
        COMPOSE["services"]["scheduler"]
    )


def test_compose_keeps_the_key_and_the_database_from_the_dask_services():
    for name in SUBMITTED_CODE:
        service = COMPOSE["services"][name]
        env = _environment(service)
        assert not {"BFD_ADMIN_API_KEY", "BFD_DATABASE_URL"} & set(env), (name, env)
        assert not any("POSTGRES_PASSWORD" in v or "BFD_ADMIN_API_KEY" in v for v in env.values()), name
        assert "env_file" not in service, name
    for name in ("migrate", "api", "runner"):  # those that do need them
        env = _environment(COMPOSE["services"][name])
        assert "BFD_ADMIN_API_KEY" in env and "@db:5432/" in env["BFD_DATABASE_URL"], name


def test_a_stored_set_larger_than_the_cache_is_never_loaded(db_url, monkeypatch):
    """A set stored before the budget (or with a larger cache) is refused, not decoded."""
    import app.service.precompute as precompute
    from tests.support.seeding import seed_small_set, seeded_profile_body

    bridge_id = seed_small_set(db_url)
    decoded = []
    monkeypatch.setattr(precompute, "decode_block", lambda data: decoded.append(1) or None)
    with _app(db_url, cache_bytes=1024) as api:
        r = api.post(
            f"/v1/bridges/{bridge_id}/optimal-damping",
            headers=admin(),
            # sent: the blocks are read (the stored profile's histories, made by the worker, would
            # answer without them)
            json={"vehicle_id": TRUCK, "speed_kmh": 81.0, "profile": seeded_profile_body()},
        )
    assert r.status_code == 503 and "BFD_CACHE_BYTES" in r.json()["detail"], r.text
    assert decoded == []  # refused from its header, before a block was read
