"""Slow and stalled clients cannot hold the service (issue 11, items 2 and 3), on a real server on loopback.

Attackers connect from 127.0.0.2 (any 127/8 address is loopback on Linux), the good client from 127.0.0.1,
so the per-address upload limit is exercised as it would be between hosts.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

import httpx
import numpy as np
from net_testlib import hostport, read_answer, read_response, scan_bytes
from svc_testlib import FIXTURE_MODEL, make_settings, serve, wait_for

PREDICT = f"/v1/models/{FIXTURE_MODEL}/predict"
ATTACKER = "127.0.0.2"


@contextmanager
def stalled_uploads(url: str, n: int, *, body_bytes: int = 80_000, sent: int = 1000) -> Iterator[list[socket.socket]]:
    """`n` connections from ATTACKER that send headers and `sent` bytes of a `body_bytes` body, then stall."""
    host, port = hostport(url)
    head = (
        f"POST {PREDICT} HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
        f"Content-Length: {body_bytes}\r\n\r\n"
    ).encode()
    with ExitStack() as stack:
        socks = []
        for _ in range(n):
            s = stack.enter_context(socket.create_connection((host, port), timeout=30, source_address=(ATTACKER, 0)))
            s.sendall(head + b"\0" * sent)
            socks.append(s)
        yield socks


def good_requests(url: str, n: int) -> list[float]:
    """`n` sequential predictions from 127.0.0.1; every one must be a 200. Returns latencies in s."""
    body = scan_bytes()
    lat = []
    with httpx.Client(base_url=url, timeout=30) as client:
        for _ in range(n):
            t0 = time.perf_counter()
            r = client.post(PREDICT, content=body, headers={"Content-Type": "application/octet-stream"})
            lat.append(time.perf_counter() - t0)
            assert r.status_code == 200, r.text
    return lat


def test_a_stalled_upload_is_cut_off_by_the_rate_rule(store: Path) -> None:
    settings = make_settings(store, upload_grace_s=0.3, min_upload_rate_bps=100_000, body_timeout_s=30)
    with serve(settings) as srv, stalled_uploads(srv.url, 1) as (s,):
        t0 = time.monotonic()
        answer = read_answer(s)
        waited_s = time.monotonic() - t0
        assert answer.startswith("HTTP/1.1 408"), answer
        assert "request_timeout" in answer and "1000 body bytes" in answer and "TERRAIN_MIN_UPLOAD_RATE_BPS" in answer
        # grace 0.3 s + 1000 B / 100 kB/s = 0.31 s, far below body_timeout_s
        assert waited_s < 5.0
        assert srv.runtime.pipeline.inflight == 0 and srv.runtime.http.config.app.state.uploads.active == 0


def test_stalled_uploads_hold_no_inference_place_and_lock_out_only_their_host(store: Path) -> None:
    settings = make_settings(store, upload_grace_s=60, max_uploads=100, max_uploads_per_client=20)
    with serve(settings) as srv:
        gate = srv.runtime.http.config.app.state.uploads
        with stalled_uploads(srv.url, 20):
            wait_for(lambda: gate.active == 20, "20 bodies in reception")
            # the 21st from the same host is refused at once, before its body is read
            with stalled_uploads(srv.url, 1) as (extra,):
                answer = read_answer(extra)
            assert answer.startswith("HTTP/1.1 503") and "too_many_uploads" in answer, answer
            assert "TERRAIN_MAX_UPLOADS_PER_CLIENT=20" in answer and "retry-after: 1" in answer.lower()
            assert srv.runtime.pipeline.inflight == 0  # 20 bodies in reception, no inference place taken
            good_requests(srv.url, 5)  # another host is served as if nothing happened


def test_two_hundred_stalled_uploads_do_not_slow_a_good_client(store: Path) -> None:
    settings = make_settings(store, upload_grace_s=2.0)
    with serve(settings) as srv:
        good_requests(srv.url, 5)  # warm
        unloaded = good_requests(srv.url, 30)
        with stalled_uploads(srv.url, 200) as socks:
            loaded = good_requests(srv.url, 30)
            answers = [read_answer(s) for s in socks]
    codes = {a.split(" ")[1] for a in answers if a}
    assert codes <= {"408", "503"}, codes  # each stalled upload is answered: cut off or refused, never run
    # the good client's latency stays near its unloaded value (a loose bound: this is a shared machine;
    # bench/soak.py measures the p99 ratio on quiet runs)
    assert float(np.median(loaded)) < 4 * float(np.median(unloaded)) + 0.05


def test_half_sent_headers_get_408_and_are_closed(store: Path) -> None:
    with serve(make_settings(store, header_timeout_s=0.3)) as srv:
        host, port = hostport(srv.url)
        with socket.create_connection((host, port), timeout=30) as s:
            t0 = time.monotonic()
            s.sendall(b"POST " + PREDICT.encode() + b" HTTP/1.1\r\nHost: x\r\nContent-Ty")  # and then nothing
            answer = read_answer(s)
            waited_s = time.monotonic() - t0
            assert s.recv(1) == b""  # closed after the answer
        assert answer.startswith("HTTP/1.1 408") and "TERRAIN_HEADER_TIMEOUT_S" in answer, answer
        assert 0.25 < waited_s < 5.0
        with socket.create_connection((host, port), timeout=30) as s:  # a connection that never sends a byte
            assert read_answer(s).startswith("HTTP/1.1 408")


def test_header_timeout_also_guards_the_next_request_on_a_kept_alive_connection(store: Path) -> None:
    with serve(make_settings(store, header_timeout_s=0.5)) as srv:
        host, port = hostport(srv.url)
        body = scan_bytes()
        with socket.create_connection((host, port), timeout=30) as s:
            s.sendall(
                f"POST {PREDICT} HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                f"Content-Length: {len(body)}\r\n\r\n".encode()
                + body
            )
            assert read_response(s).startswith(b"HTTP/1.1 200")
            time.sleep(0.8)  # idle between requests: longer than the header timeout, and that is allowed
            s.sendall(b"GET /v2/health/live HTTP/1.1\r\nHo")  # the next request, half sent
            assert read_answer(s).startswith("HTTP/1.1 408")


def test_many_half_open_connections_do_not_block_a_good_client(store: Path) -> None:
    with serve(make_settings(store, header_timeout_s=30)) as srv:
        host, port = hostport(srv.url)
        with ExitStack() as stack:
            for i in range(500):
                s = stack.enter_context(
                    socket.create_connection((host, port), timeout=30, source_address=(ATTACKER, 0))
                )
                s.sendall(b"GET /v2/health/live HTTP/1.1\r\n" if i % 2 else b"POS")
            good_requests(srv.url, 10)
