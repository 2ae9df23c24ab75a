"""The batch collector's rule (pure) and the Batcher around it (thread, bounded queue, deadlines)."""

import threading
import time

import pytest

from service.batcher import Batcher, Pending, collect_batch
from service.errors import ServiceError


def p(key: object, t: float, deadline: float | None = None) -> Pending:
    return Pending(key=key, payload=None, enqueued_at=t, deadline=deadline)


def test_full_batch_runs_at_once() -> None:
    pending = [p("a", 10.0 + i * 0.001) for i in range(5)]
    col = collect_batch(pending, now=10.004, max_batch_size=4, max_delay_s=1.0)
    assert col.batch == pending[:4] and col.remaining == pending[4:] and col.expired == []


def test_partial_batch_waits_until_the_oldest_is_due() -> None:
    pending = [p("a", 10.0), p("a", 10.002)]
    col = collect_batch(pending, now=10.003, max_batch_size=8, max_delay_s=0.005)
    assert col.batch == [] and col.remaining == pending
    assert col.wait_s == pytest.approx(0.002)
    col = collect_batch(pending, now=10.005, max_batch_size=8, max_delay_s=0.005)
    assert col.batch == pending and col.remaining == []


def test_batches_never_mix_model_versions() -> None:
    a1, b1, a2 = p(("m", 1), 1.0), p(("m", 2), 1.001), p(("m", 1), 1.002)
    col = collect_batch([a1, b1, a2], now=2.0, max_batch_size=8, max_delay_s=0.005)
    assert col.batch == [a1, a2] and col.remaining == [b1]


def test_a_full_group_runs_before_an_older_partial_one() -> None:
    old = p("b", 1.0)
    full = [p("a", 1.001 + i * 0.001) for i in range(3)]
    col = collect_batch([old, *full], now=1.004, max_batch_size=3, max_delay_s=1.0)
    assert col.batch == full and col.remaining == [old]


def test_expired_requests_are_returned_separately_and_not_run() -> None:
    late, ok = p("a", 1.0, deadline=1.5), p("a", 1.1, deadline=9.0)
    col = collect_batch([late, ok], now=2.0, max_batch_size=8, max_delay_s=0.005)
    assert col.expired == [late] and col.batch == [ok]


def test_wait_is_cut_short_by_the_next_deadline() -> None:
    col = collect_batch([p("a", 1.0, deadline=1.001)], now=1.0, max_batch_size=8, max_delay_s=0.5)
    assert col.batch == [] and col.wait_s == pytest.approx(0.001)


def test_nothing_pending_waits_for_an_arrival() -> None:
    col = collect_batch([], now=1.0, max_batch_size=8, max_delay_s=0.5)
    assert col.batch == [] and col.wait_s is None


def _blocking_batcher(
    max_queue: int, max_batch_size: int = 1
) -> tuple[Batcher, threading.Event, threading.Event, list]:
    entered, release = threading.Event(), threading.Event()
    batches: list[list[int]] = []

    def run(batch: list[Pending]) -> list[int]:
        entered.set()
        release.wait(30)
        batches.append([x.payload for x in batch])
        return [x.payload * 10 for x in batch]

    b = Batcher(run, max_batch_size=max_batch_size, max_delay_s=0.0, max_queue=max_queue)
    b.start()
    return b, entered, release, batches


def test_bounded_queue_refuses_with_503_and_retry_after() -> None:
    b, entered, release, _ = _blocking_batcher(max_queue=2)
    try:
        first = b.submit("k", 1)
        assert entered.wait(10)  # the inference thread is busy with `first`
        queued = [b.submit("k", 2), b.submit("k", 3)]
        with pytest.raises(ServiceError) as exc:
            b.submit("k", 4)
        assert exc.value.status == 503 and exc.value.code == "queue_full"
        assert exc.value.retry_after_s is not None and exc.value.retry_after_s >= 1
        assert "maximum of 2" in exc.value.detail
    finally:
        release.set()
    assert first.result(10) == 10 and [f.result(10) for f in queued] == [20, 30]
    b.stop()


def test_request_whose_deadline_passes_in_the_queue_gets_504_and_never_runs() -> None:
    b, entered, release, batches = _blocking_batcher(max_queue=4, max_batch_size=4)
    try:
        first = b.submit("k", 1)
        assert entered.wait(10)
        deadline = time.monotonic() + 0.01
        doomed = b.submit("k", 2, deadline=deadline)
        kept = b.submit("k", 3)
        while time.monotonic() <= deadline:  # let it expire while the thread is busy
            time.sleep(0.005)
    finally:
        release.set()
    assert first.result(10) == 10 and kept.result(10) == 30
    with pytest.raises(ServiceError) as exc:
        doomed.result(10)
    assert exc.value.status == 504 and exc.value.code == "deadline_exceeded"
    assert all(2 not in batch for batch in batches)
    b.stop()


