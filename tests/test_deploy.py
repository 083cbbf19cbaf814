"""docker-compose.yml and the Dockerfile, without a Docker engine: every service's command exists in
the installed package (a `bfd` subcommand that parses, or a console script of a dependency), every
path the Dockerfile copies exists, and the services of the deployment are there."""

import re
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def _scripts() -> set[str]:
    return {ep.name for ep in entry_points(group="console_scripts")}


def test_compose_has_the_services_of_the_deployment():
    services = COMPOSE["services"]
    assert {"db", "migrate", "api", "scheduler", "dask-worker", "runner"} <= set(services)
    assert services["runner"]["environment"]["BFD_DASK_SCHEDULER"] == "tcp://scheduler:8786"
    assert services["api"]["depends_on"]["migrate"]["condition"] == "service_completed_successfully"
    for name in ("migrate", "api", "runner"):
        env = services[name]["environment"]
        assert (
            env["BFD_DATABASE_URL"].startswith("postgresql+psycopg://")
            and "@db:5432/" in env["BFD_DATABASE_URL"]
        )
        assert env["BFD_ENV"] == "production" and "BFD_ADMIN_API_KEY" in env


@pytest.mark.parametrize("name", sorted(n for n, s in COMPOSE["services"].items() if "command" in s))
def test_every_command_exists(name):
    command = COMPOSE["services"][name]["command"]
    assert command[0] in _scripts(), f"{name}: {command[0]} is not an installed console script"
    if command[0] == "bfd":
        # the subcommand and its options parse (--help exits 0 after parsing everything before it)
        out = subprocess.run(
            [sys.executable, "-m", "app.cli", *command[1:], "--help"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode == 0, out.stderr
    else:
        script = Path(sys.executable).parent / command[0]  # the environment's own, not whatever is on PATH
        out = subprocess.run([str(script), command[1], "--help"], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        for option in (a for a in command[2:] if a.startswith("--")):
            assert option in out.stdout, f"{name}: {command[0]} {command[1]} has no {option}"


def test_dockerfile_copies_what_exists_and_runs_bfd():
    text = (ROOT / "Dockerfile").read_text()
    for line in re.findall(r"^COPY (.+)$", text, re.M):
        for source in line.split()[:-1]:
            assert (ROOT / source).exists(), f"Dockerfile copies {source}, which is not in the repository"
    cmd = re.search(r'^CMD \["(\w+)", "(\w+)"', text, re.M)
    assert cmd is not None and cmd.group(1) == "bfd" and cmd.group(2) == "serve"
    assert "uv==" in text and "--frozen" in text  # the same locked versions as the tests


def test_the_apis_block_cache_is_a_tmpfs_with_room_for_its_bound():
    api = COMPOSE["services"]["api"]
    cache_dir, bound = api["environment"]["BFD_CACHE_DIR"], int(api["environment"]["BFD_CACHE_BYTES"])
    mounts = [v for v in api["volumes"] if isinstance(v, dict) and v["type"] == "tmpfs"]
    assert any(cache_dir.startswith(m["target"] + "/") and m["tmpfs"]["size"] > bound for m in mounts)
