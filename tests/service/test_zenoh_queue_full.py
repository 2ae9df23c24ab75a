"""A full inference queue over Zenoh, end to end: the real runtime (HTTP and Zenoh in one process), the
inference thread held by a gate so the queue fills deterministically, a second Zenoh session as the robot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from svc_testlib import FIXTURE_MODEL, free_port, gate_inference, make_settings, open_zenoh_client, serve, wait_for

pytestmark = pytest.mark.timeout(120)
KEY = f"terrain/{FIXTURE_MODEL}/predict"


def _scan(n: int = 3000, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    xyz = np.column_stack([rng.uniform(1, 50, n), rng.uniform(-25, 25, n), rng.uniform(-1.9, 2, n)])
    return np.column_stack([xyz, np.zeros(n)]).astype("<f4").tobytes()


def _one(handler) -> object:  # type: ignore[no-untyped-def]
    replies = list(handler)
    assert len(replies) == 1, f"expected exactly one reply, got {len(replies)}"
    return replies[0]


def test_a_full_queue_is_reply_err_503_queue_full_with_retry_after_and_the_service_recovers(store: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    settings = make_settings(
        store, max_batch_size=1, max_queue=1, zenoh_enabled=True, zenoh_listen=[endpoint], zenoh_stream_enabled=False
    )
    scan = _scan()
    with serve(settings) as srv:
        session = open_zenoh_client(endpoint, queryable_key=KEY)
        try:
            gate = gate_inference(srv.runtime)
            first = session.get(KEY, payload=scan, timeout=60)
            wait_for(gate.entered.is_set, "the first query to reach the inference thread")
            second = session.get(KEY, payload=scan, timeout=60)
            wait_for(lambda: srv.runtime.pipeline.batcher.depth == 1, "the second query to wait in the queue")

            refused = _one(session.get(KEY, payload=scan, timeout=60))
            assert refused.err is not None, "a query beyond the queue's limit must be refused"
            err = json.loads(refused.err.payload.to_bytes())
            assert (err["status"], err["code"]) == (503, "queue_full"), err
            assert "maximum of 1 requests" in err["detail"], err
            # no batch has finished yet, so the batcher's estimate is its floor of one second
            assert err["retry_after_s"] == 1.0, err
            reg = srv.runtime.metrics.registry
            assert reg.get_sample_value("terrain_rejections_total", {"transport": "zenoh", "reason": "queue_full"}) == 1

            gate.release.set()
            answers = [_one(first), _one(second)]
            assert all(a.ok is not None for a in answers), [a.err.payload.to_bytes() for a in answers if a.err]
            again = _one(session.get(KEY, payload=scan, timeout=60))  # room again: answered normally
            assert again.ok is not None, again.err.payload.to_bytes()
        finally:
            session.close()
    rows = [np.frombuffer(a.ok.payload.to_bytes(), "<f4").reshape(-1, 4) for a in (*answers, again)]
    assert len(rows[0]) > 0
    for r in rows[1:]:  # the same scan gives the same rows, before and after the refusal
        np.testing.assert_array_equal(r, rows[0])
    assert gate.batch_sizes == [1, 1, 1]