def test_batches_form_under_load_and_results_map_back_in_order() -> None:
    b, entered, release, batches = _blocking_batcher(max_queue=16, max_batch_size=4)
    first = b.submit("k", 0)
    assert entered.wait(10)
    futs = [b.submit("k", i) for i in range(1, 9)]
    release.set()
    assert [f.result(10) for f in futs] == [10 * i for i in range(1, 9)]
    assert first.result(10) == 0
    assert batches[1:] == [[1, 2, 3, 4], [5, 6, 7, 8]]
    b.stop()


def test_failing_batch_fails_its_requests_not_the_thread() -> None:
    calls = []

    def run(batch: list[Pending]) -> list[int]:
        calls.append(len(batch))
        if len(calls) == 1:
            raise RuntimeError("boom")
        return [1 for _ in batch]

    b = Batcher(run, max_batch_size=1, max_delay_s=0.0, max_queue=4)
    b.start()
    with pytest.raises(ServiceError, match="boom"):
        b.submit("k", None).result(10)
    assert b.submit("k", None).result(10) == 1
    b.stop()


def test_stop_runs_what_was_queued_then_refuses() -> None:
    b, entered, release, _ = _blocking_batcher(max_queue=8, max_batch_size=8)
    first = b.submit("k", 1)
    assert entered.wait(10)
    b.max_delay_s = 60.0  # a partial batch would now wait a minute; stop() must not
    second = b.submit("k", 2)
    stopper = threading.Thread(target=b.stop)
    stopper.start()
    release.set()
    stopper.join(30)
    assert first.result(0) == 10 and second.result(0) == 20
    with pytest.raises(ServiceError) as exc:
        b.submit("k", 3)
    assert exc.value.code == "shutting_down"


def test_batch_boundaries_exactly_at_the_size_and_the_delay() -> None:
    # exactly max_batch_size requests run at once, long before the window closes; one fewer waits
    four = [p("a", 10.0 + i * 0.001) for i in range(4)]
    col = collect_batch(four, now=10.004, max_batch_size=4, max_delay_s=1.0)
    assert col.batch == four and col.remaining == [] and col.wait_s is None
    col = collect_batch(four[:3], now=10.004, max_batch_size=4, max_delay_s=1.0)
    assert col.batch == [] and col.wait_s == pytest.approx(0.996)
    # the oldest request exactly max_delay old runs now (the window is half-open: age < delay waits)
    col = collect_batch(four[:3], now=11.0, max_batch_size=4, max_delay_s=1.0)
    assert col.batch == four[:3]
    # a deadline exactly now has expired; one a hair later has not
    late, ok = p("a", 10.0, deadline=10.5), p("a", 10.0, deadline=10.5001)
    col = collect_batch([late, ok], now=10.5, max_batch_size=8, max_delay_s=0.001)
    assert col.expired == [late] and col.batch == [ok]


def test_retry_after_is_the_time_to_drain_the_queue_from_the_last_batch_never_under_a_second() -> None:
    b, entered, release, _ = _blocking_batcher(max_queue=8, max_batch_size=2)
    try:
        assert b.retry_after_s() == 1.0  # nothing measured yet: the 0.05 s guess, floored at one second
        b.submit("k", 1)
        assert entered.wait(10)
        for i in range(3):
            b.submit("k", 2 + i)
        assert b.depth == 3
        b._last_batch_s = 0.7  # as if the last batch took 0.7 s: 3 waiting = 1.5 more batches
        assert b.retry_after_s() == 1.8  # 0.7 s * (1 + 3 / 2), to a tenth of a second
        b._last_batch_s = 0.1
        assert b.retry_after_s() == 1.0
    finally:
        release.set()
        b.stop()


def test_submit_before_start_or_after_stop_is_503_shutting_down_with_retry_after() -> None:
    b = Batcher(lambda batch: [0] * len(batch), max_batch_size=2, max_delay_s=0.0, max_queue=4)
    for when in ("before start", "after stop"):
        with pytest.raises(ServiceError) as exc:
            b.submit("k", 1)
        e = exc.value
        assert (e.status, e.code, e.retry_after_s) == (503, "shutting_down", 1.0), when
        assert e.detail == "the service is shutting down; retry on another instance"
        b.start()
        assert b.submit("k", 1).result(10) == 0  # running: accepted
        b.stop()


def test_the_inference_thread_is_named_and_does_not_keep_the_process_alive() -> None:
    b = Batcher(
        lambda batch: [threading.current_thread() for _ in batch], max_batch_size=1, max_delay_s=0.0, max_queue=1
    )
    b.start()
    try:
        thread = b.submit("k", None).result(10)
    finally:
        b.stop()
    assert thread.name == "inference" and thread.daemon


