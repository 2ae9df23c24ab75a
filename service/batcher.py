"""Dynamic batching: a pure batch collector, and the inference thread(s) that drive it.

Triton's rule, per group of requests for the same model version: a full batch (`max_batch_size`)
runs at once; otherwise the oldest waiting request waits at most `max_delay_s` and then runs with
whatever has gathered. Requests whose deadline has passed are taken out and failed with 504
without running. The queue is bounded: `submit` beyond `max_queue` raises 503 queue_full.

`collect_batch` has no I/O, no clock and no threads, so its rule is tested directly (LitServe's
shape); `Batcher` only adds the lock, the thread and the futures.
"""

from __future__ import annotations

import concurrent.futures
import logging
import threading
import time
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any

from service.errors import ServiceError
from service.metrics import Metrics

log = logging.getLogger("service.batcher")


@dataclass(eq=False)
class Pending:
    """One request waiting for the inference thread."""

    key: Hashable  # batches never mix keys: (model name, version)
    payload: Any  # what `run_batch` needs, e.g. (LoadedModel, (n_points, 3 | 4) network input)
    enqueued_at: float  # time.monotonic() seconds
    deadline: float | None = None  # absolute time.monotonic() seconds; None = none
    future: concurrent.futures.Future[Any] = field(default_factory=concurrent.futures.Future)
    started_at: float | None = None  # set when its batch starts (queue wait = started_at - enqueued_at)


@dataclass
class Collected:
    batch: list[Pending]  # run now (empty: nothing is due yet)
    expired: list[Pending]  # deadline passed: answer 504, do not run
    remaining: list[Pending]  # still waiting, in arrival order
    wait_s: float | None  # when `batch` is empty: how long until something is due (None = until an arrival)


def collect_batch(pending: Sequence[Pending], now: float, max_batch_size: int, max_delay_s: float) -> Collected:
    """Decide what runs now. `pending` is in arrival order; `now` is time.monotonic() seconds."""
    expired = [p for p in pending if p.deadline is not None and p.deadline <= now]
    expired_ids = {id(p) for p in expired}
    live = [p for p in pending if id(p) not in expired_ids]
    if not live:
        return Collected([], expired, [], None)
    groups: dict[Hashable, list[Pending]] = {}
    for p in live:  # dict order = order of each group's oldest request
        groups.setdefault(p.key, []).append(p)
    chosen = next((g[:max_batch_size] for g in groups.values() if len(g) >= max_batch_size), None)
    if chosen is None:
        oldest_group = next(iter(groups.values()))
        age_s = now - oldest_group[0].enqueued_at
        if age_s < max_delay_s:
            wait_s = max_delay_s - age_s
            deadlines = [p.deadline - now for p in live if p.deadline is not None]
            return Collected([], expired, live, min([wait_s, *deadlines]))
        chosen = oldest_group[:max_batch_size]
    chosen_ids = {id(p) for p in chosen}
    remaining = [p for p in live if id(p) not in chosen_ids]
    return Collected(chosen, expired, remaining, None)


RunBatch = Callable[[list[Pending]], Sequence[Any]]  # one result per request, in order


