"""The door (service/http/door.py): an overloaded service answers a predict request's 503 from the
connection's protocol, on its line and headers, with what the app would answer; everything the door
does not decide still reaches the app. Real servers on loopback, raw sockets."""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import httpx
import pytest
from net_testlib import hostport, read_response, scan_bytes
from svc_testlib import FIXTURE_MODEL, Server, make_settings, serve

KEY = "door-test-key-0123456789"
NATIVE = f"/v1/models/{FIXTURE_MODEL}/predict"
PINNED = f"/v1/models/{FIXTURE_MODEL}/versions/1/predict"
INFER = f"/v2/models/{FIXTURE_MODEL}/infer"


@pytest.fixture
def srv(store: Any) -> Iterator[Server]:
    with serve(make_settings(store, api_key=KEY)) as server:
        yield server


@contextmanager
def overloaded(server: Server) -> Iterator[None]:
    """Admission refuses every request (as when the maximum in flight is reached) for the `with` body."""
    admission = server.runtime.pipeline.admission_control
    before = admission.max_inflight
    admission.max_inflight = 0
    try:
        yield
    finally:
        admission.max_inflight = before


def spy_on_app(server: Server) -> list[str]:
    """The predict/infer requests that reached the app's routes (they all call `Pipeline.check` first)."""
    pipeline = server.runtime.pipeline
    calls: list[str] = []
    inner = pipeline.check

    def check(req: Any) -> Any:
        calls.append(req.model)
        return inner(req)

    pipeline.check = check  # type: ignore[method-assign]
    return calls


def post(path: str, body: bytes, *headers: str) -> bytes:
    lines = [f"POST {path} HTTP/1.1", "Host: x", "Content-Type: application/octet-stream",
             f"Content-Length: {len(body)}", *headers]
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + body


def split(response: bytes) -> tuple[int, dict[str, str], bytes]:
    head, _, body = response.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    headers = {k.strip().lower(): v.strip() for k, _, v in (line.partition(":") for line in lines[1:])}
    return int(lines[0].split()[1]), headers, body


def rejections(server: Server, code: str) -> float:
    text = httpx.get(server.url + "/metrics").text
    total = 0.0
    for line in text.splitlines():
        if line.startswith("terrain_rejections_total{") and f'reason="{code}"' in line:
            total += float(line.rsplit(" ", 1)[1])
    return total


def test_an_overloaded_predict_is_refused_at_the_door_and_the_connection_stays_usable(srv: Server) -> None:
    calls = spy_on_app(srv)
    body = scan_bytes()
    before = rejections(srv, "queue_full")
    with socket.create_connection(hostport(srv.url), timeout=30) as s:
        with overloaded(srv):
            for path in (NATIVE, PINNED):
                s.sendall(post(path, body, f"X-API-Key: {KEY}"))
                status, headers, content = split(read_response(s))
                assert status == 503, (status, content)
                assert json.loads(content)["code"] == "queue_full"
                assert "maximum of 0 requests in flight" in json.loads(content)["detail"]
                assert int(headers["retry-after"]) >= 1
                assert headers["content-type"] == "application/json"
                assert "close" not in headers.get("connection", "")
        assert calls == [], "the app ran for a request the door refused"
        # the same connection: the refused bodies were skipped, the next request is read correctly
        s.sendall(post(NATIVE, body, f"Authorization: Bearer {KEY}"))
        status, headers, content = split(read_response(s))
    assert status == 200, content
    assert int(headers["x-points"]) > 0
    assert calls and set(calls) == {FIXTURE_MODEL}  # it reached the app
    assert rejections(srv, "queue_full") == before + 2


