"""Domain errors raised by the service functions.  Each type means one outcome; the API maps the
types to HTTP statuses in one table (`app.api.errors.STATUS`)."""

from __future__ import annotations

from typing import Any


class ServiceError(Exception):
    def __init__(self, message: str, *, headers: dict[str, str] | None = None, **detail: Any) -> None:
        super().__init__(message)
        self.message = message
        self.headers = headers or {}
        self.detail = detail

    def __reduce__(self) -> tuple[Any, ...]:
        # pickled whole (an upload is parsed in another process): the default would call
        # ``type(self)(*self.args)``, which loses headers and detail and breaks Invalid's signature
        return (_restore, (type(self), self.args, self.__dict__))


def _restore(cls: type[ServiceError], args: tuple[Any, ...], state: dict[str, Any]) -> ServiceError:
    error = cls.__new__(cls)
    Exception.__init__(error, *args)
    error.__dict__.update(state)
    return error


class NotFound(ServiceError):
    pass


class Forbidden(ServiceError):
    pass


class Invalid(ServiceError):
    """Input that is well-formed but cannot be used.  ``field`` names it as the client sent it
    (``body``, ``profile``, ``speed_kmh``, ``body.span_m``, a query parameter); the message is
    ``"<field>: <problem>"``."""

    def __init__(self, field: str, problem: str, **detail: Any) -> None:
        super().__init__(f"{field}: {problem}", **detail)
        self.field = field
        self.problem = problem


class UnsupportedMedia(ServiceError):
    pass


class Conflict(ServiceError):
    """The request would duplicate what must be unique (a bridge's external_id)."""


class Finished(ServiceError):
    """The request would change what has finished (cancel a job that is done or failed)."""


class TooManyQueued(ServiceError):
    """A precompute request would queue more jobs than its key may have waiting."""


class JobQueueFull(ServiceError):
    """A precompute request would queue more jobs than all keys together may have waiting."""


class NotPrecomputed(ServiceError):
    """No finished precompute covers the request; ``detail['precompute']`` says what to request."""


class InputError(Exception):
    """Bad input to a command: printed as one line on stderr, exit status 2."""
