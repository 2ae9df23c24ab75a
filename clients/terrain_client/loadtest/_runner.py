"""Open-loop (fixed arrival rate) and closed-loop (N clients back to back) runs.

Open loop, as wrk2: request i is due at t0 + offsets[i] whatever happened to earlier requests; its
latency counts from that intended time, so when the server stalls, the requests that *would* have
been sent during the stall are charged the wait (no coordinated omission). At most `max_inflight`
requests are on the wire; a request that waits for a slot still counts from its intended time.

Closed loop: `concurrency` workers, each sending its next request when the previous answer came;
latency counts from the actual send (that is what such a tester can measure; it understates the
latency users see under overload, which is why open loop is the default).
"""

from __future__ import annotations

import asyncio
import itertools
import time
from collections.abc import Callable, Sequence

import numpy as np

from .._exceptions import ServerError, TerrainError
from .._wire import PredictCall
from ._schedule import MAX_DURATION_S, MAX_REQUESTS
from ._stats import Sample
from ._targets import Target

Progress = Callable[[Sample], None]


async def _one(target: Target, call: PredictCall, intended_s: float, t0: float,
               sem: asyncio.Semaphore | None) -> Sample:
    async def go() -> Sample:
        sent = time.perf_counter()
        try:
            pred, done = await target.send(call)
        except TerrainError as exc:
            return Sample(intended_s=intended_s, sent_s=sent - t0, done_s=time.perf_counter() - t0, ok=False,
                          error=type(exc).__name__, status=exc.status if isinstance(exc, ServerError) else None,
                          message=str(exc))
        except Exception as exc:  # noqa: BLE001 - an unexpected failure is a counted error, not a dead run
            return Sample(intended_s=intended_s, sent_s=sent - t0, done_s=time.perf_counter() - t0, ok=False,
                          error=f"unexpected:{type(exc).__name__}", message=repr(exc))
        return Sample(intended_s=intended_s, sent_s=sent - t0, done_s=done - t0, ok=True,
                      server_ms=pred.timing.as_dict())

    if sem is None:
        return await go()
    async with sem:
        return await go()


async def open_loop(
    target: Target,
    calls: Sequence[PredictCall],
    offsets_s: np.ndarray,
    *,
    max_inflight: int = 64,
    drain_timeout_s: float = 60.0,
    progress: Progress | None = None,
) -> tuple[list[Sample], float]:
    """Send calls[i % len(calls)] at t0 + offsets_s[i]; returns (samples, wall_s).

    Requests still unanswered `drain_timeout_s` after the last send are counted as "Abandoned".
    """
    if not calls:
        raise ValueError("no scans to send")
    if len(offsets_s) > MAX_REQUESTS:
        raise ValueError(f"at most {MAX_REQUESTS} requests per run, got {len(offsets_s)}")
    sem = asyncio.Semaphore(max_inflight)
    tasks: list[asyncio.Task[Sample]] = []
    t0 = time.perf_counter()
    for i, offset in enumerate(offsets_s):
        delay = t0 + float(offset) - time.perf_counter()
        if delay > 0:
            await asyncio.sleep(delay)
        task = asyncio.create_task(_one(target, calls[i % len(calls)], float(offset), t0, sem))
        if progress is not None:
            task.add_done_callback(lambda t: t.cancelled() or t.exception() or progress(t.result()))
        tasks.append(task)
    done, pending = await asyncio.wait(tasks, timeout=drain_timeout_s)
    for task in pending:
        task.cancel()
    samples = [t.result() for t in tasks if t in done]
    now = time.perf_counter() - t0
    samples += [Sample(intended_s=float(offsets_s[i]), sent_s=float(offsets_s[i]), done_s=now, ok=False,
                       error="Abandoned") for i, t in enumerate(tasks) if t in pending]
    wall = max((s.done_s for s in samples), default=0.0)
    return samples, wall


async def closed_loop(
    target: Target,
    calls: Sequence[PredictCall],
    *,
    concurrency: int,
    duration_s: float,
    max_requests: int | None = None,
    progress: Progress | None = None,
) -> tuple[list[Sample], float]:
    """`concurrency` workers send back to back until `duration_s` or `max_requests` is reached."""
    if not calls:
        raise ValueError("no scans to send")
    if not 1 <= concurrency <= 1024:
        raise ValueError(f"concurrency must be in [1, 1024], got {concurrency}")
    if not 0 < duration_s <= MAX_DURATION_S:
        raise ValueError(f"duration_s must be in (0, {MAX_DURATION_S:g}], got {duration_s}")
    limit = MAX_REQUESTS if max_requests is None else min(max_requests, MAX_REQUESTS)
    counter = itertools.count()
    samples: list[Sample] = []
    t0 = time.perf_counter()

    async def worker() -> None:
        while True:
            i = next(counter)
            now = time.perf_counter() - t0
            if i >= limit or now >= duration_s:
                return
            s = await _one(target, calls[i % len(calls)], now, t0, None)
            samples.append(s)
            if progress is not None:
                progress(s)

    await asyncio.gather(*(worker() for _ in range(concurrency)))
    wall = max((s.done_s for s in samples), default=time.perf_counter() - t0)
    return samples, wall
