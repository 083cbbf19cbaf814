"""The admin console in a real browser: Debian's Chromium driven by Playwright, against a
live `bfd serve` and `bfd worker` over the seeded paper bridge, found by the accessible names a
person with a screen reader would use.  Each step writes a screenshot under test-output/console/
(BFD_TEST_OUTPUT moves it).  SQLite only: the browser drives the API that the other tests check on
both databases (tests/test_bridge_records.py for the console's reads)."""

import hashlib
import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest

from app.local import SEED_NAME, seed_bridge
from app.physics.synthesis import synthesize_profile
from app.service.precompute import request_precompute
from app.store.db import session_scope
from app.store.tables import Job, ResponseBlockRecord
from tests.support.databases import migrated
from tests.support.seeding import live_grid
from tests.support.servers import LIVE_ADMIN, LiveServer

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = Path(os.environ.get("BFD_TEST_CHROMIUM", "/usr/bin/chromium"))
OUTPUT = Path(os.environ.get("BFD_TEST_OUTPUT", ROOT / "test-output")) / "console"
TIMEOUT_MS = 120_000  # a precompute on a machine many times slower than ours, not a window to hit
STEP_MS = 20_000  # anything else the page does: a failure says what it waited for, soon
# a small set, so the worker finishes it in seconds: 3 speed nodes, a 10 m approach
ASK_KMH = 81.3
PRECOMPUTE = {"speed_min": "80", "speed_max": "82", "n_speeds": "3", "approach": "10"}


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """A live server and a worker over a database holding what `make run` seeds (the paper
    bridge and its profile), without its default precompute: (server, bridge_id)."""
    tmp = tmp_path_factory.mktemp("console")
    url = migrated(f"sqlite:///{tmp / 'console.sqlite3'}")
    with session_scope(url) as session:
        bridge_id = seed_bridge(session).id
    server = LiveServer(url, tmp / "server.log", BFD_RATE_LIMIT_PER_S="0", BFD_CACHE_DIR=str(tmp / "c"))
    server.start()
    log = open(tmp / "worker.log", "ab")
    worker = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "worker"],
        env={**server.env, "BFD_WORKER_POLL_S": "0.2"},
        stdout=log,
        stderr=log,
        start_new_session=True,
    )
    server.worker = worker  # type: ignore[attr-defined]  # for a test that pauses it
    try:
        yield server, bridge_id
    finally:
        worker.send_signal(signal.SIGCONT)
        worker.send_signal(signal.SIGTERM)
        try:
            worker.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(worker.pid, signal.SIGKILL)
            worker.wait()
        log.close()
        server.stop()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    if not CHROMIUM.exists():
        pytest.fail(
            f"the browser tests need Chromium at {CHROMIUM}: apt-get install chromium (make test does)"
        )
    with sync_playwright() as p:
        # root (as CI runs) has no user namespace sandbox to give Chromium
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox"])
        try:
            yield chromium
        finally:
            chromium.close()


@pytest.fixture
def page(browser, site):
    server, _ = site
    context = browser.new_context(base_url=server.base, viewport={"width": 1200, "height": 900})
    context.set_default_timeout(STEP_MS)
    tab = context.new_page()
    tab.outside: list[str] = []  # type: ignore[attr-defined]
    tab.on(
        "request",
        lambda r: None if r.url.startswith(server.base) else tab.outside.append(r.url),  # type: ignore[attr-defined]
    )
    yield tab
    context.close()


def shot(page, name: str) -> Path:
    OUTPUT.mkdir(parents=True, exist_ok=True)
    path = OUTPUT / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    return path


def shot_between(page, name: str, top: str, bottom: str) -> Path:
    """The page from the top of one element to the bottom of another (the README's pictures)."""
    a, b = page.locator(top).bounding_box(), page.locator(bottom).bounding_box()
    OUTPUT.mkdir(parents=True, exist_ok=True)
    path = OUTPUT / f"{name}.png"
    scroll = page.evaluate("() => window.scrollY")  # the boxes are the viewport's, the clip the page's
    y0, y1 = scroll + a["y"] - 12, scroll + b["y"] + b["height"] + 12
    page.screenshot(path=str(path), full_page=True, clip={"x": 40, "y": y0, "width": 1120, "height": y1 - y0})
    return path


