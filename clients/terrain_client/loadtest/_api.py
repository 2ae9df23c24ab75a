"""The load tester's Python API: pick a target, load scans, run open loop / closed loop / a sweep.

Everything runs inside one event loop (`asyncio.run(...)` in the CLI) so the HTTP connection pool
and the Zenoh session are made once and reused across the steps of a sweep.
"""

from __future__ import annotations

import asyncio
import datetime as _dt
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._base import DEFAULT_MODEL
from .._wire import PredictCall, make_call
from .._zenoh_security import ZenohSecurity
from ..io import load_points
from ._raw_http import RawHttpTarget
from ._runner import closed_loop, open_loop
from ._schedule import intended_send_times
from ._stats import Sample, summarize
from ._targets import HttpTarget, Target, ZenohTarget

SCAN_SUFFIXES = (".bin", ".npy", ".pcd")


@dataclass(frozen=True, kw_only=True)
class TargetSpec:
    """Where to send: `transport` "http" (url, the package's httpx client), "http-raw" (url, plain asyncio
    HTTP/1.1: the same requests at a fifth of the generator's CPU) or "zenoh" (connect endpoints)."""

    transport: str = "http"
    url: str = "http://127.0.0.1:8000"
    zenoh_connect: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    zenoh_prefix: str = "terrain"
    zenoh_security: ZenohSecurity | None = None
    timeout_s: float = 30.0
    api_key: str | None = None
    max_connections: int = 64

    def open(self) -> Target:
        if self.transport == "http":
            return HttpTarget(self.url, timeout_s=self.timeout_s, api_key=self.api_key,
                              max_connections=self.max_connections)
        if self.transport == "http-raw":
            return RawHttpTarget(self.url, timeout_s=self.timeout_s, api_key=self.api_key,
                                 max_connections=self.max_connections)
        if self.transport == "zenoh":
            return ZenohTarget(self.zenoh_connect, prefix=self.zenoh_prefix, timeout_s=self.timeout_s,
                               security=self.zenoh_security)
        raise ValueError(f"transport must be 'http', 'http-raw' or 'zenoh', got {self.transport!r}")

    def describe(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("api_key")
        d.pop("zenoh_security")  # credentials stay out of reports; the user name is enough to tell runs apart
        if self.transport in ("http", "http-raw"):
            d.pop("zenoh_connect")
            d.pop("zenoh_prefix")
        elif self.zenoh_security is not None:
            d["zenoh_user"] = self.zenoh_security.user
        else:
            d.pop("url")
            d.pop("max_connections")
        return d


@dataclass
class RunResult:
    """One run: its configuration, its summary (percentiles, throughput, errors) and the raw samples."""

    config: dict[str, Any]
    summary: dict[str, Any]
    samples: list[Sample] = field(repr=False, default_factory=list)

    def to_json(self, *, include_samples: bool = False) -> dict[str, Any]:
        out: dict[str, Any] = {"config": self.config, **self.summary}
        if include_samples:
            out["samples"] = [
                {"intended_s": round(s.intended_s, 6), "latency_ms": round(s.latency_ms, 3), "ok": s.ok,
                 "error": s.error} for s in self.samples
            ]
        return out


def scan_files(folder: str | Path, *, limit: int = 20) -> list[Path]:
    """The first `limit` scans (sorted by name) of a folder: .bin, .npy or .pcd."""
    root = Path(folder)
    if not root.is_dir():
        raise ValueError(f"scan folder not found: {root}")
    files = sorted(p for p in root.iterdir() if p.suffix.lower() in SCAN_SUFFIXES and p.is_file())
    if not files:
        raise ValueError(f"no scans (*.bin, *.npy, *.pcd) in {root}")
    return files[: max(1, limit)]


def load_calls(
    scans: str | Path | Sequence[np.ndarray],
    *,
    limit: int = 20,
    model: str = DEFAULT_MODEL,
    version: int | None = None,
    output: str = "predicted",
    deadline_ms: float | None = None,
) -> list[PredictCall]:
    """Encode the scans once, up front, so the run measures the service and not the encoder."""
    arrays = [load_points(p) for p in scan_files(scans, limit=limit)] if isinstance(scans, (str, Path)) \
        else [load_points(a) for a in scans[:limit]]
    return [make_call(a, model=model, version=version, output=output, deadline_ms=deadline_ms) for a in arrays]


def _calls_info(calls: Sequence[PredictCall]) -> dict[str, Any]:
    pts = [c.n_points for c in calls]
    return {"count": len(calls), "mean_points": round(float(np.mean(pts)), 1), "output": calls[0].output,
            "model": calls[0].model}


class _Bar:
    """A tqdm bar if tqdm is installed and wanted, else nothing."""

    def __init__(self, total: int | None, desc: str, enabled: bool) -> None:
        self._bar = None
        self.errors = 0
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:
                return
            self._bar = tqdm(total=total, desc=desc, unit="req", leave=False, dynamic_ncols=True)

    def __call__(self, s: Sample) -> None:
        if self._bar is None:
            return
        self.errors += not s.ok
        self._bar.update(1)
        if self._bar.n % 10 == 0:
            self._bar.set_postfix(errors=self.errors, last_ms=f"{s.latency_ms:.0f}")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


async def run_open_loop(
    target: Target,
    calls: Sequence[PredictCall],
    *,
    rate_hz: float,
    duration_s: float,
    max_requests: int | None = None,
    arrival: str = "uniform",
    max_inflight: int = 64,
    progress: bool = True,
    seed: int = 0,
) -> RunResult:
    """Fixed arrival rate for `duration_s`; latency from the intended send time."""
    offsets = intended_send_times(rate_hz, duration_s=duration_s, max_requests=max_requests, arrival=arrival,
                                  seed=seed)
    config = {"mode": "open", "transport": target.name, "target": target.description, "rate_hz": rate_hz,
              "duration_s": duration_s, "arrival": arrival, "max_inflight": max_inflight,
              "scans": _calls_info(calls), "started_at": _now()}
    bar = _Bar(len(offsets), f"open {rate_hz:g} req/s", progress)
    try:
        samples, wall = await open_loop(target, calls, offsets, max_inflight=max_inflight, progress=bar)
    finally:
        bar.close()
    # The run lasts at least its schedule: a throughput over the span of the first to the last answer
    # alone would report more than was offered.
    summary = summarize(samples, wall_s=max(wall, duration_s))
    summary["offered_rps"] = round(len(offsets) / duration_s, 3)
    return RunResult(config, summary, samples)


async def run_closed_loop(
    target: Target,
    calls: Sequence[PredictCall],
    *,
    concurrency: int,
    duration_s: float,
    max_requests: int | None = None,
    progress: bool = True,
) -> RunResult:
    """`concurrency` clients back to back for `duration_s`."""
    config = {"mode": "closed", "transport": target.name, "target": target.description,
              "concurrency": concurrency, "duration_s": duration_s, "scans": _calls_info(calls),
              "started_at": _now()}
    bar = _Bar(max_requests, f"closed x{concurrency}", progress)
    try:
        samples, wall = await closed_loop(target, calls, concurrency=concurrency, duration_s=duration_s,
                                          max_requests=max_requests, progress=bar)
    finally:
        bar.close()
    return RunResult(config, summarize(samples, wall_s=wall), samples)


def sustainable(summary: dict[str, Any], *, slo_p99_ms: float, max_error_rate: float, offered_rps: float) -> bool:
    """A rate is sustainable when p99 meets the SLO, errors stay under `max_error_rate` and the server
    keeps up (achieved >= 90 % of offered)."""
    p99 = summary["latency_ms"]["p99"]
    return (
        p99 is not None
        and p99 <= slo_p99_ms
        and summary["error_rate"] <= max_error_rate
        and summary["achieved_rps"] >= 0.9 * offered_rps
    )


async def run_sweep(
    target: Target,
    calls: Sequence[PredictCall],
    *,
    slo_p99_ms: float,
    start_rate_hz: float = 1.0,
    factor: float = 1.5,
    max_rate_hz: float = 200.0,
    step_duration_s: float = 10.0,
    max_steps: int = 12,
    refine_steps: int = 2,
    max_error_rate: float = 0.01,
    pause_s: float = 1.0,
    max_inflight: int = 64,
    progress: bool = True,
) -> dict[str, Any]:
    """Raise the open-loop rate geometrically until a step misses the SLO, then bisect between the
    last good and the first bad rate `refine_steps` times. Bounded: at most max_steps + refine_steps
    steps of `step_duration_s` each."""
    if not factor > 1:
        raise ValueError(f"factor must be > 1, got {factor}")
    steps: list[dict[str, Any]] = []
    results: list[RunResult] = []

    async def step(rate: float) -> bool:
        res = await run_open_loop(target, calls, rate_hz=rate, duration_s=step_duration_s,
                                  max_inflight=max_inflight, progress=progress)
        good = sustainable(res.summary, slo_p99_ms=slo_p99_ms, max_error_rate=max_error_rate,
                           offered_rps=res.summary["offered_rps"])
        steps.append({"rate_hz": round(rate, 3), "sustainable": good, **{k: res.summary[k] for k in (
            "offered_rps", "achieved_rps", "error_rate", "errors", "latency_ms", "server_timing_ms")}})
        results.append(res)
        await asyncio.sleep(pause_s)  # let the server's queue drain before the next step
        return good

    best: float | None = None
    worst: float | None = None
    rate = start_rate_hz
    for _ in range(max_steps):
        if await step(rate):
            best = rate
            if rate >= max_rate_hz:
                break
            rate = min(rate * factor, max_rate_hz)
        else:
            worst = rate
            break
    if best is not None and worst is not None:
        lo, hi = best, worst
        for _ in range(refine_steps):
            mid = (lo + hi) / 2
            if await step(mid):
                lo = mid
            else:
                hi = mid
        best = lo
    return {
        "config": {"mode": "sweep", "transport": target.name, "target": target.description,
                   "slo_p99_ms": slo_p99_ms, "start_rate_hz": start_rate_hz, "factor": factor,
                   "max_rate_hz": max_rate_hz, "step_duration_s": step_duration_s,
                   "max_error_rate": max_error_rate, "scans": _calls_info(calls), "started_at": _now()},
        "max_sustainable_rps": round(best, 3) if best is not None else None,
        "first_unsustainable_rps": round(worst, 3) if worst is not None else None,
        "steps": steps,
        "_results": results,
    }
