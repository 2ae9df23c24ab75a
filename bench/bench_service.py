"""Service benchmark: latency of the in-process pipeline vs HTTP vs Zenoh, and throughput with batching on/off.

On a real 124k-point SemanticKITTI scan (`000000.bin` of sequence 00), with the model store's
serving model (default: the repository's `model_store/`):

1. latency at one client (sequential requests): in-process `Pipeline.predict` (decode included),
   native HTTP `POST /v1/models/<m>/predict`, Zenoh `get terrain/<m>/predict`; p50/p99 per run,
   the median over `--repeats` runs, the ratio HTTP / in-process, and the server-side split
   (queue, preprocess, inference, total) from `Server-Timing` / the Zenoh attachment;
2. Zenoh streams: one robot publishing at 10 and 30 Hz; publish -> prediction latency and the
   fraction of scans answered (the rest are dropped as stale, latest-only);
3. throughput at 1/4/8 concurrent clients (threads, each sending back to back for `--duration`
   seconds) with batching on (TERRAIN_MAX_BATCH_SIZE=8) and off (=1): scans/s, p50/p99.

HTTP and Zenoh run against `python -m service` in a subprocess (as deployed); the clients run
in this process. On a shared 2-core machine the client competes with the service for the CPU,
which is part of what the numbers show. Writes `bench/results/service.json` and prints a summary.

    .venv/bin/python bench/bench_service.py                 # ~3 minutes
    .venv/bin/python bench/bench_service.py --quick         # ~1 minute, fewer requests
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import json
import os
import platform
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import zenoh
from terrain_client.loadtest import percentiles

from service.config import Settings

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the one launcher of `python -m service`, shared with the tests
from service_proc import ServiceProcess  # noqa: E402

DEFAULT_SCAN = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences" / "00" / "velodyne" / "000000.bin"
AIMS = {
    "http_p50_ms": 50.0,
    "http_p99_ms": 100.0,
    "sustained_scans_per_s": 25.0,
    "sustained_p99_ms": 200.0,
    "http_over_inprocess": 1.10,
}


def summarize(latencies_s: list[float]) -> dict[str, Any]:
    """n, p50/p99/mean in ms, by the load tester's statistics (nearest-rank percentiles)."""
    p = percentiles([1000.0 * x for x in latencies_s])
    nan = float("nan")
    return {"n": len(latencies_s), "p50_ms": p["p50"] or nan, "p99_ms": p["p99"] or nan, "mean_ms": p["mean"] or nan}


def median_of_runs(runs: list[dict[str, float]]) -> dict[str, Any]:
    keys = ("p50_ms", "p99_ms", "mean_ms")
    out: dict[str, Any] = {k: float(np.median([r[k] for r in runs])) for k in keys}
    out["n_per_run"] = runs[0]["n"]
    out["runs"] = runs
    return out


def parse_server_timing(header: str) -> dict[str, float]:
    out = {}
    for part in header.split(","):
        name, _, dur = part.strip().partition(";dur=")
        if dur:
            out[name] = float(dur)
    return out


def median_timing(timings: list[dict[str, float]]) -> dict[str, float]:
    keys = sorted({k for t in timings for k in t})
    return {k: round(float(np.median([t[k] for t in timings if k in t])), 2) for k in keys}


# ---------------------------------------------------------------- in-process


class InProcess:
    """The service's pipeline in this process, on its own loop thread, called like a transport calls it."""

    def __init__(self, store: Path, model: str) -> None:
        from service.config import Settings
        from service.runtime import ServiceRuntime

        self.model = model
        self.settings = Settings(model_store=store, zenoh_enabled=False, poll_interval_s=0)
        self.runtime = ServiceRuntime(self.settings)
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        asyncio.run_coroutine_threadsafe(self.runtime.start(), self.loop).result()

    def caller(self, scan: bytes, timings: list[dict[str, float]]) -> Callable[[], None]:
        from service.contract import PredictRequest

        def call() -> None:
            req = PredictRequest(self.model)  # as a transport does: the scan bytes beside the request
            (result,) = asyncio.run_coroutine_threadsafe(self.runtime.pipeline.predict(req, scan), self.loop).result()
            timings.append(result.timing_ms)

        return call

    def close(self) -> None:
        asyncio.run_coroutine_threadsafe(self.runtime.stop(), self.loop).result()
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join()