def sign_in(page, key: str) -> None:
    page.goto("/console/")
    page.get_by_label("API key", exact=True).fill(key)
    page.get_by_role("button", name="Sign in").click()
    page.get_by_role("table", name="Bridges").wait_for()


def open_bridge(page, name: str) -> None:
    page.get_by_label("Search by name").fill("paper")
    page.get_by_role("button", name="Search").click()
    page.get_by_role("table", name="Bridges").get_by_role("link", name=name).click()
    page.get_by_role("heading", name=name).wait_for()


def upload_outcome(page) -> str:
    """What the page says once an upload has an answer, stored or refused."""
    page.wait_for_function(
        "() => { const t = document.getElementById('upload-result').textContent;"
        " return t && t !== 'Uploading…'; }"
    )
    return page.locator("#upload-result").inner_text()


def api(site, method: str, path: str, key: str = LIVE_ADMIN, **kw) -> httpx.Response:
    server, _ = site
    return httpx.request(method, f"{server.base}{path}", headers={"X-API-Key": key}, timeout=60, **kw)


def profile_csv() -> tuple[bytes, int, float]:
    """A class-C profile over a 12 m approach and the deck, as a measured file would come (the
    one on which tests/test_api.py finds the optimum inside the damping range at 81.3 km/h):
    the file, its number of samples and its last x."""
    p = synthesize_profile(23.0, roughness="C", seed=1, x0_m=-12.0)
    x = p.x0_m + p.dx_m * np.arange(p.elevation_m.size)
    text = "x_m,elevation_m\n" + "".join(
        f"{float(a)!r},{float(b)!r}\n" for a, b in zip(x, p.elevation_m, strict=True)
    )
    return text.encode(), p.elevation_m.size, float(x[-1])


