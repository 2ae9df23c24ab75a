"""`RawHttpTarget`: the load tester's HTTP/1.1 over plain asyncio streams, for a generator that costs the
machine little.

It sends what `HttpTarget` sends and reads answers the same way: the request comes from the client's
`http_predict_request`, a 200 becomes a Prediction through `parse_http_prediction`, an error through
`http_error`. Only the transport differs: no httpx/httpcore pool, so one request costs the generator
about a fifth of the CPU (0.3-0.5 ms against 1.8-1.9 ms for a 2 MB scan on one connection here,
docs/clients.md). On a 2-core machine that shares the cores with the service under test, the
generator's CPU is taken from the service, so a cheaper generator measures the service more fairly.

Plain `http://` only (no TLS), keep-alive connections up to `max_connections`, answers with a
Content-Length, chunked, or read to the close. A kept-alive connection that the server has closed while
it was idle (its keep-alive timeout) is dropped before it is used, and so is one idle for longer than
`keepalive_expiry_s` (as httpx's `keepalive_expiry`): the server may be closing it at the very moment it
is reused (uvicorn closes after 5 s), and a request sent into that close is lost. A request is never sent twice: a
connection that closes before its answer is an error, so a load test counts every request the server
left unanswered (bench/soak.py checks that there are none).
"""

from __future__ import annotations

import asyncio
import builtins
import time
from urllib.parse import urlencode, urlsplit

from .._exceptions import TimeoutError, TransportError
from .._models import Prediction
from .._wire import PredictCall, http_error, http_predict_request, parse_http_prediction

_MAX_HEAD_BYTES = 64 * 1024  # status line + headers of one answer
_Conn = tuple[asyncio.StreamReader, asyncio.StreamWriter]
KEEPALIVE_EXPIRY_S = 2.0  # well inside uvicorn's 5 s keep-alive timeout


class _Unanswered(Exception):
    """The connection closed before any byte of an answer."""


class RawHttpTarget:
    """POSTs over keep-alive asyncio connections (up to `max_connections` at once)."""

    name = "http-raw"

    def __init__(self, url: str, *, timeout_s: float = 30.0, api_key: str | None = None,
                 max_connections: int = 64, keepalive_expiry_s: float = KEEPALIVE_EXPIRY_S) -> None:
        parts = urlsplit(url)
        if parts.scheme != "http" or not parts.hostname:
            raise ValueError(f"the http-raw transport takes a plain http://host[:port] URL, got {url!r}")
        if max_connections < 1:
            raise ValueError(f"max_connections must be >= 1, got {max_connections}")
        self.description = url
        self._host, self._port = parts.hostname, parts.port or 80
        self._prefix = parts.path.rstrip("/")
        self._host_header = parts.netloc
        self._timeout_s = timeout_s
        self._api_key = api_key
        self._slots = asyncio.Semaphore(max_connections)
        self._keepalive_expiry_s = keepalive_expiry_s
        self._idle: list[tuple[_Conn, float]] = []  # (connection, when it went idle), most recent last

    def _head(self, call: PredictCall) -> bytes:
        req = http_predict_request(call, api_key=self._api_key)
        target = self._prefix + req.path + ("?" + urlencode(req.params) if req.params else "")
        lines = [f"{req.method} {target} HTTP/1.1", f"Host: {self._host_header}",
                 f"Content-Length: {len(req.content or b'')}", *(f"{k}: {v}" for k, v in req.headers.items())]
        return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1")

    async def send(self, call: PredictCall) -> tuple[Prediction, float]:
        head, body = self._head(call), call.body
        async with self._slots:
            t0 = time.perf_counter()
            try:
                status, headers, content = await asyncio.wait_for(self._exchange(head, body), self._timeout_s)
            except builtins.TimeoutError:  # what wait_for raises (the name TimeoutError is the client's)
                raise TimeoutError(f"no answer from {self.description} within {self._timeout_s:g} s",
                                   transport="http") from None
            except (OSError, asyncio.IncompleteReadError, _Unanswered, ValueError) as exc:
                raise TransportError(f"cannot reach {self.description}: {exc!r}", transport="http") from exc
        done_s = time.perf_counter()
        if status >= 400:
            raise http_error(status, headers, content)
        latency_ms = (done_s - t0) * 1000.0
        return parse_http_prediction(call, headers, content, latency_ms=latency_ms), done_s

    async def _exchange(self, head: bytes, body: bytes) -> tuple[int, dict[str, str], bytes]:
        while self._idle:
            conn, idle_since = self._idle.pop()
            reader, writer = conn
            if reader.at_eof() or writer.is_closing() or time.monotonic() - idle_since > self._keepalive_expiry_s:
                writer.close()  # the server closed it while it was idle, or may be closing it now
                continue
            return await self._on(conn, head, body)
        return await self._on(await asyncio.open_connection(self._host, self._port), head, body)

    async def _on(self, conn: _Conn, head: bytes, body: bytes) -> tuple[int, dict[str, str], bytes]:
        reader, writer = conn
        keep = False
        try:
            try:
                writer.write(head)
                writer.write(body)
                await writer.drain()
                status_line = await reader.readline()
            except (ConnectionResetError, BrokenPipeError) as exc:
                raise _Unanswered(f"the connection closed before an answer ({exc!r})") from exc
            if not status_line:
                raise _Unanswered("the connection closed before an answer")
            status, headers, content, keep = await _read_answer(status_line, reader)
            return status, headers, content
        finally:
            if keep:
                self._idle.append((conn, time.monotonic()))
            else:
                writer.close()

    async def close(self) -> None:
        idle, self._idle = self._idle, []
        for (_, writer), _ in idle:
            writer.close()
        for (_, writer), _ in idle:
            try:
                await writer.wait_closed()
            except OSError:
                pass


