"""The door: an overloaded service refuses a predict request before the app runs.

Under 3x overload two requests of three are refused with 503 queue_full. Through FastAPI each of
those refusals runs the middleware stack, routing, dependency solving and an exception handler on
the event loop: a profile of the server under 3x overload found its thread in the app's code 46 % of
the time, while the accepted requests' preprocessing and inference waited for the same two cores
(docs/service.md, "Limits and failure behaviour", the door). The door takes the same decision on
the request line and headers alone, in the connection's protocol (`server.GuardedHttpToolsProtocol`),
and answers what the app would: the same status, JSON body, Retry-After and metrics.

It takes the decision only where the app would have reached it: an authorised POST to a loaded
model's predict (native) or infer (v2) path while `Admission.refusal()` says no. Anything else (no
or a wrong key, an unknown model or version, another path) goes to the app, which answers 401 / 404 /
200 as before. Under overload a predict request is therefore refused before its query parameters
and Content-Type are checked; its retry meets them.

A client that sent `Expect: 100-continue` (curl does for bodies over 1 MiB) has not sent its body:
the refusal says `Connection: close`, so the next request on the connection cannot be read as the
unsent body (RFC 9110, 10.1.1). The app's own early errors follow the same rule (`app.error_response`).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from urllib.parse import unquote

import httptools
from starlette.types import Receive, Scope, Send

from service.errors import ServiceError
from service.http.deps import key_matches
from service.pipeline import Pipeline

__all__ = ["Door", "RefusalApp", "error_headers"]

# The paths of routes_native.predict / predict_version and routes_v2.infer / infer_version. A version is
# ASCII digits, at most 9 (as the app reads it); any other spelling goes to the app, which says why.
_PATHS = (
    ("http", re.compile(r"/v1/models/(?P<name>[^/]+)(?:/versions/(?P<version>[0-9]{1,9}))?/predict")),
    ("v2", re.compile(r"/v2/models/(?P<name>[^/]+)(?:/versions/(?P<version>[0-9]{1,9}))?/infer")),
)
_BEARER = b"bearer "


def _predict_path(path: str) -> tuple[str, re.Match[str]] | None:
    """(transport, match) when `path` is a predict or infer path."""
    for transport, pattern in _PATHS:
        match = pattern.fullmatch(path)
        if match is not None:
            return transport, match
    return None


def error_headers(err: ServiceError) -> dict[str, str]:
    """The headers every HTTP error answer carries beside its JSON body (the app's and the door's)."""
    headers = {}
    if err.retry_after_s is not None:
        headers["Retry-After"] = str(max(1, math.ceil(err.retry_after_s)))
    if err.status == 401:
        headers["WWW-Authenticate"] = "Bearer"
    return headers


class RefusalApp:
    """A one-answer ASGI app: the door's 503, sent without reading the request's body."""

    def __init__(self, status: int, headers: list[tuple[bytes, bytes]], body: bytes) -> None:
        self.status, self.headers, self.body = status, headers, body

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        await send({"type": "http.response.start", "status": self.status, "headers": self.headers})
        await send({"type": "http.response.body", "body": self.body})


class Door:
    """Decides, from a request's line and headers, whether the pipeline refuses it now (module docstring)."""

    def __init__(self, pipeline: Pipeline) -> None:
        self.pipeline = pipeline

    def refusal(self, method: bytes, target: bytes, headers: Sequence[tuple[bytes, bytes]]) -> RefusalApp | None:
        """The answer for a refused request, or None to hand it to the app. `target`: the request line's
        path and query; `headers`: lower-case names. The URL is parsed only once the request would be refused."""
        if method != b"POST":
            return None
        err = self.pipeline.admission_control.refusal()  # the cheap test first: None whenever not overloaded
        if err is None:
            return None
        try:
            raw_path = httptools.parse_url(target).path
        except httptools.HttpParserInvalidURLError:
            return None  # uvicorn answers it
        path = raw_path.decode("ascii", "replace")
        if "%" in path:
            path = unquote(path)  # as uvicorn hands the path to the app
        found = _predict_path(path)
        if found is None:
            return None
        transport, match = found
        if not self._authorised(headers):
            return None  # the app answers 401
        name = match["name"]
        version = int(match["version"]) if match["version"] else None
        try:
            self.pipeline.store.get(name, version)
        except ServiceError:
            return None  # the app answers 404
        model, version_label = self.pipeline.store.metric_labels(name, version)
        self.pipeline.metrics.observe_error(transport, err, 0.0, model, version_label)
        body: dict[str, object] = err.to_dict()
        if transport == "v2":
            body["error"] = err.detail  # the v2 protocol's error field, as app.error_response adds it
        content = json.dumps(body, separators=(",", ":")).encode()
        out = [(b"content-type", b"application/json"), (b"content-length", str(len(content)).encode())]
        out += [(k.lower().encode("latin-1"), v.encode("latin-1")) for k, v in error_headers(err).items()]
        if any(k == b"expect" and v.lower() == b"100-continue" for k, v in headers):
            out.append((b"connection", b"close"))  # its body was never sent (module docstring)
        return RefusalApp(err.status, out, content)

    def _authorised(self, headers: Sequence[tuple[bytes, bytes]]) -> bool:
        expected = self.pipeline.settings.api_key
        if expected is None:
            return True
        given: str | None = None
        for name, value in headers:
            if name == b"x-api-key":
                given = value.decode("latin-1")
                break
            if name == b"authorization" and value[: len(_BEARER)].lower() == _BEARER and given is None:
                given = value[len(_BEARER):].strip().decode("latin-1")
        return key_matches(expected, given)