def test_an_admin_signs_in_uploads_precomputes_asks_and_verifies(page, site, tmp_path):
    server, bridge_id = site
    sign_in(page, LIVE_ADMIN)
    assert page.evaluate("() => [sessionStorage.getItem('bfd.api-key'), localStorage.length]") == [
        LIVE_ADMIN,
        0,
    ]
    assert page.context.cookies() == []
    rows = page.get_by_role("table", name="Bridges").get_by_role("row")
    rows.filter(has_text=SEED_NAME).wait_for()
    shot(page, "01-bridges")

    open_bridge(page, SEED_NAME)
    plot = page.get_by_role("img", name=re.compile("^Road profile: version 1"))
    plot.wait_for()
    assert "the deck from 0 to 10 m marked" in plot.get_attribute("aria-label")
    shot(page, "02-bridge")

    csv = tmp_path / "measured.csv"
    text, n_samples, end_m = profile_csv()
    csv.write_bytes(text)
    page.get_by_label("Profile file").set_input_files(str(csv))
    page.get_by_role("button", name="Upload").click()
    assert "Stored as version 2" in upload_outcome(page)
    page.get_by_role(
        "img", name=re.compile(f"^Road profile: version 2, .* from -12.0 m to {end_m:.1f} m")
    ).wait_for()
    versions = page.get_by_role("table", name="Profile versions").get_by_role("row")
    assert versions.nth(1).get_by_role("cell").first.inner_text() == "v2"  # newest first, after the header
    stored = api(site, "GET", f"/v1/bridges/{bridge_id}/profiles/2").json()
    assert stored["n_samples"] == n_samples and stored["source"] == "csv"
    shot(page, "03-uploaded")
    shot_between(page, "readme-bridge", "#bridge-title", "#upload-form")

    page.get_by_label("Lowest speed (km/h)").fill(PRECOMPUTE["speed_min"])
    page.get_by_label("Highest speed (km/h)").fill(PRECOMPUTE["speed_max"])
    page.get_by_label("Approach (m)").fill(PRECOMPUTE["approach"])
    page.get_by_label("Speed nodes").fill(PRECOMPUTE["n_speeds"])
    page.get_by_role("button", name="Precompute").click()
    bar = page.get_by_role("progressbar", name="Precompute progress")
    bar.wait_for()
    page.wait_for_function(
        "() => document.querySelector('[role=progressbar]').getAttribute('aria-valuenow') === '100'",
        timeout=TIMEOUT_MS,
    )
    page.get_by_role("status").filter(has_text=re.compile("^Done: 100 %")).wait_for(timeout=TIMEOUT_MS)
    sets = page.get_by_role("table", name="Response sets")
    sets.get_by_role("cell", name="complete").wait_for()
    assert sets.get_by_role("cell", name="3 of 3").count() == 1
    shot(page, "04-precomputed")

    page.get_by_label("Speed (km/h)", exact=True).fill(str(ASK_KMH))
    page.get_by_role("button", name="Optimal damping").click()
    curve = page.get_by_role("img", name=re.compile("^DAE against damping: optimum"))
    curve.wait_for()
    ask = {"vehicle_id": "harris2007-5axle", "speed_kmh": ASK_KMH}
    truth = api(site, "POST", f"/v1/bridges/{bridge_id}/optimal-damping", json=ask).json()
    assert truth["at_bound"] is None  # the DAF's minimum is inside 5-45 kNs/m here (tests/test_api.py)
    answer = page.get_by_role("table", name="Answer")

    def cell_of(row: str) -> str:
        return (
            answer.get_by_role("row", name=re.compile(f"^{re.escape(row)}")).get_by_role("cell").inner_text()
        )

    assert cell_of("Optimal damping") == f"{truth['damping_kns_m']:.2f}"
    assert cell_of("Passive damping") == f"{truth['passive_damping_kns_m']:.2f}"
    assert cell_of("DAE at the optimum") == f"{truth['dae']:.4f}"
    assert cell_of("DAE at the passive damping") == f"{truth['dae_passive']:.4f}"
    label = curve.get_attribute("aria-label")
    assert f"optimum {truth['damping_kns_m']:.2f} kN·s/m with DAE {truth['dae']:.4f}" in label
    assert f"passive {truth['passive_damping_kns_m']:.2f} kN·s/m with DAE {truth['dae_passive']:.4f}" in label
    # the marks where the numbers say: the optimum (8.8) left of the passive damping (10)
    at = {m: float(page.locator(f"#dae-plot line.{m}").get_attribute("x1")) for m in ("optimum", "passive")}
    assert (at["optimum"] < at["passive"]) == (truth["damping_kns_m"] < truth["passive_damping_kns_m"])
    shot(page, "05-answer")

    page.get_by_role("button", name="Verify").click()
    page.get_by_role("table", name="Verify results").wait_for()
    page.get_by_role("img", name=re.compile("full-simulation DAF points")).wait_for()
    shown_rows = page.get_by_role("table", name="Verify results").locator("tbody tr")
    verified = api(site, "POST", f"/v1/bridges/{bridge_id}/verify", json=ask).json()
    assert shown_rows.count() == len(verified["results"])
    first = shown_rows.first.get_by_role("cell").all_inner_texts()
    assert first[:2] == [
        f"{verified['results'][0]['damping_kns_m']:.2f}",
        f"{verified['results'][0]['daf']:.4f}",
    ]
    shot(page, "06-verified")
    shot_between(page, "readme-dae", "#answer-form", "#verify-table")
    assert page.outside == []  # every script, style and call went to this server


def test_refused_requests_show_the_servers_message(page, site, tmp_path):
    server, bridge_id = site
    bad = tmp_path / "broken.csv"
    bad.write_bytes(b"x_m,elevation_m\n0.0,0.0\n0.1,not-a-number\n")
    refused = api(
        site,
        "PUT",
        f"/v1/bridges/{bridge_id}/profile",
        files={"file": ("broken.csv", bad.read_bytes(), "text/csv")},
    )
    assert refused.status_code == 422
    sign_in(page, LIVE_ADMIN)
    open_bridge(page, SEED_NAME)
    page.get_by_label("Profile file").set_input_files(str(bad))
    page.get_by_role("button", name="Upload").click()
    shown = upload_outcome(page)
    assert shown.startswith("422: ") and refused.json()["detail"] in shown
    shot(page, "07-refused-upload")

    page.get_by_label("Lowest speed (km/h)").fill("90")
    page.get_by_label("Highest speed (km/h)").fill("80")
    page.get_by_role("button", name="Precompute").click()
    said = page.locator("#job-state.error")
    said.wait_for()
    refused = api(
        site,
        "POST",
        f"/v1/bridges/{bridge_id}/precompute",
        json={"vehicle_id": "harris2007-5axle", "speed_kmh": {"min": 90, "max": 80}},
    )
    assert refused.status_code == 422 and refused.json()["detail"] in said.inner_text()
    assert page.get_by_role("progressbar").get_attribute("aria-valuenow") == "0"

    # a refusal that lists its field errors: each is shown, where and why
    page.get_by_label("Speed (km/h)", exact=True).fill("5")
    page.get_by_role("button", name="Optimal damping").click()
    alert = page.get_by_role("alert").filter(has_text="422: ")
    alert.wait_for()
    body = api(
        site,
        "POST",
        f"/v1/bridges/{bridge_id}/optimal-damping",
        json={"vehicle_id": "harris2007-5axle", "speed_kmh": 5},  # as the page sends it
    ).json()
    assert body["errors"] and body["detail"] in alert.inner_text()
    for error in body["errors"]:
        assert f"{'.'.join(map(str, error['loc']))}: {error['msg']}" in alert.inner_text()


