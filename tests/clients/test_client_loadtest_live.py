"""`terrain-loadtest` against the real service on loopback: open loop on both transports, closed loop,
a short sweep; JSON and PNG outputs."""

from __future__ import annotations

import json
import subprocess
import sys

from client_testlib import REPO, SCANS_DIR


def loadtest(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "terrain_client.loadtest.cli", *args, "--scans", str(SCANS_DIR),
                           "--limit", "3", "--no-progress"], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO)


def test_open_loop_http_reports_percentiles_throughput_and_server_breakdown(service, tmp_path):
    js, png = tmp_path / "open.json", tmp_path / "open.png"
    r = loadtest("open", "--url", service.url, "--rate", "4", "--duration", "2", "--json", str(js), "--plot",
                 str(png), "--include-samples")
    assert r.returncode == 0, r.stderr
    report = json.loads(js.read_text())
    run = report["runs"][0]
    assert run["config"]["mode"] == "open" and run["config"]["rate_hz"] == 4
    assert run["requests"] == 8 and run["ok"] == 8 and run["errors"] == {}
    lat = run["latency_ms"]
    assert lat["p50"] <= lat["p90"] <= lat["p99"] <= lat["p99.9"] <= lat["max"]
    assert set(run["server_timing_ms"]) >= {"queue", "preprocess", "inference", "total"}
    assert run["server_timing_ms"]["total"]["p50"] <= lat["max"]
    assert 0 < run["achieved_rps"] <= 8 and len(run["samples"]) == 8
    assert png.read_bytes()[:4] == b"\x89PNG" and "rate 4/s" in r.stdout


def test_open_loop_over_zenoh_counts_errors_by_type(service, tmp_path):
    js = tmp_path / "z.json"
    r = loadtest("open", "--transport", "zenoh", "--zenoh-connect", service.zenoh_endpoint, "--rate", "4",
                 "--duration", "1.5", "--model", "no-such-model", "--json", str(js))
    assert r.returncode == 0, r.stderr
    run = json.loads(js.read_text())["runs"][0]
    assert run["requests"] == 6 and run["ok"] == 0
    assert run["errors"] == {"NotFound": 6} and run["error_statuses"] == {"404": 6}
    r = loadtest("open", "--transport", "zenoh", "--zenoh-connect", service.zenoh_endpoint, "--rate", "3",
                 "--duration", "1", "--json", str(js))
    run = json.loads(js.read_text())["runs"][0]
    assert r.returncode == 0 and run["ok"] == 3 and run["config"]["transport"] == "zenoh"
    assert run["server_timing_ms"]["inference"]["mean"] > 0


def test_closed_loop_is_bounded_by_max_requests(service, tmp_path):
    js = tmp_path / "c.json"
    r = loadtest("closed", "--url", service.url, "--concurrency", "2", "--duration", "30", "--max-requests", "6",
                 "--json", str(js))
    assert r.returncode == 0, r.stderr
    run = json.loads(js.read_text())["runs"][0]
    assert run["requests"] == 6 and run["ok"] == 6 and run["config"]["concurrency"] == 2


def test_sweep_reports_the_highest_rate_within_the_slo(service, tmp_path):
    js, png = tmp_path / "s.json", tmp_path / "s.png"
    r = loadtest("sweep", "--url", service.url, "--slo-p99-ms", "20000", "--start-rate", "1", "--factor", "2",
                 "--max-rate", "2", "--step-duration", "1.5", "--json", str(js), "--plot", str(png))
    assert r.returncode == 0, r.stderr
    sweep = json.loads(js.read_text())
    assert [s["rate_hz"] for s in sweep["steps"]] == [1, 2]
    assert sweep["max_sustainable_rps"] == 2 and all(s["sustainable"] for s in sweep["steps"])
    assert png.exists() and (tmp_path / "s_runs.png").exists()
    assert "max sustainable rate" in r.stdout
