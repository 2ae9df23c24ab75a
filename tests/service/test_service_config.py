import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import ValidationError

from service.config import DEFAULT_MODEL_STORE, Settings


def test_defaults_run_without_configuration(monkeypatch: pytest.MonkeyPatch) -> None:
    for key in [k for k in __import__("os").environ if k.startswith("TERRAIN_")]:
        monkeypatch.delenv(key)
    s = Settings()
    assert (s.http_host, s.http_port) == ("127.0.0.1", 8000)
    assert s.model_store == DEFAULT_MODEL_STORE == Path(__file__).resolve().parents[2] / "model_store"
    assert s.zenoh_enabled and s.zenoh_mode == "peer" and s.zenoh_listen == ["tcp/127.0.0.1:7447"]
    assert s.zenoh_connect == [] and s.zenoh_multicast_scouting is False
    assert (s.zenoh_prefix, s.zenoh_stream_key) == ("terrain", "robot/*/lidar/points")
    assert s.zenoh_stream_outputs == ["predicted", "extended"]
    assert s.max_batch_size == 2 and s.inference_workers == 2 and s.api_key is None and s.version_policy == "latest"


def test_environment_with_prefix_and_json_lists(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TERRAIN_HTTP_PORT", "8123")
    monkeypatch.setenv("TERRAIN_ZENOH_LISTEN", '["tcp/127.0.0.1:7450", "udp/127.0.0.1:7451"]')
    monkeypatch.setenv("TERRAIN_ZENOH_ENABLED", "false")
    monkeypatch.setenv("TERRAIN_MODEL_STORE", "/tmp/elsewhere")
    s = Settings()
    assert s.http_port == 8123 and not s.zenoh_enabled and s.model_store == Path("/tmp/elsewhere")
    assert s.zenoh_listen == ["tcp/127.0.0.1:7450", "udp/127.0.0.1:7451"]


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("http_port", 70000, "less than or equal"),
        ("max_queue", 0, "greater than or equal"),
        ("max_queue", 100_000, "less than or equal"),
        ("max_body_bytes", 2**40, "less than or equal"),
        ("max_batch_size", 0, "greater than or equal"),
        ("api_key", "short", "at least 16 characters"),
        ("zenoh_prefix", "terrain/*", "no wildcards"),
        ("zenoh_prefix", "/terrain", "no wildcards"),
        ("zenoh_listen", ["127.0.0.1:7447"], "tcp/127.0.0.1:7447"),
        ("zenoh_stream_outputs", ["predicted", "bogus"], "subset"),
        ("zenoh_mode", "server", "peer"),
        ("version_policy", "newest", "latest"),
        ("versions", [0], "positive"),
    ],
)
def test_unsafe_values_are_refused(field: str, value: object, match: str) -> None:
    with pytest.raises(ValidationError, match=match):
        Settings(**{field: value})


def test_specific_policy_needs_versions_and_queue_must_hold_a_batch() -> None:
    with pytest.raises(ValidationError, match="TERRAIN_VERSIONS"):
        Settings(version_policy="specific")
    assert Settings(version_policy="specific", versions=[3, 1, 3]).versions == [1, 3]
    with pytest.raises(ValidationError, match="max_queue"):
        Settings(max_batch_size=16, max_queue=8)


def test_invalid_configuration_exits_2_naming_the_setting() -> None:
    env = {"PATH": "/usr/bin:/bin", "TERRAIN_API_KEY": "short", "TERRAIN_ZENOH_ENABLED": "false"}
    out = subprocess.run([sys.executable, "-m", "service"], cwd=Path(__file__).resolve().parents[2], env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "api_key must be at least 16 characters" in out.stderr


def test_a_wait_budget_below_the_batch_delay_is_refused() -> None:
    with pytest.raises(ValidationError, match=r"max_queue_wait_ms \(200\) must be 0 \(no wait budget\) or at least"):
        Settings(max_queue_delay_ms=300, max_queue_wait_ms=200)
    assert Settings(max_queue_delay_ms=300, max_queue_wait_ms=0).max_queue_wait_s is None
    assert Settings(max_queue_delay_ms=300, max_queue_wait_ms=300).max_queue_wait_s == 0.3
