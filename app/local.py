"""`bfd seed` and `bfd up`: the README's `make run` on one machine.

`bfd seed` puts the paper's 10 m bridge with a synthetic ISO class-B profile into the database and
queues its precompute with the paper's truck (idempotent).  `bfd up` makes sure there is an admin
key (BFD_ADMIN_API_KEY, or one generated into .bfd/admin-key), migrates, seeds (and, from a
checkout, imports the example inventory), starts a worker process and then the API, and prints the
key and a `curl` that works once the job is done.
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.formats.bridge_files import parse_bridges
from app.formats.inputs import BridgeIn
from app.keyhash import is_burned
from app.physics.responses import ResponseGrid
from app.physics.synthesis import synthesize_profile
from app.server import checked_settings, db_upgrade, run_api
from app.service.catalog import add_profile, create_bridge
from app.service.imports import import_bridges
from app.service.precompute import request_precompute
from app.settings import Settings
from app.store.db import session_for
from app.store.tables import BridgeRow

SEED_NAME = "paper 10 m beam (Harris, OBrien & Gonzalez)"
SEED_BRIDGE = BridgeIn.model_validate(
    dict(
        name=SEED_NAME,
        span_m=10.0,
        first_frequency_hz=10.0,
        mass_per_length_kg_m=17125.0,
        damping_ratio=0.015,
        n_modes=6,
    )
)


def seed_bridge(session: Session) -> BridgeRow:
    """The paper's bridge with a class-B profile over its 50 m approach (created the first time
    only)."""
    bridge = session.scalars(select(BridgeRow).where(BridgeRow.name == SEED_NAME)).first()
    if bridge is None:
        bridge = create_bridge(session=session, data=SEED_BRIDGE)
        profile = synthesize_profile(61.0, roughness="B", seed=2026, x0_m=-50.0)
        add_profile(session=session, bridge_id=bridge.id, profile=profile, source="synthetic ISO 8608 B")
    return bridge


# a checkout's made-up inventory (36 bridges of 8-30 m along three roads), for the console and the
# fleet example to find more than one bridge; an installed package has none
EXAMPLE_INVENTORY = Path(__file__).resolve().parent.parent / "examples" / "inventory.csv"


def seed_inventory(session: Session, path: Path = EXAMPLE_INVENTORY) -> int:
    """The example inventory's bridges, imported as `POST /v1/bridges:import` would (the second
    time they are matched by their external_id, not duplicated); none is precomputed.  Returns
    how many it holds, 0 with no file."""
    if not path.is_file():
        return 0
    result = import_bridges(
        session=session, records=parse_bridges("text/csv", path.read_text()), partial=False
    )
    return result.created + result.updated


def seed(settings: Settings) -> tuple[str, str]:
    """The seeded bridge's id and its precompute job's id (created the first time only)."""
    with session_for(settings) as session:
        bridge = seed_bridge(session)
        job = request_precompute(
            session=session, bridge_id=bridge.id, vehicle_id="harris2007-5axle", grid=ResponseGrid()
        )
        return bridge.id, job.id


class KeyFileError(Exception):
    """A key file `bfd up` will not use; the message is one line, for the terminal."""


def _tracked_by_git(path: Path) -> bool:
    try:
        out = subprocess.run(
            ["git", "ls-files", "--error-unmatch", path.name],
            cwd=path.parent,
            capture_output=True,
            timeout=10,
        )
    except (OSError, subprocess.TimeoutExpired):  # no git: nothing can track it
        return False
    return out.returncode == 0


def admin_key(path: Path = Path(".bfd") / "admin-key") -> str:
    """BFD_ADMIN_API_KEY if set, else the key in ``path``, generated there (mode 0600) the first
    time.  A key file that git tracks, that others may read or that holds a burned key is refused:
    each of those means the key is, or may be, known to someone else."""
    key = os.environ.get("BFD_ADMIN_API_KEY")
    if key:
        return key
    if path.exists():
        if _tracked_by_git(path):
            raise KeyFileError(f"{path} is tracked by git, so the key is public: git rm it and run again")
        if path.stat().st_mode & 0o077:
            raise KeyFileError(f"{path} can be read by others: chmod 600 it, or delete it for a new key")
        key = path.read_text().strip()
        if is_burned(key):
            raise KeyFileError(f"{path} holds a published (burned) key: delete it for a new key")
        return key
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    key = "bfd_admin_" + secrets.token_urlsafe(24)
    # created with mode 0600 (O_EXCL: never through a planted file or symlink), not chmod-ed after
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key + "\n")
    return key


def _stop_with_parent() -> None:
    """In the worker child, before it runs: SIGTERM when `bfd up` dies, however it dies.  uvicorn
    ends a SIGTERMed `bfd up` by raising the signal again after its shutdown, which kills the
    process before any `finally` could stop the worker (seen: the worker went on alone)."""
    import ctypes

    pr_set_pdeathsig = 1
    ctypes.CDLL(None).prctl(pr_set_pdeathsig, signal.SIGTERM)


def up() -> None:
    """Migrate, seed, start a worker, print how to call the API, then serve it (Ctrl-C stops both)."""
    key = admin_key()
    os.environ["BFD_ADMIN_API_KEY"] = key
    settings = checked_settings()  # a short key in the file: one line naming the variable
    db_upgrade()
    bridge_id, job_id = seed(settings)
    with session_for(settings) as session:
        examples = seed_inventory(session)
    worker = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "worker"],
        env=os.environ.copy(),
        preexec_fn=_stop_with_parent if sys.platform == "linux" else None,
    )
    base = f"http://{settings.host}:{settings.port}"
    inventory = (
        f"\nThe {examples} bridges of examples/inventory.csv are there too, with no response set "
        "(precompute them\nfrom the console or with POST /v1/campaigns)."
        if examples
        else ""
    )
    print(
        f"""
BFD is starting on {base} (docs: {base}/docs, console in a browser: {base}/console/).
A worker is computing the paper bridge's response set (about a minute on 2 cores).{inventory}

  admin key:  {key}   (saved in .bfd/admin-key)
  job:        curl -s -H 'X-API-Key: {key}' {base}/v1/jobs/{job_id}
  optimal damping, once the job is done:
    curl -s -X POST {base}/v1/bridges/{bridge_id}/optimal-damping \\
         -H 'X-API-Key: {key}' -H 'Content-Type: application/json' \\
         -d '{{"vehicle_id": "harris2007-5axle", "speed_kmh": 83.4}}'
""",
        flush=True,
    )
    try:
        run_api(settings, workers=1)  # the same server and flags as `bfd serve`
    finally:
        worker.terminate()
        worker.wait(timeout=30)