class Batcher:
    """A bounded queue in front of `workers` inference threads that run `run_batch` on collected batches.

    The first worker takes every due batch it can. The others take one only when a backlog waits (at least
    two full batches queued): under overload batches then run side by side on all cores, while at moderate
    load one worker runs them alone, without two forwards slowing each other (docs/service.md, limits)."""

    def __init__(
        self,
        run_batch: RunBatch,
        *,
        max_batch_size: int,
        max_delay_s: float,
        max_queue: int,
        metrics: Metrics | None = None,
        on_thread_start: Callable[[], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        workers: int = 1,
    ) -> None:
        # `clock` (seconds) times enqueues, deadlines and the batch delay; a test passes a fake one so that
        # whether a batch waits is decided by the clock it sets, not by how fast the threads happen to run
        self.run_batch = run_batch
        self.max_batch_size = max_batch_size
        self.max_delay_s = max_delay_s
        self.max_queue = max_queue
        self.metrics = metrics or Metrics(max_batch_size)
        self._on_thread_start = on_thread_start
        self._clock = clock
        self._pending: list[Pending] = []
        self._cond = threading.Condition()
        self._stopping = False
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self._threads: list[threading.Thread] = []
        self._last_batch_s = 0.05  # rough service time of one batch, for Retry-After

    @property
    def depth(self) -> int:
        return len(self._pending)

    def start(self) -> None:
        if not self._threads:
            self._stopping = False
            names = ["inference"] if self.workers == 1 else [f"inference-{i}" for i in range(self.workers)]
            self._threads = [threading.Thread(target=self._loop, args=(i,), name=n, daemon=True)
                             for i, n in enumerate(names)]
            for t in self._threads:
                t.start()

    def stop(self, timeout_s: float = 30.0) -> None:
        """Refuse new requests, run what is queued (without waiting for batches to fill), join."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        end = time.monotonic() + timeout_s
        for t in self._threads:
            t.join(timeout=max(0.0, end - time.monotonic()))
        self._threads = []

    def retry_after_s(self) -> float:
        return max(1.0, round(self._last_batch_s * (1 + len(self._pending) / self.max_batch_size), 1))

    def submit(self, key: Hashable, payload: Any, deadline: float | None = None) -> concurrent.futures.Future[Any]:
        """Queue one request (`deadline`: absolute seconds on the batcher's clock); its future gets run_batch's
        result, or a ServiceError (503 / 504 / 500)."""
        with self._cond:
            if self._stopping or not self._threads:
                raise ServiceError(
                    503, "shutting_down", "the service is shutting down; retry on another instance", retry_after_s=1.0
                )
            if len(self._pending) >= self.max_queue:
                raise ServiceError(
                    503,
                    "queue_full",
                    f"the inference queue holds its maximum of {self.max_queue} requests; retry later",
                    retry_after_s=self.retry_after_s(),
                )
            p = Pending(key=key, payload=payload, enqueued_at=self._clock(), deadline=deadline)
            self._pending.append(p)
            self.metrics.queue_depth.set(len(self._pending))
            self._cond.notify_all()  # every worker: the one that can take it may not be the one woken
        return p.future

    def _next(self, worker: int = 0) -> tuple[list[Pending], list[Pending]] | None:
        """Block until a batch is due for this worker; None when stopping and drained."""
        with self._cond:
            while True:
                if self._stopping and not self._pending:
                    return None
                if worker > 0 and not self._stopping and len(self._pending) < 2 * self.max_batch_size:
                    self._cond.wait()  # no backlog: the first worker keeps up
                    continue
                delay = 0.0 if self._stopping else self.max_delay_s
                col = collect_batch(self._pending, self._clock(), self.max_batch_size, delay)
                self._pending = col.remaining
                self.metrics.queue_depth.set(len(self._pending))
                if col.batch or col.expired:
                    return col.batch, col.expired
                self._cond.wait(col.wait_s)

    def _loop(self, worker: int = 0) -> None:
        if self._on_thread_start is not None:
            self._on_thread_start()
        while (nxt := self._next(worker)) is not None:
            batch, expired = nxt
            for p in expired:
                if p.future.set_running_or_notify_cancel():
                    p.future.set_exception(
                        ServiceError(
                            504,
                            "deadline_exceeded",
                            f"the request's deadline passed after {1000 * (self._clock() - p.enqueued_at):.1f} ms "
                            "in the queue; it was not run",
                        )
                    )
            batch = [p for p in batch if p.future.set_running_or_notify_cancel()]  # skip cancelled callers
            if batch:
                self._run(batch)

    def _run(self, batch: list[Pending]) -> None:
        t0 = self._clock()
        for p in batch:
            p.started_at = t0
        try:
            results = self.run_batch(batch)
            if len(results) != len(batch):
                raise RuntimeError(f"run_batch returned {len(results)} results for {len(batch)} requests")
        except Exception as exc:  # a failing batch must fail its requests, not the thread
            log.exception("inference failed on a batch of %d", len(batch))
            err = ServiceError(500, "inference_failed", f"inference failed: {type(exc).__name__}: {exc}")
            for p in batch:
                p.future.set_exception(err)
            return
        finally:
            self._last_batch_s = self._clock() - t0
        for p, r in zip(batch, results, strict=True):
            p.future.set_result(r)
