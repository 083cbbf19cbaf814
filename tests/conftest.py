"""The tests' fixtures, built on tests/support (which the tests and the benchmarks import)."""

import os

from app.blas import one_blas_thread
from tests.support.environment import drop_service_settings

one_blas_thread()  # before numpy loads
# the settings come from the tests alone; their own knobs (BFD_TEST_*, read in
# tests/support/databases.py) stay
drop_service_settings()
# the pool processes of the tests' servers at the tests' own priority: with the suite's workers
# running at once, a process ten steps lower waits behind all of them (an outline test took 50 s
# instead of 2 under four workers); tests/test_pool.py checks the production default, 10
os.environ["BFD_POOL_NICENESS"] = "0"

import pytest  # noqa: E402

from app.physics.beam import Bridge  # noqa: E402
from app.physics.presets import build_vehicle  # noqa: E402
from tests.support.databases import drop_postgres_database, fresh_postgres_database, migrated  # noqa: E402
from tests.support.seeding import in_process_dask, seed_small_set  # noqa: E402
from tests.support.servers import LIVE_ADMIN, LiveServer  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def session_block_cache_dir(tmp_path_factory):
    """Block files of servers that module fixtures start (before any test's own directory is
    set) under the session's temporary directory, not the default one per database."""
    os.environ["BFD_CACHE_DIR"] = str(tmp_path_factory.mktemp("block-cache"))
    yield
    os.environ.pop("BFD_CACHE_DIR", None)


@pytest.fixture(autouse=True)
def block_cache_dir(tmp_path, monkeypatch):
    """Each test's block files in its own directory (its apps and servers share it, as the
    processes of one host do), not in the default one per database under /tmp, which would
    outlive the test's database."""
    monkeypatch.setenv("BFD_CACHE_DIR", str(tmp_path / "block-cache"))


@pytest.fixture(scope="session")
def truck():
    """The paper's Table 1 tractor/semi-trailer."""
    return build_vehicle("harris2007-5axle")


@pytest.fixture(scope="session")
def paper_bridge():
    """The paper's 10 m, 10 Hz, 17125 kg/m, 1.5 % beam with 6 modes."""
    return Bridge()


# ---- databases: every DB test runs on SQLite and on PostgreSQL ----


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def empty_db_url(request, tmp_path):
    """A URL of an empty database (no schema): a fresh SQLite file or a fresh PostgreSQL database."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path / 'bfd.sqlite3'}"
        return
    url = fresh_postgres_database()
    try:
        yield url
    finally:
        drop_postgres_database(url)


@pytest.fixture
def db_url(empty_db_url):
    """A migrated database with the presets seeded."""
    return migrated(empty_db_url)


@pytest.fixture(scope="module")
def dask_client():
    """Dask in this process: the tasks are the functions the worker processes run."""
    with in_process_dask() as client:
        yield client


# ---- a live server: `bfd serve` in its own process on loopback, over a small finished set ----


@pytest.fixture
def live(db_url, tmp_path):
    """A running server over a seeded database: (server, bridge_id)."""
    bridge_id = seed_small_set(db_url)
    server = LiveServer(db_url, tmp_path / "server.log", BFD_RATE_LIMIT_PER_S="0").start()
    try:
        yield server, bridge_id
    finally:
        server.stop()


@pytest.fixture
def api(db_url):
    """The app over the migrated database in this process, with the tests' admin key and no rate
    limit (modules that need other settings define their own ``api``)."""
    from fastapi.testclient import TestClient

    from app.api.main import create_app
    from app.settings import Settings

    with TestClient(
        create_app(Settings(database_url=db_url, admin_api_key=LIVE_ADMIN, rate_limit_per_s=0))
    ) as client:
        yield client


def pytest_configure(config):
    """With several test processes, the query's compiled loops are compiled here, once, before
    they start (make test does it beside the lint): in a fresh clone every test process and server
    compiled them at once until one had written numba's cache (47 s of CPU each)."""
    if getattr(config.option, "numprocesses", None) and not hasattr(config, "workerinput"):
        from app.physics.dae import warm_up

        warm_up()
