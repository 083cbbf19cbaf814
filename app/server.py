"""Running the API under uvicorn: one place for its flags, used by `bfd serve` and `bfd up`."""

from __future__ import annotations

from app.settings import Settings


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
