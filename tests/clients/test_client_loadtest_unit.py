"""The load tester's own logic against in-process fake targets: schedule, stats, no coordinated
omission, closed loop, and the sweep's stopping rule."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest
from terrain_client import Overloaded, Prediction, ServerTiming
from terrain_client._wire import make_call
from terrain_client.loadtest import (
    Sample,
    intended_send_times,
    percentiles,
    run_closed_loop,
    run_open_loop,
    run_sweep,
    summarize,
)

CALLS = [make_call(np.zeros((8, 4)), model="m", version=None, output="predicted", deadline_ms=None)]
PRED = Prediction(predicted_xyz=np.zeros((1, 3), np.float32), confidence=np.ones(1, np.float32), model="m",
                  version=1, timing=ServerTiming(queue_ms=1.0, inference_ms=2.0, total_ms=3.0))


class FakeTarget:
    """A server with `capacity` parallel slots and a fixed service time; request number `stall_at`
    takes `stall_s` instead; every `fail_every`-th request is refused with 503."""

    name = "fake"
    description = "in-process"

    def __init__(self, *, service_s=0.005, capacity=1, stall_at=None, stall_s=0.0, fail_every=None):
        self.service_s, self.stall_at, self.stall_s, self.fail_every = service_s, stall_at, stall_s, fail_every
        self.slots = asyncio.Semaphore(capacity)
        self.n = 0

    async def send(self, call):
        self.n += 1
        n = self.n
        async with self.slots:
            await asyncio.sleep(self.stall_s if n == self.stall_at else self.service_s)
        if self.fail_every and n % self.fail_every == 0:
            raise Overloaded("queue is full", status=503, code="queue_full", retry_after_s=1.0)
        return PRED, time.perf_counter()

    async def close(self):
        pass


def test_schedule_is_evenly_spaced_bounded_and_seeded():
    t = intended_send_times(10, duration_s=2.0)
    assert len(t) == 20 and np.allclose(np.diff(t), 0.1) and t[0] == 0
    assert len(intended_send_times(1000, duration_s=10, max_requests=7)) == 7
    p1 = intended_send_times(50, duration_s=4, arrival="poisson", seed=3)
    assert np.array_equal(p1, intended_send_times(50, duration_s=4, arrival="poisson", seed=3))
    assert np.all(np.diff(p1) > 0) and p1.max() < 4
    with pytest.raises(ValueError, match="duration_s"):
        intended_send_times(1, duration_s=10_000)


def test_percentiles_are_nearest_rank_against_a_sorted_reference():
    values = np.random.default_rng(0).exponential(10, size=1234)
    got = percentiles(values)
    ref = np.sort(values)
    for name, q in (("p50", 50), ("p90", 90), ("p99", 99), ("p99.9", 99.9)):
        rank = int(np.ceil(q / 100 * (len(ref) - 1)))  # "higher": the first sample at or above the quantile
        assert got[name] == pytest.approx(ref[rank], abs=1e-3), name
    assert got["max"] == pytest.approx(ref[-1], abs=1e-3)
    assert percentiles([])["p99"] is None


def test_summary_counts_errors_by_type_and_breaks_down_server_time():
    samples = [Sample(0.0, 0.0, 0.010, True, server_ms={"queue": 1.0, "total": 8.0}),
               Sample(0.1, 0.1, 0.130, True, server_ms={"queue": 3.0, "total": 20.0}),
               Sample(0.2, 0.2, 0.201, False, error="Overloaded", status=503, message="503 queue_full: first"),
               Sample(0.3, 0.3, 0.301, False, error="Overloaded", status=503, message="503 queue_full: second")]
    s = summarize(samples[:3], wall_s=0.5)
    assert s["requests"] == 3 and s["ok"] == 2 and s["errors"] == {"Overloaded": 1}
    assert summarize(samples, wall_s=0.5)["error_examples"] == {"Overloaded": "503 queue_full: first"}
    assert s["error_statuses"] == {"503": 1} and s["error_rate"] == pytest.approx(1 / 3, abs=1e-3)
    assert s["achieved_rps"] == 4.0
    assert s["latency_ms"]["max"] == pytest.approx(30.0)
    assert s["server_timing_ms"]["queue"]["mean"] == 2.0 and s["server_timing_ms"]["total"]["max"] == 20.0


def test_open_loop_charges_a_stall_to_the_requests_queued_behind_it():
    """One slot, 20 req/s, request 3 stalls 0.6 s: the ~12 requests due during the stall must show
    latencies that grow to ~0.6 s even though each one's own service time is 5 ms."""

    async def go():
        target = FakeTarget(capacity=1, stall_at=3, stall_s=0.6)
        return await run_open_loop(target, CALLS, rate_hz=20, duration_s=1.5, max_inflight=1, progress=False)

    res = asyncio.run(go())
    lat = res.summary["latency_ms"]
    svc = res.summary["service_time_ms"]
    assert res.summary["ok"] == 30
    assert lat["max"] >= 550  # the stalled request itself, from its intended time
    assert lat["p90"] >= 200  # the requests that were due during the stall waited too
    assert svc["p50"] < 50  # ... though the server was quick for each of them once sent
    after = sorted((s for s in res.samples if s.intended_s > 0.2), key=lambda s: s.intended_s)
    assert after[0].latency_ms > after[-1].latency_ms  # the backlog drains


