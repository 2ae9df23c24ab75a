"""`terrain-loadtest`: open loop, closed loop and SLO sweep against a running service.

    terrain-loadtest open   --scans DIR --rate 2,4,8 --duration 20 --json lt.json --plot lt.png
    terrain-loadtest closed --scans DIR --concurrency 1,4 --duration 20
    terrain-loadtest sweep  --scans DIR --slo-p99-ms 500 --start-rate 1 --factor 1.5 --step-duration 10

Prints one line per run (p50/p90/p99/p99.9/max ms, achieved req/s, errors) and, with --json, writes
the full report (config, percentiles, errors by type, server-side timing breakdown).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
from collections.abc import Sequence
from typing import Any

from .._base import DEFAULT_MODEL
from .._exceptions import TerrainError
from .._zenoh_security import add_security_arguments, security_from_args
from ._api import RunResult, TargetSpec, load_calls, run_closed_loop, run_open_loop, run_sweep
from ._report import plot_runs, plot_sweep, write_json

__all__ = ["main"]


def _floats(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values or any(v <= 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive numbers, got {text!r}")
    return values


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--scans", required=True, help="folder of scans (.bin/.npy/.pcd), e.g. sequences/00/velodyne")
    common.add_argument("--limit", type=int, default=10, help="use the first LIMIT scans, cycled (default 10)")
    common.add_argument("--transport", choices=("http", "http-raw", "zenoh"), default="http",
                        help="http: the package's client (httpx); http-raw: the same requests over plain asyncio "
                             "HTTP/1.1, a fifth of the generator's CPU per request; zenoh: Zenoh queries")
    common.add_argument("--url", default=os.environ.get("TERRAIN_URL", "http://127.0.0.1:8000"))
    common.add_argument("--zenoh-connect", action="append", default=None, help="default tcp/127.0.0.1:7447")
    common.add_argument("--zenoh-prefix", default="terrain")
    add_security_arguments(common)
    common.add_argument("--api-key", default=os.environ.get("TERRAIN_API_KEY"))
    common.add_argument("--model", default=DEFAULT_MODEL)
    common.add_argument("--output", choices=("predicted", "extended"), default="predicted")
    common.add_argument("--deadline-ms", type=float, default=None)
    common.add_argument("--timeout", type=float, default=30.0, help="per-request client timeout, s")
    common.add_argument("--max-inflight", type=int, default=64, help="open loop: requests on the wire at once")
    common.add_argument("--json", default=None, help="write the report here")
    common.add_argument("--plot", default=None, help="write a PNG here")
    common.add_argument("--include-samples", action="store_true", help="put every request into the JSON")
    common.add_argument("--no-progress", action="store_true")

    p = argparse.ArgumentParser(prog="terrain-loadtest", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="mode", required=True)
    op = sub.add_parser("open", parents=[common], help="fixed arrival rate(s), latency from intended send")
    op.add_argument("--rate", type=_floats, required=True, help="req/s, comma-separated for several runs")
    op.add_argument("--duration", type=float, default=20.0, help="seconds per rate (default 20)")
    op.add_argument("--max-requests", type=int, default=None)
    op.add_argument("--arrival", choices=("uniform", "poisson"), default="uniform")
    cl = sub.add_parser("closed", parents=[common], help="N clients back to back")
    cl.add_argument("--concurrency", type=_floats, required=True, help="clients, comma-separated for several runs")
    cl.add_argument("--duration", type=float, default=20.0)
    cl.add_argument("--max-requests", type=int, default=None)
    sw = sub.add_parser("sweep", parents=[common], help="raise the rate until p99 exceeds the SLO")
    sw.add_argument("--slo-p99-ms", type=float, required=True)
    sw.add_argument("--start-rate", type=float, default=1.0)
    sw.add_argument("--factor", type=float, default=1.5)
    sw.add_argument("--max-rate", type=float, default=200.0)
    sw.add_argument("--step-duration", type=float, default=10.0)
    sw.add_argument("--max-steps", type=int, default=12)
    sw.add_argument("--refine", type=int, default=2, help="bisection steps after the first miss")
    sw.add_argument("--max-error-rate", type=float, default=0.01)
    return p


def _line(res: RunResult) -> str:
    s, lat = res.summary, res.summary["latency_ms"]

    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:.1f}"

    head = f"rate {res.config['rate_hz']:g}/s" if res.config["mode"] == "open" else \
        f"closed x{res.config['concurrency']}"
    errors = ",".join(f"{k}={v}" for k, v in s["errors"].items()) or "0"
    return (f"{head}: n={s['requests']} ok={s['ok']} achieved={s['achieved_rps']:.2f}/s "
            f"p50={f(lat['p50'])} p90={f(lat['p90'])} p99={f(lat['p99'])} p99.9={f(lat['p99.9'])} "
            f"max={f(lat['max'])} ms errors={errors}")


async def _run(args: argparse.Namespace) -> dict[str, Any]:
    spec = TargetSpec(transport=args.transport, url=args.url,
                      zenoh_connect=tuple(args.zenoh_connect or ("tcp/127.0.0.1:7447",)),
                      zenoh_prefix=args.zenoh_prefix, zenoh_security=security_from_args(args),
                      timeout_s=args.timeout, api_key=args.api_key,
                      max_connections=args.max_inflight)
    calls = load_calls(args.scans, limit=args.limit, model=args.model, output=args.output,
                       deadline_ms=args.deadline_ms)
    progress = not args.no_progress
    target = spec.open()
    try:
        if args.mode == "sweep":
            sweep = await run_sweep(
                target, calls, slo_p99_ms=args.slo_p99_ms, start_rate_hz=args.start_rate, factor=args.factor,
                max_rate_hz=args.max_rate, step_duration_s=args.step_duration, max_steps=args.max_steps,
                refine_steps=args.refine, max_error_rate=args.max_error_rate, max_inflight=args.max_inflight,
                progress=progress)
            for r in sweep["_results"]:
                print(_line(r))
            print(f"max sustainable rate at p99 <= {args.slo_p99_ms:g} ms: {sweep['max_sustainable_rps']} req/s")
            return sweep
        runs: list[RunResult] = []
        if args.mode == "open":
            for rate in args.rate:
                runs.append(await run_open_loop(target, calls, rate_hz=rate, duration_s=args.duration,
                                                max_requests=args.max_requests, arrival=args.arrival,
                                                max_inflight=args.max_inflight, progress=progress))
                print(_line(runs[-1]))
        else:
            for conc in args.concurrency:
                runs.append(await run_closed_loop(target, calls, concurrency=int(conc), duration_s=args.duration,
                                                  max_requests=args.max_requests, progress=progress))
                print(_line(runs[-1]))
        return {"target": spec.describe(), "runs": runs}
    finally:
        await target.close()


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        report = asyncio.run(_run(args))
    except (TerrainError, ValueError) as exc:
        print(f"terrain-loadtest: {exc}", file=sys.stderr)
        return 2
    if args.mode == "sweep":
        results = report.pop("_results")
        if args.plot:
            plot_sweep(args.plot, report)
            plot_runs(_sibling(args.plot, "_runs"), results, slo_p99_ms=args.slo_p99_ms)
        if args.json:
            write_json(args.json, report)
        return 0
    runs: list[RunResult] = report["runs"]
    if args.json:
        write_json(args.json, {"target": report["target"],
                               "runs": [r.to_json(include_samples=args.include_samples) for r in runs]})
    if args.plot:
        plot_runs(args.plot, runs)
    return 0


def _sibling(path: str, suffix: str) -> str:
    root, dot, ext = path.rpartition(".")
    return f"{root}{suffix}.{ext}" if dot else path + suffix


if __name__ == "__main__":
    sys.exit(main())
