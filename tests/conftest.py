import os

# Many small matrix products on 2 cores: BLAS threads only thrash (style.md). Before numpy loads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

# The service's settings come from the tests alone, never from the shell that runs them: a
# BFD_DASK_SCHEDULER there would send test work to a remote scheduler, a BFD_DATABASE_URL to a real
# database, and every Settings() and every subprocess (they copy os.environ) would see it.  The
# tests' own knobs (BFD_TEST_*, read below) stay.
for _var in [v for v in os.environ if v.startswith("BFD_") and not v.startswith("BFD_TEST_")]:
    del os.environ[_var]

import pytest  # noqa: E402

from app.physics.beam import Bridge  # noqa: E402
from app.physics.presets import build_vehicle  # noqa: E402


@pytest.fixture(scope="session")
def truck():
    """The paper's Table 1 tractor/semi-trailer."""
    return build_vehicle("harris2007-5axle")


@pytest.fixture(scope="session")
def paper_bridge():
    """The paper's 10 m, 10 Hz, 17125 kg/m, 1.5 % beam with 6 modes."""
    return Bridge()


# ---- databases: every DB test runs on SQLite and on PostgreSQL ----

import secrets  # noqa: E402

PG_URL = os.environ.get("BFD_TEST_POSTGRES_URL", "postgresql+psycopg://postgres@127.0.0.1:5432/test")


def _fresh_postgres_database() -> str:
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    name = f"bfd_test_{secrets.token_hex(5)}"
    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'CREATE DATABASE "{name}"'))
    admin.dispose()
    return make_url(PG_URL).set(database=name).render_as_string(hide_password=False)


def _drop_postgres_database(url: str) -> None:
    from sqlalchemy import create_engine, text
    from sqlalchemy.engine import make_url

    from app.db import get_engine

    get_engine(url).dispose()
    admin = create_engine(PG_URL, isolation_level="AUTOCOMMIT")
    with admin.connect() as connection:
        connection.execute(text(f'DROP DATABASE IF EXISTS "{make_url(url).database}" WITH (FORCE)'))
    admin.dispose()


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def empty_db_url(request, tmp_path):
    """A URL of an empty database (no schema): a fresh SQLite file or a fresh PostgreSQL database."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'bfd.sqlite3'}"
        return
    url = _fresh_postgres_database()
    try:
        yield url
    finally:
        _drop_postgres_database(url)


@pytest.fixture
def db_url(empty_db_url):
    """A migrated database with the presets seeded."""
    from app.catalog import ensure_presets
    from app.db import session_scope
    from app.migrate import upgrade

    upgrade(empty_db_url)
    with session_scope(empty_db_url) as session:
        ensure_presets(session=session)
    return empty_db_url


# ---- waiting for state, not for time ----


def wait_until(condition, timeout_s: float = 60.0, what: str = "the condition", interval_s: float = 0.02):
    """Poll ``condition()`` until it is true; fail after ``timeout_s`` (a bound for a machine many
    times slower than ours, not a window the test depends on).  Returns the true value."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            pytest.fail(f"{what} did not happen within {timeout_s:g} s")
        time.sleep(interval_s)


# ---- a live server: `bfd serve` in its own process on loopback, over a small finished set ----

LIVE_ADMIN = "admin-key-for-live-tests-0123"


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def live_grid():
    from app.physics.responses import ResponseGrid

    return ResponseGrid(speed_min_kmh=80.0, speed_max_kmh=82.0, n_speeds=3, n_dampings=3, approach_m=10.0)


