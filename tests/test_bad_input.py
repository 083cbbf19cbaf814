"""Bad input: schemathesis against a live server's /openapi.json, hypothesis on the
profile parsers through the API, and a list of named bad inputs, each a clear 4xx that names what is
wrong and leaves the database exactly as it was."""

import itertools
import json
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from app.api.main import create_app
from app.settings import Settings
from tests.support.databases import db_snapshot
from tests.support.seeding import seed_small_set
from tests.support.servers import LIVE_ADMIN

ADMIN = {"X-API-Key": LIVE_ADMIN}
TRUCK = "harris2007-5axle"


def test_schemathesis_finds_no_server_error_and_no_response_off_its_schema(live, tmp_path):
    server, _ = live
    st_cli = Path(sys.executable).parent / "st"
    out = subprocess.run(
        [
            str(st_cli),
            "run",
            f"{server.base}/openapi.json",
            "-H",
            f"X-API-Key: {LIVE_ADMIN}",
            # every check but one: 'positive_data_acceptance' expects every schema-valid body to
            # succeed, and some cannot (a profile that misses the approach, a speed no set covers)
            "--checks",
            "all",
            "--exclude-checks",
            "positive_data_acceptance",
            "--max-examples",
            "25",
            "--seed",
            "2026",
            "--workers",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert out.returncode == 0, out.stdout[-6000:] + out.stderr[-2000:]
    assert "passed" in out.stdout and "Server error" not in out.stdout
    assert "Traceback" not in server.log() and LIVE_ADMIN not in server.log()


@pytest.fixture
def api(db_url):
    bridge_id = seed_small_set(db_url)
    # no rate limit: a robust query costs 10 tokens, and the generated ones come quickly
    settings = Settings(
        database_url=db_url, admin_api_key=LIVE_ADMIN, max_body_bytes=64 * 1024, rate_limit_per_s=0
    )
    app = create_app(settings)
    with TestClient(app) as client:
        client.bridge_id = bridge_id
        client.db_url = db_url
        yield client


def _profile(x0=-11.0, n=221, dx=0.1, value=0.0):
    return {"x0_m": x0, "dx_m": dx, "elevation_m": [value] * n}


def _cases(bridge_id):
    put = f"/v1/bridges/{bridge_id}/profile"
    opt = f"/v1/bridges/{bridge_id}/optimal-damping"
    ver = f"/v1/bridges/{bridge_id}/verify"
    csv = {**ADMIN, "content-type": "text/csv"}
    erd = {**ADMIN, "content-type": "application/x-erd"}
    ask = {"vehicle_id": TRUCK, "speed_kmh": 81.0}
    raw = '{"x0_m": -11, "dx_m": 0.1, "elevation_m": [0.0, %s, 0.0]}'
    # (what, method, path, headers, json body or raw text, status, fragment of the message)
    return [
        ("NaN elevation", "put", put, ADMIN, raw % "NaN", 422, "elevation_m"),
        ("infinite elevation", "put", put, ADMIN, raw % "1e999", 422, "elevation_m"),
        ("absurd elevation", "put", put, ADMIN, raw % "5.0", 422, "1 m"),
        ("boolean elevation", "put", put, ADMIN, raw % "true", 422, "elevation_m"),
        ("non-increasing x in CSV", "put", put, csv, "x,e\n0,0\n0.2,0\n0.1,0\n", 422, "increasing"),
        ("duplicate x in CSV", "put", put, csv, "x,e\n0,0\n0.1,0\n0.1,0\n", 422, "increasing"),
        ("NaN in CSV", "put", put, csv, "x,e\n0,0\n0.1,nan\n0.2,0\n", 422, "finite"),
        ("empty CSV", "put", put, csv, "", 422, "no data rows"),
        ("one-point CSV", "put", put, csv, "x,e\n0,0\n", 422, "at least 2 data points"),
        ("empty profile", "put", put, ADMIN, _profile(n=0), 422, "elevation_m"),
        ("one-point profile", "put", put, ADMIN, _profile(n=1), 422, "elevation_m"),
        ("zero spacing", "put", put, ADMIN, _profile(dx=0.0), 422, "dx_m"),
        ("profile 40 km long", "put", put, ADMIN, _profile(x0=-9000.0, dx=10.0, n=4001), 422, "long"),
        ("profile 20000 km away", "put", put, ADMIN, _profile(x0=-2e7), 422, "x0_m"),
        ("CSV 10.01 km long", "put", put, csv, "".join(f"{10 * k},0\n" for k in range(1002)), 422, "long"),
        ("ERD with a broken header", "put", put, erd, "ERDFILEV2.00\nnot,numbers\n0.0\n", 422, "erd line 2"),
        ("ERD without its identifier", "put", put, erd, "1,2,3\n0.0\n", 422, "identifier"),
        (
            "wrong content type",
            "put",
            put,
            {**ADMIN, "content-type": "image/png"},
            b"\x89PNG\r\n\x1a\n\x00",
            415,
            "image/png",
        ),
        ("body over the size limit", "put", put, ADMIN, _profile(n=20_000), 413, "limit"),
        ("not UTF-8", "put", put, csv, b"\xff\xfe\x00", 422, "UTF-8"),
        (
            "profile too short for the approach",
            "post",
            opt,
            ADMIN,
            {**ask, "profile": _profile(x0=-5.0)},
            422,
            "approach",
        ),
        ("speed 0", "post", opt, ADMIN, {**ask, "speed_kmh": 0}, 422, "body.speed_kmh"),
        ("negative speed", "post", opt, ADMIN, {**ask, "speed_kmh": -80}, 422, "body.speed_kmh"),
        ("speed 1000 km/h", "post", opt, ADMIN, {**ask, "speed_kmh": 1000}, 422, "body.speed_kmh"),
        ("speed as text", "post", opt, ADMIN, {**ask, "speed_kmh": "81"}, 422, "body.speed_kmh"),
        (
            "passive damping outside the set",
            "post",
            opt,
            ADMIN,
            {**ask, "passive_damping_kns_m": 100},
            422,
            "passive_damping_kns_m",
        ),
        (
            "damping outside the range",
            "post",
            ver,
            ADMIN,
            {**ask, "damping_kns_m": [10, 500]},
            422,
            "body.damping_kns_m",
        ),
        (
            "verify from 5 km before the deck",
            "post",
            ver,
            ADMIN,
            {**ask, "speed_kmh": 60, "profile": _profile(x0=-5000.0, dx=1.0, n=5012)},
            422,
            "at most 1000 m",
        ),
        ("unknown vehicle", "post", opt, ADMIN, {**ask, "vehicle_id": "bus"}, 404, "vehicle 'bus'"),
        ("unknown bridge", "post", "/v1/bridges/nope/optimal-damping", ADMIN, ask, 404, "nope"),
        ("unknown field", "post", opt, ADMIN, {**ask, "speed_kmph": 80}, 422, "speed_kmph"),
        (
            "JSON that does not parse",
            "post",
            opt,
            {**ADMIN, "content-type": "application/json"},
            "{",
            422,
            "not valid JSON at character 1",
        ),
        (
            "bridge with negative span",
            "post",
            "/v1/bridges",
            ADMIN,
            {"span_m": -10, "first_frequency_hz": 10, "mass_per_length_kg_m": 17125},
            422,
            "body.span_m",
        ),
        (
            "bridge as built, which the service cannot store yet",
            "post",
            "/v1/bridges",
            ADMIN,
            {
                "spans_m": [15.0, 20.0, 15.0],
                "supports": ["pin", "pin", "pin", "pin"],
                "span_m": 50.0,
                "flexural_rigidity_n_m2": 4.8654e10,
                "mass_per_length_kg_m": 18358.0,
            },
            422,
            "spans_m, supports: a bridge as built",
        ),
        (
            "speed range upside down",
            "post",
            f"/v1/bridges/{bridge_id}/precompute",
            ADMIN,
            {"vehicle_id": TRUCK, "speed_kmh": {"min": 120, "max": 60}},
            422,
            "min must be < max",
        ),
        (
            "unknown vehicle preset",
            "post",
            "/v1/vehicles",
            ADMIN,
            {"name": "x", "preset": "hovercraft"},
            422,
            "hovercraft",
        ),
    ]


def test_named_bad_inputs_are_clear_4xx_and_change_nothing(api):
    for what, method, path, headers, body, status, fragment in _cases(api.bridge_id):
        before = db_snapshot(api.db_url)
        if isinstance(body, str | bytes):
            r = api.request(method.upper(), path, headers=headers, content=body)
        else:
            r = api.request(method.upper(), path, headers=headers, json=body)
        assert r.status_code == status, (what, r.status_code, r.text[:300])
        detail = r.json()["detail"]
        assert isinstance(detail, str) and fragment in detail, (what, detail)
        assert db_snapshot(api.db_url) == before, what


# ---- hypothesis: profile uploads and queries from generated values ----
#
# Each oracle is two-way: the endpoint answers 200 exactly when an independent statement of the
# rules says the input is valid (an endpoint that refused everything, or something valid, fails as
# surely as one that stored something invalid), and what it stored or answered is checked.  The
# strategies mix values near the limits with arbitrary ones, so both branches run many times; each
# test counts them and asserts a minimum of each.

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-0.05, max_value=0.05),
    st.integers(min_value=-(10**20), max_value=10**20),
    st.booleans(),
    st.none(),
    st.text(max_size=5),
)

