"""The HTTP server: uvicorn, with the two connection rules it lacks.

1. A header timeout. uvicorn times out only idle keep-alive connections. A client that opens a
   connection and sends half a request line is held until it goes away (the issue measured
   135 s for one, 40 s for 3,000). nginx (`client_header_timeout`) and Go's net/http
   (`ReadHeaderTimeout`) have this rule; uvicorn has no setting for it, so the protocol below adds
   it. Its request headers must be complete `header_timeout_s` after the connection opens, or after
   the first byte of a later request on a kept-alive connection; otherwise the client gets 408 and
   the connection is closed.
2. A drain on shutdown. uvicorn's shutdown closes idle kept-alive connections at once. A request
   already on its way over such a connection then finds it closed, and the client cannot tell
   whether it ran. `DrainingServer` first closes the listener only, then keeps serving open
   connections for `drain_s` with `Connection: close` on every answer, so clients reconnect (to
   another replica) instead of losing a request. After that, uvicorn's own graceful shutdown runs
   as before.
3. A door for overload refusals (`service.http.door`): when the pipeline would refuse a predict request
   with 503, the answer is sent from here, on the request line and headers, and the app never runs.
4. A small send buffer for endless streams (the operator page's events). Linux grows a loopback
   connection's send buffer to megabytes; for a page that reads slowly that is a backlog of
   hundreds of frames held in the kernel. On the paths in `stream_paths` the buffer is fixed at
   `STREAM_SEND_BUFFER_BYTES`, so a slow page holds a few frames and the rest are skipped.
"""

from __future__ import annotations

import asyncio
import logging
import socket
from asyncio import TimerHandle
from collections.abc import Callable
from typing import Any

import uvicorn
from starlette.types import ASGIApp
from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

__all__ = ["DoorFn", "DrainingServer", "guarded_protocol"]

# (method, request target, headers with lower-case names) -> the app that answers a refused request, or None
DoorFn = Callable[[bytes, bytes, list[tuple[bytes, bytes]]], ASGIApp | None]

log = logging.getLogger("service.http")
STREAM_SEND_BUFFER_BYTES = 64 * 1024  # a few operator frames (~30 kB each); the kernel doubles it
_408 = (
    b"HTTP/1.1 408 Request Timeout\r\ncontent-type: application/json\r\nconnection: close\r\n"
    b"content-length: %d\r\n\r\n%s"
)


class GuardedHttpToolsProtocol(HttpToolsProtocol):
    """httptools' protocol with a header timeout and a drain mode; `guarded_protocol` sets the timeout."""

    header_timeout_s: float = 10.0
    stream_paths: frozenset[str] = frozenset()
    door: DoorFn | None = None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._header_timer: TimerHandle | None = None
        self._awaiting_headers = True  # the next bytes begin a request
        self._draining = False

    # --- header timeout ---
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_header_timer()

    def data_received(self, data: bytes) -> None:
        if self._awaiting_headers and self._header_timer is None:
            self._arm_header_timer()  # the first byte of a request on a kept-alive connection
        super().data_received(data)

    def on_headers_complete(self) -> None:
        self._awaiting_headers = False
        self._cancel_header_timer()
        refusal = self._door_refusal()
        if refusal is None:
            super().on_headers_complete()
        else:  # the same request cycle (keep-alive, pipelining, the unread body skipped), another app
            app, self.app = self.app, refusal
            try:
                super().on_headers_complete()
            finally:
                self.app = app
        if self._draining:
            self.cycle.keep_alive = False  # answer it, then close: this server is going away
        if self.scope.get("path") in self.stream_paths:  # set by the parse above; the app has not run yet
            sock = self.transport.get_extra_info("socket")
            if sock is not None:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, STREAM_SEND_BUFFER_BYTES)

    def _door_refusal(self) -> ASGIApp | None:
        if self.door is None or self.parser.should_upgrade():
            return None
        try:
            return self.door(self.parser.get_method(), self.url, self.headers)
        except Exception:  # a bug in the door must not cost the request: the app answers it instead
            log.exception("the door failed on %r; the app answers the request", self.url[:200])
            return None

    def on_message_complete(self) -> None:
        super().on_message_complete()
        self._awaiting_headers = True

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_header_timer()
        super().connection_lost(exc)

    def _arm_header_timer(self) -> None:
        self._header_timer = self.loop.call_later(self.header_timeout_s, self._header_timeout)

    def _cancel_header_timer(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _header_timeout(self) -> None:
        self._header_timer = None
        if self.transport.is_closing() or not self._awaiting_headers:
            return
        if self.cycle is not None and not self.cycle.response_complete:
            self._arm_header_timer()  # a pipelined request waits for the answer before it; it is not late
            return
        body = (
            b'{"code":"request_timeout","detail":"the request headers were not complete within %g s '
            b'(TERRAIN_HEADER_TIMEOUT_S)"}' % self.header_timeout_s
        )
        self.transport.write(_408 % (len(body), body))
        self.transport.close()

    def send_400_response(self, msg: str) -> None:
        """The parser's 400 (a malformed request line or header) as our JSON error, then close."""
        body = b'{"code":"bad_request","detail":"malformed HTTP request: %s"}' % msg.encode("ascii", "replace")
        self.transport.write(
            b"HTTP/1.1 400 Bad Request\r\ncontent-type: application/json\r\nconnection: close\r\n"
            b"content-length: %d\r\n\r\n%s" % (len(body), body)
        )
        self.transport.close()

    # --- drain ---
    def drain(self) -> None:
        """Keep serving this connection, but close it after the answer in progress or the next one."""
        self._draining = True
        if self.cycle is not None and not self.cycle.response_complete:
            self.cycle.keep_alive = False


def guarded_protocol(
    header_timeout_s: float, stream_paths: frozenset[str] = frozenset(), door: DoorFn | None = None
) -> type[GuardedHttpToolsProtocol]:
    """The protocol class for `uvicorn.Config(http=...)` with this header timeout, these endless streams and
    this door."""
    attrs = {"header_timeout_s": header_timeout_s, "stream_paths": stream_paths,
             "door": staticmethod(door) if door is not None else None}
    return type("GuardedHttpToolsProtocol", (GuardedHttpToolsProtocol,), attrs)


class DrainingServer(uvicorn.Server):
    """uvicorn.Server whose shutdown first drains open connections for `drain_s` (module docstring)."""

    def __init__(self, config: uvicorn.Config, drain_s: float, on_shutdown: Callable[[], None] | None = None) -> None:
        super().__init__(config)
        self.drain_s = drain_s
        self.on_shutdown = on_shutdown  # called first: ends responses that would never finish (event streams)

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        if self.on_shutdown is not None:
            self.on_shutdown()
        if self.drain_s > 0 and not self.force_exit:
            for server in self.servers:
                server.close()  # no new connections; a load balancer moves on
            for sock in sockets or []:
                sock.close()
            connections = list(self.server_state.connections)
            for connection in connections:
                drain = getattr(connection, "drain", None)
                if drain is not None:
                    drain()
            log.info("draining %d connection(s) for up to %.1f s", len(connections), self.drain_s)
            loop = asyncio.get_running_loop()
            end = loop.time() + self.drain_s
            while self.server_state.connections and loop.time() < end and not self.force_exit:
                await asyncio.sleep(0.05)
        await super().shutdown(sockets)
