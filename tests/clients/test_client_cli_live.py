"""`terrain-client` and `examples/robot_stream.py` as a user runs them, against the real service."""

from __future__ import annotations

import json
import subprocess
import sys

import httpx
import numpy as np
from client_testlib import REPO, SCANS_DIR


def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "terrain_client.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def test_predict_over_http_writes_points_and_a_birds_eye_png(service, scan_path, tmp_path):
    out, png = tmp_path / "pred.npy", tmp_path / "bev.png"
    r = run("predict", str(scan_path), "--out", str(out), "--url", service.url, "--plot", str(png))
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    rows = np.load(out)
    assert rows.shape == (summary["predicted_points"], 4)  # x, y, z, confidence
    assert np.all((rows[:, 3] >= 0) & (rows[:, 3] <= 1))
    assert summary["model"] == "pointr-terrain" and set(summary["server_timing_ms"]) >= {"inference", "total"}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_predict_over_zenoh_extended_to_a_bin(service, scan_path, tmp_path):
    out = tmp_path / "ext.bin"
    r = run("predict", str(scan_path), "--out", str(out), "--transport", "zenoh",
            "--zenoh-connect", service.zenoh_endpoint, "--output", "extended")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    rows = np.fromfile(out, dtype="<f4").reshape(-1, 4)  # x, y, z, predicted flag
    assert rows.shape[0] == summary["input_points"] + summary["predicted_points"]
    assert int(rows[:, 3].sum()) == summary["predicted_points"] and summary["transport"] == "zenoh"


def test_models_and_health(service):
    r = run("models", "--url", service.url)
    assert r.returncode == 0 and r.stdout.startswith("pointr-terrain\tversions=")
    info = httpx.get(service.url + "/v1/models").json()["models"][0]
    assert f"\tmax_points={info['max_points']}\t" in r.stdout
    assert ("\tfused_with_baseline_within_m=" in r.stdout) == (info["fusion"] is not None)
    veto = (info["fusion"] or {}).get("veto", "none")
    assert (f"\tveto={veto}" in r.stdout) == (veto != "none")
    r = run("health", "--url", service.url)
    assert r.returncode == 0 and json.loads(r.stdout) == {"url": service.url, "live": True, "ready": True}


def test_a_refusal_exits_1_with_the_servers_message(service, scan_path, tmp_path):
    r = run("predict", str(scan_path), "--out", str(tmp_path / "x.npy"), "--url", service.url, "--model", "nope")
    assert r.returncode == 1 and "404 unknown_model" in r.stderr and "nope" in r.stderr
    r = run("predict", str(tmp_path / "missing.bin"), "--out", str(tmp_path / "x.npy"), "--url", service.url)
    assert r.returncode == 2 and "not found" in r.stderr


def test_robot_stream_example_prints_a_latency_per_frame(service, tmp_path):
    out = tmp_path / "frames.json"
    r = subprocess.run([sys.executable, str(REPO / "examples" / "robot_stream.py"), "--scans", str(SCANS_DIR),
                        "--connect", service.zenoh_endpoint, "--frames", "5", "--rate", "10", "--json", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr
    frame_lines = [ln for ln in r.stdout.splitlines() if ln.startswith("frame ")]
    assert frame_lines and all("latency" in ln and " ms" in ln for ln in frame_lines)
    report = json.loads(out.read_text())
    assert report["frames_sent"] == 5 and report["answers"] == len(frame_lines) >= 1
    assert all(f["latency_ms"] > 0 and f["points"] >= 0 for f in report["frames"])
