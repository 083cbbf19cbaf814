"""No secret in git: no tracked file holds anything shaped like a BFD key, the
key published in commit ac22b3a is refused everywhere, and `bfd up` makes its key file 0600 and
refuses one that git tracks, that others can read or that holds a burned key."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.api.main import create_app
from app.keyhash import BURNED_KEY_SHA256, hash_key
from app.local import KeyFileError, admin_key
from app.service.keys import authenticate, new_key
from app.settings import Settings

ROOT = Path(__file__).resolve().parent.parent
ADMIN = "admin-key-for-secret-tests-0123"
# generated shapes: "bfd_admin_" + token_urlsafe(24) (32 characters), "bfd_" + token_urlsafe(32)
# (43); a looser bound on the admin shape, so a differently sized admin key is caught too
KEY_SHAPES = re.compile(
    r"bfd_admin_[A-Za-z0-9_-]{20,}|(?<![A-Za-z0-9_-])bfd_[A-Za-z0-9_-]{43}(?![A-Za-z0-9_-])"
)


def _git(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=30)


def test_no_tracked_file_holds_a_key():
    files = _git("ls-files", "-z").stdout.split("\0")
    assert "pyproject.toml" in files, "not run from a git checkout"
    found = []
    for name in filter(None, files):
        path = ROOT / name
        if not path.is_file():  # deleted in the work tree
            continue
        text = path.read_bytes().decode("utf-8", errors="replace")
        found += [(name, m.group()[:14] + "...") for m in KEY_SHAPES.finditer(text)]
    assert found == []
    # the shapes do match what the code generates, so the scan above is not vacuous
    assert KEY_SHAPES.fullmatch(new_key()) is not None
    assert KEY_SHAPES.search(f"key: {'bfd_admin_'}{'x' * 32}\n") is not None


def test_the_key_folder_is_ignored_by_git():
    assert _git("check-ignore", "-q", ".bfd/admin-key").returncode == 0
    assert _git("ls-files", ".bfd").stdout == ""


@pytest.fixture(scope="module")
def burned_key() -> str:
    """The published key itself, read from the git history that published it."""
    out = _git("show", "ac22b3a:.bfd/admin-key")
    if out.returncode != 0:  # a shallow clone: the mechanism test below still runs
        pytest.skip("commit ac22b3a is not in this clone's history")
    return out.stdout.strip()


def test_the_published_key_is_on_the_burned_list(burned_key):
    assert hash_key(burned_key) in BURNED_KEY_SHA256


def test_the_burned_key_is_refused_everywhere(burned_key, db_url, tmp_path):
    # as the configured admin key: settings, and so every command, refuse it
    with pytest.raises(ValueError, match="burned"):
        Settings(database_url=db_url, admin_api_key=burned_key)
    for command in (["serve"], ["worker"], ["up"], ["db", "upgrade"]):
        env = {k: v for k, v in os.environ.items() if not k.startswith("BFD_")}
        env.update(BFD_ADMIN_API_KEY=burned_key, BFD_DATABASE_URL=f"sqlite:///{tmp_path / 'x.sqlite3'}")
        out = subprocess.run(
            [sys.executable, "-m", "app.cli", *command],
            env=env,
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert out.returncode == 2, (command, out.stderr)
        assert out.stderr.count("\n") == 1 and "burned" in out.stderr, out.stderr
        assert burned_key not in out.stderr + out.stdout
    assert not (tmp_path / "x.sqlite3").exists()
    # even configured past the settings' check, the key gives no role
    assert authenticate(session=None, key=burned_key, admin_key=burned_key) is None  # type: ignore[arg-type]
    # as a request's key: 401 on every operation of the OpenAPI document
    with TestClient(create_app(Settings(database_url=db_url, admin_api_key=ADMIN))) as api:
        operations = api.get("/openapi.json").json()["paths"]
        assert len(operations) > 5
        for path, methods in operations.items():
            if path == "/healthz":  # the one endpoint without a key
                continue
            url = re.sub(r"\{[a-z_]+\}", "x", path)
            for method in methods:
                r = api.request(method, url, headers={"X-API-Key": burned_key}, json={})
                assert r.status_code == 401, (method, path, r.status_code)
    # as `bfd up`'s key file
    key_file = tmp_path / ".bfd" / "admin-key"
    key_file.parent.mkdir()
    key_file.write_text(burned_key + "\n")
    key_file.chmod(0o600)
    with pytest.raises(KeyFileError, match="burned"):
        admin_key(key_file)


def test_bfd_up_generates_a_private_key_per_checkout(tmp_path, monkeypatch):
    monkeypatch.delenv("BFD_ADMIN_API_KEY", raising=False)
    old = os.umask(0)  # the most permissive umask: the mode must not come from it
    try:
        first = admin_key(tmp_path / "a" / ".bfd" / "admin-key")
    finally:
        os.umask(old)
    path = tmp_path / "a" / ".bfd" / "admin-key"
    assert path.stat().st_mode & 0o777 == 0o600
    assert path.parent.stat().st_mode & 0o077 == 0
    assert first.startswith("bfd_admin_") and len(first) >= 32
    assert admin_key(path) == first  # kept
    assert admin_key(tmp_path / "b" / ".bfd" / "admin-key") != first  # one per checkout


def test_bfd_up_refuses_a_key_file_others_can_read_or_git_tracks(tmp_path, monkeypatch):
    monkeypatch.delenv("BFD_ADMIN_API_KEY", raising=False)
    path = tmp_path / ".bfd" / "admin-key"
    admin_key(path)
    path.chmod(0o644)
    with pytest.raises(KeyFileError, match="read by others"):
        admin_key(path)
    path.chmod(0o600)
    assert _git("init", "-q", cwd=tmp_path).returncode == 0
    assert _git("add", "-f", ".bfd/admin-key", cwd=tmp_path).returncode == 0
    with pytest.raises(KeyFileError, match="tracked by git"):
        admin_key(path)
    # and through the command: one line, exit 2, nothing migrated
    env = {k: v for k, v in os.environ.items() if not k.startswith("BFD_")}
    env["BFD_DATABASE_URL"] = f"sqlite:///{tmp_path / 'bfd.sqlite3'}"
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", "up"],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "tracked by git" in out.stderr
    assert not (tmp_path / "bfd.sqlite3").exists()