async def _read_answer(status_line: bytes, reader: asyncio.StreamReader) -> tuple[int, dict[str, str], bytes, bool]:
    """The rest of one HTTP/1.1 answer after its status line: status, headers (lower-case names), body, and
    whether the connection stays open."""
    parts = status_line.split(None, 2)
    if len(parts) < 2 or not parts[0].startswith(b"HTTP/1.") or not parts[1].isdigit():
        raise ValueError(f"not an HTTP/1.x status line: {status_line[:80]!r}")
    status, http10 = int(parts[1]), parts[0] == b"HTTP/1.0"
    headers: dict[str, str] = {}
    size = len(status_line)
    while (line := await reader.readline()) not in (b"\r\n", b"\n"):
        size += len(line)
        if not line or size > _MAX_HEAD_BYTES:
            raise ValueError("the answer's headers were cut off or over 64 kB")
        name, sep, value = line.decode("latin-1").partition(":")
        if not sep:
            raise ValueError(f"malformed header line {line[:80]!r}")
        name = name.strip().lower()
        value = value.strip()
        headers[name] = f"{headers[name]}, {value}" if name in headers else value
    connection = headers.get("connection", "").lower()
    keep = "close" not in connection and (not http10 or "keep-alive" in connection)
    if "chunked" in headers.get("transfer-encoding", "").lower():
        content = await _read_chunked(reader)
    elif "content-length" in headers:
        content = await reader.readexactly(int(headers["content-length"]))
    else:  # no length: the body runs to the close
        content, keep = await reader.read(), False
    return status, headers, content, keep


async def _read_chunked(reader: asyncio.StreamReader) -> bytes:
    chunks: list[bytes] = []
    while True:
        size_line = await reader.readline()
        try:
            size = int(size_line.split(b";", 1)[0].strip(), 16)
        except ValueError:
            raise ValueError(f"malformed chunk size line {size_line[:80]!r}") from None
        if size == 0:
            while await reader.readline() not in (b"\r\n", b"\n", b""):
                pass  # trailers
            return b"".join(chunks)
        chunks.append(await reader.readexactly(size))
        await reader.readexactly(2)  # the CRLF after each chunk