def test_erd_and_json_files_are_uploaded_too(page, site, tmp_path):
    """An ERD file has no positions: the page sends where its first sample lies."""
    _, bridge_id = site
    values_mm = [0.1 * (k % 7) for k in range(240)]
    erd = tmp_path / "run1.erd"
    erd.write_text(
        f"ERDFILEV2.00\n1, {len(values_mm)}, -1, 1, 5, 0.1, -1\nTITLE   t\nUNITSNAMmm\nXUNITS  m\nEND\n"
        + "\n".join(f"{v:.3f}" for v in values_mm)
        + "\n"
    )
    body = {"x0_m": -20.0, "dx_m": 0.2, "elevation_m": [0.001 * (k % 5) for k in range(160)]}
    as_json = tmp_path / "profile.json"
    as_json.write_text(json.dumps(body))
    sign_in(page, LIVE_ADMIN)
    open_bridge(page, SEED_NAME)
    page.get_by_label("ERD files: first sample at x (m)").fill("-12.5")
    page.get_by_label("Profile file").set_input_files(str(erd))
    page.get_by_role("button", name="Upload").click()
    said = upload_outcome(page)
    version = int(re.search(r"Stored as version (\d+)", said).group(1))
    stored = api(site, "GET", f"/v1/bridges/{bridge_id}/profiles/{version}").json()
    assert (stored["source"], stored["x0_m"], stored["n_samples"]) == ("erd", -12.5, 240)
    assert stored["elevation_m"][:3] == pytest.approx([0.0, 1e-4, 2e-4])  # mm in the file, m stored
    page.get_by_label("Profile file").set_input_files(str(as_json))
    page.get_by_role("button", name="Upload").click()
    page.get_by_role("status").filter(has_text=f"Stored as version {version + 1}").wait_for()
    stored = api(site, "GET", f"/v1/bridges/{bridge_id}/profiles/{version + 1}").json()
    assert (stored["source"], stored["x0_m"], stored["dx_m"]) == ("json", -20.0, 0.2)  # x0 is the file's own
    page.get_by_role(
        "img", name=re.compile(f"^Road profile: version {version + 1}, .* from -20.0 m")
    ).wait_for()


def create_key(page, name: str) -> str:
    """Create a client key on the keys view; the key the page shows."""
    page.get_by_role("link", name="Keys").click()
    page.get_by_label("Key name").fill(name)
    page.get_by_role("button", name="Create key").click()
    made = page.locator("#new-key-value").filter(has_text=re.compile("."))
    made.wait_for()
    return made.inner_text()


def test_keys_are_created_shown_once_and_revoked(page, site):
    page.on("dialog", lambda dialog: dialog.accept())
    sign_in(page, LIVE_ADMIN)
    key = create_key(page, "console-made")
    assert api(site, "GET", "/v1/me", key=key).json()["role"] == "client"
    page.context.grant_permissions(
        ["clipboard-read", "clipboard-write"], origin=page.url.split("/console")[0]
    )
    page.get_by_role("button", name="Copy key").click()
    page.get_by_role("status").filter(has_text="Copied.").wait_for()
    assert page.evaluate("() => navigator.clipboard.readText()") == key
    shot(page, "08-key-created")
    keys = page.get_by_role("table", name="API keys")
    keys.get_by_role("button", name=re.compile("^Revoke console-made")).click()
    keys.get_by_role("row", name=re.compile("console-made")).get_by_role("button").wait_for(state="detached")
    assert api(site, "GET", "/v1/me", key=key).status_code == 401
    page.reload()  # shown once: a new page has only the key's record
    keys.wait_for()
    assert key not in page.content()


