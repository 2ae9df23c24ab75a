"""`python -m service` as a real process on free loopback ports: the one launcher of the tests and the
benchmarks (importable as `service_proc`: tests/ is on pytest's path; bench scripts add it).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServiceProcess:
    """Start `python -m service` (HTTP and Zenoh on free ports, `env` on top) and wait until it is ready.

    Raises RuntimeError with the log's tail when it exits or is not ready within `timeout_s`.
    """

    def __init__(self, store: Path, log_path: Path, *, timeout_s: float = 90.0, new_session: bool = False,
                 **env: str) -> None:
        self.http_port, zenoh_port = free_port(), free_port()
        self.url = f"http://127.0.0.1:{self.http_port}"
        self.zenoh_endpoint = f"tcp/127.0.0.1:{zenoh_port}"
        self.store = Path(store)
        self.log_path = Path(log_path)
        full_env = {
            **os.environ,
            "TERRAIN_MODEL_STORE": str(store),
            "TERRAIN_HTTP_HOST": "127.0.0.1",
            "TERRAIN_HTTP_PORT": str(self.http_port),
            "TERRAIN_ZENOH_LISTEN": json.dumps([self.zenoh_endpoint]),
            "TERRAIN_POLL_INTERVAL_S": "0",
            **env,
        }
        with self.log_path.open("wb") as log_file:
            # new_session: the service leads a process session of its own (a benchmark reads its CPU by session)
            self.proc = subprocess.Popen([sys.executable, "-m", "service"], cwd=REPO, env=full_env, stdout=log_file,
                                         stderr=subprocess.STDOUT, start_new_session=new_session)
        deadline = time.monotonic() + timeout_s
        while not self.ready():
            if self.proc.poll() is not None:
                raise RuntimeError(f"python -m service exited with {self.proc.returncode}:\n{self.log_tail()}")
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"python -m service not ready within {timeout_s:g} s:\n{self.log_tail()}")
            time.sleep(0.2)

    def ready(self) -> bool:
        try:
            return httpx.get(f"{self.url}/v2/health/ready", timeout=1).status_code == 200
        except httpx.HTTPError:
            return False

    def log_tail(self, n: int = 40) -> str:
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])

    def stop(self, timeout_s: float = 30.0) -> int:
        """SIGTERM, then SIGKILL after `timeout_s`; the exit status."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        return self.proc.wait()
