"""The package as users install it (`pip install .`, not editable): the console script, the
migrations and the admin console's files work from another directory, from site-packages rather
than this checkout."""

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from app.store.migrate import head_revision

ROOT = Path(__file__).resolve().parents[1]
UV = ROOT / ".tools" / "bin" / "uv"


@pytest.mark.slow
@pytest.mark.skipif(not UV.exists(), reason="needs the pinned uv that `make` bootstraps into .tools")
def test_installed_package_migrates_from_anywhere(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([str(UV), "venv", "-q", "-p", sys.executable, str(venv)], check=True, timeout=300)
    # the dependencies come from this environment (a .pth file); the project itself is installed
    site = next((venv / "lib").glob("python*/site-packages"))
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = {**os.environ, "VIRTUAL_ENV": str(venv)}
    subprocess.run(
        [str(UV), "pip", "install", "-q", "--no-deps", str(ROOT)],
        check=True,
        env=env,
        cwd=tmp_path,
        timeout=600,
    )
    work = tmp_path / "elsewhere"
    work.mkdir()
    url = f"sqlite:///{work / 'x.sqlite3'}"
    run_env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | {"BFD_DATABASE_URL": url}
    out = subprocess.run(
        [str(venv / "bin" / "bfd"), "db", "upgrade"],
        cwd=work,
        env=run_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert f"revision {head_revision()}" in out.stdout
    where = subprocess.run(
        [
            str(venv / "bin" / "python"),
            "-c",
            "import app, migrations; print(app.__file__); print(migrations.__file__)",
        ],
        cwd=work,
        env=run_env,
        capture_output=True,
        text=True,
        timeout=120,
    ).stdout.split()
    assert all(str(site) in path for path in where), where  # not this checkout
    # the console's static files come with the package: the installed app serves them
    served = subprocess.run(
        [
            str(venv / "bin" / "python"),
            "-c",
            "from fastapi.testclient import TestClient; from app.api.main import create_app; "
            f"from app.settings import Settings; c = TestClient(create_app(Settings(database_url={url!r}))); "
            "print(*(c.get('/console/' + f).status_code for f in ('', 'console.js', 'plot.js')))",
        ],
        cwd=work,
        env=run_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert served.stdout.split() == ["200", "200", "200"], served.stderr
    shutil.rmtree(venv, ignore_errors=True)
