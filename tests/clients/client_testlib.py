"""Helpers of the client tests: a real `python -m service` with a copy of the shipped model store.

A module of its own (not conftest.py) so test files can import it by a name no other test folder uses.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from service_proc import REPO, ServiceProcess, free_port

__all__ = ["API_KEY", "MAX_BODY_BYTES", "REPO", "SCANS_DIR", "RunningService", "free_port", "start_service",
           "stop_service"]  # free_port and REPO re-exported for the client tests

MODEL_STORE = REPO / "model_store"
SCANS_DIR = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences" / "00" / "velodyne"
API_KEY = "test-key-0123456789abcdef"
MAX_BODY_BYTES = 4_000_000
RunningService = ServiceProcess


def start_service(workdir: Path, **env_overrides: str) -> ServiceProcess:
    """Start `python -m service` over a copy of the shipped store and wait for /v2/health/ready."""
    if not (MODEL_STORE / "pointr-terrain").is_dir():
        pytest.fail(f"no shipped model under {MODEL_STORE}/pointr-terrain: the client tests need the default model")
    store = workdir / "model_store"
    shutil.copytree(MODEL_STORE, store)
    try:
        return ServiceProcess(store, workdir / "service.log", TERRAIN_LOG_LEVEL="warning", **env_overrides)
    except RuntimeError as exc:
        pytest.fail(str(exc))


def stop_service(svc: ServiceProcess) -> None:
    svc.stop(timeout_s=15)