# the rules (app/formats/inputs.py, app/physics/profile.py, app/api/schemas.py), written out again
MAX_OFFSET_M = 10_000  # the first sample within 10 km of the deck
MAX_LENGTH_M = 10_000  # at most 10 km long
MAX_SPACING_M = 10  # samples at most 10 m apart (and more than 0)
MAX_SAMPLES = 1_000_000
MAX_ELEVATION_M = 1  # |elevation| <= 1 m
BODY_LIMIT = 64 * 1024  # the fixture's BFD_MAX_BODY_BYTES
# queries: speeds 10-200 km/h, a speed band 0-50 km/h, passive damping 0.5-200 kNs/m; the seeded
# set covers 80-82 km/h and 5-45 kNs/m, and a band it does not cover is a 409 (a 422 when no set
# could cover it: outside 10-200 km/h)
SPEED_KMH, BAND_KMH, DAMPING_KNS_M = (10, 200), (0, 50), (0.5, 200)
SET_SPEED_KMH, SET_DAMPING_KNS_M = (80, 82), (5, 45)
# accepted and refused examples each test must have seen: over 200 seeds of these strategies the
# fewest were 6 (queries, either way) and 12 (profiles)
MIN_EACH_WAY = 5


def _number(value) -> bool:
    """A finite JSON number: an int or a float, not a boolean, NaN or an infinity."""
    return type(value) in (int, float) and math.isfinite(value)


