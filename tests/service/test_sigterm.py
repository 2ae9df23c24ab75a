"""`python -m service` as a real process: starts with env configuration, and SIGTERM loses no accepted request."""

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import numpy as np
from svc_testlib import FIXTURE_MODEL, free_port, wait_for

REPO = Path(__file__).resolve().parents[2]


def test_sigterm_finishes_accepted_requests(store: Path, real_scan: np.ndarray, tmp_path: Path) -> None:
    port = free_port()
    env = {
        **os.environ,
        "TERRAIN_MODEL_STORE": str(store),
        "TERRAIN_HTTP_PORT": str(port),
        "TERRAIN_ZENOH_ENABLED": "false",
        "TERRAIN_WARMUP": "false",
        "TERRAIN_TORCH_THREADS": "1",
        # a partial batch waits 1.5 s: the requests are certainly still in the batcher when SIGTERM arrives
        "TERRAIN_MAX_QUEUE_DELAY_MS": "1500",
        "TERRAIN_MAX_BATCH_SIZE": "16",
    }
    log = open(tmp_path / "service.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "service"], cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        def ready() -> bool:
            assert proc.poll() is None, (tmp_path / "service.log").read_text()
            try:
                return httpx.get(url + "/v2/health/ready", timeout=5).status_code == 200
            except httpx.HTTPError:
                return False

        wait_for(ready, "the service to become ready", timeout_s=120)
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
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
    text = (tmp_path / "service.log").read_text()
    assert results == [200] * 6, text
    assert proc.returncode in (0, -signal.SIGTERM), text
    assert "Shutting down" in text and "service stopped" in text
