"""What every client shares, without I/O: options, request preparation, the retry decision.

`HttpClient`, `AsyncHttpClient` and `ZenohClient` subclass `BaseClient` and add only the sending; the
retry loop is written once here as a pure planner (`_plan_retry`) that the sync and async loops call.
"""

from __future__ import annotations

import random
import time

from ._exceptions import InvalidInput, TerrainError
from ._retry import RetryPolicy
from ._wire import PredictCall, make_call
from .io import load_points

DEFAULT_MODEL = "pointr-terrain"


class BaseClient:
    """Options and helpers shared by every transport (no sockets here)."""

    transport_name = "base"

    def __init__(
        self,
        *,
        model: str = DEFAULT_MODEL,
        timeout_s: float = 10.0,
        retry: RetryPolicy | None = None,
    ) -> None:
        if not timeout_s > 0:
            raise InvalidInput(f"timeout_s must be > 0, got {timeout_s!r}")
        self.model = model
        self.timeout_s = float(timeout_s)
        self.retry = retry if retry is not None else RetryPolicy()
        self._rng = random.Random()

    def _prepare(
        self,
        points: object,
        *,
        model: str | None,
        version: int | None,
        output: str,
        deadline_ms: float | None,
        threshold: float | None = None,
    ) -> PredictCall:
        arr = load_points(points)  # type: ignore[arg-type]
        return make_call(
            arr, model=model or self.model, version=version, output=output, deadline_ms=deadline_ms, threshold=threshold
        )

    def _plan_retry(self, error: TerrainError, attempt: int, started_s: float, call: PredictCall) -> float | None:
        """Seconds to sleep before the next attempt, or None to give up and raise `error`.

        A request with a deadline is not retried past it: the answer would arrive too late to use.
        """
        if not self.retry.should_retry(error, attempt):
            return None
        delay = self.retry.delay_s(error, attempt, rng=self._rng)
        if call.deadline_ms is not None:
            elapsed_ms = (time.monotonic() - started_s) * 1000.0
            if elapsed_ms + delay * 1000.0 >= call.deadline_ms:
                return None
        return delay
