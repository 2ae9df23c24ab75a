"""ZenohClient's retry and timeout paths against a scripted Zenoh queryable on loopback (real Zenoh,
no service): 503 reply_err with retry_after_s is retried, silence is a TimeoutError."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import zenoh
from client_testlib import free_port
from terrain_client import Overloaded, RetryPolicy, TimeoutError, ZenohClient

SCAN = np.random.default_rng(0).normal(size=(300, 4)).astype(np.float32)


class ScriptedQueryable:
    """Answers `terrain/*/predict`: the first `n_full` queries with 503 queue_full, then a 2-point
    prediction; with `silent=True` it never answers."""

    def __init__(self, *, n_full: int = 0, silent: bool = False) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        conf.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        self.session = zenoh.open(conf)
        self.n_full, self.silent = n_full, silent
        self.queries: list[tuple[str, float]] = []
        self.lock = threading.Lock()
        self.held: list[zenoh.Query] = []
        self.queryable = self.session.declare_queryable("terrain/*/predict", self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        with self.lock:
            self.queries.append((str(query.selector), time.monotonic()))
            n = len(self.queries)
        if self.silent:
            self.held.append(query)  # a dropped Query would finalise it at once; hold it to stay silent
            return
        if n <= self.n_full:
            query.reply_err(json.dumps({"status": 503, "code": "queue_full", "detail": "queue is full",
                                        "retry_after_s": 0.2}))
            return
        rows = np.array([[1, 2, 0, 0.9], [3, 4, 0, 0.7]], dtype="<f4")
        att = {"model": "pointr-terrain", "version": 3, "fields": ["x", "y", "z", "confidence"], "points": 2,
               "dropped_nonfinite": 0, "timing_ms": {"queue": 1, "preprocess": 2, "inference": 3, "total": 6}}
        query.reply(query.key_expr, rows.tobytes(), attachment=json.dumps(att))

    def close(self) -> None:
        self.held.clear()
        self.queryable.undeclare()
        self.session.close()


@pytest.fixture
def scripted(request):
    q = ScriptedQueryable(**request.param)
    yield q
    q.close()


@pytest.mark.parametrize("scripted", [{"n_full": 2}], indirect=True)
def test_zenoh_503_is_retried_after_the_servers_retry_after(scripted):
    policy = RetryPolicy(max_attempts=5, backoff_s=0.01, jitter=0.0)
    with ZenohClient(connect=[scripted.endpoint], timeout_s=5, retry=policy) as client:
        pred = client.predict(SCAN, deadline_ms=5000)
    assert pred.attempts == 3 and pred.version == 3 and pred.n_predicted == 2
    np.testing.assert_allclose(pred.confidence, [0.9, 0.7], rtol=1e-6)
    gaps = np.diff([t for _, t in scripted.queries])
    assert np.all(gaps >= 0.19), gaps  # waited the 0.2 s Retry-After, not the 10 ms backoff
    assert "deadline_ms=5000" in scripted.queries[0][0] and "fields=xyzi" in scripted.queries[0][0]


@pytest.mark.parametrize("scripted", [{"n_full": 10}], indirect=True)
def test_zenoh_gives_up_with_overloaded(scripted):
    with ZenohClient(connect=[scripted.endpoint], timeout_s=5, retry=RetryPolicy(max_attempts=2)) as client:
        with pytest.raises(Overloaded) as info:
            client.predict(SCAN)
    assert info.value.retry_after_s == 0.2 and info.value.transport == "zenoh" and len(scripted.queries) == 2


@pytest.mark.parametrize("scripted", [{"silent": True}], indirect=True)
def test_zenoh_silence_is_a_timeout(scripted):
    with ZenohClient(connect=[scripted.endpoint], timeout_s=0.5, retry=RetryPolicy.none()) as client:
        t0 = time.monotonic()
        with pytest.raises(TimeoutError):
            client.predict(SCAN)
    assert 0.4 < time.monotonic() - t0 < 3.0
