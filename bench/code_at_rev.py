"""A module of this repository as it was at a git revision, loaded beside today's: for benchmarks that
time a change against the code before it in the same interleaved rounds (`--against REV`)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]


def module_at(rev: str, path: str) -> ModuleType:
    """`path` (e.g. "terrain_spec/baseline.py") at git revision `rev`, as its own module. Its imports of
    other project modules resolve to today's code."""
    source = subprocess.run(
        ["git", "-C", str(REPO), "show", f"{rev}:{path}"], check=True, capture_output=True, text=True
    ).stdout
    name = f"{Path(path).stem}_at_{rev.replace('/', '_').replace('-', '_')}"
    file = Path(tempfile.mkdtemp()) / f"{name}.py"
    file.write_text(source)
    spec = importlib.util.spec_from_file_location(name, file)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module