def _as_written(value) -> float | None:
    try:
        return float(f"{value}")
    except ValueError:
        return None


def _extent_ok(x0: float, dx: float, n: int) -> bool:
    return (
        0 < dx <= MAX_SPACING_M
        and abs(x0) <= MAX_OFFSET_M
        and 2 <= n <= MAX_SAMPLES
        and (n - 1) * dx <= MAX_LENGTH_M
    )


def _json_profile_stored(x0, dx, elevation) -> tuple[float, float, int] | None:
    """(x0_m, dx_m, n_samples) a JSON profile is stored as, or None if the rules refuse it."""
    if not (_number(x0) and _number(dx) and isinstance(elevation, list)):
        return None
    if not all(_number(e) and abs(e) <= MAX_ELEVATION_M for e in elevation):
        return None
    return (x0, dx, len(elevation)) if _extent_ok(x0, dx, len(elevation)) else None


def _csv_profile_stored(rows, header: bool) -> tuple[float, float, int] | None:
    """(x0_m, dx_m, n_samples) a CSV of these rows is stored as, or None if the rules refuse it:
    every line two finite numbers (a first line that is not is a header), x strictly increasing,
    |elevation| <= 1 m, put on a uniform grid (as it is when evenly spaced to 1e-9, else at its
    median spacing from its first x), and then the extent rules."""
    read = [(_as_written(x), _as_written(e)) for x, e in rows]  # as the CSV text has them
    if not header and read and None in read[0]:
        read = read[1:]
    if len(read) < 2 or len(read) > MAX_SAMPLES or any(None in row for row in read):
        return None
    if not all(math.isfinite(v) for row in read for v in row):
        return None
    xs = [x for x, _ in read]
    if any(abs(e) > MAX_ELEVATION_M for _, e in read) or any(b <= a for a, b in itertools.pairwise(xs)):
        return None
    steps = np.diff(xs)
    median = float(np.median(steps))
    span = xs[-1] - xs[0]
    if np.max(np.abs(steps - median)) <= 1e-9 * median:
        dx, n = span / (len(xs) - 1), len(xs)
    else:
        samples = span / median + 1e-9
        if samples >= MAX_SAMPLES:
            return None
        dx, n = median, math.floor(samples) + 1
    return (xs[0], dx, n) if _extent_ok(xs[0], dx, n) else None


