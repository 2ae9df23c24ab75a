"""bench/capacity.py: the fleet table of docs/deploy.md comes from bench/results/service.json."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from k8s_testlib import REPO

sys.path.insert(0, str(REPO / "bench"))
import capacity  # noqa: E402

BENCH = json.loads((REPO / "bench" / "results" / "service.json").read_text())


def test_docs_quote_the_scripts_output() -> None:
    out = subprocess.run(
        [sys.executable, str(REPO / "bench" / "capacity.py")], capture_output=True, text=True, check=True, timeout=30
    ).stdout.strip()
    assert out and out in (REPO / "docs" / "deploy.md").read_text(), "rerun bench/capacity.py into docs/deploy.md"


def test_replicas_follow_the_measured_throughput() -> None:
    replica = capacity.replica_from_bench(BENCH, 4)
    [row] = [r for r in BENCH["throughput"] if (r["clients"], r["transport"], r["batching"]) == (4, "http", "on")]
    assert replica.scans_per_s == row["scans_per_s"]
    # enough replicas, and one fewer would not be
    for robots in (1, 3, 100, 1000):
        n = capacity.replicas_for(robots, replica, 10.0, 0.75)
        assert n * replica.scans_per_s * 0.75 >= robots * 10.0 > (n - 1) * replica.scans_per_s * 0.75
    assert capacity.replicas_for(0, replica, 10.0, 0.75) == 0
    # a replica that is twice as fast needs half as many (up to rounding)
    fast = capacity.Replica(2 * replica.scans_per_s, 4, replica.cpus, replica.scan_bytes, replica.scan_points)
    assert capacity.replicas_for(1000, fast, 10.0, 1.0) == -(-capacity.replicas_for(1000, replica, 10.0, 1.0) // 2)


def test_bad_inputs_say_what_is_wrong() -> None:
    with pytest.raises(ValueError, match="clients=3"):
        capacity.replica_from_bench(BENCH, 3)
    erroneous = json.loads(json.dumps(BENCH))
    for r in erroneous["throughput"]:
        r["errors"] = 2
    with pytest.raises(ValueError, match="2 errors"):
        capacity.replica_from_bench(erroneous, 4)
    with pytest.raises(ValueError, match="utilisation"):
        capacity.replicas_for(10, capacity.replica_from_bench(BENCH, 4), 10.0, 1.5)
