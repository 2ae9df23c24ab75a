"""When to try a request again: backoff on 503 Overloaded, honouring the server's Retry-After."""

from __future__ import annotations

import random
from dataclasses import dataclass

from ._exceptions import Overloaded, TerrainError, TransportError

__all__ = ["RetryPolicy"]


@dataclass(frozen=True, kw_only=True)
class RetryPolicy:
    """Retries for idempotent predict calls.

    Attempt k (k = 1 for the first retry) waits `min(backoff_max_s, backoff_s * 2**(k-1))`, scaled by
    a random factor in [1 - jitter, 1 + jitter] so that clients rejected together do not return
    together; a server's Retry-After is a floor on that wait (capped at `retry_after_max_s`, so a
    misconfigured server cannot park the client). Only `Overloaded` (503) is retried by default; a
    504 means the request's own deadline is gone, and 4xx answers will not change on a retry.
    """

    max_attempts: int = 3
    backoff_s: float = 0.1
    backoff_max_s: float = 2.0
    jitter: float = 0.2
    retry_after_max_s: float = 10.0
    retry_transport_errors: bool = False

    def __post_init__(self) -> None:
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, got {self.max_attempts}")
        if self.backoff_s < 0 or self.backoff_max_s < 0 or self.retry_after_max_s < 0:
            raise ValueError("backoff_s, backoff_max_s and retry_after_max_s must be >= 0")
        if not 0 <= self.jitter < 1:
            raise ValueError(f"jitter must be in [0, 1), got {self.jitter}")

    @classmethod
    def none(cls) -> RetryPolicy:
        """One attempt, no retries (what a load tester wants)."""
        return cls(max_attempts=1)

    def should_retry(self, error: TerrainError, attempt: int) -> bool:
        """Whether to retry after `attempt` (1-based) failed with `error`."""
        if attempt >= self.max_attempts:
            return False
        if isinstance(error, Overloaded):
            return True
        return self.retry_transport_errors and isinstance(error, TransportError)

    def delay_s(self, error: TerrainError, attempt: int, *, rng: random.Random | None = None) -> float:
        """Seconds to wait before attempt `attempt + 1`."""
        base = min(self.backoff_max_s, self.backoff_s * 2 ** (attempt - 1))
        r = rng.random() if rng is not None else random.random()
        delay = base * (1 - self.jitter + 2 * self.jitter * r)
        retry_after = getattr(error, "retry_after_s", None)
        if retry_after is not None:
            delay = max(delay, min(float(retry_after), self.retry_after_max_s))
        return delay
