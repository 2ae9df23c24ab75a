"""Fixtures for the service tests; the helpers live in svc_testlib.py (importable by other test files)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from svc_testlib import write_version

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences"
SCAN_PATH = DATA / "00" / "velodyne" / "000000.bin"


@pytest.fixture
def store(tmp_path: Path) -> Path:
    """A tmp model store holding the tiny fixture model `pointr-terrain` version 1."""
    root = tmp_path / "model_store"
    write_version(root, 1)
    return root


@pytest.fixture(scope="session")
def real_scan() -> np.ndarray:
    """A real SemanticKITTI scan, (N, 4) float32 x, y, z, remission (about 124k points)."""
    if not SCAN_PATH.is_file():
        pytest.skip(f"real scan {SCAN_PATH} not available")
    return np.fromfile(SCAN_PATH, dtype="<f4").reshape(-1, 4)
