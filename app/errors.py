"""Domain errors raised by the service functions; the API maps each to one HTTP status."""

from __future__ import annotations

from typing import Any


class ServiceError(Exception):
    status = 400

    def __init__(self, message: str, *, headers: dict[str, str] | None = None, **detail: Any) -> None:
        super().__init__(message)
        self.message = message
        self.headers = headers or {}
        self.detail = detail


class NotFound(ServiceError):
    status = 404


class Forbidden(ServiceError):
    status = 403


class Invalid(ServiceError):
    """Input that is well-formed but cannot be used (the message names the field)."""

    status = 422


class UnsupportedMedia(ServiceError):
    status = 415


class NotPrecomputed(ServiceError):
    """No finished precompute covers the request; ``detail['precompute']`` says what to request."""

    status = 409
