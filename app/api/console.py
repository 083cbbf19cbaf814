"""The admin console (app/console): static files served by the app itself, so it works with no
internet and with no build step.  It holds no secret: the person signs in with an API key, which
the page keeps in the tab's session storage and sends as X-API-Key, as any client would."""

from __future__ import annotations

from pathlib import Path

from starlette.responses import Response
from starlette.staticfiles import StaticFiles
from starlette.types import Scope

CONSOLE_DIR = Path(__file__).resolve().parent.parent / "console"
# only this server's own scripts and styles, and only this server to talk to: a script injected
# through a bridge's name could not run, nor send a key elsewhere
HEADERS = {
    "Content-Security-Policy": "default-src 'none'; script-src 'self'; style-src 'self'; "
    "img-src 'self' data:; connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-cache",
}


class ConsoleFiles(StaticFiles):
    async def get_response(self, path: str, scope: Scope) -> Response:
        response = await super().get_response(path, scope)
        response.headers.update(HEADERS)
        return response


def console_app() -> ConsoleFiles:
    return ConsoleFiles(directory=CONSOLE_DIR, html=True)