def test_expired_requests_come_back_when_nothing_else_is_pending_or_the_rest_still_waits() -> None:
    old, young = p("k", 0.0, deadline=0.5), p("k", 0.9)
    alone = collect_batch([old], now=1.0, max_batch_size=4, max_delay_s=0.5)
    assert (alone.batch, alone.expired, alone.remaining, alone.wait_s) == ([], [old], [], None)
    waiting = collect_batch([old, young], now=1.0, max_batch_size=4, max_delay_s=0.5)
    assert waiting.batch == [] and waiting.expired == [old] and waiting.remaining == [young]
    assert waiting.wait_s == pytest.approx(0.4)


def test_a_failed_batch_is_500_inference_failed_naming_the_exception_or_the_count() -> None:
    answers = iter([RuntimeError("boom"), [1]])  # then a run_batch that returns one result for two requests

    def run(batch: list[Pending]) -> list[int]:
        a = next(answers, [7])
        if isinstance(a, Exception):
            raise a
        return a

    b = Batcher(run, max_batch_size=2, max_delay_s=0.0, max_queue=4)
    b.start()
    try:
        with pytest.raises(ServiceError) as exc:
            b.submit("k", None).result(10)
        assert (exc.value.status, exc.value.code) == (500, "inference_failed")
        assert exc.value.detail == "inference failed: RuntimeError: boom"
        assert b.submit("k", None).result(10) == 1
        b.max_delay_s = 60.0  # the next two meet in one batch
        futs = [b.submit("k", None), b.submit("k", None)]
        for f in futs:
            with pytest.raises(ServiceError) as exc:
                f.result(10)
            assert exc.value.detail == "inference failed: RuntimeError: run_batch returned 1 results for 2 requests"
    finally:
        b.stop()


def test_the_deadline_error_says_how_long_the_request_waited() -> None:
    b, entered, release, _ = _blocking_batcher(max_queue=4, max_batch_size=4)
    try:
        b.submit("k", 1)
        assert entered.wait(10)
        t0 = time.monotonic()
        doomed = b.submit("k", 2, deadline=t0 + 0.02)
        while time.monotonic() <= t0 + 0.02:  # the clock passing the deadline is what is tested
            time.sleep(0.005)
        waited_ms = 1000 * (time.monotonic() - t0)
    finally:
        release.set()
    with pytest.raises(ServiceError) as exc:
        doomed.result(10)
    b.stop()
    detail = exc.value.detail
    assert detail.startswith("the request's deadline passed after ") and detail.endswith(
        " ms in the queue; it was not run"
    ), detail
    ms = float(detail.split(" after ")[1].split(" ms")[0])
    assert waited_ms - 1 <= ms < waited_ms + 10_000, (ms, waited_ms)  # from its enqueue time, in ms


def test_each_run_records_its_start_time_and_duration_and_calls_the_thread_hook() -> None:
    seen: list[tuple[str, float, float]] = []
    hook_threads: list[str] = []

    def run(batch: list[Pending]) -> list[None]:
        seen.extend((threading.current_thread().name, x.enqueued_at, x.started_at) for x in batch)
        return [None for _ in batch]

    b = Batcher(
        run,
        max_batch_size=1,
        max_delay_s=0.0,
        max_queue=2,
        on_thread_start=lambda: hook_threads.append(threading.current_thread().name),
    )
    b.start()
    try:
        b.submit("k", None).result(10)
        assert b.retry_after_s() == 1.0  # the measured batch took far less than a second
    finally:
        b.stop()
    assert hook_threads == ["inference"]
    ((name, enqueued, started),) = seen
    assert name == "inference" and started is not None and enqueued <= started <= time.monotonic()
    assert 0 <= b._last_batch_s < 5


def test_a_partial_batch_waits_for_the_delay_and_batches_never_mix_keys() -> None:
    b, entered, release, batches = _blocking_batcher(max_queue=16, max_batch_size=3)
    try:
        b.submit("k", 0)
        assert entered.wait(10)
        b.max_delay_s = 60.0  # nothing is due before its group fills
        futs = [b.submit(key, i) for i, key in enumerate(["a", "b", "a", "b", "a", "b"], start=1)]
    finally:
        release.set()
    assert [f.result(10) for f in futs] == [10, 20, 30, 40, 50, 60]
    b.stop()
    assert batches[1:] == [[1, 3, 5], [2, 4, 6]]


def test_a_partial_batch_waits_for_its_group_to_fill_within_the_delay() -> None:
    batches: list[list[int]] = []
    b = Batcher(
        lambda batch: batches.append([x.payload for x in batch]) or [0] * len(batch),
        max_batch_size=3,
        max_delay_s=60.0,
        max_queue=8,
    )
    b.start()
    try:
        futs = [b.submit("k", i) for i in range(3)]  # the first waits (up to a minute) for the other two
        assert [f.result(10) for f in futs] == [0, 0, 0]
    finally:
        b.stop()
    assert batches == [[0, 1, 2]]


