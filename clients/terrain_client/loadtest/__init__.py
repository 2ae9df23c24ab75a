"""Load tester for the terrain service: open loop (wrk2-style, no coordinated omission), closed loop,
and a rate sweep against a p99 SLO; HTTP or Zenoh; real scans from a folder.

    terrain-loadtest open  --scans DIR --rate 5 --duration 20 --json out.json --plot out.png
    terrain-loadtest closed --scans DIR --concurrency 4 --duration 20
    terrain-loadtest sweep --scans DIR --slo-p99-ms 500 --step-duration 10

From Python, inside one event loop::

    spec = TargetSpec(transport="http", url="http://127.0.0.1:8000")
    target = spec.open()
    calls = load_calls("scans/", limit=10)
    result = await run_open_loop(target, calls, rate_hz=5, duration_s=20)
    await target.close()
"""

from ._api import RunResult, TargetSpec, load_calls, run_closed_loop, run_open_loop, run_sweep, sustainable
from ._report import plot_runs, plot_sweep, write_json
from ._schedule import intended_send_times
from ._stats import Sample, percentiles, summarize

__all__ = [
    "RunResult",
    "Sample",
    "TargetSpec",
    "intended_send_times",
    "load_calls",
    "percentiles",
    "plot_runs",
    "plot_sweep",
    "run_closed_loop",
    "run_open_loop",
    "run_sweep",
    "summarize",
    "sustainable",
    "write_json",
]
