from pathlib import Path

import pytest

REAL_ROOT = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "semantic-kitti-mini"


@pytest.fixture(scope="session")
def real_root() -> Path:
    if not (REAL_ROOT / "sequences").is_dir():
        pytest.skip(f"real data not found at {REAL_ROOT}")
    return REAL_ROOT
