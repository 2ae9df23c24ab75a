"""ZenohTransport's threading and lifecycle, against a controllable pipeline on a real Zenoh link.

The end-to-end answers are tested against the real service in test_zenoh.py; here a fake pipeline
(which can block, fail or count its concurrent calls) proves what the real one cannot show
deterministically: Zenoh's callback thread is never blocked by a prediction, every query is
finalized even when the pipeline raises, and `stop()` answers the queries it had accepted.
"""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import zenoh
from svc_testlib import free_port, open_zenoh_client, wait_for

from service.config import Settings
from service.contract import PredictRequest, PredictResult, decode_points
from service.errors import ServiceError
from service.metrics import Metrics
from service.zenoh_transport import ZenohTransport, zenoh_config

pytestmark = pytest.mark.timeout(60)
SCAN = np.arange(400 * 4, dtype="<f4").reshape(400, 4)


class _Store:
    def get(self, name: str, version: int | None = None) -> object:
        if name != "m":
            raise ServiceError(404, "unknown_model", f"unknown model {name!r}")
        return object()

    def metric_labels(self, name: object, version: int | None = None, *, xyz_only: bool = False) -> tuple[str, str]:
        return ("m", "7") if name == "m" else ("_unknown", "")


@dataclass
class FakePipeline:
    """`predict` checks and decodes like the real one, waits for `release` (when set), then answers the
    input's first row, or raises `fail`."""

    release: threading.Event | None = None
    fail: BaseException | None = None
    store: _Store = field(default_factory=_Store)
    started: threading.Semaphore = field(default_factory=lambda: threading.Semaphore(0))
    active: int = 0
    max_active: int = 0

    async def predict(self, req: PredictRequest, scan: bytes) -> list[PredictResult]:
        self.store.get(req.model, req.version)
        points = decode_points(scan, req.fields)
        self.active += 1
        self.max_active = max(self.max_active, self.active)
        self.started.release()
        try:
            if self.release is not None:
                await asyncio.to_thread(self.release.wait, 20)
            if self.fail is not None:
                raise self.fail
            rows = np.concatenate([points[:1, :3], [[1.0]]], axis=1).astype(np.float32)
            timing = {"queue": 0.0, "preprocess": 0.0, "inference": 0.0, "total": 0.0}
            return [PredictResult(rows, ("x", "y", "z", "confidence"), req.model, 7, 0, timing) for _ in req.outputs]
        finally:
            self.active -= 1


@dataclass
class Running:
    transport: ZenohTransport
    pipeline: FakePipeline
    metrics: Metrics
    client: zenoh.Session


@pytest.fixture
def make_running(tmp_path: Path) -> Iterator[object]:
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    started: list[Running] = []

    def make(pipeline: FakePipeline, **overrides: object) -> Running:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        settings = Settings(model_store=tmp_path, zenoh_listen=[endpoint], graceful_timeout_s=20, **overrides)
        metrics = Metrics()
        transport = ZenohTransport(settings, pipeline, loop, metrics)
        transport.start()
        # returned once the queryable (and the stream subscriber, when on) is declared to the client
        stream_key = "robot/probe/lidar/points" if settings.zenoh_stream_enabled else None
        client = open_zenoh_client(endpoint, queryable_key="terrain/m/predict", stream_key=stream_key)
        running = Running(transport, pipeline, metrics, client)
        started.append(running)
        return running

    yield make
    for r in started:
        if r.pipeline.release is not None:
            r.pipeline.release.set()
        r.client.close()
        r.transport.stop(timeout_s=5)
    loop.call_soon_threadsafe(loop.stop)
    thread.join(timeout=10)
    loop.close()


def _outcome(reply: zenoh.Reply) -> str:
    return "ok" if reply.ok is not None else json.loads(reply.err.payload.to_bytes())["code"]