class FakeClock:
    """A `time.monotonic` stand-in that reads `now` (set by the test); `inference_read` is set whenever the
    inference thread reads it, i.e. whenever that thread has looked at the queue."""

    def __init__(self, now: float) -> None:
        self.now = now
        self.inference_read = threading.Event()

    def __call__(self) -> float:
        if threading.current_thread().name == "inference":
            self.inference_read.set()
        return self.now


def test_a_lone_request_waits_for_its_batch_to_fill_while_the_clock_is_inside_the_delay() -> None:
    clock, batches = FakeClock(100.0), []
    b = Batcher(
        lambda batch: batches.append([x.payload for x in batch]) or [0] * len(batch),
        max_batch_size=3,
        max_delay_s=0.5,
        max_queue=8,
        clock=clock,
    )
    b.start()
    try:
        with b._cond:  # the inference thread cannot look at the queue before the request is in it
            first = b.submit("k", 0)
            clock.inference_read.clear()
        assert clock.inference_read.wait(10)  # it has looked at the lone request at t = 100.0 ...
        with b._cond:  # ... and decided under the lock: wait for the group (still queued), or run it alone
            assert b.depth == 1 and batches == [] and not first.done()
        futs = [first, b.submit("k", 1), b.submit("k", 2)]  # the third fills the batch
        assert [f.result(10) for f in futs] == [0, 0, 0]
    finally:
        b.stop()
    assert batches == [[0, 1, 2]]


def test_stop_runs_a_waiting_partial_batch_at_once_whatever_the_delay() -> None:
    clock = FakeClock(100.0)  # never moves: a batch left to wait for any delay would never run
    b = Batcher(
        lambda batch: [x.payload * 10 for x in batch], max_batch_size=3, max_delay_s=60.0, max_queue=8, clock=clock
    )
    b.start()
    fut = b.submit("k", 1)
    b.stop(timeout_s=5)  # returns after 5 s with the request still queued if stop() let it wait
    assert fut.done() and fut.result(0) == 10


def test_the_deadline_error_gives_the_queue_wait_in_milliseconds_of_the_clock() -> None:
    clock = FakeClock(100.0)
    b = Batcher(lambda batch: [None] * len(batch), max_batch_size=4, max_delay_s=60.0, max_queue=4, clock=clock)
    b.start()
    try:
        doomed = b.submit("k", 1, deadline=100.5)
        clock.now = 102.0
        b.submit("k", 2)  # wakes the inference thread, which now finds the deadline passed
        exc = doomed.exception(10)
    finally:
        b.stop()
    assert isinstance(exc, ServiceError) and (exc.status, exc.code) == (504, "deadline_exceeded")
    assert exc.detail == "the request's deadline passed after 2000.0 ms in the queue; it was not run"


def test_with_no_delay_a_partial_batch_runs_at_once_and_with_one_it_waits_out_the_rest() -> None:
    pending = [p("a", 10.0), p("a", 10.1)]
    now = collect_batch(pending, now=10.1, max_batch_size=8, max_delay_s=0.0)  # what stop() drains with
    assert now.batch == pending and now.wait_s is None
    later = collect_batch(pending, now=10.1, max_batch_size=8, max_delay_s=0.25)
    assert later.batch == [] and later.remaining == pending and later.wait_s == pytest.approx(0.15)


def test_a_second_worker_runs_batches_beside_the_first_only_when_a_backlog_waits() -> None:
    both_inside = threading.Barrier(2, timeout=10)  # passes only when two batches run at the same moment
    names: list[tuple[int, str]] = []

    def run(batch: list[Pending]) -> list[int]:
        if batch[0].payload in (0, 1):  # the first two batches must run side by side
            both_inside.wait()
        names.append((batch[0].payload, threading.current_thread().name))
        return [x.payload for x in batch]

    b = Batcher(run, max_batch_size=1, max_delay_s=0.0, max_queue=8, workers=2)
    b.start()
    try:
        futures = [b.submit("k", i) for i in range(6)]  # a backlog: the second worker joins in
        assert [f.result(10) for f in futures] == list(range(6))
        assert {n for i, n in names if i in (0, 1)} == {"inference-0", "inference-1"}
        names.clear()
        for i in range(10, 15):  # one at a time: no backlog, the first worker alone keeps up
            assert b.submit("k", i).result(10) == i
        assert {n for _, n in names} == {"inference-0"}
    finally:
        b.stop()
    with pytest.raises(ServiceError, match="shutting down"):
        b.submit("k", 9)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        Batcher(run, max_batch_size=1, max_delay_s=0.0, max_queue=1, workers=0)
