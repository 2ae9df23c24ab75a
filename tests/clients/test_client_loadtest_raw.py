"""The load tester's `http-raw` transport (RawHttpTarget): the same answers as the httpx target from the
real service, and the HTTP/1.1 cases the service rarely produces, from a small server on a real socket."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
from collections.abc import Awaitable, Callable

import numpy as np
import pytest
from client_testlib import REPO, SCANS_DIR
from terrain_client import NotFound, TimeoutError, TransportError
from terrain_client._wire import make_call
from terrain_client.loadtest._raw_http import RawHttpTarget
from terrain_client.loadtest._targets import HttpTarget

ROWS = np.arange(8, dtype="<f4").reshape(2, 4)
OK_HEAD = ("HTTP/1.1 200 OK\r\nX-Points: 2\r\nX-Fields: x,y,z,confidence\r\nX-Model-Name: m\r\nX-Model-Version: 3\r\n"
           "Content-Type: application/octet-stream\r\n")


def call_of(points: np.ndarray, model: str = "pointr-terrain"):
    return make_call(points, model=model, version=None, output="predicted", deadline_ms=None)


def test_raw_and_httpx_targets_get_the_same_answers_from_the_service(service, scan):
    async def both() -> tuple:
        raw, pooled = RawHttpTarget(service.url), HttpTarget(service.url)
        try:
            a, _ = await raw.send(call_of(scan))
            again, _ = await raw.send(call_of(scan))  # on the kept-alive connection
            b, _ = await pooled.send(call_of(scan))
            with pytest.raises(NotFound, match="no-such-model"):
                await raw.send(call_of(scan, model="no-such-model"))
            return a, again, b
        finally:
            await raw.close()
            await pooled.close()

    a, again, b = asyncio.run(both())
    assert a.predicted_xyz.shape[0] > 0 and a.transport == "http"
    for pred in (again, b):
        np.testing.assert_array_equal(a.predicted_xyz, pred.predicted_xyz)
        np.testing.assert_array_equal(a.confidence, pred.confidence)
    assert (a.model, a.version) == (b.model, b.version)
    assert a.timing.inference_ms > 0


Handler = Callable[[asyncio.StreamReader, asyncio.StreamWriter, int], Awaitable[None]]


async def with_server(handler: Handler, client: Callable[[str], Awaitable[object]]) -> tuple[object, int]:
    """Run `client(url)` against a loopback server whose connections `handler` answers; returns the
    client's result and how many connections the server accepted."""
    accepted = 0

    async def on_connect(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        nonlocal accepted
        accepted += 1
        try:
            await handler(reader, writer, accepted)
        finally:
            writer.close()

    server = await asyncio.start_server(on_connect, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        result = await client(f"http://127.0.0.1:{port}")
    finally:
        server.close()
        await server.wait_closed()
    return result, accepted


async def read_request(reader: asyncio.StreamReader) -> bytes:
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.lower().split(b"\r\n")
    length = next(int(line.split(b":")[1]) for line in lines if line.startswith(b"content-length"))
    await reader.readexactly(length)
    return head


def send_twice(timeout_s: float = 5.0, **options: float) -> Callable[[str], Awaitable[list]]:
    async def client(url: str) -> list:
        target = RawHttpTarget(url, timeout_s=timeout_s, **options)
        try:
            out = []
            for _ in range(2):
                pred, _ = await target.send(call_of(ROWS[:, :3].copy()))
                out.append(pred)
                await asyncio.sleep(0.05)
            return out
        finally:
            await target.close()

    return client


def test_a_connection_the_server_closed_while_idle_is_dropped_before_it_is_used():
    async def handler(reader, writer, n):  # answers one request per connection, then closes (a keep-alive timeout)
        await read_request(reader)
        writer.write(OK_HEAD.encode() + f"Content-Length: {ROWS.nbytes}\r\n\r\n".encode() + ROWS.tobytes())
        await writer.drain()

    preds, accepted = asyncio.run(with_server(handler, send_twice()))
    assert accepted == 2
    for pred in preds:
        np.testing.assert_array_equal(pred.predicted_xyz, ROWS[:, :3])
        assert (pred.model, pred.version) == ("m", 3)


def test_a_connection_idle_past_the_keepalive_expiry_is_not_reused():
    async def handler(reader, writer, n):  # keeps the connection open for any number of requests
        while True:
            try:
                await read_request(reader)
            except asyncio.IncompleteReadError:
                return
            writer.write(OK_HEAD.encode() + f"Content-Length: {ROWS.nbytes}\r\n\r\n".encode() + ROWS.tobytes())
            await writer.drain()

    _, reused = asyncio.run(with_server(handler, send_twice()))  # 50 ms apart: within the default 2 s
    _, expired = asyncio.run(with_server(handler, send_twice(keepalive_expiry_s=0.01)))
    assert (reused, expired) == (1, 2)


def test_chunked_answers_and_answers_that_run_to_the_close_are_read_whole():
    async def handler(reader, writer, n):
        await read_request(reader)
        body = ROWS.tobytes()
        if n == 1:  # chunked, in two chunks with an extension and a trailer; the connection stays open
            chunks = b"5;x=y\r\n" + body[:5] + b"\r\n" + f"{len(body) - 5:x}\r\n".encode() + body[5:] + b"\r\n"
            writer.write(OK_HEAD.encode() + b"Transfer-Encoding: chunked\r\n\r\n" + chunks + b"0\r\nX-T: 1\r\n\r\n")
            await writer.drain()
            await read_request(reader)
            body_to_close = OK_HEAD.encode() + b"Connection: close\r\n\r\n" + body
            writer.write(body_to_close)  # no length: the body ends with the connection
            await writer.drain()

    preds, accepted = asyncio.run(with_server(handler, send_twice()))
    assert accepted == 1
    for pred in preds:
        np.testing.assert_array_equal(pred.confidence, ROWS[:, 3])


def test_an_error_answer_is_raised_as_the_clients_error_type():
    async def handler(reader, writer, n):
        await read_request(reader)
        body = json.dumps({"code": "unknown_model", "detail": "unknown model 'x'"}).encode()
        writer.write(b"HTTP/1.1 404 Not Found\r\nContent-Type: application/json\r\n"
                     + f"Content-Length: {len(body)}\r\n\r\n".encode() + body)
        await writer.drain()

    with pytest.raises(NotFound, match="unknown model 'x'"):
        asyncio.run(with_server(handler, send_twice()))


def test_no_answer_within_the_timeout_is_a_timeout_and_a_cut_answer_is_not_retried():
    async def silent(reader, writer, n):
        await read_request(reader)
        await asyncio.sleep(3)

    with pytest.raises(TimeoutError, match="within 0.3 s"):
        asyncio.run(with_server(silent, send_twice(timeout_s=0.3)))

    async def cut(reader, writer, n):  # one whole answer, then half of the next, and the connection drops
        await read_request(reader)
        writer.write(OK_HEAD.encode() + f"Content-Length: {ROWS.nbytes}\r\n\r\n".encode() + ROWS.tobytes())
        await read_request(reader)
        writer.write(OK_HEAD.encode() + f"Content-Length: {ROWS.nbytes}\r\n\r\n".encode() + ROWS.tobytes()[:7])
        await writer.drain()

    async def client(url: str) -> None:
        target = RawHttpTarget(url, timeout_s=5)
        try:
            await target.send(call_of(ROWS[:, :3].copy()))
            with pytest.raises(TransportError, match="cannot reach"):
                await target.send(call_of(ROWS[:, :3].copy()))
        finally:
            await target.close()

    _, accepted = asyncio.run(with_server(cut, client))
    assert accepted == 1  # the server had started answering: sending again could run the request twice


def test_only_plain_http_urls_are_taken():
    with pytest.raises(ValueError, match="plain http://"):
        RawHttpTarget("https://example.org")
    with pytest.raises(ValueError, match="max_connections"):
        RawHttpTarget("http://127.0.0.1:1", max_connections=0)


def test_the_cli_runs_an_open_loop_over_http_raw(service, tmp_path):
    js = tmp_path / "raw.json"
    r = subprocess.run([sys.executable, "-m", "terrain_client.loadtest.cli", "open", "--transport", "http-raw",
                        "--url", service.url, "--rate", "4", "--duration", "1.5", "--json", str(js), "--scans",
                        str(SCANS_DIR), "--limit", "2", "--no-progress"], capture_output=True, text=True, timeout=120,
                       cwd=REPO)
    assert r.returncode == 0, r.stderr
    run = json.loads(js.read_text())["runs"][0]
    assert run["config"]["transport"] == "http-raw" and run["requests"] == 6 and run["ok"] == 6
    assert run["server_timing_ms"]["inference"]["mean"] > 0