def sequential(call: Callable[[], None], n: int, warmup: int) -> dict[str, float]:
    for _ in range(warmup):
        call()
    lat = []
    for _ in range(n):
        t0 = time.perf_counter()
        call()
        lat.append(time.perf_counter() - t0)
    return summarize(lat)


# ---------------------------------------------------------------- the service subprocess


def start_service(store: Path, max_batch_size: int, log_path: Path) -> ServiceProcess:
    return ServiceProcess(store, log_path, timeout_s=120, TERRAIN_MAX_BATCH_SIZE=str(max_batch_size),
                          TERRAIN_LOG_LEVEL="warning")


def zenoh_session(svc: ServiceProcess) -> zenoh.Session:
    conf = {
        "mode": "peer",
        "connect": {"endpoints": [svc.zenoh_endpoint]},
        "listen": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    deadline = time.monotonic() + 10
    while not list(session.info.peers_zid()) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.2)
    return session


def http_caller(
    svc: ServiceProcess, model: str, scan: bytes, timings: list[dict[str, float]] | None
) -> tuple[Callable[[], None], Callable[[], None]]:
    client = httpx.Client(timeout=60)
    url = f"{svc.url}/v1/models/{model}/predict"
    headers = {"Content-Type": "application/octet-stream"}

    def call() -> None:
        r = client.post(url, content=scan, headers=headers)
        if r.status_code != 200:
            raise RuntimeError(f"HTTP {r.status_code}: {r.text[:200]}")
        if timings is not None:
            timings.append(parse_server_timing(r.headers.get("Server-Timing", "")))

    return call, client.close


def zenoh_caller(
    session: zenoh.Session, model: str, scan: bytes, timings: list[dict[str, float]] | None
) -> Callable[[], None]:
    selector = f"terrain/{model}/predict"

    def call() -> None:
        replies = list(session.get(selector, payload=scan, timeout=60))
        if len(replies) != 1 or replies[0].ok is None:
            err = replies[0].err.payload.to_bytes() if replies and replies[0].err else b"no reply"
            raise RuntimeError(f"zenoh: {err[:200]!r}")
        att = replies[0].ok.attachment
        if timings is not None and att is not None:
            timings.append(json.loads(att.to_bytes())["timing_ms"])

    return call


def caller_factory(
    transport: str, svc: ServiceProcess, session: zenoh.Session, model: str, scan: bytes
) -> tuple[Callable[[], None], Callable[[], None]]:
    """A (call, close) pair for one client thread of `throughput`."""
    if transport == "http":
        return http_caller(svc, model, scan, None)
    return zenoh_caller(session, model, scan, None), lambda: None


def throughput(
    make_call: Callable[[], tuple[Callable[[], None], Callable[[], None]]],
    clients: int,
    duration_s: float,
    warmup_s: float,
) -> dict[str, Any]:
    """`clients` threads calling back to back; counts calls that complete inside the measured window."""
    start = time.perf_counter() + warmup_s
    stop = start + duration_s
    lat: list[list[float]] = [[] for _ in range(clients)]
    errors = [0] * clients
    barrier = threading.Barrier(clients)

    def worker(i: int) -> None:
        call, close = make_call()
        try:
            barrier.wait()
            while True:
                t0 = time.perf_counter()
                if t0 >= stop:
                    return
                try:
                    call()
                except Exception:  # noqa: BLE001 - counted, the run goes on
                    errors[i] += 1
                    continue
                t1 = time.perf_counter()
                if t0 >= start and t1 <= stop:
                    lat[i].append(t1 - t0)
        finally:
            close()

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    flat = [x for per in lat for x in per]
    return {"clients": clients, "scans_per_s": len(flat) / duration_s, **summarize(flat), "errors": sum(errors)}