def seed_small_set(db_url: str, grid=None) -> str:
    """The paper bridge with a class-B profile and a finished small response set; its id."""
    from distributed import Client, LocalCluster

    from app.catalog import add_profile, create_bridge
    from app.db import session_scope
    from app.inputs import BridgeIn
    from app.physics.profiles import synthesize_profile
    from app.precompute import request_precompute
    from app.settings import Settings
    from workers.runner import run

    with session_scope(db_url) as session:
        bridge = create_bridge(
            session=session,
            data=BridgeIn(name="paper", span_m=10.0, first_frequency_hz=10.0, mass_per_length_kg_m=17125.0),
        )
        add_profile(
            session=session,
            bridge_id=bridge.id,
            profile=synthesize_profile(22.0, roughness="B", seed=5, x0_m=-11.0),
            source="json",
        )
        request_precompute(
            session=session, bridge_id=bridge.id, vehicle_id="harris2007-5axle", grid=grid or live_grid()
        )
        bridge_id = bridge.id
    cluster = LocalCluster(processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None)
    with Client(cluster) as client:
        run(Settings(database_url=db_url, worker_poll_s=0.05), client=client, until_idle=True)
    cluster.close()
    return bridge_id


@pytest.fixture(scope="module")
def dask_client():
    """Dask in this process: the tasks are the functions the worker processes run."""
    from distributed import Client, LocalCluster

    cluster = LocalCluster(processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None)
    with Client(cluster) as c:
        yield c
    cluster.close()


class LiveServer:
    """``bfd serve`` as a subprocess; stderr goes to a file, so it can be read after the fact."""

    def __init__(self, db_url: str, log_path, port: int | None = None, workers: int = 1, **env: str) -> None:
        self.db_url, self.log_path, self.workers = db_url, log_path, workers
        self.port = port or free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "BFD_DATABASE_URL": db_url,
            "BFD_PORT": str(self.port),
            "BFD_ADMIN_API_KEY": LIVE_ADMIN,
            **env,
        }
        self.process = None
        self._log = None

    def start(self, wait: bool = True) -> "LiveServer":
        import subprocess
        import sys

        if self._log is not None:
            self._log.close()  # of a process that was killed without stop()
        self._log = open(self.log_path, "ab")  # kept open for the process's life
        self.process = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--workers", str(self.workers)],
            env=self.env,
            stdout=self._log,
            stderr=self._log,
            # its own process group: a server that will not stop is killed with all its processes
            start_new_session=True,
        )
        if wait:
            try:
                self.wait_healthy()
            except BaseException:  # a server that never came up must not outlive the test
                self.stop(signal_number=9)
                raise
        return self

    def wait_healthy(self, timeout_s: float = 30.0) -> None:
        import time

        import httpx

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process is not None and self.process.poll() is not None:
                pytest.fail(f"server exited with {self.process.returncode}: {self.log()}")
            try:
                if httpx.get(f"{self.base}/healthz", timeout=1).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.05)
        pytest.fail(f"server did not start: {self.log()}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def stop(self, signal_number: int | None = None, timeout_s: float = 20.0) -> None:
        """SIGTERM (or ``signal_number``), then SIGKILL to its whole process group if it has not
        exited within ``timeout_s``: a server that does not stop must not keep holding its port."""
        import signal
        import subprocess

        if self.process is None:
            return
        process, self.process = self.process, None
        try:
            process.send_signal(signal.SIGTERM if signal_number is None else signal_number)
            try:
                process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                pass
        finally:
            try:  # what is left of the group (the server if it hung, any worker it left behind)
                os.killpg(process.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            process.wait(timeout=10)
            self._log.close()


@pytest.fixture
def live(db_url, tmp_path):
    """A running server over a seeded database: (server, bridge_id)."""
    bridge_id = seed_small_set(db_url)
    server = LiveServer(db_url, tmp_path / "server.log", BFD_RATE_LIMIT_PER_S="0").start()
    try:
        yield server, bridge_id
    finally:
        server.stop()


def db_snapshot(url: str) -> str:
    """Every row of every table, as text: equal snapshots mean nothing was stored or changed."""
    from sqlalchemy import MetaData, select

    from app.db import get_engine

    engine = get_engine(url)
    meta = MetaData()
    meta.reflect(engine)
    with engine.connect() as connection:
        return repr(
            {t.name: sorted(map(repr, connection.execute(select(t)).all())) for t in meta.sorted_tables}
        )
