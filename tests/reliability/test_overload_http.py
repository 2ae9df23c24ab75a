"""The wait budget at the HTTP door: a request that would wait too long is refused with 503 + Retry-After
before its body is read, while the accepted ones are answered (the rule itself: test_admission_rule.py)."""

from __future__ import annotations

import socket
import threading
from pathlib import Path

import httpx
from net_testlib import read_answer, scan_bytes
from svc_testlib import FIXTURE_MODEL, gate_inference, make_settings, serve, wait_for

PREDICT = f"/v1/models/{FIXTURE_MODEL}/predict"


def test_a_request_over_the_wait_budget_is_refused_before_its_body(store: Path) -> None:
    settings = make_settings(store, max_batch_size=1, preprocess_workers=1, max_queue_wait_ms=500)
    with serve(settings) as srv:
        pipeline = srv.runtime.pipeline
        gate = gate_inference(srv.runtime)
        codes: list[int] = []

        def send() -> None:
            r = httpx.post(
                srv.url + PREDICT,
                content=scan_bytes(),
                timeout=60,
                headers={"Content-Type": "application/octet-stream"},
            )
            codes.append(r.status_code)

        held = [threading.Thread(target=send) for _ in range(2)]  # min_inflight = 1 + 1: the budget applies
        for t in held:
            t.start()
        wait_for(lambda: pipeline.inflight == 2 and gate.entered.is_set(), "two requests in flight")
        pipeline.admission_control.service_s = 1.0  # as measured on a slow machine: 1 s per request
        host, port = srv.url.removeprefix("http://").split(":")
        with socket.create_connection((host, int(port)), timeout=30) as s:
            s.sendall(
                f"POST {PREDICT} HTTP/1.1\r\nHost: x\r\nContent-Type: application/octet-stream\r\n"
                "Content-Length: 32000\r\n\r\n".encode()
            )  # no body: the answer must not wait for it
            answer = read_answer(s)
        gate.release.set()
        for t in held:
            t.join(60)
    assert answer.startswith("HTTP/1.1 503") and "queue_full" in answer and "about 3000 ms" in answer, answer
    assert "retry-after: 3" in answer.lower()
    assert codes == [200, 200]
