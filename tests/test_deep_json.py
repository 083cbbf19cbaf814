"""JSON nested too deep is refused as a 422 naming the body on every path that reads client JSON:
profile uploads and GeoJSON inventories, raw and as a form's file part, small (read in a thread)
and large (read in a parse process), and the bodies FastAPI reads itself; nothing is stored."""

from __future__ import annotations

import json

import pytest

from app.errors import Invalid
from app.formats.json_input import MAX_JSON_DEPTH, read_json
from tests.support.servers import LIVE_ADMIN

H = {"X-API-Key": LIVE_ADMIN}
PAPER = {"name": "paper", "span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}
TOO_DEEP = f"body: JSON nested more than {MAX_JSON_DEPTH} levels deep"
# 100,000 brackets are read in a thread of the API process, 400,000 (above 256 KiB) in a parse process


def _profile_raw(api, bridge_id, body):
    return api.put(
        f"/v1/bridges/{bridge_id}/profile", headers={**H, "Content-Type": "application/json"}, content=body
    )


def _profile_form(api, bridge_id, body):
    return api.put(
        f"/v1/bridges/{bridge_id}/profile", headers=H, files={"file": ("road.json", body, "application/json")}
    )


def _import_raw(api, _, body):
    return api.post("/v1/bridges:import", headers={**H, "Content-Type": "application/geo+json"}, content=body)


def _import_form(api, _, body):
    return api.post(
        "/v1/bridges:import",
        headers=H,
        files={"file": ("inventory.geojson", body, "application/octet-stream")},
    )


def _fastapi_body(api, _, body):
    return api.post("/v1/bridges", headers={**H, "Content-Type": "application/json"}, content=body)


PATHS = [_profile_raw, _profile_form, _import_raw, _import_form, _fastapi_body]


@pytest.mark.parametrize(
    ("openers", "paths"),
    [
        (100_000, PATHS),
        # a parse process for each (a second's start-up): each parser and each body reader once
        (400_000, [_profile_raw, _import_form]),
    ],
)
def test_json_nested_too_deep_is_a_422_naming_the_body_on_every_path(api, openers, paths):
    bridge_id = api.post("/v1/bridges", headers=H, json=PAPER).json()["id"]
    body = b"[" * openers
    for send in paths:
        r = send(api, bridge_id, body)
        assert r.status_code == 422, (send.__name__, r.status_code, r.text[:200])
        assert r.json()["detail"].startswith(TOO_DEEP), (send.__name__, r.text[:200])
    assert api.get(f"/v1/bridges/{bridge_id}", headers=H).json()["profile"] is None
    assert [b["id"] for b in api.get("/v1/bridges", headers=H).json()["items"]] == [bridge_id]


def _nested(levels: int) -> str:
    return "[" * levels + "0" + "]" * levels


def test_well_formed_json_deeper_than_the_limit_is_refused_and_the_limit_itself_is_read(api):
    """Valid JSON below the interpreter's recursion limit but above the service's: refused the
    same way, so what the validators and error messages see is never deeper than the limit."""
    bridge_id = api.post("/v1/bridges", headers=H, json=PAPER).json()["id"]
    over = '{"x0_m": -12.0, "dx_m": 0.25, "elevation_m": ' + _nested(MAX_JSON_DEPTH) + "}"
    r = _profile_raw(api, bridge_id, over.encode())
    assert r.status_code == 422 and r.json()["detail"].startswith(TOO_DEEP), r.text
    at = '{"x0_m": -12.0, "dx_m": 0.25, "elevation_m": ' + _nested(MAX_JSON_DEPTH - 1) + "}"
    r = _profile_raw(api, bridge_id, at.encode())
    assert r.status_code == 422 and r.json()["detail"].startswith("body.elevation_m"), r.text
    doc = {"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {"name": []}}]}
    inner = json.dumps(doc).replace("[]", _nested(MAX_JSON_DEPTH))
    r = _import_raw(api, None, inner.encode())
    assert r.status_code == 422 and r.json()["detail"].startswith(TOO_DEEP), r.text


@pytest.mark.parametrize("levels", [1, MAX_JSON_DEPTH - 1, MAX_JSON_DEPTH])
def test_read_json_reads_up_to_the_limit(levels):
    value = read_json(_nested(levels))
    for _ in range(levels):
        (value,) = value
    assert value == 0
    assert read_json('{"a": {"b": "[[[[[[" }}') == {"a": {"b": "[[[[[["}}  # brackets in strings are text


@pytest.mark.parametrize("text", [_nested(MAX_JSON_DEPTH + 1), "[" * 100_000, '{"a":' * 5000])
def test_read_json_refuses_beyond_the_limit_naming_the_field(text):
    with pytest.raises(Invalid) as caught:
        read_json(text, field="body.file")
    assert caught.value.field == "body.file" and "nested more than" in caught.value.problem
