"""`python -m service` as a real process: starts with env configuration, and SIGTERM loses no accepted request."""

import signal
import threading
from pathlib import Path

import httpx
import numpy as np
from service_proc import ServiceProcess
from svc_testlib import FIXTURE_MODEL, wait_for


def test_sigterm_finishes_accepted_requests(store: Path, real_scan: np.ndarray, tmp_path: Path) -> None:
    svc = ServiceProcess(
        store, tmp_path / "service.log", timeout_s=120,
        TERRAIN_ZENOH_ENABLED="false", TERRAIN_WARMUP="false", TERRAIN_TORCH_THREADS="1",
        # a partial batch waits 1.5 s: the requests are certainly still in the batcher when SIGTERM arrives
        TERRAIN_MAX_QUEUE_DELAY_MS="1500", TERRAIN_MAX_BATCH_SIZE="16", TERRAIN_MAX_QUEUE_WAIT_MS="0",
    )
    proc, url = svc.proc, svc.url
    try:
        body = real_scan[:20000].tobytes()
        results: list[int] = []

        def send() -> None:
            r = httpx.post(f"{url}/v1/models/{FIXTURE_MODEL}/predict", content=body,
                           headers={"Content-Type": "application/octet-stream"}, timeout=60)
            results.append(r.status_code)

        threads = [threading.Thread(target=send) for _ in range(6)]
        for t in threads:
            t.start()

        def queued() -> bool:
            text = httpx.get(url + "/metrics", timeout=5).text
            return "terrain_queue_depth 6.0" in text

        wait_for(queued, "6 accepted requests waiting in the batcher")
        proc.send_signal(signal.SIGTERM)
        for t in threads:
            t.join(60)
        proc.wait(60)
    finally:
        svc.stop()
    text = (tmp_path / "service.log").read_text()
    assert results == [200] * 6, text
    assert proc.returncode in (0, -signal.SIGTERM), text
    assert "Shutting down" in text and "service stopped" in text
