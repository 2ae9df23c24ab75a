"""`--model KEY=VALUE` / `--loss KEY=VALUE` command-line overrides of a config dataclass."""

from __future__ import annotations

import json
from dataclasses import fields
from typing import Any


def parse_overrides(pairs: list[str], cls: type) -> dict[str, Any]:
    """['dim=96', 'group_dims=[16,32,32,96]'] -> {'dim': 96, ...}; values parse as JSON, else as strings."""
    known = {f.name for f in fields(cls)}
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or key not in known:
            raise SystemExit(
                f"bad override {pair!r} for {cls.__name__}: expected KEY=VALUE with KEY in {sorted(known)}"
            )
        try:
            out[key] = json.loads(raw)
        except json.JSONDecodeError:
            out[key] = raw
    return out
