"""Fleet capacity from the service benchmark: replicas needed for N robots at a scan rate.

Input: bench/results/service.json (bench/bench_service.py), the closed-loop throughput of one replica
(2 cores) over HTTP with batching on at `--clients` concurrent clients, and the scan's size. A replica is
planned at `--utilisation` of that: the autoscaler (deploy/kubernetes/hpa.yaml) adds pods at 3 requests in
flight per pod, 3/4 of the 4 at which the throughput was measured. Prints the Markdown table that
docs/deploy.md quotes (tests/deploy/test_k8s_capacity.py checks that the docs hold this output).

    python bench/capacity.py                       # 10 Hz, 100 and 1,000 robots
    python bench/capacity.py --hz 5 --robots 10,100,1000
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_BENCH = REPO / "bench" / "results" / "service.json"


@dataclass(frozen=True)
class Replica:
    """One replica as measured: scans/s at `clients` concurrent clients, on `cpus` cores."""

    scans_per_s: float
    clients: int
    cpus: int
    scan_bytes: int
    scan_points: int


def replica_from_bench(bench: dict, clients: int, transport: str = "http") -> Replica:
    """The batching-on throughput row of `transport` at `clients` clients; ValueError naming what is missing."""
    rows = [
        r
        for r in bench.get("throughput", [])
        if r.get("clients") == clients and r.get("transport") == transport and r.get("batching") == "on"
    ]
    if len(rows) != 1:
        have = sorted({(r.get("transport"), r.get("clients"), r.get("batching")) for r in bench.get("throughput", [])})
        raise ValueError(
            f"expected one throughput row with transport={transport}, clients={clients}, batching=on; "
            f"found {len(rows)} among {have}"
        )
    if rows[0].get("errors", 0):
        raise ValueError(f"the throughput row at {clients} clients has {rows[0]['errors']} errors: not a capacity")
    return Replica(
        scans_per_s=float(rows[0]["scans_per_s"]),
        clients=clients,
        cpus=int(bench["machine"]["cpus"]),
        scan_bytes=int(bench["scan"]["bytes"]),
        scan_points=int(bench["scan"]["points"]),
    )


def robots_per_replica(replica: Replica, hz: float, utilisation: float) -> float:
    return replica.scans_per_s * utilisation / hz


def replicas_for(robots: int, replica: Replica, hz: float, utilisation: float) -> int:
    """Replicas that carry `robots` robots at `hz` scans/s each, every replica at `utilisation` of capacity."""
    if robots < 0 or hz <= 0 or not 0 < utilisation <= 1:
        raise ValueError(f"need robots >= 0, hz > 0 and 0 < utilisation <= 1; got {robots}, {hz}, {utilisation}")
    return math.ceil(robots * hz / (replica.scans_per_s * utilisation) - 1e-9)


def table(replica: Replica, hz: float, utilisation: float, robots: list[int],
          source: str = "bench/results/service.json") -> str:
    lines = [
        f"One replica ({replica.cpus} cores): {replica.scans_per_s:g} scans/s at {replica.clients} clients "
        f"({source}, HTTP, batching on), planned at {utilisation:.0%}: "
        f"{robots_per_replica(replica, hz, utilisation):.2f} robots at {hz:g} Hz per replica "
        f"({replica.scans_per_s / hz:.2f} at 100%). Scans of {replica.scan_points:,} points, "
        f"{replica.scan_bytes / 1e6:.1f} MB each.",
        "",
        f"| robots at {hz:g} Hz | scans/s | replicas (at {utilisation:.0%}) | replicas (at 100%) | cores "
        f"| scans in (robots to cluster) |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for n in robots:
        planned = replicas_for(n, replica, hz, utilisation)
        lines.append(
            f"| {n:,} | {n * hz:,.0f} | {planned:,} | {replicas_for(n, replica, hz, 1.0):,} "
            f"| {planned * replica.cpus:,} | {n * hz * replica.scan_bytes / 1e9:,.2f} GB/s |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bench", type=Path, default=DEFAULT_BENCH)
    p.add_argument("--clients", type=int, default=4, help="the throughput row to plan on (best sustained)")
    p.add_argument("--hz", type=float, default=10.0, help="scans per second per robot")
    p.add_argument("--utilisation", type=float, default=0.75, help="planned share of a replica's throughput")
    p.add_argument("--robots", default="100,1000", help="fleet sizes, comma separated")
    args = p.parse_args(argv)
    try:
        replica = replica_from_bench(json.loads(args.bench.read_text()), args.clients)
        robots = [int(x) for x in args.robots.split(",") if x]
        bench = args.bench.resolve()
        source = str(bench.relative_to(REPO)) if bench.is_relative_to(REPO) else str(bench)
        print(table(replica, args.hz, args.utilisation, robots, source))
    except (OSError, ValueError, KeyError) as e:
        print(f"capacity: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
