"""The one error type every layer raises and every transport translates (HTTP JSON, Zenoh reply_err).

The wire form is the same everywhere: `{"code": "<snake_case>", "detail": "<message>"}` with an HTTP
status (Zenoh puts the status into the JSON as well). Codes are listed in docs/contracts.md.
"""

from __future__ import annotations

from typing import Any


class ServiceError(Exception):
    """A request that cannot be answered with a result.

    status: HTTP status code (400, 401, 404, 413, 415, 422, 503, 504, ...)
    code: stable snake_case code (bad_length, too_large, unknown_model, queue_full, ...)
    detail: human message naming what was expected and what was got
    retry_after_s: for 503, how long the client should wait (HTTP `Retry-After`)
    """

    def __init__(self, status: int, code: str, detail: str, retry_after_s: float | None = None) -> None:
        super().__init__(f"{status} {code}: {detail}")
        self.status = int(status)
        self.code = code
        self.detail = detail
        self.retry_after_s = retry_after_s

    def to_dict(self) -> dict[str, Any]:
        """The HTTP error body; the Zenoh transport adds `status`."""
        return {"code": self.code, "detail": self.detail}

    def __repr__(self) -> str:
        return f"ServiceError({self.status}, {self.code!r}, {self.detail!r})"


def bad_parameter(name: str, expected: str, got: object) -> ServiceError:
    return ServiceError(422, "bad_parameter", f"parameter {name!r} must be {expected}, got {got!r}")
