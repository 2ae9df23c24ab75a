"""Every failure answers our JSON error shape with a stable `code`, also where the router or the HTTP parser
refuse a request before any route runs (found by the fuzzer: these used to be `{"detail": ...}` or text)."""

from __future__ import annotations

import socket
from pathlib import Path

import httpx
from net_testlib import hostport, read_answer
from svc_testlib import make_settings, serve


def test_router_404_and_405_carry_a_code(store: Path) -> None:
    with serve(make_settings(store)) as srv, httpx.Client(base_url=srv.url, timeout=30) as c:
        r = c.get("/no/such/path")
        assert r.status_code == 404 and r.json()["code"] == "not_found" and "/no/such/path" in r.json()["detail"]
        r = c.get("/v1/models/pointr-terrain/predict")  # the route exists for POST only
        assert r.status_code == 405 and r.json()["code"] == "method_not_allowed"
        assert "POST" in r.headers["allow"]


def test_a_malformed_request_line_gets_a_json_400_and_a_close(store: Path) -> None:
    with serve(make_settings(store)) as srv:
        with socket.create_connection(hostport(srv.url), timeout=30) as s:
            s.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nBad Header Without Colon\r\n\r\n")
            answer = read_answer(s)
            assert s.recv(1) == b""
    head, _, body = answer.partition("\r\n\r\n")
    assert head.startswith("HTTP/1.1 400") and "application/json" in head
    assert '"code":"bad_request"' in body and "malformed HTTP request" in body
