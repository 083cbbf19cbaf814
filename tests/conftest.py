import os

# Many small matrix products on 2 cores: BLAS threads only thrash (style.md). Before numpy loads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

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
