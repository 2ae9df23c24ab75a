"""When each request of an open-loop run is meant to leave: a fixed rate, or Poisson arrivals."""

from __future__ import annotations

import numpy as np

MAX_REQUESTS = 1_000_000  # a hard ceiling on any one run: request loops are bounded in count
MAX_DURATION_S = 3600.0  # ... and in time


def intended_send_times(
    rate_hz: float, *, duration_s: float, max_requests: int | None = None, arrival: str = "uniform", seed: int = 0
) -> np.ndarray:
    """Send offsets in seconds from the run's start, (R,) float64, increasing, all < duration_s.

    `uniform` spaces requests exactly 1/rate apart (wrk2's constant throughput); `poisson` draws
    exponential gaps of mean 1/rate (independent users), seeded so a run can be repeated.
    """
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
    if not 0 < duration_s <= MAX_DURATION_S:
        raise ValueError(f"duration_s must be in (0, {MAX_DURATION_S:g}], got {duration_s}")
    cap = MAX_REQUESTS if max_requests is None else min(int(max_requests), MAX_REQUESTS)
    if cap < 1:
        raise ValueError(f"max_requests must be >= 1, got {max_requests}")
    n = min(cap, max(1, int(np.ceil(rate_hz * duration_s - 1e-9))))
    if arrival == "uniform":
        times = np.arange(n, dtype=np.float64) / rate_hz
    elif arrival == "poisson":
        gaps = np.random.default_rng(seed).exponential(1.0 / rate_hz, size=n)
        times = np.concatenate([[0.0], np.cumsum(gaps[:-1])])
    else:
        raise ValueError(f"arrival must be 'uniform' or 'poisson', got {arrival!r}")
    return times[times < duration_s]