def _query_outcome(speed, passive, band) -> tuple[int, str | None]:
    """The status of an optimal-damping query and the field its 422 names."""
    for field, value, (lo, hi) in (  # in the schema's field order: the first wrong one is named
        ("speed_kmh", speed, SPEED_KMH),
        ("speed_uncertainty_kmh", band, BAND_KMH),
        ("passive_damping_kns_m", passive, DAMPING_KNS_M),
    ):
        if not (_number(value) and lo <= value <= hi):
            return 422, f"body.{field}"
    lo, hi = speed - band, speed + band
    if not (SET_SPEED_KMH[0] - 1e-9 <= lo and hi <= SET_SPEED_KMH[1] + 1e-9):
        if lo < SPEED_KMH[0] or hi > SPEED_KMH[1]:
            return 422, "speed_uncertainty_kmh"
        return 409, None
    if not SET_DAMPING_KNS_M[0] <= passive <= SET_DAMPING_KNS_M[1]:
        return 422, "passive_damping_kns_m"
    return 200, None


def _newest_version(api) -> int:
    from sqlalchemy import func, select

    from app.store.db import session_scope
    from app.store.tables import ProfileRow

    with session_scope(api.db_url) as session:
        query = select(func.max(ProfileRow.version)).where(ProfileRow.bridge_id == api.bridge_id)
        return session.scalar(query) or 0


def _as_json(value):
    # NaN and infinities as Python's json writes them (JavaScript literals), as clients do send
    return json.dumps(value, allow_nan=True)


def _count(outcomes: Counter, accepted: bool, status: int) -> None:
    outcomes["accepted" if accepted else "refused"] += 1
    event(f"answered {status}")  # shown by pytest --hypothesis-show-statistics


def _both_ways(outcomes: Counter) -> None:
    assert outcomes["accepted"] >= MIN_EACH_WAY and outcomes["refused"] >= MIN_EACH_WAY, outcomes


