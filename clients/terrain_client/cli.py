"""`terrain-client`: predict one scan, list models, check health, from a shell.

    terrain-client predict scan.bin --out pred.npy [--transport zenoh] [--output extended] [--plot bev.png]
    terrain-client models [--url http://127.0.0.1:8000]
    terrain-client health

Exit status: 0 ok, 1 the server refused (ServerError), 2 usage or input error, 3 transport failure.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence

from ._base import DEFAULT_MODEL
from ._exceptions import InvalidInput, ServerError, TerrainError, TransportError
from ._http import DEFAULT_URL, HttpClient
from ._models import Prediction
from ._retry import RetryPolicy
from ._zenoh_security import add_security_arguments, security_from_args
from .io import load_points, save_points

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="terrain-client", description=__doc__.split("\n\n")[0])
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--url", default=os.environ.get("TERRAIN_URL", DEFAULT_URL), help="HTTP base URL")
    common.add_argument("--api-key", default=os.environ.get("TERRAIN_API_KEY"), help="API key (or TERRAIN_API_KEY)")
    common.add_argument("--timeout", type=float, default=30.0, help="client timeout in seconds (default 30)")
    sub = p.add_subparsers(dest="command", required=True)

    pr = sub.add_parser("predict", parents=[common], help="predict the terrain for one scan")
    pr.add_argument("scan", help="scan file: KITTI .bin, .npy or .pcd")
    pr.add_argument("--out", required=True, help="output file (.npy, .bin or .pcd)")
    pr.add_argument("--transport", choices=("http", "zenoh"), default="http")
    pr.add_argument("--zenoh-connect", action="append", default=None,
                    help="Zenoh endpoint (repeatable), default tcp/127.0.0.1:7447")
    pr.add_argument("--zenoh-prefix", default="terrain")
    add_security_arguments(pr)
    pr.add_argument("--model", default=DEFAULT_MODEL)
    pr.add_argument("--version", type=int, default=None, help="model version (default: latest)")
    pr.add_argument("--output", choices=("predicted", "extended"), default="predicted",
                    help="predicted: (K,4) x,y,z,confidence; extended: (N+K,4) x,y,z,predicted-flag")
    pr.add_argument("--deadline-ms", type=float, default=None)
    pr.add_argument("--threshold", type=float, default=None, help="confidence cut in [0, 1] (default: the model's)")
    pr.add_argument("--retries", type=int, default=3, help="attempts on 503 (default 3)")
    pr.add_argument("--plot", default=None, help="also write a bird's-eye PNG (input blue, prediction green)")

    sub.add_parser("models", parents=[common], help="list the server's models and versions")
    sub.add_parser("health", parents=[common], help="liveness and readiness")
    return p


def _rows(pred: Prediction):  # type: ignore[no-untyped-def]
    import numpy as np

    if pred.extended_xyz is not None and pred.is_predicted is not None:
        return np.column_stack([pred.extended_xyz, pred.is_predicted.astype(np.float32)])
    assert pred.confidence is not None
    return np.column_stack([pred.predicted_xyz, pred.confidence])


def _predict(args: argparse.Namespace) -> int:
    scan = load_points(args.scan)
    retry = RetryPolicy(max_attempts=max(1, args.retries))
    client: HttpClient | object
    if args.transport == "zenoh":
        from ._zenoh import DEFAULT_CONNECT, ZenohClient

        client = ZenohClient(connect=args.zenoh_connect or DEFAULT_CONNECT, prefix=args.zenoh_prefix,
                             model=args.model, timeout_s=args.timeout, retry=retry,
                             security=security_from_args(args))
    else:
        client = HttpClient(args.url, model=args.model, timeout_s=args.timeout, retry=retry, api_key=args.api_key)
    with client:  # type: ignore[attr-defined]
        pred = client.predict(scan, version=args.version, output=args.output,  # type: ignore[attr-defined]
                              deadline_ms=args.deadline_ms, threshold=args.threshold)
    out = save_points(args.out, _rows(pred))
    summary = {
        "out": str(out),
        "model": pred.model,
        "version": pred.version,
        "transport": pred.transport,
        "input_points": int(scan.shape[0]),
        "predicted_points": pred.n_predicted,
        "dropped_nonfinite": pred.dropped_nonfinite,
        "latency_ms": round(pred.latency_ms, 2),
        "server_timing_ms": pred.timing.as_dict(),
    }
    if args.plot:
        from ._plot import plot_bev

        summary["plot"] = str(plot_bev(args.plot, scan, pred))
    print(json.dumps(summary, indent=2))
    return 0


def _models(args: argparse.Namespace) -> int:
    with HttpClient(args.url, timeout_s=args.timeout, api_key=args.api_key) as client:
        models = client.models()
    if not models:
        print("no models loaded")
    for m in models:
        versions = ",".join(str(v) for v in m.versions)
        fusion = f"\tfused_with_baseline_within_m={m.fusion['gap_m']:g}" if m.fusion else ""
        if m.fusion and m.fusion.get("veto", "none") != "none":  # v12 on; older servers send no veto
            fusion += f"\tveto={m.fusion['veto']}"
        if m.latest_xyz != m.latest:  # the latest needs intensities: x, y, z scans go to another version
            fusion += f"\tlatest_xyz={m.latest_xyz if m.latest_xyz is not None else 'none'}"
        print(f"{m.name}\tversions={versions}\tlatest={m.latest}\tn_points={m.n_points}\t"
              f"n_predicted={m.n_predicted}\tmax_points={m.max_points}\t"
              f"confidence_threshold={m.confidence_threshold:g}{fusion}")
    return 0


def _health(args: argparse.Namespace) -> int:
    with HttpClient(args.url, timeout_s=args.timeout, api_key=args.api_key) as client:
        health = client.health()
    print(json.dumps({"url": args.url, "live": health.live, "ready": health.ready}))
    return 0 if health.live and health.ready else 1


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    handler = {"predict": _predict, "models": _models, "health": _health}[args.command]
    try:
        return handler(args)
    except ServerError as exc:
        print(f"terrain-client: server refused: {exc.status} {exc.code}: {exc.detail}", file=sys.stderr)
        return 1
    except InvalidInput as exc:
        print(f"terrain-client: {exc}", file=sys.stderr)
        return 2
    except TransportError as exc:
        print(f"terrain-client: {exc}", file=sys.stderr)
        return 3
    except TerrainError as exc:
        print(f"terrain-client: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
