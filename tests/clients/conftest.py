"""Fixtures for the client tests: real services on loopback (helpers in client_testlib.py).

`service`: the shipped model store (copied into a tmp dir), HTTP + Zenoh, a 4 MB body limit so 413
is reachable with a small array. `guarded_service`: an API key and a queue of one, so 401 and 503
queue_full are real answers too. Both live for the whole session: starting one costs seconds.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from client_testlib import API_KEY, MAX_BODY_BYTES, SCANS_DIR, RunningService, start_service, stop_service


@pytest.fixture(scope="session")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningService]:
    # no wait budget: on a loaded CI machine the budget may shed a load test's request, and these tests are
    # about what the client does with answers (shedding has its own tests in tests/reliability/)
    svc = start_service(tmp_path_factory.mktemp("service"), TERRAIN_MAX_BODY_BYTES=str(MAX_BODY_BYTES),
                        TERRAIN_MAX_QUEUE_WAIT_MS="0")
    yield svc
    stop_service(svc)


@pytest.fixture(scope="session")
def guarded_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningService]:
    svc = start_service(tmp_path_factory.mktemp("guarded"), TERRAIN_API_KEY=API_KEY, TERRAIN_MAX_QUEUE="1",
                        TERRAIN_MAX_BATCH_SIZE="1", TERRAIN_WARMUP="false", TERRAIN_ZENOH_ENABLED="false")
    yield svc
    stop_service(svc)


@pytest.fixture(scope="session")
def scan_path() -> Path:
    path = SCANS_DIR / "000000.bin"
    if not path.is_file():
        pytest.skip(f"real scan {path} not available")
    return path


@pytest.fixture(scope="session")
def scan(scan_path: Path) -> np.ndarray:
    """A real SemanticKITTI scan, (N, 4) float32 (about 124k points)."""
    return np.fromfile(scan_path, dtype="<f4").reshape(-1, 4)
