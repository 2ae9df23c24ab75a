"""What a load test sends to: one awaitable `send(call)` per transport, no retries.

A retried request would hide overload from the measurement, so targets use `RetryPolicy.none()`.
`send` returns (Prediction, done_s) with done_s = time.perf_counter() when the answer arrived: for
Zenoh that is taken on the Zenoh thread, before the hop back onto the event loop.
"""

from __future__ import annotations

import asyncio
import itertools
import time
from collections.abc import Sequence
from typing import Protocol

from .._exceptions import TerrainError
from .._http import AsyncHttpClient
from .._models import Prediction
from .._retry import RetryPolicy
from .._wire import PredictCall
from .._zenoh_security import ZenohSecurity


class Target(Protocol):
    name: str
    description: str

    async def send(self, call: PredictCall) -> tuple[Prediction, float]: ...

    async def close(self) -> None: ...


POOL_SHARD = 32  # keep-alive connections per httpx client of an HttpTarget


def shard_sizes(total: int, per: int = POOL_SHARD) -> list[int]:
    """`total` connections as the fewest pools of at most `per`, their sizes as equal as can be."""
    if total < 1 or per < 1:
        raise ValueError(f"need total >= 1 and per >= 1, got {total}, {per}")
    n = -(-total // per)
    return [total // n + (i < total % n) for i in range(n)]


class HttpTarget:
    """POSTs over pooled httpx.AsyncClients (keep-alive, up to `max_connections` at once in all).

    The connections are split over clients of at most POOL_SHARD each, taken in turn: httpcore's pool
    scans all its connections and queued requests on every request and response. Open loop at 88/s
    against an overloaded service, one pool of 512 cost the generator 14.3 ms of CPU per request and fell
    behind its schedule; pools of 32 cost 4.1 ms (docs/clients.md).
    """

    name = "http"

    def __init__(self, url: str, *, timeout_s: float = 30.0, api_key: str | None = None,
                 max_connections: int = 64) -> None:
        self.description = url
        self._clients = [AsyncHttpClient(url, timeout_s=timeout_s, retry=RetryPolicy.none(), api_key=api_key,
                                         max_connections=n) for n in shard_sizes(max_connections)]
        self._turn = itertools.cycle(self._clients)

    async def send(self, call: PredictCall) -> tuple[Prediction, float]:
        pred = await next(self._turn).predict_call(call)
        return pred, time.perf_counter()

    async def close(self) -> None:
        await asyncio.gather(*(c.aclose() for c in self._clients))


class ZenohTarget:
    """Zenoh queries through `ZenohClient.submit`, completed as asyncio futures."""

    name = "zenoh"

    def __init__(self, connect: Sequence[str], *, prefix: str = "terrain", timeout_s: float = 30.0,
                 mode: str = "client", security: ZenohSecurity | None = None) -> None:
        from .._zenoh import ZenohClient

        self.description = ",".join(connect)
        self._client = ZenohClient(connect=connect, prefix=prefix, timeout_s=timeout_s,
                                   retry=RetryPolicy.none(), mode=mode, security=security)

    async def send(self, call: PredictCall) -> tuple[Prediction, float]:
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[tuple[Prediction | TerrainError, float]] = loop.create_future()

        def deliver(result: Prediction | TerrainError) -> None:
            done_s = time.perf_counter()

            def settle() -> None:
                if not fut.done():
                    fut.set_result((result, done_s))

            loop.call_soon_threadsafe(settle)

        self._client.submit(call, deliver)
        result, done_s = await fut
        if isinstance(result, TerrainError):
            raise result
        return result, done_s

    async def close(self) -> None:
        self._client.close()