def test_a_new_key_is_gone_once_the_person_signs_out(page, site):
    """The next person at the desk, even with a client key, sees nothing of the last one's."""
    sign_in(page, LIVE_ADMIN)
    key = create_key(page, "made-before-sign-out")
    page.get_by_role("link", name="Bridges").click()  # leaving the view forgets it too
    page.get_by_role("table", name="Bridges").wait_for()
    assert key not in page.content()
    second = create_key(page, "made-before-sign-out-2")
    page.get_by_role("button", name="Sign out").click()
    page.get_by_label("API key", exact=True).wait_for()
    assert second not in page.content() and page.evaluate("() => sessionStorage.length") == 0
    client_key = api(site, "POST", "/v1/api-keys", json={"name": "desk", "role": "client"}).json()["key"]
    sign_in(page, client_key)
    page.goto("/console/#/keys")
    page.get_by_role("alert").filter(has_text="admin key").wait_for()
    assert second not in page.content()
    assert not page.get_by_role("button", name="Create key").is_visible()


def test_a_client_key_sees_no_admin_control(page, site):
    made = api(site, "POST", "/v1/api-keys", json={"name": "fleet", "role": "client"})
    client_key = made.json()["key"]
    sign_in(page, client_key)
    assert page.get_by_text("Signed in with a client key").is_visible()
    assert not page.get_by_role("link", name="Keys").is_visible()
    open_bridge(page, SEED_NAME)
    page.get_by_role("button", name="Optimal damping").wait_for()
    for control in ("Upload", "Precompute"):
        assert (
            page.get_by_role("button", name=control, exact=True).count() == 0
            or not page.get_by_role("button", name=control, exact=True).is_visible()
        )
    assert not page.get_by_label("Profile file").is_visible()
    shot(page, "09-client-key")
    page.goto("/console/#/keys")
    page.get_by_role("alert").filter(has_text="admin key").wait_for()
    # and the API behind it refuses what the page does not show
    _, bridge_id = site
    put = api(
        site,
        "PUT",
        f"/v1/bridges/{bridge_id}/profile",
        key=client_key,
        json={"x0_m": 0, "dx_m": 1, "elevation_m": [0, 0]},
    )
    assert put.status_code == 403


def test_a_wrong_key_is_refused_and_nothing_is_kept(page):
    page.goto("/console/")
    page.get_by_label("API key", exact=True).fill("not-a-key-at-all-0000000000")
    page.get_by_role("button", name="Sign in").click()
    page.get_by_role("alert").filter(has_text="401").wait_for()
    assert page.evaluate("() => sessionStorage.length") == 0
    assert page.context.cookies() == []
    assert not page.get_by_role("table", name="Bridges").is_visible()


def test_the_api_docs_render_with_nothing_from_another_site(page):
    """Served from the app (fastapi-offline's files): it works with no internet, and no other
    site's script runs on the origin where the console keeps its key."""
    page.goto("/docs")
    page.get_by_text("The bridges ahead of a truck").first.wait_for(
        state="attached"
    )  # drawn (redoc folds it)
    assert page.outside == []
    shot(page, "10-docs")


def test_the_console_is_served_with_a_policy_that_keeps_it_to_this_server(site):
    server, _ = site
    for path in ("/console/", "/console/console.js", "/console/plot.js", "/console/console.css"):
        r = httpx.get(f"{server.base}{path}")
        assert r.status_code == 200, path
        directives = dict(d.strip().split(" ", 1) for d in r.headers["content-security-policy"].split(";"))
        for name in ("script-src", "style-src", "connect-src"):
            assert directives[name] == "'self'", (path, name)  # no 'unsafe-inline', no other site
        for name in ("default-src", "base-uri", "form-action", "frame-ancestors"):
            assert directives[name] == "'none'", (path, name)
        assert (
            r.headers["x-content-type-options"] == "nosniff" and r.headers["referrer-policy"] == "no-referrer"
        )
        policy = r.headers["content-security-policy"]
        assert (
            "script-src 'self'" in policy
            and "connect-src 'self'" in policy
            and "default-src 'none'" in policy
        )
    page = httpx.get(f"{server.base}/console/").text
    assert "http://" not in page and "https://" not in page  # no CDN, no font service
    served = httpx.get(f"{server.base}/docs")
    assert "https://" not in served.text and "connect-src 'self'" in served.headers["content-security-policy"]
    assert httpx.get(f"{server.base}/redoc").status_code == 404
    assert "/console/" in httpx.get(f"{server.base}/openapi.json").json()["info"]["description"]


