"""File uploads as multipart/form-data: a profile or an inventory sent as the one
file part of a form, its format from the part's Content-Type or its file name, stored exactly as
the raw upload of the same bytes is."""

from __future__ import annotations

from fastapi.testclient import TestClient

from app.api.main import create_app
from app.settings import Settings
from tests.support.servers import LIVE_ADMIN
from tests.test_import import HEADER, ROWS

H = {"X-API-Key": LIVE_ADMIN}
PAPER = {"name": "paper", "span_m": 10.0, "first_frequency_hz": 10.0, "mass_per_length_kg_m": 17125.0}
CSV = "x_m,elevation_m\n" + "".join(f"{-12 + 0.25 * k:.2f},{0.001 * (k % 3):.4f}\n" for k in range(93))


def test_a_profile_uploaded_as_a_form_file_is_the_raw_uploads_profile(api):
    bridge_id = api.post("/v1/bridges", headers=H, json=PAPER).json()["id"]
    put = f"/v1/bridges/{bridge_id}/profile"
    raw = api.put(put, headers={**H, "content-type": "text/csv"}, content=CSV)
    typed = api.put(put, headers=H, files={"file": ("road.txt", CSV.encode(), "text/csv")})
    named = api.put(put, headers=H, files={"file": ("road.CSV", CSV.encode(), "application/octet-stream")})
    assert [r.status_code for r in (raw, typed, named)] == [200, 200, 200], named.text
    a, b, c = raw.json(), typed.json(), named.json()
    assert (a["version"], b["version"], c["version"]) == (1, 2, 3)
    for got in (b, c):
        assert {k: v for k, v in got.items() if k not in ("version", "id", "created_at")} == {
            k: v for k, v in a.items() if k not in ("version", "id", "created_at")
        }
    broken = api.put(put, headers=H, files={"file": ("road.csv", b"x,e\n1,0\n0.5,0\n", "text/csv")})
    assert broken.status_code == 422 and "increasing" in broken.json()["detail"]
    unknown = api.put(put, headers=H, files={"file": ("road.pdf", b"%PDF", "application/octet-stream")})
    assert unknown.status_code == 415
    empty = api.put(put, headers=H, data={"note": "no file"}, files={})
    assert empty.status_code in (415, 422)
    no_file = api.put(
        put,
        headers={**H, "content-type": "multipart/form-data; boundary=xyz"},
        content=b'--xyz\r\nContent-Disposition: form-data; name="note"\r\n\r\nhello\r\n--xyz--\r\n',
    )
    assert no_file.status_code == 422 and no_file.json()["detail"].startswith("body.file")
    parts = "".join(f'--xyz\r\nContent-Disposition: form-data; name="f{k}"\r\n\r\n{k}\r\n' for k in range(9))
    crowded = api.put(
        put,
        headers={**H, "content-type": "multipart/form-data; boundary=xyz"},
        content=(parts + "--xyz--\r\n").encode(),
    )
    assert crowded.status_code == 422 and crowded.json()["detail"].startswith(
        "body: not a usable multipart form"
    )
    assert api.get(f"/v1/bridges/{bridge_id}", headers=H).json()["profile"]["version"] == 3


def test_an_inventory_uploaded_as_a_form_file_is_imported(api):
    text = "\n".join([HEADER, *ROWS]).encode()
    r = api.post(
        "/v1/bridges:import", headers=H, files={"file": ("inventory.csv", text, "application/octet-stream")}
    )
    assert r.status_code == 200, r.text
    assert r.json() == {"created": 3, "updated": 0, "errors": [], "error_count": 0}
    again = api.post("/v1/bridges:import", headers=H, files={"file": ("inventory.csv", text, "text/csv")})
    assert again.json()["updated"] == 3


def test_the_openapi_document_offers_the_form_upload(api):
    doc = api.get("/openapi.json").json()
    for path, method in (("/v1/bridges/{bridge_id}/profile", "put"), ("/v1/bridges:import", "post")):
        form = doc["paths"][path][method]["requestBody"]["content"]["multipart/form-data"]["schema"]
        assert form["properties"]["file"] == {"type": "string", "format": "binary", "description": "the file"}


def test_a_generated_client_uploads_a_csv_profile_and_the_generator_warns_of_nothing(db_url, tmp_path):
    """openapi-python-client (a dev dependency) on /openapi.json: no warning, and the client it
    makes uploads a CSV profile as a form file."""
    import importlib
    import io
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    bin_dir = Path(sys.executable).parent
    generator = bin_dir / "openapi-python-client"
    assert generator.exists(), "install the dev dependencies: make install"
    settings = Settings(database_url=db_url, admin_api_key=LIVE_ADMIN, rate_limit_per_s=0)
    with TestClient(create_app(settings)) as api:
        spec = tmp_path / "openapi.json"
        spec.write_text(json.dumps(api.get("/openapi.json").json()))
        out = subprocess.run(
            [str(generator), "generate", "--path", str(spec), "--output-path", str(tmp_path / "gen")],
            capture_output=True,
            text=True,
            env={**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"},
            timeout=300,
        )
        said = out.stdout + out.stderr
        assert out.returncode == 0, said
        assert "Warning" not in said and "WARNING" not in said, said
        package = next(p.name for p in (tmp_path / "gen").iterdir() if (p / "client.py").exists())
        sys.path.insert(0, str(tmp_path / "gen"))
        try:
            client_module = importlib.import_module(f"{package}.client")
            types = importlib.import_module(f"{package}.types")
            upload = importlib.import_module(
                f"{package}.api.bridges.put_profile_v1_bridges_bridge_id_profile_put"
            )
            body_module = importlib.import_module(
                f"{package}.models.put_profile_v1_bridges_bridge_id_profile_put_files_body"
            )
        finally:
            sys.path.pop(0)
        bridge_id = api.post("/v1/bridges", headers=H, json=PAPER).json()["id"]
        client = client_module.AuthenticatedClient(
            base_url="http://testserver", token=LIVE_ADMIN, prefix="", auth_header_name="X-API-Key"
        )
        client.set_httpx_client(api)  # the generated client's calls go to this app
        api.headers.update(H)  # (the httpx client given carries the key itself)
        body = body_module.PutProfileV1BridgesBridgeIdProfilePutFilesBody(
            file=types.File(payload=io.BytesIO(CSV.encode()), file_name="road.csv", mime_type="text/csv")
        )
        response = upload.sync_detailed(bridge_id, client=client, body=body)
        assert response.status_code == 200, response.content
        assert response.parsed.version == 1 and response.parsed.source == "csv"
        assert api.get(f"/v1/bridges/{bridge_id}", headers=H).json()["profile"]["version"] == 1
