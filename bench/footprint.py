"""What one replica needs from a cluster: start-up time, memory (RSS) and CPU per scan.

Against `python -m service` in a subprocess with the shipped model store and its defaults (warm-up on),
on a real 124k-point SemanticKITTI scan:

1. start-up: seconds from process start until `/v2/health/live` and until `/v2/health/ready` answer 200
   (import, model load, warm-up forwards), over `--starts` starts; sizes the Kubernetes startupProbe;
2. RSS at rest (ready, idle) and its peak under `--clients` HTTP clients back to back for `--duration`
   seconds; sizes the memory request and limit;
3. CPU per scan: the service process's user + system CPU seconds over that run divided by the scans
   answered; sizes the CPU request (scans/s a replica is meant to carry x CPU s per scan).

The clients run in this process on the same machine, as in bench/bench_service.py. CPU-heavy: run it
alone (`flock /tmp/work/cpu.lock ...`). Writes `bench/results/footprint.json`; deploy/kubernetes/ is
checked against it (tests/deploy/test_k8s_manifests.py).

    .venv/bin/python bench/footprint.py            # ~1 minute
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # the one launcher of `python -m service`, shared with the tests
sys.path.insert(0, str(REPO / "bench"))
from bench_service import DEFAULT_SCAN, http_caller, throughput  # noqa: E402
from service_proc import ServiceProcess  # noqa: E402
from soak import RssSampler, rss_mb  # noqa: E402

_CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process `pid` (all its threads) from /proc/<pid>/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # utime, stime (fields 14, 15 of stat(5))


class TimedService(ServiceProcess):
    """ServiceProcess that notes when `/v2/health/live` first answered 200 while it waits for ready."""

    def __init__(self, store: Path, log: Path) -> None:
        self.t0, self.live_s = time.perf_counter(), None
        # No wait budget: under load every request is served (none refused with 503 queue_full), so the CPU
        # per scan is that of scans answered, not of admissions refused on a busy machine.
        super().__init__(store, log, timeout_s=300.0, TERRAIN_MAX_QUEUE_WAIT_MS="0", TERRAIN_LOG_LEVEL="warning")
        self.ready_s = time.perf_counter() - self.t0

    def ready(self) -> bool:
        if self.live_s is None:
            try:
                if httpx.get(f"{self.url}/v2/health/live", timeout=1).status_code == 200:
                    self.live_s = time.perf_counter() - self.t0
            except httpx.HTTPError:
                pass
        return super().ready()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--store", type=Path, default=REPO / "model_store")
    p.add_argument("--model", default="pointr-terrain")
    p.add_argument("--scan", type=Path, default=DEFAULT_SCAN)
    p.add_argument("--starts", type=int, default=3)
    p.add_argument("--clients", type=int, default=4)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "footprint.json")
    args = p.parse_args(argv)
    scan = args.scan.read_bytes()

    load_start = list(os.getloadavg())  # the machine is shared: say how busy it was
    starts: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.starts):
            svc = TimedService(args.store, Path(tmp) / f"start{i}.log")
            starts.append({"live_s": svc.live_s if svc.live_s is not None else svc.ready_s, "ready_s": svc.ready_s})
            if i < args.starts - 1:
                svc.stop()
        try:  # the last start serves the load
            rest_mb = rss_mb(svc.proc.pid)
            loaded = svc

            def call_factory() -> tuple:
                return http_caller(loaded, args.model, scan, None)

            throughput(call_factory, args.clients, 3.0, 0.0)  # warm the connections and the allocator
            cpu0 = cpu_s(svc.proc.pid)
            with RssSampler(svc.proc.pid) as sampler:
                run = throughput(call_factory, args.clients, args.duration, 0.0)
            cpu1 = cpu_s(svc.proc.pid)
        finally:
            svc.stop()
    scans = run["n"]
    if run["errors"] or not scans:
        print(f"footprint: {run['errors']} errors, {scans} scans answered: not a measurement", file=sys.stderr)
        return 1
    result = {
        "what": "bench/footprint.py: start-up time, RSS and CPU per scan of `python -m service`",
        "scan": {"path": str(args.scan), "points": len(scan) // 16},
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
        "load_average_start": load_start,
        "startup": {
            "starts": starts,
            "live_s_max": max(s["live_s"] for s in starts),
            "ready_s_max": max(s["ready_s"] for s in starts),
            "ready_s_median": statistics.median(s["ready_s"] for s in starts),
        },
        "memory": {"rss_rest_mb": rest_mb, "rss_peak_mb": sampler.peak_mb, "clients": args.clients},
        "cpu": {
            "clients": args.clients,
            "duration_s": args.duration,
            "scans": scans,
            "scans_per_s": run["scans_per_s"],
            "errors": run["errors"],
            "cpu_s": cpu1 - cpu0,
            "cpu_s_per_scan": (cpu1 - cpu0) / scans if scans else None,
            "cores_busy": (cpu1 - cpu0) / args.duration,
        },
    }
    result["load_average_end"] = list(os.getloadavg())
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: result[k] for k in ("startup", "memory", "cpu")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
