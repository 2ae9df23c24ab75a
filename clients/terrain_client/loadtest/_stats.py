"""Per-request samples and their summary: percentiles, throughput, errors by type, server breakdown."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

PERCENTILES: tuple[tuple[str, float], ...] = (("p50", 50.0), ("p90", 90.0), ("p99", 99.0), ("p99.9", 99.9))


@dataclass(frozen=True)
class Sample:
    """One request of a run. Times are seconds since the run's start (time.perf_counter based).

    `latency_ms` counts from the INTENDED send time (open loop) so a stalled server shows up as the
    queueing its users would see, not hidden by the tester sending late (coordinated omission);
    `service_ms` counts from the moment the request actually left, as a closed-loop tester sees it.
    """

    intended_s: float
    sent_s: float
    done_s: float
    ok: bool
    error: str | None = None  # exception class name, e.g. "Overloaded"
    message: str | None = None  # the error's text (the report keeps the first one of each type)
    status: int | None = None
    server_ms: dict[str, float] = field(default_factory=dict)  # server timing phases

    @property
    def latency_ms(self) -> float:
        return (self.done_s - self.intended_s) * 1000.0

    @property
    def service_ms(self) -> float:
        return (self.done_s - self.sent_s) * 1000.0


def percentiles(values_ms: Sequence[float] | np.ndarray) -> dict[str, float | None]:
    """p50/p90/p99/p99.9/max/mean of `values_ms`, nearest-rank ("higher"): a reported p99 is a latency
    some request really had, never an interpolation below it. None for an empty input."""
    arr = np.asarray(values_ms, dtype=np.float64)
    if arr.size == 0:
        empty: dict[str, float | None] = {name: None for name, _ in PERCENTILES}
        return empty | {"max": None, "mean": None}
    out: dict[str, float | None] = {
        name: round(float(np.percentile(arr, q, method="higher")), 3) for name, q in PERCENTILES
    }
    out["max"] = round(float(arr.max()), 3)
    out["mean"] = round(float(arr.mean()), 3)
    return out


def summarize(samples: Sequence[Sample], *, wall_s: float) -> dict[str, Any]:
    """The report of one run (see docs/clients.md for the fields)."""
    ok = [s for s in samples if s.ok]
    errors = Counter(s.error or "unknown" for s in samples if not s.ok)
    statuses = Counter(str(s.status) for s in samples if not s.ok and s.status is not None)
    examples: dict[str, str] = {}
    for s in samples:  # what each kind of error said, once: a connection closed without an answer says why
        if not s.ok and s.message and (s.error or "unknown") not in examples:
            examples[s.error or "unknown"] = s.message[:300]
    phases: dict[str, list[float]] = {}
    for s in ok:
        for name, ms in s.server_ms.items():
            phases.setdefault(name, []).append(ms)
    server = {
        name: {k: v for k, v in percentiles(vals).items() if k in ("mean", "p50", "p99", "max")}
        for name, vals in sorted(phases.items())
    }
    span_s = max(wall_s, 1e-9)
    return {
        "requests": len(samples),
        "ok": len(ok),
        "errors": dict(sorted(errors.items())),
        "error_examples": dict(sorted(examples.items())),
        "error_statuses": dict(sorted(statuses.items())),
        "error_rate": round(1 - len(ok) / len(samples), 4) if samples else 0.0,
        "wall_s": round(wall_s, 3),
        "achieved_rps": round(len(ok) / span_s, 3),
        "latency_ms": percentiles([s.latency_ms for s in ok]),
        "service_time_ms": percentiles([s.service_ms for s in ok]),
        "server_timing_ms": server,
    }