def test_closed_loop_is_bounded_by_count_and_counts_errors():
    async def go():
        target = FakeTarget(capacity=4, fail_every=5)
        return await run_closed_loop(target, CALLS, concurrency=4, duration_s=5.0, max_requests=40,
                                     progress=False)

    res = asyncio.run(go())
    assert res.summary["requests"] == 40
    assert res.summary["errors"] == {"Overloaded": 8}
    assert res.summary["achieved_rps"] > 50  # 4 slots of 5 ms


def test_sweep_stops_at_the_first_rate_over_the_slo_and_reports_the_last_good_one():
    """Capacity 1 slot x 20 ms = 50 req/s: 10 and 20 req/s keep p99 near 20 ms; 80 req/s
    overloads and the backlog pushes p99 far past a 60 ms SLO."""

    async def go():
        target = FakeTarget(capacity=1, service_s=0.02)
        return await run_sweep(target, CALLS, slo_p99_ms=60, start_rate_hz=10, factor=2, max_rate_hz=200,
                               step_duration_s=1.0, refine_steps=0, pause_s=0.3, progress=False)

    sweep = asyncio.run(go())
    rates = [s["rate_hz"] for s in sweep["steps"]]
    assert rates == [10, 20, 40, 80] or rates == [10, 20, 40]
    assert sweep["max_sustainable_rps"] in (20, 40)
    assert sweep["steps"][-1]["sustainable"] is False
    assert sweep["steps"][-1]["latency_ms"]["p99"] > 60


def test_http_target_splits_its_connections_into_small_pools() -> None:
    """httpcore scans a whole pool on every event, so the HTTP target uses pools of at most 32."""
    from terrain_client.loadtest._targets import POOL_SHARD, HttpTarget, shard_sizes

    assert shard_sizes(1) == [1] and shard_sizes(32) == [32] and shard_sizes(33) == [17, 16]
    assert shard_sizes(512) == [POOL_SHARD] * 16 and shard_sizes(70) == [24, 23, 23]
    for total in range(1, 300):
        sizes = shard_sizes(total)
        assert sum(sizes) == total and max(sizes) <= POOL_SHARD and max(sizes) - min(sizes) <= 1
    with pytest.raises(ValueError, match="total >= 1"):
        shard_sizes(0)
    target = HttpTarget("http://127.0.0.1:9", max_connections=70)
    try:
        assert len(target._clients) == 3
        assert [next(target._turn) for _ in range(6)] == target._clients * 2  # taken in turn
    finally:
        asyncio.run(target.close())