json_profiles = st.one_of(
    # anything at all: almost always refused
    st.tuples(
        numbers,
        numbers,
        st.one_of(st.lists(numbers, max_size=40), numbers, st.lists(st.floats(-0.01, 0.01), max_size=300)),
    ),
    # a road near the deck: valid unless the list is short
    st.tuples(st.floats(-200, 0), st.floats(0.01, 1), st.lists(st.floats(-0.1, 0.1), max_size=100)),
    # near the limits of position, spacing and elevation
    st.tuples(
        st.floats(-10_050, 10_050),
        st.floats(0, 10.5),
        st.one_of(st.lists(st.floats(-1, 1), max_size=300), st.lists(st.floats(-1.5, 1.5), max_size=6)),
    ),
    # near the 10 km length limit at the coarsest spacings
    st.tuples(
        st.floats(-10_000, 10_000),
        st.floats(9, 10),
        st.integers(990, 1120).map(lambda n: [0.0] * n),
    ),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(profile=json_profiles)
def _check_json_profile(api, outcomes, profile):
    x0, dx, elevation = profile
    before, before_version = db_snapshot(api.db_url), _newest_version(api)
    body = _as_json({"x0_m": x0, "dx_m": dx, "elevation_m": elevation})
    r = api.put(f"/v1/bridges/{api.bridge_id}/profile", headers=ADMIN, content=body)
    expected = None if len(body) > BODY_LIMIT else _json_profile_stored(x0, dx, elevation)
    assert (r.status_code == 200) == (expected is not None), (r.status_code, r.text[:300], profile)
    if r.status_code != 200:
        _count(outcomes, False, r.status_code)
        assert r.status_code == (413 if len(body) > BODY_LIMIT else 422), r.text
        assert db_snapshot(api.db_url) == before
        assert r.json()["detail"].startswith("body")
        return
    _count(outcomes, True, r.status_code)
    stored = r.json()
    assert (stored["x0_m"], stored["dx_m"], stored["n_samples"]) == expected
    assert stored["version"] == _newest_version(api) == before_version + 1


def test_generated_json_profiles_are_stored_exactly_when_valid(api):
    outcomes: Counter = Counter()
    _check_json_profile(api, outcomes)
    _both_ways(outcomes)


# no free text in CSV cells: '#' starts a comment there, and the oracle above would need the parser
cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(min_value=-0.05, max_value=0.05),
    st.integers(min_value=-(10**20), max_value=10**20),
    st.booleans(),
    st.none(),
)


@st.composite
def plausible_rows(draw, max_rows=30, spacing=(0.01, 11.0), elevation=(-1.02, 1.02)):
    """Increasing x near the limits: evenly spaced or jittered (then resampled), starting within
    about 10 km of the deck, elevations around +-1 m."""
    x0 = draw(st.floats(-10_050, 10_050))
    dx = draw(st.floats(*spacing))
    n = draw(st.integers(0, max_rows))
    jitter = draw(st.sampled_from([0.0, 0.0, 0.3]))
    xs = [x0 + dx * (k + jitter * draw(st.floats(0, 1))) for k in range(n)]
    return [(x, draw(st.floats(*elevation))) for x in xs]


csv_rows = st.one_of(
    st.lists(st.tuples(cells, cells), max_size=30),  # anything at all
    plausible_rows(),
    plausible_rows(max_rows=30, spacing=(0.01, 1.0), elevation=(-1.0, 1.0)),
    # near the 10 km length limit at the coarsest spacings
    st.builds(
        lambda x0, dx, n: [(x0 + dx * k, 0.0) for k in range(n)],
        st.floats(-10_000, 0),
        st.floats(9.5, 10.0),
        st.integers(990, 1060),
    ),
)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=csv_rows, separator=st.sampled_from([",", ";", "\t", " "]), header=st.booleans())
def _check_csv_profile(api, outcomes, rows, separator, header):
    text = ("x_m,elevation_m\n" if header else "") + "".join(f"{x}{separator}{e}\n" for x, e in rows)
    before, before_version = db_snapshot(api.db_url), _newest_version(api)
    r = api.put(
        f"/v1/bridges/{api.bridge_id}/profile", headers={**ADMIN, "content-type": "text/csv"}, content=text
    )
    expected = _csv_profile_stored(rows, header)
    assert (r.status_code == 200) == (expected is not None), (r.status_code, r.text[:300], rows[:5])
    if r.status_code != 200:
        _count(outcomes, False, r.status_code)
        assert r.status_code == 422, r.text
        assert db_snapshot(api.db_url) == before and r.json()["detail"].startswith("body")
        return
    _count(outcomes, True, r.status_code)
    stored = r.json()
    assert (stored["x0_m"], stored["n_samples"]) == (expected[0], expected[2])
    assert stored["dx_m"] == pytest.approx(expected[1], rel=1e-12)
    assert stored["version"] == _newest_version(api) == before_version + 1