def stream_run(
    svc: ServiceProcess, session: zenoh.Session, scan: bytes, rate_hz: float, duration_s: float
) -> dict[str, Any]:
    """One robot publishing scans at `rate_hz` on robot/<id>/lidar/points; latency = publish -> prediction
    received (`robot/<id>/terrain/predicted`), and how many scans were answered / dropped as stale."""
    robot = f"bench{int(rate_hz)}"
    arrivals: dict[int, float] = {}
    lock = threading.Lock()

    def on_prediction(sample: zenoh.Sample) -> None:
        att = json.loads(sample.attachment.to_bytes()) if sample.attachment is not None else {}
        with lock:
            arrivals[int(att["seq"])] = time.perf_counter()

    sub = session.declare_subscriber(f"robot/{robot}/terrain/predicted", on_prediction)
    pub = session.declare_publisher(f"robot/{robot}/lidar/points", congestion_control=zenoh.CongestionControl.BLOCK)
    time.sleep(0.3)
    sent: dict[int, float] = {}
    period = 1.0 / rate_hz
    t_start = time.perf_counter()
    seq = 0
    while (now := time.perf_counter()) < t_start + duration_s:
        sent[seq] = now
        pub.put(scan, attachment=json.dumps({"seq": seq, "stamp": time.time()}).encode())
        seq += 1
        time.sleep(max(0.0, t_start + seq * period - time.perf_counter()))
    time.sleep(1.0)  # the last predictions
    sub.undeclare()
    pub.undeclare()
    with lock:
        lat = [arrivals[k] - sent[k] for k in arrivals if k in sent]
    return {
        "rate_hz": rate_hz,
        "published": len(sent),
        "answered": len(lat),
        "answered_fraction": len(lat) / max(1, len(sent)),
        "answered_per_s": len(lat) / duration_s,
        **summarize(lat),
    }


def latency_interleaved(
    svc: ServiceProcess, session: zenoh.Session, args: argparse.Namespace, scan: bytes
) -> dict[str, dict[str, Any]]:
    """One client, sequential requests; the runs of the three paths alternate (in-process, HTTP,
    Zenoh, in-process, ...) so that a change in the machine's load hits all three alike. The
    in-process pipeline lives in this process while the (idle) service subprocess waits."""
    inproc = InProcess(args.store, args.model)
    timings: dict[str, list[dict[str, float]]] = {"inprocess": [], "http": [], "zenoh": []}
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in timings}
    try:
        for _ in range(args.repeats):
            runs["inprocess"].append(sequential(inproc.caller(scan, timings["inprocess"]), args.requests, args.warmup))
            call, close = http_caller(svc, args.model, scan, timings["http"])
            runs["http"].append(sequential(call, args.requests, args.warmup))
            close()
            zcall = zenoh_caller(session, args.model, scan, timings["zenoh"])
            runs["zenoh"].append(sequential(zcall, args.requests, args.warmup))
    finally:
        inproc.close()
    return {k: {**median_of_runs(runs[k]), "server_timing_ms": median_timing(timings[k])} for k in runs}


