"""Helpers of the client tests: start and stop a real `python -m service` on free loopback ports.

A module of its own (not conftest.py) so test files can import it by a name no other test folder uses.
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
MODEL_STORE = REPO / "model_store"
SCANS_DIR = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences" / "00" / "velodyne"
API_KEY = "test-key-0123456789abcdef"
MAX_BODY_BYTES = 4_000_000
START_TIMEOUT_S = 90.0


@dataclass(frozen=True)
class RunningService:
    url: str
    zenoh_endpoint: str
    store: Path
    log: Path
    proc: subprocess.Popen

    def log_tail(self, n: int = 40) -> str:
        return "\n".join(self.log.read_text(errors="replace").splitlines()[-n:])


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_service(workdir: Path, **env_overrides: str) -> RunningService:
    """Start `python -m service` on free loopback ports and wait for /v2/health/ready."""
    if not (MODEL_STORE / "pointr-terrain").is_dir():
        pytest.fail(f"no shipped model under {MODEL_STORE}/pointr-terrain: the client tests need the default model")
    store = workdir / "model_store"
    shutil.copytree(MODEL_STORE, store)
    http_port, zenoh_port = free_port(), free_port()
    env = {
        **os.environ,
        "TERRAIN_HTTP_HOST": "127.0.0.1",
        "TERRAIN_HTTP_PORT": str(http_port),
        "TERRAIN_ZENOH_LISTEN": f'["tcp/127.0.0.1:{zenoh_port}"]',
        "TERRAIN_MODEL_STORE": str(store),
        "TERRAIN_POLL_INTERVAL_S": "0",
        "TERRAIN_LOG_LEVEL": "warning",
        **env_overrides,
    }
    log = workdir / "service.log"
    with log.open("wb") as fh:
        proc = subprocess.Popen([sys.executable, "-m", "service"], cwd=REPO, env=env, stdout=fh,
                                stderr=subprocess.STDOUT)
    svc = RunningService(f"http://127.0.0.1:{http_port}", f"tcp/127.0.0.1:{zenoh_port}", store, log, proc)
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"python -m service exited with {proc.returncode}:\n{svc.log_tail()}")
        try:
            if httpx.get(svc.url + "/v2/health/ready", timeout=1.0).status_code == 200:
                return svc
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    stop_service(svc)
    pytest.fail(f"service not ready within {START_TIMEOUT_S:g} s:\n{svc.log_tail()}")


def stop_service(svc: RunningService) -> None:
    if svc.proc.poll() is None:
        svc.proc.terminate()
        try:
            svc.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            svc.proc.kill()
            svc.proc.wait(timeout=5)
