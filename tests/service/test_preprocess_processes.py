"""TERRAIN_PREPROCESS_PROCESSES: preprocessing in worker processes gives the thread pool's answers, its
errors, and survives a worker that dies (503 preprocess_unavailable, then new workers)."""

import os
import signal
import time
from pathlib import Path

import httpx
import numpy as np
from svc_testlib import make_settings, serve

OCTET = {"Content-Type": "application/octet-stream"}


def _post(url: str, body: bytes, output: str = "predicted") -> httpx.Response:
    return httpx.post(f"{url}/v1/models/pointr-terrain/predict?output={output}", content=body, headers=OCTET,
                      timeout=60)


def test_worker_processes_answer_as_threads_do(store: Path, real_scan: np.ndarray) -> None:
    body = real_scan.tobytes()
    answers = {}
    for processes in (False, True):
        with serve(make_settings(store, preprocess_processes=processes)) as srv:
            pool = srv.runtime.pipeline._pool
            assert type(pool).__name__ == ("ProcessPoolExecutor" if processes else "ThreadPoolExecutor")
            answers[processes] = [_post(srv.url, body, out).content for out in ("predicted", "extended")]
            few = _post(srv.url, real_scan[:10].tobytes())
            assert few.status_code == 422 and few.json()["code"] == "too_few_points"
    assert answers[True] == answers[False] and len(answers[True][0]) > 0


def test_a_dead_worker_process_costs_a_retry_not_the_service(store: Path, real_scan: np.ndarray) -> None:
    body = real_scan.tobytes()
    with serve(make_settings(store, preprocess_processes=True)) as srv:
        assert _post(srv.url, body).status_code == 200
        old = srv.runtime.pipeline._pool
        for pid in list(old._processes):  # type: ignore[attr-defined]
            os.kill(pid, signal.SIGKILL)
        time.sleep(0.5)  # the pool notices its workers are gone
        codes = []
        for _ in range(5):
            r = _post(srv.url, body)
            if r.status_code == 200:
                break
            codes.append((r.status_code, r.json()["code"], r.headers.get("Retry-After")))
        assert r.status_code == 200, codes
        # the request that finds the pool broken is told so; one arriving while new workers start, not_ready
        assert codes and codes[0] == (503, "preprocess_unavailable", "1"), codes
        assert all(c in ((503, "preprocess_unavailable", "1"), (503, "not_ready", "1")) for c in codes), codes
        assert srv.runtime.pipeline._pool is not old