# ---------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--store", type=Path, default=REPO / "model_store", help="model store (default: the shipped one)")
    p.add_argument("--model", default="pointr-terrain")
    p.add_argument("--scan", type=Path, default=DEFAULT_SCAN)
    p.add_argument("--requests", type=int, default=60, help="sequential requests per latency run")
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--repeats", type=int, default=3, help="latency runs per transport (the JSON gives medians)")
    p.add_argument("--duration", type=float, default=10.0, help="seconds per throughput run")
    p.add_argument("--clients", default="1,4,8")
    p.add_argument("--batch-sizes", default=f"{Settings().max_batch_size},1",
                   help="TERRAIN_MAX_BATCH_SIZE values (batching on, off; default: the service's default, then 1)")
    p.add_argument("--throughput-transports", default="http,zenoh")
    p.add_argument("--stream-rates", default="10,30", help="robot scan rates (Hz) for the Zenoh stream runs")
    p.add_argument("--quick", action="store_true", help="20 requests x 1 run, 5 s throughput runs")
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "service.json")
    args = p.parse_args(argv)
    if args.quick:
        args.requests, args.repeats, args.duration = 20, 1, 5.0
    scan = args.scan.read_bytes()
    clients = [int(c) for c in args.clients.split(",")]
    batch_sizes = [int(b) for b in args.batch_sizes.split(",")]
    transports = [t for t in args.throughput_transports.split(",") if t]
    streams = [float(r) for r in args.stream_rates.split(",") if r]
    from terrain_spec.store import latest_version

    latest = args.store / args.model / str(latest_version(args.store / args.model))
    manifest = json.loads((latest / "manifest.json").read_text())
    results: dict[str, Any] = {
        "scan": {"path": str(args.scan), "points": len(scan) // 16, "bytes": len(scan)},
        "model": {
            "name": args.model,
            "version": manifest["version"],
            "description": manifest.get("description", ""),
            "n_points": manifest["preprocess"]["n_points"],
        },
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "settings": {"requests": args.requests, "repeats": args.repeats, "duration_s": args.duration},
        "aims": AIMS,
        "latency_one_client": {},
        "throughput": [],
        "streams": [],
    }
    lat = results["latency_one_client"]
    print(f"scan {args.scan.name}: {len(scan) // 16} points; model {args.model} v{manifest['version']}", flush=True)
    results["load_average_start"] = os.getloadavg()

    with tempfile.TemporaryDirectory() as tmp:
        for mbs in batch_sizes:
            svc = start_service(args.store, mbs, Path(tmp) / f"service-b{mbs}.log")
            session = zenoh_session(svc)
            try:
                if mbs == batch_sizes[0]:
                    lat.update(latency_interleaved(svc, session, args, scan))
                    for name, r in lat.items():
                        print(
                            f"{name:<10}  p50 {r['p50_ms']:.1f} ms  p99 {r['p99_ms']:.1f} ms  "
                            f"server {r['server_timing_ms']}",
                            flush=True,
                        )
                if mbs == batch_sizes[0]:
                    for rate in streams:
                        r = stream_run(svc, session, scan, rate, args.duration)
                        results["streams"].append(r)
                        print(
                            f"stream {rate:g} Hz: answered {r['answered']}/{r['published']}  "
                            f"p50 {r['p50_ms']:.1f} ms  p99 {r['p99_ms']:.1f} ms",
                            flush=True,
                        )
                for transport in transports:
                    make = functools.partial(caller_factory, transport, svc, session, args.model, scan)
                    for c in clients:
                        r = throughput(make, c, args.duration, warmup_s=1.0)
                        r.update(transport=transport, max_batch_size=mbs, batching="on" if mbs > 1 else "off")
                        results["throughput"].append(r)
                        print(
                            f"{transport:<5} batch {mbs} clients {c}: {r['scans_per_s']:.1f} scans/s  "
                            f"p50 {r['p50_ms']:.1f} ms  p99 {r['p99_ms']:.1f} ms  errors {r['errors']}",
                            flush=True,
                        )
            finally:
                session.close()
                svc.stop(timeout_s=60)

    results["load_average_end"] = os.getloadavg()
    ratio = {q: lat["http"][q] / lat["inprocess"][q] for q in ("p50_ms", "p99_ms")}
    results["http_over_inprocess"] = ratio
    results["zenoh_over_inprocess"] = {q: lat["zenoh"][q] / lat["inprocess"][q] for q in ("p50_ms", "p99_ms")}
    sustained = [
        r for r in results["throughput"] if r["transport"] == "http" and r["p99_ms"] <= AIMS["sustained_p99_ms"]
    ]
    best = max(sustained, key=lambda r: r["scans_per_s"], default=None)
    results["verdict"] = {
        "http_p50_ms": lat["http"]["p50_ms"] <= AIMS["http_p50_ms"],
        "http_p99_ms": lat["http"]["p99_ms"] <= AIMS["http_p99_ms"],
        "http_over_inprocess": ratio["p50_ms"] <= AIMS["http_over_inprocess"],
        "sustained": best is not None and best["scans_per_s"] >= AIMS["sustained_scans_per_s"],
        "best_sustained_http": best,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"HTTP / in-process: p50 {ratio['p50_ms']:.2f}x  p99 {ratio['p99_ms']:.2f}x")
    print(f"verdict: {json.dumps({k: v for k, v in results['verdict'].items() if k != 'best_sustained_http'})}")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