def test_queries_run_concurrently_not_on_zenohs_callback_thread(make_running) -> None:  # type: ignore[no-untyped-def]
    r = make_running(FakePipeline(release=threading.Event()))
    handlers = [r.client.get("terrain/m/predict", payload=SCAN.tobytes(), timeout=20) for _ in range(4)]
    for _ in range(4):  # all four are inside the pipeline at once: no callback is waiting for a prediction
        assert r.pipeline.started.acquire(timeout=10)
    assert r.pipeline.max_active == 4
    r.pipeline.release.set()  # type: ignore[union-attr]
    replies = [list(h) for h in handlers]
    assert [len(x) for x in replies] == [1, 1, 1, 1]
    for (reply,) in replies:
        assert reply.ok is not None
        np.testing.assert_array_equal(np.frombuffer(reply.ok.payload.to_bytes(), "<f4"), [0, 1, 2, 1])
        att = json.loads(reply.ok.attachment.to_bytes())
        assert (att["model"], att["version"], att["points"]) == ("m", 7, 1)


def test_an_unexpected_pipeline_error_is_a_500_reply_not_a_hanging_query(make_running) -> None:  # type: ignore[no-untyped-def]
    r = make_running(FakePipeline(fail=RuntimeError("boom")))
    (reply,) = list(r.client.get("terrain/m/predict", payload=SCAN.tobytes(), timeout=20))
    err = json.loads(reply.err.payload.to_bytes())
    # the exception's text stays in the log: a reply must not hand internals to whoever caused it
    assert err == {"status": 500, "code": "internal_error", "detail": "unexpected server error (logged)"}


def test_refused_queries_are_recorded_once_in_metrics(make_running) -> None:  # type: ignore[no-untyped-def]
    r = make_running(FakePipeline())
    (reply,) = list(r.client.get("terrain/nope/predict", payload=SCAN.tobytes(), timeout=20))
    assert _outcome(reply) == "unknown_model"
    (reply,) = list(r.client.get("terrain/m/predict", payload=b"\x00" * 5, timeout=20))
    assert _outcome(reply) == "bad_length"
    (reply,) = list(r.client.get("terrain/m/predict?output=both", payload=SCAN.tobytes(), timeout=20))
    assert _outcome(reply) == "bad_parameter"
    (reply,) = list(r.client.get("terrain/m/predict", payload=SCAN.tobytes(), timeout=20))
    assert _outcome(reply) == "ok"
    reg = r.metrics.registry
    for code in ("unknown_model", "bad_length", "bad_parameter"):
        assert reg.get_sample_value("terrain_rejections_total", {"transport": "zenoh", "reason": code}) == 1
    ok = {"transport": "zenoh", "model": "m", "version": "7", "outcome": "ok"}
    assert reg.get_sample_value("terrain_request_duration_seconds_count", ok) == 1


def test_stop_answers_accepted_queries_then_refuses(make_running) -> None:  # type: ignore[no-untyped-def]
    r = make_running(FakePipeline(release=threading.Event()))
    handler = r.client.get("terrain/m/predict", payload=SCAN.tobytes(), timeout=20)
    assert r.pipeline.started.acquire(timeout=10)
    querier = r.client.declare_querier("terrain/m/predict")
    wait_for(lambda: querier.matching_status.matching, "the client to see the queryable", 10)
    stopper = threading.Thread(target=r.transport.stop)
    stopper.start()
    # stop() has stopped accepting (the queryable is gone) and now waits: the held query keeps it alive
    wait_for(lambda: not querier.matching_status.matching, "stop() to undeclare the queryable", 10)
    assert stopper.is_alive(), "stop() waits for the query in flight"
    querier.undeclare()
    r.pipeline.release.set()  # type: ignore[union-attr]
    replies = list(handler)
    stopper.join(timeout=10)
    assert not stopper.is_alive()
    assert [_outcome(x) for x in replies] == ["ok"]
    assert list(r.client.get("terrain/m/predict", payload=SCAN.tobytes(), timeout=2)) == []  # nobody serves


