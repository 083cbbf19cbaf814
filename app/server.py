"""Starting the service: its settings (or a one-line error naming the variable), the database
brought to the newest schema, and the API under uvicorn with its flags; used by `bfd serve`,
`bfd db upgrade`, `bfd worker` and `bfd up` alike."""

from __future__ import annotations

from pydantic import ValidationError

from app.errors import InputError
from app.settings import Settings


def checked_settings() -> Settings:
    """The service settings, or InputError naming the variable."""
    try:
        return Settings()
    except ValidationError as exc:
        err = exc.errors()[0]
        message = str(err["msg"]).removeprefix("Value error, ")
        if not err["loc"]:  # a rule across variables: its message names them
            raise InputError(message) from None
        raise InputError(f"BFD_{str(err['loc'][0]).upper()}: {message}") from None


def db_upgrade() -> None:
    """``bfd db upgrade``: Alembic upgrade to head, then the presets as vehicles."""
    from sqlalchemy.exc import OperationalError

    from app.service.catalog import ensure_presets
    from app.store.db import session_for
    from app.store.migrate import current_revision, upgrade

    s = checked_settings()
    try:
        upgrade(s.database_url)
        with session_for(s) as session:
            ensure_presets(session=session)
    except OperationalError as exc:
        raise InputError(f"BFD_DATABASE_URL: cannot reach the database: {exc.orig}") from None
    print(f"database at revision {current_revision(s.database_url)}")


def run_api(settings: Settings, workers: int) -> None:
    import uvicorn

    # no access log: it costs more per request than the database lookups (errors are still
    # logged); no proxy-header rewriting here (BFD_TRUSTED_PROXIES does it in the app, for the
    # proxies listed only) and no Server header
    uvicorn.run(
        "app.api.main:create_supervised_app" if workers > 1 else "app.api.main:create_app",
        factory=True,
        host=settings.host,
        port=settings.port,
        workers=workers,
        http="app.api.protocol:GuardedHttpToolsProtocol",
        access_log=False,
        proxy_headers=False,
        server_header=False,
    )
