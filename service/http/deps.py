"""FastAPI dependencies: the pipeline, the API key check, the media-type and deadline checks (bodies: body.py)."""

from __future__ import annotations

import secrets
from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer

from service.contract import deadline_at
from service.errors import ServiceError
from service.pipeline import Pipeline

_api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, description="the configured TERRAIN_API_KEY")
_bearer = HTTPBearer(auto_error=False, description="the configured TERRAIN_API_KEY as a bearer token")


def pipeline_of(request: Request) -> Pipeline:
    pipeline: Pipeline = request.app.state.pipeline
    return pipeline


async def get_pipeline(request: Request) -> Pipeline:
    # async on purpose: FastAPI runs a plain `def` dependency in its thread pool, a thread hop per request
    return pipeline_of(request)


async def require_api_key(
    request: Request,
    api_key: Annotated[str | None, Security(_api_key_header)] = None,
    bearer: Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)] = None,
) -> None:
    """401 unless the configured key comes as `X-API-Key` or `Authorization: Bearer` (no key configured: open)."""
    expected = pipeline_of(request).settings.api_key
    given = api_key if api_key is not None else (bearer.credentials if bearer is not None else None)
    if not key_matches(expected, given):
        raise ServiceError(401, "unauthorized", "missing or wrong API key (send X-API-Key or Authorization: Bearer)")


def key_matches(expected: str | None, given: str | None) -> bool:
    """True when no key is configured, or `given` is it (compared in constant time)."""
    if expected is None:
        return True
    return given is not None and secrets.compare_digest(given.encode(), expected.encode())


PipelineDep = Annotated[Pipeline, Depends(get_pipeline)]
ApiKeyHeader = Annotated[str | None, Security(_api_key_header)]  # for routes that also take the key elsewhere
BearerToken = Annotated[HTTPAuthorizationCredentials | None, Security(_bearer)]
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
