"""`python -m service` / `terrain-serve`: HTTP on :8000 and Zenoh, the shipped default model, no set-up.

Configuration comes from `TERRAIN_*` environment variables (docs/service.md); the flags below only
override the most common ones. SIGTERM / Ctrl-C: uvicorn stops accepting connections, finishes the
requests it accepted (up to TERRAIN_GRACEFUL_TIMEOUT_S), then the runtime stops Zenoh and drains the
batcher (service/runtime.py).
"""

from __future__ import annotations

import argparse
import logging
import sys

from pydantic import ValidationError

from service.config import Settings
from service.runtime import ServiceRuntime


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="terrain-serve", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", help="HTTP bind address (TERRAIN_HTTP_HOST, default 127.0.0.1)")
    p.add_argument("--port", type=int, help="HTTP port (TERRAIN_HTTP_PORT, default 8000)")
    p.add_argument("--model-store", help="model store folder (TERRAIN_MODEL_STORE, default the shipped one)")
    p.add_argument("--no-zenoh", action="store_true", help="HTTP only (TERRAIN_ZENOH_ENABLED=false)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    overrides: dict[str, object] = {}
    if args.host:
        overrides["http_host"] = args.host
    if args.port is not None:
        overrides["http_port"] = args.port
    if args.model_store:
        overrides["model_store"] = args.model_store
    if args.no_zenoh:
        overrides["zenoh_enabled"] = False
    try:
        settings = Settings(**overrides)  # type: ignore[arg-type]
    except ValidationError as exc:
        print(f"terrain-serve: invalid configuration:\n{exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return 0 if ServiceRuntime(settings).run() else 1


if __name__ == "__main__":
    sys.exit(main())
