"""The exceptions the client raises, one class per way a call can fail.

Hierarchy::

    TerrainError                    any failure of this library
    ├── InvalidInput (ValueError)   the caller's points/options are wrong; nothing was sent
    ├── TransportError              no usable answer: connection refused, reset, no Zenoh queryable
    │   └── TimeoutError            no answer within the client's timeout (also a builtins.TimeoutError)
    └── ServerError                 the server answered with an error: .status, .code, .detail
        ├── BadRequest              400 bad_length (body is not whole float32 rows)
        ├── Unauthorized            401 unauthorized (missing or wrong API key)
        ├── NotFound                404 unknown_model / unknown_version
        ├── PayloadTooLarge         413 too_large
        ├── UnsupportedMediaType    415 unsupported_media_type
        ├── Unprocessable           422 too_few_points / needs_intensity / bad_parameter
        ├── Overloaded              503 queue_full (.retry_after_s from Retry-After)
        └── DeadlineExceeded        504 deadline_exceeded

Catch `ServerError` to handle every answer the server refused, `TransportError` for network trouble,
`TerrainError` for both. The server's own words are kept in `.detail` and `.code` so a log line says
what was expected and what was sent, without the caller re-reading the wire.
"""

from __future__ import annotations

import builtins

__all__ = [
    "BadRequest",
    "DeadlineExceeded",
    "InvalidInput",
    "NotFound",
    "Overloaded",
    "PayloadTooLarge",
    "ServerError",
    "TerrainError",
    "TimeoutError",
    "TransportError",
    "Unauthorized",
    "UnsupportedMediaType",
    "Unprocessable",
    "error_for_status",
]


class TerrainError(Exception):
    """Base class of every error raised by `terrain_client`."""


class InvalidInput(TerrainError, ValueError):
    """The points or options given to the client are not valid; no request was sent."""


class TransportError(TerrainError):
    """The request could not be delivered or no answer came back (network, Zenoh routing)."""

    def __init__(self, message: str, *, transport: str = "http") -> None:
        super().__init__(message)
        self.transport = transport


class TimeoutError(TransportError, builtins.TimeoutError):  # noqa: A001 - the name users expect
    """No answer within the client-side timeout (`timeout_s`)."""


class ServerError(TerrainError):
    """The server answered with an error status; `.status`, `.code` and `.detail` are the server's."""

    status_default: int = 500

    def __init__(
        self,
        detail: str,
        *,
        status: int | None = None,
        code: str = "server_error",
        transport: str = "http",
        retry_after_s: float | None = None,
    ) -> None:
        self.status = self.status_default if status is None else status
        self.code = code
        self.detail = detail
        self.transport = transport
        self.retry_after_s = retry_after_s
        super().__init__(f"{self.status} {code}: {detail}")


class BadRequest(ServerError):
    """400: the body is not a whole number of float32 rows (code `bad_length`)."""

    status_default = 400


class Unauthorized(ServerError):
    """401: the server wants an API key (`api_key=`) and got none or a wrong one."""

    status_default = 401


class NotFound(ServerError):
    """404: no such model (`unknown_model`) or version (`unknown_version`)."""

    status_default = 404


class PayloadTooLarge(ServerError):
    """413: the scan is larger than the server accepts (`too_large`)."""

    status_default = 413


class UnsupportedMediaType(ServerError):
    """415: the request's Content-Type is not application/octet-stream."""

    status_default = 415


class Unprocessable(ServerError):
    """422: well-formed but unusable: too few finite points, or a bad query parameter."""

    status_default = 422


class Overloaded(ServerError):
    """503: the server's queue is full; `.retry_after_s` says when to try again."""

    status_default = 503


class DeadlineExceeded(ServerError):
    """504: the server could not answer within the request's `deadline_ms`."""

    status_default = 504


_BY_STATUS: dict[int, type[ServerError]] = {
    400: BadRequest,
    401: Unauthorized,
    403: Unauthorized,
    404: NotFound,
    413: PayloadTooLarge,
    415: UnsupportedMediaType,
    422: Unprocessable,
    503: Overloaded,
    504: DeadlineExceeded,
}


def error_for_status(
    status: int,
    *,
    code: str | None,
    detail: str,
    transport: str,
    retry_after_s: float | None = None,
) -> ServerError:
    """Build the `ServerError` subclass that matches an HTTP status (unknown statuses -> ServerError)."""
    cls = _BY_STATUS.get(status, ServerError)
    return cls(
        detail,
        status=status,
        code=code or f"http_{status}",
        transport=transport,
        retry_after_s=retry_after_s,
    )