def test_the_door_leaves_401_404_and_other_paths_to_the_app(srv: Server) -> None:
    body = scan_bytes()
    versions = f"/v1/models/{FIXTURE_MODEL}/versions"
    with overloaded(srv), socket.create_connection(hostport(srv.url), timeout=30) as s:
        cases = [
            (post(NATIVE, body), 401, "unauthorized"),  # no key: 401 as when not overloaded
            (post(NATIVE, body, "X-API-Key: wrong"), 401, "unauthorized"),
            (post(NATIVE, body, "Authorization: Bearer wrong"), 401, "unauthorized"),
            (post("/v1/models/nope/predict", body, f"X-API-Key: {KEY}"), 404, "unknown_model"),
            (post(f"{versions}/7/predict", body, f"X-API-Key: {KEY}"), 404, "unknown_version"),
            (post(f"{versions}/%C2%B2/predict", body, f"X-API-Key: {KEY}"), 422, "bad_parameter"),
            (post(f"{versions}/{'9' * 5000}/predict", body, f"X-API-Key: {KEY}"), 422, "bad_parameter"),
            (post("/v1/models/a%2Fb/predict", body, f"X-API-Key: {KEY}"), 404, "not_found"),
            (post("/v1/models/%ZZ/predict", body, f"X-API-Key: {KEY}"), 404, "unknown_model"),
        ]
        for request, want_status, want_code in cases:
            s.sendall(request)
            status, _, content = split(read_response(s))
            assert (status, json.loads(content)["code"]) == (want_status, want_code), (request[:80], content)
    r = httpx.get(srv.url + "/v2/health/ready")  # GETs never meet the door
    assert r.status_code == 200


def test_an_overloaded_v2_infer_gets_the_v2_error_field(srv: Server) -> None:
    request = {"inputs": [{"name": "points", "shape": [1, 3], "datatype": "FP32", "data": [0.0, 0.0, 0.0]}]}
    with overloaded(srv):
        r = httpx.post(srv.url + INFER, json=request, headers={"X-API-Key": KEY})
    assert r.status_code == 503, r.text
    assert r.json()["code"] == "queue_full" and r.json()["error"] == r.json()["detail"]
    assert int(r.headers["retry-after"]) >= 1


def read_until_closed(s: socket.socket) -> bytes:
    data = b""
    while chunk := s.recv(65536):
        data += chunk
    return data


def test_a_refusal_before_100_continue_closes_the_connection_without_reading_the_body(srv: Server) -> None:
    body = scan_bytes()
    head = post(NATIVE, b"", f"X-API-Key: {KEY}", "Expect: 100-continue").replace(
        b"Content-Length: 0", f"Content-Length: {len(body)}".encode()
    )
    with overloaded(srv), socket.create_connection(hostport(srv.url), timeout=30) as s:
        s.sendall(head)  # the body is never sent: the client waits for 100 Continue
        data = read_until_closed(s)
    status, headers, content = split(data)
    assert not data.startswith(b"HTTP/1.1 100"), data[:200]
    assert status == 503 and json.loads(content)["code"] == "queue_full"
    assert headers["connection"] == "close"


def test_the_apps_early_errors_also_close_when_the_body_was_never_asked_for(srv: Server) -> None:
    body = scan_bytes()

    def head(path: str, key: str = KEY) -> bytes:
        return post(path, b"", f"X-API-Key: {key}", "Expect: 100-continue").replace(
            b"Content-Length: 0", f"Content-Length: {len(body)}".encode()
        )

    for path, key, want in (("/v1/models/nope/predict", KEY, 404), (NATIVE, "wrong", 401)):
        with socket.create_connection(hostport(srv.url), timeout=30) as s:
            s.sendall(head(path, key))
            data = read_until_closed(s)
        status, headers, _ = split(data)
        assert (status, headers.get("connection")) == (want, "close"), data[:300]
    # an accepted request gets 100 Continue, then its answer, and the connection stays open
    with socket.create_connection(hostport(srv.url), timeout=30) as s:
        s.sendall(head(NATIVE))
        interim = b""
        while b"\r\n\r\n" not in interim:
            interim += s.recv(65536)
        assert interim.startswith(b"HTTP/1.1 100 Continue\r\n\r\n"), interim[:200]
        assert interim == b"HTTP/1.1 100 Continue\r\n\r\n", interim[:200]  # nothing else before the body
        s.sendall(body)
        status, headers, _ = split(read_response(s))
    assert status == 200 and "close" not in headers.get("connection", "")


def test_a_failing_door_hands_the_request_to_the_app(srv: Server) -> None:
    door = srv.runtime.http.config.http.door.__self__  # the protocol class's bound Door.refusal

    def broken(headers: Any) -> bool:
        raise RuntimeError("a bug in the door")

    door._authorised = broken
    calls = spy_on_app(srv)
    with overloaded(srv):
        r = httpx.post(srv.url + NATIVE, content=scan_bytes(), headers={"X-API-Key": KEY,
                                                                        "Content-Type": "application/octet-stream"})
    assert r.status_code == 503 and r.json()["code"] == "queue_full", r.text  # the app's own refusal
    assert calls == [FIXTURE_MODEL]
