"""What a refused request costs the server: CPU per request, read from /proc, one keep-alive client.

`python -m service` (the tests' tiny model) answers, `--requests` times each:
- `GET /v2/health/live` (the cheapest answer: routing, a JSON body);
- a 2 MB real scan POSTed to an unknown model: refused with 404 before the body is read, the same
  path as the 503 of an overloaded service (`Pipeline.check`, `refuse_early`), plus receiving and
  discarding the body, which the kept-alive connection needs;
- the same without a body.
The overload phase of bench/soak.py refuses about twice as many requests as it answers: this says
what they cost.

    flock /tmp/work/cpu.lock .venv/bin/python bench/refusal_cost.py    # ~20 s -> bench/results/refusal_cost.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
sys.path.insert(0, str(REPO / "tests" / "service"))
from service_proc import ServiceProcess  # noqa: E402
from soak import cpu_s  # noqa: E402  (bench/ is the script's own folder)
from svc_testlib import write_version  # noqa: E402  (the tests' tiny model)

SCAN = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences" / "00" / "velodyne" / "000000.bin"


def measure(pid: int, send: Callable[[], httpx.Response], n: int) -> dict[str, object]:
    for _ in range(20):  # warm-up
        send()
    c0, t0 = cpu_s(pid), time.perf_counter()
    statuses = sorted({send().status_code for _ in range(n)})
    return {"statuses": statuses, "server_cpu_ms_per_request": round(1000 * (cpu_s(pid) - c0) / n, 3),
            "wall_ms_per_request": round(1000 * (time.perf_counter() - t0) / n, 3)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--requests", type=int, default=400)
    p.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "refusal_cost.json")
    args = p.parse_args(argv)
    body = SCAN.read_bytes()
    octet = {"Content-Type": "application/octet-stream"}
    results: dict[str, object] = {"created_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                                  "cpus": os.cpu_count(), "loadavg_start": list(os.getloadavg()),
                                  "body_bytes": len(body), "requests_each": args.requests}
    with tempfile.TemporaryDirectory() as tmp:
        store = Path(tmp) / "store"
        write_version(store, 1)
        svc = ServiceProcess(store, Path(tmp) / "service.log", TERRAIN_LOG_LEVEL="warning")
        try:
            with httpx.Client(base_url=svc.url, timeout=30) as c:
                cases = {
                    "health_get": lambda: c.get("/v2/health/live"),
                    "refused_before_body_2mb": lambda: c.post("/v1/models/nope/predict", content=body, headers=octet),
                    "refused_no_body": lambda: c.post("/v1/models/nope/predict", content=b"", headers=octet),
                }
                for name, send in cases.items():
                    results[name] = measure(svc.proc.pid, send, args.requests)
                    print(name, json.dumps(results[name]), flush=True)
        finally:
            svc.stop()
    results["loadavg_end"] = list(os.getloadavg())
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
