import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_service_needs_no_training_code() -> None:
    """The service imports terrain_spec and torch, never the `terrain` training package."""
    code = (
        "import sys, service.__main__, service.http.app, service.pipeline, service.runtime\n"
        "bad = sorted(m for m in sys.modules if m == 'terrain' or m.startswith('terrain.'))\n"
        "assert not bad, bad\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


def test_invalid_configuration_exits_2_naming_the_setting() -> None:
    env = {"PATH": "/usr/bin:/bin", "TERRAIN_API_KEY": "short", "TERRAIN_ZENOH_ENABLED": "false"}
    out = subprocess.run([sys.executable, "-m", "service"], cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2 and "api_key must be at least 16 characters" in out.stderr
