"""Admission control: how many requests the pipeline holds, and whether one more would wait too long.

Two bounds, both checked before a request's scan is decoded and preprocessed:
- a count (`max_inflight`): requests between admission and answer. It bounds memory, since each one
  holds a decoded scan;
- a wait budget (`max_wait_s`, Triton's `max_queue_delay` idea applied at the door): a request that
  would wait longer than the budget for the requests ahead of it is refused now, with 503 and a
  Retry-After. A queue bounded only by count lets every accepted request wait seconds under
  overload, so the answers come too late to use and goodput collapses.

The expected wait is (inflight + 1) x the service time per request, estimated from completions:
the time between one completion and the next while the pipeline was busy, averaged (a running mean
over the first 1 / alpha completions, then an EWMA). Batches complete in clumps (two at once, then a
gap), so the average is over many completions. Under overload this gap is exactly 1 / throughput.
The first answer of a busy period counts from the period's start only when it was alone: a lone
request's latency is its service time, but the first answer of a burst measures how deep the
pipeline is, not how fast it serves. (A freshly started service met by 8 clients at once took its
first answer's 0.3 s as the pace and refused almost every request for 2 s.) At light load the
estimate is the latency of a lone request, which overestimates the wait, so the budget does not
apply below `min_inflight` requests.

Pure: no I/O and no threads. The clock is injectable, so the rule is tested directly.
Event-loop only: every caller runs on the one asyncio loop.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Iterator

from service.errors import ServiceError

__all__ = ["Admission"]


class Admission:
    """Counts requests in flight and refuses one more with 503 queue_full when it cannot be served in time."""

    def __init__(
        self,
        max_inflight: int,
        max_wait_s: float | None,
        *,
        min_inflight: int,
        alpha: float = 0.05,
        clock: Callable[[], float] = time.monotonic,
        on_change: Callable[[int], None] | None = None,
    ) -> None:
        self.max_inflight = max_inflight
        self.max_wait_s = max_wait_s  # None: no wait budget, the count alone
        self.min_inflight = min_inflight  # below this many in flight the budget is not applied
        self.alpha = alpha
        self.inflight = 0
        self.service_s: float | None = None  # EWMA of the time per completed request while busy
        self._clock = clock
        self._on_change = on_change
        self._busy_since: float | None = None  # when inflight last went 0 -> 1
        self._last_done: float | None = None
        self._samples = 0  # gaps averaged so far

    def expected_wait_s(self) -> float | None:
        """How long one more request would take to be answered now (None: no estimate yet)."""
        if self.service_s is None:
            return None
        return (self.inflight + 1) * self.service_s

    def retry_after_s(self) -> float:
        wait = self.expected_wait_s()
        return float(max(1, math.ceil(wait))) if wait is not None else 1.0

    def refusal(self) -> ServiceError | None:
        """The 503 a new request would get now, or None if it would be admitted."""
        if self.inflight >= self.max_inflight:
            return ServiceError(
                503,
                "queue_full",
                f"the service holds its maximum of {self.max_inflight} requests in flight; retry later",
                retry_after_s=self.retry_after_s(),
            )
        wait = self.expected_wait_s()
        if (
            self.max_wait_s is not None
            and wait is not None
            and self.inflight >= self.min_inflight
            and wait > self.max_wait_s
        ):
            return ServiceError(
                503,
                "queue_full",
                f"the service is overloaded: a new request would wait about {1000 * wait:.0f} ms, over its budget "
                f"of {1000 * self.max_wait_s:.0f} ms (TERRAIN_MAX_QUEUE_WAIT_MS); retry later",
                retry_after_s=self.retry_after_s(),
            )
        return None

    @contextlib.contextmanager
    def enter(self) -> Iterator[None]:
        """Hold one place for the body of the `with`, or raise the 503 of `refusal()`.

        A body that raises (a 4xx, a 504) frees the place without counting as a completion: only an
        answered request says how fast the pipeline serves.
        """
        err = self.refusal()
        if err is not None:
            raise err
        now = self._clock()
        if self.inflight == 0:
            self._busy_since = now
        self._set(self.inflight + 1)
        completed = False
        try:
            yield
            completed = True
        finally:
            if completed:
                self._completed(self._clock())
            self._set(self.inflight - 1)

    def _completed(self, now: float) -> None:
        """One answer, while `inflight` still counts it (module docstring)."""
        last = self._last_done
        self._last_done = now
        first_of_busy = last is None or (self._busy_since is not None and last < self._busy_since)
        if first_of_busy and self.inflight > 1:
            return  # the first answer of a burst: the pipeline's depth, not its pace
        start = self._busy_since if first_of_busy else last
        gap = now - start if start is not None else 0.0
        self._samples += 1
        alpha = max(self.alpha, 1.0 / self._samples)  # a running mean until 1 / alpha samples, then the EWMA
        self.service_s = gap if self.service_s is None else self.service_s + alpha * (gap - self.service_s)

    def _set(self, n: int) -> None:
        self.inflight = n
        if self._on_change is not None:
            self._on_change(n)