def test_the_bar_follows_a_job_to_failed_and_shows_its_error(page, site):
    """The worker paused, so the job is failed here before any worker sees it queued."""
    server, bridge_id = site
    sign_in(page, LIVE_ADMIN)
    open_bridge(page, SEED_NAME)
    for label, value in (("Lowest speed (km/h)", "70"), ("Highest speed (km/h)", "72"), ("Speed nodes", "3")):
        page.get_by_label(label).fill(value)
    page.get_by_label("Approach (m)").fill("12")
    server.worker.send_signal(signal.SIGSTOP)
    try:
        page.get_by_role("button", name="Precompute").click()
        page.get_by_role("status").filter(has_text=re.compile("^Queued: 0 %")).wait_for()
        job_id = re.search(r"job (job_\w+)", page.locator("#job-state").inner_text()).group(1)
        with session_scope(server.db_url) as session:
            job = session.get(Job, job_id)
            assert job.state == "queued"
            job.state, job.progress, job.error = (
                "failed",
                0.5,
                "block 2 of 3 failed after 3 attempts: computation error",
            )
        failed = page.locator("#job-state.error")
        failed.wait_for()
        assert failed.inner_text() == (
            f"Failed: 50 % (job {job_id}) — block 2 of 3 failed after 3 attempts: computation error"
        )
        assert page.get_by_role("progressbar").get_attribute("aria-valuenow") == "50"
        shot(page, "11-failed-job")
    finally:
        server.worker.send_signal(signal.SIGCONT)


def test_the_bridges_table_searches_pages_and_shows_names_as_text(page, site):
    """Last in this file: it adds bridges the others do not expect."""
    server, _ = site
    odd = "<b>bold</b> & <img src=x onerror=alert(1)>"
    api(
        site,
        "POST",
        "/v1/bridges",
        json={"name": odd, "span_m": 12.0, "mass_per_length_kg_m": 9000.0, "first_frequency_hz": 8.0},
    )
    for k in range(21):
        api(
            site,
            "POST",
            "/v1/bridges",
            json={
                "name": f"span-{k:02d}",
                "span_m": 8.0 + k,
                "mass_per_length_kg_m": 9000.0,
                "first_frequency_hz": 9.0,
            },
        )
    sign_in(page, LIVE_ADMIN)
    page.get_by_text("Page 1 of 2 (23 bridges)").wait_for()
    table = page.get_by_role("table", name="Bridges")
    assert table.locator("tbody tr").count() == 20
    page.get_by_role("button", name="Next page").click()
    page.get_by_text("Page 2 of 2 (23 bridges)").wait_for()
    assert table.locator("tbody tr").count() == 3
    assert page.get_by_role("button", name="Next page").is_disabled()
    page.get_by_label("Search by name").fill("SPAN-0")
    page.get_by_role("button", name="Search").click()
    page.get_by_text("Page 1 of 1 (10 bridges)").wait_for()  # span-00 .. span-09, in any case
    page.get_by_label("Search by name").fill("bold")
    page.get_by_role("button", name="Search").click()
    page.get_by_text("(1 bridges)").wait_for()
    link = table.get_by_role("link")
    assert link.inner_text() == odd  # the name as text, not markup
    assert table.locator("tbody b, tbody img").count() == 0
    link.click()
    page.get_by_role("heading", name=odd).wait_for()
    assert page.locator("#bridge-title b, #bridge-title img").count() == 0

    # a set partly stored whose job failed: blocks and size as stored, the job's state and error
    bridge_id = page.url.rsplit("/", 1)[1]
    with session_scope(server.db_url) as session:  # one transaction: the worker never sees it queued
        job = request_precompute(
            session=session, bridge_id=bridge_id, vehicle_id="harris2007-5axle", grid=live_grid()
        )
        data = b"x" * 1000
        session.add(
            ResponseBlockRecord(
                set_id=job.set_id, speed_index=0, data=data, sha256=hashlib.sha256(data).hexdigest()
            )
        )
        job.state, job.progress, job.error = "failed", 1 / 3, "block 2 of 3 failed: a test"
    page.reload()
    sets = page.get_by_role("table", name="Response sets")
    row = sets.get_by_role("row").filter(has_text="harris2007-5axle")
    row.wait_for()
    assert row.get_by_role("cell").all_inner_texts()[4:] == ["1 of 3", "1000 B", "failed 33 %"]
