"""Measure a running service and write the load-test table, JSON and figures of docs/clients.md.

    python examples/loadtest_report.py --url http://127.0.0.1:8000 --zenoh-connect tcp/127.0.0.1:7447

Runs (all against real SemanticKITTI scans, one event loop, connections reused):
open loop over HTTP at each of --rates for --duration s; open loop over Zenoh at --zenoh-rate;
closed loop with 1 and 4 clients; then a sweep that raises the rate until p99 > --slo-p99-ms.
Writes --json (default docs/results/loadtest.json) and PNGs into --figures (default docs/figures),
and prints the Markdown table.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import sys
from pathlib import Path
from typing import Any

from terrain_client import HttpClient
from terrain_client.loadtest import (
    RunResult,
    TargetSpec,
    load_calls,
    plot_runs,
    plot_sweep,
    run_closed_loop,
    run_open_loop,
    run_sweep,
    write_json,
)

REPO = Path(__file__).resolve().parents[1]
SCANS = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences" / "00" / "velodyne"


def _f(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f}"


def table(runs: list[RunResult]) -> str:
    head = ("| run | transport | offered req/s | achieved req/s | p50 ms | p90 ms | p99 ms | p99.9 ms | max ms "
            "| errors | server p50 ms (queue / preprocess / inference / total) |")
    lines = [head, "|" + "---|" * 11]
    for r in runs:
        c, s = r.config, r.summary
        lat = s["latency_ms"]
        name = f"open {c['rate_hz']:g}/s" if c["mode"] == "open" else f"closed x{c['concurrency']}"
        offered = f"{s['offered_rps']:g}" if c["mode"] == "open" else "-"
        st = s["server_timing_ms"]
        server = " / ".join(_f(st.get(k, {}).get("p50")) for k in ("queue", "preprocess", "inference", "total"))
        errors = ", ".join(f"{k} {v}" for k, v in s["errors"].items()) or "0"
        lines.append(f"| {name} | {c['transport']} | {offered} | {s['achieved_rps']:.2f} | {_f(lat['p50'])} | "
                     f"{_f(lat['p90'])} | {_f(lat['p99'])} | {_f(lat['p99.9'])} | {_f(lat['max'])} | {errors} | "
                     f"{server} |")
    return "\n".join(lines)


async def measure(args: argparse.Namespace) -> dict[str, Any]:
    calls = load_calls(args.scans, limit=args.limit)
    http = TargetSpec(transport="http", url=args.url, timeout_s=60).open()
    zen = TargetSpec(transport="zenoh", zenoh_connect=tuple(args.zenoh_connect), timeout_s=60).open() \
        if args.zenoh_connect else None
    progress = not args.no_progress
    runs: list[RunResult] = []
    try:
        for conc in (1, 4):
            runs.append(await run_closed_loop(http, calls, concurrency=conc, duration_s=args.duration / 2,
                                              progress=progress))
            print(f"closed x{conc} done", file=sys.stderr)
        for rate in args.rates:
            runs.append(await run_open_loop(http, calls, rate_hz=rate, duration_s=args.duration, progress=progress))
            await asyncio.sleep(1.0)
            print(f"open {rate:g}/s done", file=sys.stderr)
        if zen is not None:
            runs.append(await run_open_loop(zen, calls, rate_hz=args.zenoh_rate, duration_s=args.duration,
                                            progress=progress))
            await asyncio.sleep(1.0)
        sweep = await run_sweep(http, calls, slo_p99_ms=args.slo_p99_ms, start_rate_hz=args.sweep_start,
                                factor=1.5, step_duration_s=args.sweep_step, max_steps=10, refine_steps=2,
                                progress=progress)
    finally:
        await http.close()
        if zen is not None:
            await zen.close()
    return {"runs": runs, "sweep": sweep}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--url", default="http://127.0.0.1:8000")
    p.add_argument("--zenoh-connect", action="append", default=None)
    p.add_argument("--scans", default=str(SCANS))
    p.add_argument("--limit", type=int, default=10)
    p.add_argument("--rates", type=lambda s: [float(x) for x in s.split(",")], default=[1.0, 2.0, 4.0, 8.0])
    p.add_argument("--zenoh-rate", type=float, default=4.0)
    p.add_argument("--duration", type=float, default=20.0, help="seconds per open-loop rate")
    p.add_argument("--slo-p99-ms", type=float, default=500.0)
    p.add_argument("--sweep-start", type=float, default=2.0)
    p.add_argument("--sweep-step", type=float, default=10.0)
    p.add_argument("--json", default=str(REPO / "docs" / "results" / "loadtest.json"))
    p.add_argument("--figures", default=str(REPO / "docs" / "figures"))
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)

    with HttpClient(args.url, timeout_s=30) as client:
        models = [m.__dict__ | {"versions": list(m.versions)} for m in client.models()]
        info = client.model_info()
    load_before = list(os.getloadavg())
    out = asyncio.run(measure(args))
    runs, sweep = out["runs"], out["sweep"]
    sweep_results = sweep.pop("_results")
    fig = Path(args.figures)
    plot_runs(fig / "loadtest_latency.png", [r for r in runs if r.config["mode"] == "open"],
              title=f"{info.name} v{info.latest}, open loop (latency from intended send time), {os.cpu_count()} CPUs")
    plot_sweep(fig / "loadtest_sweep.png", sweep,
               title=f"{info.name} v{info.latest}: sweep to p99 <= {args.slo_p99_ms:g} ms")
    report = {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
                    # the 2 cores are shared: other jobs' load skews every latency below
                    "loadavg_1_5_15_before": load_before, "loadavg_1_5_15_after": list(os.getloadavg())},
        "service": {"url": args.url, "zenoh": args.zenoh_connect, "models": models},
        "model": {"name": info.name, "version": info.latest, "n_points": info.n_points,
                  "n_predicted": info.n_predicted, "metrics": dict(info.metrics)},
        "runs": [r.to_json() for r in runs],
        "sweep": sweep | {"runs": [r.to_json() for r in sweep_results]},
    }
    write_json(args.json, report)
    print(table(runs))
    print(f"\nmax sustainable rate at p99 <= {args.slo_p99_ms:g} ms: {sweep['max_sustainable_rps']} req/s "
          f"(first miss at {sweep['first_unsustainable_rps']} req/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
