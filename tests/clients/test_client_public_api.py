"""The public surface of terrain_client: exactly `__all__`, and no torch/service imports behind it."""

from __future__ import annotations

import json
import subprocess
import sys

import terrain_client
import terrain_client.loadtest

EXPECTED = {
    "AsyncHttpClient", "BadRequest", "DeadlineExceeded", "Health", "HttpClient", "InvalidInput", "ModelInfo",
    "NotFound", "Overloaded", "PayloadTooLarge", "Prediction", "RetryPolicy", "ServerError", "ServerTiming",
    "TerrainError", "TimeoutError", "TransportError", "Unauthorized", "UnsupportedMediaType", "Unprocessable",
    "ZenohClient", "ZenohSecurity", "ZenohStream", "StreamResult", "__version__", "load_points", "save_points",
}


def test_all_is_the_documented_surface_and_every_name_exists():
    assert set(terrain_client.__all__) == EXPECTED
    assert len(terrain_client.__all__) == len(EXPECTED), "duplicates in __all__"
    for name in terrain_client.__all__:
        assert hasattr(terrain_client, name), name
    for name in terrain_client.loadtest.__all__:
        assert hasattr(terrain_client.loadtest, name), name


def test_public_names_do_not_leak_private_modules():
    public = {n for n in dir(terrain_client) if not n.startswith("_")}
    # submodules (io, cli, loadtest) are importable paths, not re-exported helpers
    assert public - EXPECTED <= {"io", "cli", "loadtest"}


def test_exception_hierarchy_matches_the_docstring():
    from terrain_client import _exceptions as e

    assert issubclass(e.TimeoutError, e.TransportError) and issubclass(e.TimeoutError, TimeoutError)
    assert issubclass(e.InvalidInput, ValueError)
    for cls in (e.BadRequest, e.Unauthorized, e.NotFound, e.PayloadTooLarge, e.UnsupportedMediaType,
                e.Unprocessable, e.Overloaded, e.DeadlineExceeded):
        assert issubclass(cls, e.ServerError) and issubclass(cls, e.TerrainError)
        assert cls.__name__ in e.__doc__
    assert not issubclass(e.ServerError, e.TransportError)


def test_importing_the_client_pulls_in_no_torch_service_or_optional_extras():
    code = (
        "import sys, json, terrain_client, terrain_client.loadtest, terrain_client.cli, terrain_client.loadtest.cli;"
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60)
    roots = set(json.loads(out.stdout))
    forbidden = {"torch", "terrain", "service", "terrain_spec", "zenoh", "matplotlib", "fastapi", "pypcd4"}
    assert not roots & forbidden, f"terrain_client imported {sorted(roots & forbidden)}"
    assert {"numpy", "httpx"} <= roots
