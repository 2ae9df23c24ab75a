"""Fuzz the service with generated bad input (issue 11, "must show"): 10,000 HTTP requests, 2,000 Zenoh
queries and stream samples, against `python -m service` in a subprocess with the tiny fixture model.

The cases are hypothesis strategies (tests/reliability/fuzz_cases.py: lengths, NaN/inf, huge values,
wrong types, lying Content-Length, chunked, slow, odd paths and parameters, OIP v2 shapes, datatypes and
JSON bombs; Zenoh keys, selector parameters, payloads, attachments); the sender and the verdicts are
tests/reliability/fuzz_run.py, the same as tests/reliability/test_fuzz.py runs with smaller counts. A
fault is a 5xx (504 only where the case asked for a short deadline), a hang past `--timeout-s`, a
connection closed with no answer, or an unhealthy service after a batch.

CPU-heavy: run it alone (`flock /tmp/work/cpu.lock .venv/bin/python bench/fuzz.py`), about 5 minutes.
Writes `bench/results/fuzz.json`; exits 1 when there was any fault.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
for sub in ("tests", "tests/reliability", "tests/service"):  # the launcher, the fuzzer and the fixture model
    sys.path.insert(0, str(REPO / sub))
from fuzz_run import FUZZ_SERVICE_ENV, FuzzPlan, HttpTarget, run_all  # noqa: E402
from service_proc import ServiceProcess  # noqa: E402
from svc_testlib import write_version  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--http", type=int, default=10_000, help="generated HTTP requests (cases)")
    p.add_argument("--queries", type=int, default=1_200, help="generated Zenoh queries")
    p.add_argument("--samples", type=int, default=800, help="generated Zenoh stream samples")
    p.add_argument("--seed", type=int, default=2024)
    p.add_argument("--workers", type=int, default=8, help="HTTP connections at once")
    p.add_argument("--timeout-s", type=float, default=10.0, help="per-request deadline: no answer by then is a hang")
    p.add_argument("--out", default=str(REPO / "bench" / "results" / "fuzz.json"))
    args = p.parse_args()
    plan = FuzzPlan(
        args.http, args.queries, args.samples, seed=args.seed, workers=args.workers, timeout_s=args.timeout_s
    )
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        write_version(tmp / "model_store", 1)
        svc = ServiceProcess(tmp / "model_store", tmp / "service.log", timeout_s=180, **FUZZ_SERVICE_ENV)
        t0 = time.monotonic()
        try:
            result = run_all(plan, HttpTarget(svc.url, lambda: svc.proc.poll() is None), svc.zenoh_endpoint)
        finally:
            exit_code = svc.stop()
            log_tail = svc.log_tail(20)
    parts = ("http", "zenoh_queries", "zenoh_streams")
    faults = sum(result[k]["faults"] for k in parts)
    out = {
        "what": "generated bad input against python -m service (tests/reliability/fuzz_cases.py, fuzz_run.py)",
        "seed": args.seed,
        "plan": {
            "http": args.http,
            "zenoh_queries": args.queries,
            "zenoh_stream_samples": args.samples,
            "http_workers": args.workers,
            "timeout_s": args.timeout_s,
            "batch_http": plan.batch_http,
            "batch_queries": plan.batch_queries,
            "batch_samples": plan.batch_samples,
        },
        "service_env": FUZZ_SERVICE_ENV,
        "summary": {
            "http_requests": result["http"]["requests"],
            "zenoh_queries": result["zenoh_queries"]["requests"],
            "zenoh_stream_samples": result["zenoh_streams"]["requests"],
            "answers_5xx": sum(result[k]["answers_5xx"] for k in parts),
            "answers_504_deadline_asked": sum(result[k]["answers_504_deadline_asked"] for k in parts),
            "hangs": sum(result[k]["hangs"] for k in parts),
            "faults": faults,
            "unhealthy_batches": sum(result[k]["unhealthy_batches"] for k in parts),
            "batches": sum(result[k]["batches"] for k in parts),
            "max_latency_s": max(result[k]["max_latency_s"] for k in parts),
            "duration_s": round(time.monotonic() - t0, 1),
            "service_exit_code": exit_code,
        },
        **{k: result[k] for k in parts},
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
    }
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out["summary"], indent=1))
    if faults:
        print("faults:", json.dumps([result[k]["fault_examples"] for k in parts], indent=1)[:8000])
        print(log_tail)
    return 1 if faults else 0


if __name__ == "__main__":
    sys.exit(main())
