"""SIGTERM under load over kept-alive connections: every request that reached the server is answered
(issue 11, item 7), and answers sent while draining carry `Connection: close`. A real `python -m service`.

A request counts as unanswered when the client had sent it on an open connection and the connection
closed without a response (httpx RemoteProtocolError / ReadError / WriteError). A refused connection
(ConnectError, the listener is closed) never reached the server: the client retries elsewhere.
"""

from __future__ import annotations

import signal
import socket
import threading
from pathlib import Path

import httpx
import numpy as np
from net_testlib import read_response
from service_proc import ServiceProcess
from svc_testlib import FIXTURE_MODEL, wait_for

PREDICT = f"/v1/models/{FIXTURE_MODEL}/predict"
UNANSWERED = (httpx.RemoteProtocolError, httpx.ReadError, httpx.WriteError)


def run_once(store: Path, log: Path, n_clients: int = 4) -> dict[str, int]:
    svc = ServiceProcess(
        store,
        log,
        timeout_s=120,
        TERRAIN_ZENOH_ENABLED="false",
        TERRAIN_WARMUP="false",
        TERRAIN_TORCH_THREADS="1",
        TERRAIN_DRAIN_S="1.0",
    )
    body = np.random.default_rng(0).uniform(-20, 20, (3000, 4)).astype(np.float32).tobytes()
    counts = {"ok": 0, "ok_close": 0, "unanswered": 0, "refused": 0, "other": 0}
    lock = threading.Lock()
    started = threading.Event()

    def client() -> None:
        with httpx.Client(base_url=svc.url, timeout=30) as c:
            while True:
                try:
                    r = c.post(PREDICT, content=body, headers={"Content-Type": "application/octet-stream"})
                except httpx.ConnectError:
                    key = "refused"
                except UNANSWERED:
                    key = "unanswered"
                else:
                    key = (
                        "other"
                        if r.status_code != 200
                        else ("ok_close" if r.headers.get("connection", "").lower() == "close" else "ok")
                    )
                with lock:
                    counts[key] += 1
                    if counts["ok"] >= 4 * n_clients:
                        started.set()
                if key in ("refused", "unanswered"):
                    return

    threads = [threading.Thread(target=client) for _ in range(n_clients)]
    try:
        for t in threads:
            t.start()
        wait_for(started.is_set, "every client under way")
        svc.proc.send_signal(signal.SIGTERM)
        for t in threads:
            t.join(60)
        svc.proc.wait(60)
    finally:
        svc.stop()
    return counts


def test_sigterm_under_keep_alive_load_leaves_no_request_unanswered(store: Path, tmp_path: Path) -> None:
    runs = [run_once(store, tmp_path / f"service{i}.log") for i in range(3)]
    logs = "\n".join((tmp_path / f"service{i}.log").read_text()[-2000:] for i in range(3))
    assert all(r["unanswered"] == 0 for r in runs), (runs, logs)
    assert all(r["other"] == 0 and r["refused"] == 4 for r in runs), runs  # each client ends at the closed door
    # requests that arrived after SIGTERM were answered and told to reconnect
    assert sum(r["ok_close"] for r in runs) >= 1, runs
    assert "draining" in logs


def test_a_request_on_an_idle_kept_alive_connection_after_sigterm_is_answered(store: Path, tmp_path: Path) -> None:
    """The deterministic form of the race: without the drain, uvicorn closes the idle connection at once."""
    log = tmp_path / "service.log"
    svc = ServiceProcess(
        store,
        log,
        timeout_s=120,
        TERRAIN_ZENOH_ENABLED="false",
        TERRAIN_WARMUP="false",
        TERRAIN_TORCH_THREADS="1",
        TERRAIN_DRAIN_S="5",
    )
    request = b"GET /v2/health/live HTTP/1.1\r\nHost: x\r\n\r\n"
    try:
        host, port = svc.url.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=30) as s:
            s.sendall(request)
            first = read_response(s)
            assert first.startswith(b"HTTP/1.1 200") and b"connection: close" not in first.lower()
            svc.proc.send_signal(signal.SIGTERM)
            wait_for(lambda: "draining 1 connection" in log.read_text(), "the drain to begin")
            s.sendall(request)  # on the kept-alive connection, after the listener closed
            answer = read_response(s)
        assert answer.startswith(b"HTTP/1.1 200") and b"connection: close" in answer.lower(), answer
        svc.proc.wait(60)  # the drain ends early once its last connection closed
    finally:
        svc.stop()