def test_stream_errors_are_counted_by_reason(make_running) -> None:  # type: ignore[no-untyped-def]
    r = make_running(FakePipeline(fail=ServiceError(503, "queue_full", "queue holds 64 requests", 1.0)),
                     zenoh_stream_model="m")
    r.client.put("robot/r9/lidar/points", SCAN.tobytes())
    reg = r.metrics.registry
    counted = {"reason": "queue_full"}
    wait_for(lambda: reg.get_sample_value("terrain_stream_frames_dropped_total", counted) == 1,
             "the refused stream scan to be counted", 10)
    r.pipeline.fail = None  # the stream goes on once the service has room again
    got: list[str] = []
    sub = r.client.declare_subscriber("robot/r9/terrain/predicted", lambda s: got.append(str(s.key_expr)))
    # no sleep: the subscriber's declaration goes out on the same link before the put
    r.client.put("robot/r9/lidar/points", SCAN.tobytes(), attachment=b'{"seq": 2}')
    wait_for(lambda: bool(got), "a prediction after the stream recovered", 10)
    sub.undeclare()
    assert got == ["robot/r9/terrain/predicted"]


@pytest.mark.parametrize("streams_on", [True, False])
def test_streams_can_be_switched_off_while_the_queryable_serves(make_running, streams_on: bool) -> None:  # type: ignore[no-untyped-def]
    """A scan put before a query reaches the pipeline before that query when streams are on (the control:
    one link delivers in order, and both go through the loop's FIFO), so when they are off, the query's
    answer is the event that proves the scan would have arrived by then: no sleep needed."""
    r = make_running(FakePipeline(), zenoh_stream_enabled=streams_on, zenoh_stream_model="m")
    r.client.put("robot/r1/lidar/points", SCAN.tobytes())
    (reply,) = list(r.client.get("terrain/m/predict", payload=SCAN.tobytes(), timeout=20))
    assert _outcome(reply) == "ok"
    entered = 0
    while r.pipeline.started.acquire(timeout=0):
        entered += 1
    assert entered == (2 if streams_on else 1), "the stream scan reaches the pipeline exactly when streams are on"


def test_session_config_from_settings(tmp_path: Path) -> None:
    conf = zenoh_config(Settings(model_store=tmp_path))
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("connect/endpoints")) == []
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    conf = zenoh_config(
        Settings(
            model_store=tmp_path,
            zenoh_mode="client",
            zenoh_connect=["tcp/10.0.0.1:7447"],
            zenoh_multicast_scouting=True,
        )
    )
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True


def test_an_unusable_listen_endpoint_fails_start_with_the_setting_named(tmp_path: Path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    loop = asyncio.new_event_loop()
    try:
        with zenoh.open(zenoh_config(Settings(model_store=tmp_path, zenoh_listen=[endpoint]))):  # the port is taken
            transport = ZenohTransport(
                Settings(model_store=tmp_path, zenoh_listen=[endpoint]), FakePipeline(), loop, Metrics()
            )
            with pytest.raises(RuntimeError, match="TERRAIN_ZENOH_LISTEN"):
                transport.start()
    finally:
        loop.close()


def test_streams_beyond_zenoh_max_streams_are_dropped_and_counted(make_running) -> None:  # type: ignore[no-untyped-def]
    """TERRAIN_ZENOH_MAX_STREAMS bounds the robots served at once (and so the streams' memory)."""
    r = make_running(FakePipeline(release=threading.Event()), zenoh_stream_model="m", zenoh_max_streams=1)
    r.client.put("robot/r1/lidar/points", SCAN.tobytes())  # held in the pipeline: r1's stream stays active
    assert r.pipeline.started.acquire(timeout=10)
    r.client.put("robot/r2/lidar/points", SCAN.tobytes())  # a second robot while r1 is served
    reg = r.metrics.registry
    wait_for(lambda: reg.get_sample_value("terrain_stream_frames_dropped_total", {"reason": "too_many_streams"}) == 1,
             "the second robot's scan to be dropped as too_many_streams", 10)
    r.pipeline.release.set()
