"""Concurrent HTTP clients are served in shared batches, with the results of single calls."""

import threading
from pathlib import Path

import httpx
import numpy as np
from svc_testlib import FIXTURE_MODEL, gate_inference, make_settings, serve, wait_for

OCTET = {"Content-Type": "application/octet-stream"}


def test_concurrent_http_requests_share_batches_and_equal_single_calls(store: Path, real_scan: np.ndarray) -> None:
    scans = [real_scan[i::8].copy() for i in range(8)]
    with serve(make_settings(store, max_batch_size=8)) as srv:
        url = f"{srv.url}/v1/models/{FIXTURE_MODEL}/predict"
        singles = [httpx.post(url, content=s.tobytes(), headers=OCTET, timeout=60).content for s in scans]
        gate = gate_inference(srv.runtime)  # hold the first forward: the others must meet in the queue
        results: dict[int, httpx.Response] = {}

        def send(i: int) -> None:  # no assert here: a failure in a thread would not fail the test
            results[i] = httpx.post(url, content=scans[i].tobytes(), headers=OCTET, timeout=60)

        threads = [threading.Thread(target=send, args=(i,)) for i in range(8)]
        for t in threads:
            t.start()
        batcher = srv.runtime.pipeline.batcher
        wait_for(lambda: gate.entered.is_set() and gate.batch_sizes[0] + batcher.depth == 8,
                 "all 8 requests in the batcher")
        gate.release.set()
        for t in threads:
            t.join(60)
        metrics = httpx.get(srv.url + "/metrics").text
    assert {i: r.status_code for i, r in results.items()} == {i: 200 for i in range(8)}
    assert sum(gate.batch_sizes) == 8 and max(gate.batch_sizes) > 1
    count = next(line for line in metrics.splitlines() if line.startswith("terrain_batch_size_count"))
    total = next(line for line in metrics.splitlines() if line.startswith("terrain_batch_size_sum"))
    assert float(total.split()[-1]) == 16 and float(count.split()[-1]) == 8 + len(gate.batch_sizes)
    for i, single in enumerate(singles):
        a = np.frombuffer(single, "<f4").reshape(-1, 4)
        b = np.frombuffer(results[i].content, "<f4").reshape(-1, 4)
        assert a.shape == b.shape
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-5)


def test_two_inference_workers_answer_concurrent_requests_as_one_does(store: Path, real_scan: np.ndarray) -> None:
    scans = [real_scan[i::6].copy() for i in range(6)]
    with serve(make_settings(store, max_batch_size=1)) as srv:
        url = f"{srv.url}/v1/models/{FIXTURE_MODEL}/predict"
        singles = [httpx.post(url, content=s.tobytes(), headers=OCTET, timeout=60).content for s in scans]
    with serve(make_settings(store, max_batch_size=1, inference_workers=2)) as srv:
        url = f"{srv.url}/v1/models/{FIXTURE_MODEL}/predict"
        results: dict[int, httpx.Response] = {}

        def send(i: int) -> None:
            results[i] = httpx.post(url, content=scans[i].tobytes(), headers=OCTET, timeout=60)

        threads = [threading.Thread(target=send, args=(i,)) for i in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        names = sorted(t.name for t in threading.enumerate() if t.name.startswith("inference"))
    assert names == ["inference-0", "inference-1"]
    assert {i: r.status_code for i, r in results.items()} == {i: 200 for i in range(6)}
    for i, single in enumerate(singles):
        np.testing.assert_allclose(np.frombuffer(results[i].content, "<f4"), np.frombuffer(single, "<f4"),
                                   rtol=1e-5, atol=1e-5)