def test_generated_csv_profiles_are_stored_exactly_when_valid(api):
    outcomes: Counter = Counter()
    _check_csv_profile(api, outcomes)
    _both_ways(outcomes)


queries = st.one_of(
    st.tuples(numbers, numbers, numbers),  # anything at all
    # within the set's speeds and dampings, with bands that fit it or not
    st.tuples(st.floats(80, 82), st.floats(5, 45), st.one_of(st.just(0.0), st.just(0), st.floats(0, 1.0))),
    st.tuples(st.floats(80, 82), st.floats(5, 45), st.just(0.0)),
    st.tuples(st.floats(80.5, 81.5), st.sampled_from([5, 10, 20.5, 45]), st.floats(0, 0.5)),
    # just outside them
    st.tuples(st.floats(79.9, 82.1), st.floats(4, 46), st.floats(0, 1.2)),
    st.tuples(
        st.one_of(st.floats(5, 205), st.sampled_from([10, 200, 80, 82])),
        st.one_of(st.floats(0, 210), st.sampled_from([0.5, 5, 45, 200])),
        st.one_of(st.floats(0, 55), st.sampled_from([0, 50])),
    ),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(query=queries)
def _check_query(api, outcomes, expected_answer, query):
    speed, passive, band = query
    body = _as_json(
        {
            "vehicle_id": TRUCK,
            "speed_kmh": speed,
            "passive_damping_kns_m": passive,
            "speed_uncertainty_kmh": band,
        }
    )
    r = api.post(
        f"/v1/bridges/{api.bridge_id}/optimal-damping",
        headers={**ADMIN, "content-type": "application/json"},
        content=body,
    )
    status, field = _query_outcome(speed, passive, band)
    assert r.status_code == status, (r.status_code, r.text[:300], query)
    if status != 200:
        _count(outcomes, False, r.status_code)
        detail = r.json()["detail"]
        if field is not None:
            assert detail.startswith(field), (detail, query)
        else:  # 409: says what to precompute, in a body that can be sent as it is
            assert r.json()["precompute"]["path"] == f"/v1/bridges/{api.bridge_id}/precompute", r.text
        return
    _count(outcomes, True, r.status_code)
    out = r.json()
    expected = expected_answer(speed, passive, band)
    assert out["speed_kmh"] == speed and out["passive_damping_kns_m"] == passive
    assert out["speed_band_kmh"] == (None if band == 0 else [speed - band, speed + band])
    # to float32 rounding: the API's block store keeps the fine rows int16 (app.physics.responses
    # SplitBlock), the offline set is decoded whole
    assert out["damping_kns_m"] == pytest.approx(expected.optimal_damping_kns_m, abs=0.05)
    assert out["dae"] == pytest.approx(expected.dae_optimal, rel=1e-6)
    assert out["dae_passive"] == pytest.approx(expected.dae_passive, rel=1e-6)


def test_generated_queries_are_answered_exactly_when_valid(api):
    from app.physics.dae import dae_curve
    from app.service.catalog import current_profile_ref, get_profile
    from app.store.db import session_scope
    from app.store.rows import profile_physics
    from app.store.sets import load_response_set
    from tests.support.queries import set_for_speed

    with session_scope(api.db_url) as session:  # the answer computed offline, from the stored data
        set_id = set_for_speed(session=session, bridge_id=api.bridge_id, vehicle_id=TRUCK, speed_kmh=81.0)
        rs = load_response_set(session=session, set_id=set_id)
        ref = current_profile_ref(session=session, bridge_id=api.bridge_id)
        profile = profile_physics(get_profile(session=session, profile_id=ref[0]))

    def expected_answer(speed, passive, band):
        return dae_curve(rs, profile, speed, passive_damping_kns_m=passive, speed_uncertainty_kmh=band)

    outcomes: Counter = Counter()
    _check_query(api, outcomes, expected_answer)
    _both_ways(outcomes)
