"""The architecture's one-way data flow, checked: the service never imports training code, the shared
contract never imports torch, and the client library needs neither torch nor the server packages."""

import json
import subprocess
import sys

import pytest


def _modules_after_import(stmt: str) -> set[str]:
    code = f"import sys, json\n{stmt}\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return {m.split(".")[0] for m in json.loads(out.strip().splitlines()[-1])}


@pytest.mark.parametrize(
    ("stmt", "forbidden"),
    [
        ("import terrain_spec", {"torch", "terrain", "service", "scipy"}),
        ("import service.__main__, service.runtime, service.zenoh_transport", {"terrain"}),
        ("import terrain_client, terrain_client.cli", {"torch", "terrain", "service", "terrain_spec"}),
    ],
)
def test_forbidden_imports_absent(stmt: str, forbidden: set[str]) -> None:
    loaded = _modules_after_import(stmt)
    assert not (loaded & forbidden), f"`{stmt}` pulled in {sorted(loaded & forbidden)}"
