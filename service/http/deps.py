"""FastAPI dependencies: the pipeline, the API key check, and the body reader with its limits."""

from __future__ import annotations

import asyncio
import secrets
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import ClientDisconnect

from service.contract import deadline_at, too_large
from service.errors import ServiceError
from service.pipeline import Pipeline

_api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, description="the configured TERRAIN_API_KEY")
_bearer = HTTPBearer(auto_error=False, description="the configured TERRAIN_API_KEY as a bearer token")


def get_pipeline(request: Request) -> Pipeline:
    pipeline: Pipeline = request.app.state.pipeline
    return pipeline


async def require_api_key(
    request: Request,
    api_key: Annotated[str | None, Security(_api_key_header)] = None,
    bearer: Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)] = None,
) -> None:
    """401 unless the configured key comes as `X-API-Key` or `Authorization: Bearer` (no key configured: open)."""
    expected = get_pipeline(request).settings.api_key
    if expected is None:
        return
    given = api_key if api_key is not None else (bearer.credentials if bearer is not None else None)
    if given is None or not secrets.compare_digest(given.encode(), expected.encode()):
        raise ServiceError(401, "unauthorized", "missing or wrong API key (send X-API-Key or Authorization: Bearer)")


PipelineDep = Annotated[Pipeline, Depends(get_pipeline)]
ApiKey = [Depends(require_api_key)]


def check_octet_stream(request: Request) -> None:
    """415 unless the body is `application/octet-stream` (parameters allowed)."""
    ctype = request.headers.get("content-type", "")
    if ctype.split(";")[0].strip().lower() != "application/octet-stream":
        raise ServiceError(
            415, "unsupported_media_type",
            f"Content-Type must be application/octet-stream (float32 LE rows), got {ctype or 'none'!r}",
        )
    check_identity_encoding(request)


def check_identity_encoding(request: Request) -> None:
    enc = request.headers.get("content-encoding", "identity").strip().lower()
    if enc not in ("", "identity"):
        raise ServiceError(415, "unsupported_media_type", f"Content-Encoding {enc!r} is not supported; send identity")


async def read_body(request: Request, max_bytes: int, limit_text: str, timeout_s: float = 30.0) -> bytearray:
    """The request body, refusing with 413 before reading past `max_bytes`.

    Content-Length is checked first (nothing is read); a chunked body is counted while it streams.
    `limit_text` explains the limit in the error, e.g. "400000 points of 16 bytes".
    """
    declared = request.headers.get("content-length")
    n_declared = None
    if declared is not None:
        try:
            n_declared = int(declared)
        except ValueError:
            raise ServiceError(400, "bad_request", f"Content-Length must be an integer, got {declared!r}") from None
        if n_declared > max_bytes:
            raise too_large(n_declared, max_bytes, limit_text)
    if n_declared is not None and n_declared >= 0:  # one allocation, one copy per chunk (a scan is MBs)
        return await _read_exact(request, n_declared, timeout_s)
    buf = bytearray()
    with _body_read_errors(lambda: len(buf), timeout_s):
        async with asyncio.timeout(timeout_s):  # a slow client must not hold its admission slot forever
            async for chunk in request.stream():
                buf += chunk
                if len(buf) > max_bytes:
                    raise ServiceError(
                        413, "too_large",
                        f"body exceeds the maximum of {max_bytes} bytes ({limit_text}); stopped reading",
                    )
    return buf


@contextmanager
def _body_read_errors(n_received: Callable[[], int], timeout_s: float) -> Iterator[None]:
    """A client that disconnects (400) or is too slow (408) while its body streams in, as ServiceErrors
    that say how many bytes had arrived."""
    try:
        yield
    except ClientDisconnect:
        raise ServiceError(
            400, "client_disconnected", f"the client went away after {n_received()} body bytes"
        ) from None
    except TimeoutError:
        raise ServiceError(
            408,
            "request_timeout",
            f"received {n_received()} body bytes in {timeout_s} s (TERRAIN_BODY_TIMEOUT_S); gave up",
        ) from None


async def _read_exact(request: Request, n_bytes: int, timeout_s: float) -> bytearray:
    """Read a body of known length into a preallocated buffer (the server enforces the Content-Length)."""
    buf = bytearray(n_bytes)
    view = memoryview(buf)
    pos = 0
    try:
        with _body_read_errors(lambda: pos, timeout_s):
            async with asyncio.timeout(timeout_s):
                async for chunk in request.stream():
                    end = pos + len(chunk)
                    if end > n_bytes:
                        raise ServiceError(400, "bad_request", f"body is longer than its Content-Length {n_bytes}")
                    view[pos:end] = chunk
                    pos = end
    finally:
        view.release()
    if pos != n_bytes:
        raise ServiceError(400, "bad_request", f"body is {pos} bytes, its Content-Length says {n_bytes}")
    return buf


def parse_deadline(deadline_ms: float | None, header_ms: str | None, now: float) -> float | None:
    """Relative budget in ms (query or X-Deadline-Ms header) -> absolute time.monotonic() seconds."""
    value = deadline_ms
    if value is None and header_ms is not None:
        try:
            value = float(header_ms)
        except ValueError:
            detail = f"X-Deadline-Ms must be a number of ms, got {header_ms!r}"
            raise ServiceError(422, "bad_parameter", detail) from None
    return deadline_at(value, now)
