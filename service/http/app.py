"""Build the FastAPI app over a pipeline: routers, error translation, /metrics (the runtime runs it)."""

from __future__ import annotations

import logging
import re
import time

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from fastapi_offline import FastAPIOffline
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Receive, Scope, Send

from service.errors import ServiceError
from service.http import routes_native, routes_ui, routes_v2
from service.http.body import BODY_REQUESTED, UploadGate, UploadPolicy
from service.http.door import error_headers
from service.metrics import CONTENT_TYPE
from service.operator_view import OperatorView
from service.pipeline import Pipeline

log = logging.getLogger("service.http")
_HTTP_CODES = {404: "not_found", 405: "method_not_allowed"}
_VERSION_TEXT = re.compile(r"[0-9]{1,9}")  # a version in a path, as the store names its folders
DESCRIPTION = """Terrain extension as a service: POST a lidar scan, get the road it cannot see yet.

Native binary API under `/v1` (float32 LE rows in and out), Open Inference Protocol v2 under `/v2`
(works with `tritonclient.http`), Prometheus metrics at `/metrics`. Errors are JSON
`{"code": ..., "detail": ...}` (v2 adds `error`). With `TERRAIN_API_KEY` set, every endpoint except
`/v2/health/*`, `/metrics`, these docs and the operator pages' files (`/ui`) needs `X-API-Key` or
`Authorization: Bearer` (the pages' event stream `/ui/events` also takes it as `?key=`).
"""


class StartTimeMiddleware:
    """Stamps each HTTP request's arrival (monotonic seconds), for the latency of early errors."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            scope["terrain_t0"] = time.monotonic()
        await self.app(scope, receive, send)


def _transport(request: Request) -> str:
    return "v2" if request.url.path.startswith("/v2") else "http"


def error_response(request: Request, err: ServiceError) -> JSONResponse:
    """The one place where HTTP (native and v2) answers, and records, a request that failed."""
    pipeline: Pipeline = request.app.state.pipeline
    t0 = request.scope.get("terrain_t0", time.monotonic())
    version = str(request.path_params.get("version", ""))
    number = int(version) if _VERSION_TEXT.fullmatch(version) else None  # not int("²") or 5,000 digits
    xyz_only = request.query_params.get("fields") == "xyz"  # the version an x, y, z scan goes to (ModelStore.get)
    model, version = pipeline.store.metric_labels(request.path_params.get("name"), number, xyz_only=xyz_only)
    pipeline.metrics.observe_error(_transport(request), err, time.monotonic() - t0, model, version)
    body: dict[str, object] = err.to_dict()
    if _transport(request) == "v2":
        body["error"] = err.detail  # the v2 protocol's error field (tritonclient reads it)
    headers = error_headers(err)
    if request.headers.get("expect", "").lower() == "100-continue" and not request.scope.get(BODY_REQUESTED):
        headers["Connection"] = "close"  # the client never sent its body: it must not be read as the next request
    return JSONResponse(body, status_code=err.status, headers=headers)


def create_app(pipeline: Pipeline, view: OperatorView | None = None) -> FastAPI:
    """The HTTP transport of `pipeline` and the operator pages over `view` (the runtime's hub; a fresh one
    when not given); starting and stopping the pipeline is the runtime's job."""
    # /docs and /redoc with Swagger UI / ReDoc from the installed package (/static-offline-docs), not a
    # CDN: robots in the field have no internet. No validator badge either (it calls validator.swagger.io).
    app = FastAPIOffline(
        title="terrain-extension service",
        version=routes_v2._VERSION,
        description=DESCRIPTION,
        swagger_ui_parameters={"validatorUrl": None},
    )
    app.state.pipeline = pipeline
    app.state.operator_view = view if view is not None else OperatorView()
    settings = pipeline.settings
    app.state.uploads = UploadGate(settings.max_uploads, settings.max_uploads_per_client)
    app.state.upload_policy = UploadPolicy.from_settings(settings)
    app.add_middleware(StartTimeMiddleware)

    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, exc: ServiceError) -> JSONResponse:
        return error_response(request, exc)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # the router's own 404 / 405 (no such path, wrong method) in our error shape, with a stable code
        code = _HTTP_CODES.get(exc.status_code, "bad_request")
        detail = f"{request.method} {request.url.path}: {exc.detail}"
        response = error_response(request, ServiceError(exc.status_code, code, detail))
        response.headers.update(exc.headers or {})  # e.g. Allow on a 405
        return response

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        parts = []
        for e in exc.errors():
            loc = ".".join(str(x) for x in e.get("loc", ()) if x not in ("query", "path", "header", "body"))
            parts.append(f"{loc or 'request'}: {e.get('msg')} (got {e.get('input')!r})")
        return error_response(request, ServiceError(422, "bad_parameter", "; ".join(parts)))

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error on %s %s", request.method, request.url.path)
        # the details stay in the log: an error body must not hand internals to whoever caused it
        return error_response(request, ServiceError(500, "internal_error", "unexpected server error (logged)"))

    @app.get("/metrics", tags=["ops"], summary="Prometheus metrics", response_class=Response,
             responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}})
    async def metrics() -> Response:
        return Response(pipeline.metrics.render(), media_type=CONTENT_TYPE)

    app.include_router(routes_native.router)
    app.include_router(routes_v2.health)
    app.include_router(routes_v2.guarded)
    app.include_router(routes_ui.router)
    return app
