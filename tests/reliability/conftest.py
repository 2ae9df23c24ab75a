"""Fixtures for the reliability tests: the service's own test helpers (tests/service/svc_testlib.py) and a
tiny fixture model, so that every test here runs a real server on loopback in a few seconds."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "service"))  # svc_testlib, as tests/service sees it

from svc_testlib import write_version  # noqa: E402


@pytest.fixture
def store(tmp_path: Path) -> Path:
    root = tmp_path / "model_store"
    write_version(root, 1)
    return root
