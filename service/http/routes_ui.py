"""The operator pages: `/ui` (live robot streams) and `/ui/upload` (one scan), and their event stream.

The pages and their one script are static files (service/http/static/, no build step, no CDN) and
load without a key. The data does not: `/ui/events` (server-sent events, one `frame` event per new
robot result, service/operator_view.py) needs the API key when TERRAIN_API_KEY is set. A browser's
EventSource cannot set headers, so the page sends the key as the `key` query parameter (typed once
into the page, kept in sessionStorage: gone when the tab closes); `X-API-Key` and `Authorization:
Bearer` work too, for curl. The service writes no access log, so the key is not written to disk here;
a proxy in front of it should not log query strings of `/ui/events` either.

Frames are dropped for a page, never queued: the stream sends a source's newest frame when the
page's connection can take one, and skips the ones published meanwhile.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse, StreamingResponse

from service.errors import ServiceError
from service.http.deps import ApiKeyHeader, BearerToken, key_matches, pipeline_of
from service.operator_view import MAX_INPUT_POINTS, VIEW_X_M, VIEW_Y_M, OperatorView

STATIC = Path(__file__).parent / "static"
MAX_PAGES = 16  # event streams open at once: each is a connection and a coroutine
HEARTBEAT_S = 10.0  # a comment line this often, so a page that went away is noticed
EVENTS_PATH = "/ui/events"  # an endless response: the server gives it a small send buffer (server.py)
router = APIRouter(prefix="/ui", include_in_schema=False)  # pages, not API: no schemathesis on an endless stream


def _page(name: str, media_type: str) -> FileResponse:
    return FileResponse(STATIC / name, media_type=media_type, headers={"Cache-Control": "no-cache"})


@router.get("")
async def operator_page() -> FileResponse:
    return _page("operator.html", "text/html")


@router.get("/upload")
async def upload_page() -> FileResponse:
    return _page("upload.html", "text/html")


@router.get("/operator.js")
async def script() -> FileResponse:
    return _page("operator.js", "text/javascript")


@router.get("/view")
async def view_settings() -> dict[str, object]:
    """The bird's-eye extent and decimation the pages draw with (one source: service/operator_view.py)."""
    return {"view_x_m": list(VIEW_X_M), "view_y_m": list(VIEW_Y_M), "max_input_points": MAX_INPUT_POINTS}


@router.get(EVENTS_PATH.removeprefix("/ui"))
async def events(
    request: Request,
    key: Annotated[str | None, Query(description="TERRAIN_API_KEY (EventSource cannot send headers)")] = None,
    api_key: ApiKeyHeader = None,
    bearer: BearerToken = None,
) -> StreamingResponse:
    """Server-sent events: `frame` (JSON of operator_view.build_frame) for each new robot result."""
    given = key if key is not None else api_key if api_key is not None else bearer.credentials if bearer else None
    if not key_matches(pipeline_of(request).settings.api_key, given):
        raise ServiceError(401, "unauthorized", "missing or wrong API key (send ?key=, X-API-Key or Bearer)")
    view: OperatorView = request.app.state.operator_view
    if view.pages >= MAX_PAGES:
        raise ServiceError(503, "too_many_pages", f"{MAX_PAGES} operator pages are open; close one", retry_after_s=5.0)
    headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}  # no proxy buffering either
    return StreamingResponse(_stream(view), media_type="text/event-stream", headers=headers)


async def _stream(view: OperatorView) -> AsyncIterator[str]:
    event = view.subscribe()
    sent: dict[str, int] = {}  # source -> the result number this page has
    try:
        yield "retry: 2000\n\n"  # the browser reconnects after 2 s if the stream breaks
        while not view.closed:
            try:
                await asyncio.wait_for(event.wait(), HEARTBEAT_S)
            except TimeoutError:
                yield ": keep-alive\n\n"
                continue
            event.clear()
            latest = view.sequences()
            for source in [s for s in sent if s not in latest]:
                del sent[source]  # evicted by the hub: forget it here too
            for source, seq in latest.items():
                if sent.get(source) == seq or view.closed:
                    continue
                frame = await view.frame(source)
                if frame is None:
                    continue
                sent[source] = frame.seq
                # yield waits until the connection takes it: a slow page gets fewer frames, never a queue
                yield frame.sse
    finally:
        view.unsubscribe(event)
