"""Where the milliseconds of one scan go: every stage from body to answer, with the served default model.

    .venv/bin/python bench/profile_stages.py [--store model_store] [--repeats 30] [--threads 1]

On a real 124k-point SemanticKITTI scan (sequence 00, frame 0):
1. in-process stages, as the service runs them (median wall ms over `--repeats`): body decode,
   finite-row count, ROI crop, farthest point sampling, collate (numpy -> batch tensor), the
   TorchScript forward at batch 1, the threshold and row formatting, the binary encode;
2. the forward split by network module: `torch.profiler` self-CPU time of every op, attributed to
   the submodule whose call it sits under (read from the TorchScript file's own code, so the
   breakdown follows whatever model is served and never re-implements its forward), scaled to the
   forward's median wall time;
3. over HTTP against `python -m service` (the service's default threads): client latency and
   Server-Timing (queue, preprocess, inference, total); client minus server total is the transport
   (body read, response send, HTTP parsing).

Writes `bench/results/profile.json` and `docs/figures/profile_stages.png`. CPU-heavy: run it alone.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import sys
import time
import warnings
import zipfile
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))
from service_proc import ServiceProcess  # noqa: E402

from service.contract import FIELDS, PredictResult, decode_points  # noqa: E402
from service.pipeline import format_rows  # noqa: E402
from terrain_spec import ModelManifest, PreprocessSpec, baseline_evidence, fuse  # noqa: E402
from terrain_spec.preprocess import count_nonfinite, crop_roi, fps_indices, preprocess, voxel_first  # noqa: E402
from terrain_spec.store import latest_version  # noqa: E402

SCAN = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences" / "00" / "velodyne" / "000000.bin"
_CALL = re.compile(r"\((\w+)\)\.forward\(")
_SELF = re.compile(r"^\s*(\w+) = self\.(\w+)\s*$")
_GETATTR = re.compile(r'^\s*(\w+) = getattr\((\w+), "(\w+)"\)\s*$')
_FRAME = re.compile(r"^code/__torch__/(.+\.py)\((\d+)\): (\w+)$")


def median_ms(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1000.0 * (time.perf_counter() - t0))
    return round(statistics.median(times), 3)


class CallSites:
    """Maps (TorchScript code file, line) -> the submodule attribute called there, e.g. "grouper" or "encoder.0"."""

    def __init__(self, model_file: Path) -> None:
        self.files: dict[str, list[str]] = {}
        with zipfile.ZipFile(model_file) as z:
            for name in z.namelist():
                if "/code/__torch__/" in name and name.endswith(".py"):
                    self.files[name.split("/code/__torch__/", 1)[1]] = z.read(name).decode().splitlines()

    def label(self, file: str, line: int) -> str | None:
        lines = self.files.get(file)
        if lines is None or not 0 < line <= len(lines):
            return None
        calls = _CALL.findall(lines[line - 1])  # `(a).forward((b).forward(x))`: both run from this line
        return "+".join(self._resolve(lines, line - 1, c) for c in calls) if calls else None

    def _resolve(self, lines: list[str], at: int, local: str) -> str:
        for i in range(at - 1, -1, -1):  # the nearest assignment above: the same method
            if m := _SELF.match(lines[i]):
                if m.group(1) == local:
                    return m.group(2)
            elif (m := _GETATTR.match(lines[i])) and m.group(1) == local:
                owner = "" if m.group(2) == "self" else f"{self._resolve(lines, i, m.group(2))}."
                return owner + m.group(3)
        return local


def module_breakdown(model: torch.jit.ScriptModule, model_file: Path, x: torch.Tensor, depth: int) -> dict[str, float]:
    """Self-CPU ms per submodule path (up to `depth` levels) over one forward, from torch.profiler."""
    from torch.profiler import ProfilerActivity, profile

    sites = CallSites(model_file)
    n = 5
    with torch.inference_mode():
        for _ in range(3):
            model(x)
        with profile(activities=[ProfilerActivity.CPU], with_stack=True, with_modules=True) as prof:
            for _ in range(n):
                model(x)
    totals: dict[str, float] = defaultdict(float)
    for ev in prof.events():
        if not ev.stack:
            continue
        path = []
        for frame in reversed(ev.stack):  # outermost first
            m = _FRAME.match(frame)
            if m is None:
                continue
            label = sites.label(m.group(1), int(m.group(2)))
            if label is not None:
                path.append(label)
        top = [p for p in path if not p.startswith("_")][:depth] or ["(ops of forward)"]
        totals[".".join(top)] += ev.self_cpu_time_total / 1000.0 / n
    return dict(sorted(totals.items(), key=lambda kv: -kv[1]))


def in_process(model_dir: Path, repeats: int, threads: int) -> dict[str, Any]:
    manifest = ModelManifest.read(model_dir)
    spec: PreprocessSpec = manifest.preprocess
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = torch.jit.load(str(model_dir / manifest.model_file)).eval()
    torch.set_num_threads(threads)
    body = SCAN.read_bytes()
    points = decode_points(bytearray(body), "xyzi")
    xyz = points[:, :3]
    roi = np.ascontiguousarray(crop_roi(xyz, spec))
    # what FPS samples from: the ROI, or its first point per voxel when the manifest thins (v5)
    def thin(pts: np.ndarray) -> np.ndarray:
        return voxel_first(pts, spec.voxel_m, spec.roi_min_m, spec.roi_max_m)

    pool = roi[thin(roi)] if spec.voxel_m > 0 else roi
    sampled = preprocess(xyz, spec).points_xyz
    batch = torch.from_numpy(np.stack([sampled]))
    with torch.inference_mode():
        pred, conf = model(batch)
    pred_np, conf_np = pred[0].numpy(), conf[0].numpy()
    rows = format_rows("predicted", pred_np, conf_np, manifest.confidence_threshold, None)
    result = PredictResult(rows, FIELDS["predicted"], manifest.name, manifest.version, 0, {})

    def forward() -> None:
        with torch.inference_mode():
            model(batch)

    stages = {
        "decode body": median_ms(lambda: decode_points(bytearray(body), "xyzi"), repeats),
        "count non-finite rows": median_ms(lambda: count_nonfinite(xyz), repeats),
        "ROI crop": median_ms(lambda: np.ascontiguousarray(crop_roi(xyz, spec)), repeats),
        **({"voxel thinning": median_ms(lambda: thin(roi), repeats)} if spec.voxel_m > 0 else {}),
        "farthest point sampling": median_ms(lambda: fps_indices(pool, spec.n_points, spec), repeats),
        "collate": median_ms(lambda: torch.from_numpy(np.stack([roi[:spec.n_points]])), repeats),
        "forward (batch 1)": median_ms(forward, repeats),
        "threshold + rows": median_ms(
            lambda: format_rows("predicted", pred_np, conf_np, manifest.confidence_threshold, None), repeats),
        "encode": median_ms(result.encode, repeats),
    }
    if manifest.fusion is not None:  # a fused version: its baseline runs beside the stages above, then the fusion
        fusion = manifest.fusion
        base_xyz, veto_bev = baseline_evidence(points, fusion)
        stages["baseline (fused; beside the rest)"] = median_ms(lambda: baseline_evidence(points, fusion), repeats)
        stages["fuse"] = median_ms(
            lambda: fuse(pred_np, conf_np, manifest.confidence_threshold, base_xyz, fusion.gap_m, veto_bev), repeats)
    split = module_breakdown(model, model_dir / manifest.model_file, batch, depth=2)
    total = sum(split.values())
    forward_split = {k: round(v / total * stages["forward (batch 1)"], 3) for k, v in split.items()}
    return {
        "model": f"{manifest.name}/{manifest.version}", "threads": threads, "n_points_in": int(points.shape[0]),
        "n_in_roi": int(roi.shape[0]), "n_into_fps": int(pool.shape[0]), "n_sampled": spec.n_points,
        "n_out_rows": int(rows.shape[0]),
        "stages_ms": stages, "forward_split_ms": forward_split,
    }


def over_http(store: Path, n: int) -> dict[str, Any]:
    import httpx

    body = SCAN.read_bytes()
    svc = ServiceProcess(store, Path("/tmp") / f"profile-service-{os.getpid()}.log", timeout_s=180,
                         TERRAIN_ZENOH_ENABLED="false")
    lat: list[float] = []
    timing: dict[str, list[float]] = defaultdict(list)
    try:
        with httpx.Client(base_url=svc.url, timeout=30) as c:
            for i in range(n + 5):
                t0 = time.perf_counter()
                r = c.post("/v1/models/pointr-terrain/predict", content=body,
                           headers={"Content-Type": "application/octet-stream"})
                dt = 1000 * (time.perf_counter() - t0)
                r.raise_for_status()
                if i < 5:
                    continue
                lat.append(dt)
                for part in r.headers["server-timing"].split(","):
                    name, dur = part.strip().split(";dur=")
                    timing[name].append(float(dur))
    finally:
        svc.stop()
    out = {"client_ms": round(statistics.median(lat), 3)}
    out |= {f"server_{k}_ms": round(statistics.median(v), 3) for k, v in timing.items()}
    out["transport_ms"] = round(out["client_ms"] - out["server_total_ms"], 3)
    return out


def figure(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages = {k: v for k, v in result["in_process"]["stages_ms"].items() if k != "forward (batch 1)"}
    split = result["in_process"]["forward_split_ms"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for ax, data, title in ((axes[0], stages, "outside the network (ms)"),
                            (axes[1], dict(list(split.items())[:12]), "forward by module (ms)")):
        names = list(data)[::-1]
        ax.barh(names, [data[n] for n in names], color="tab:blue")
        ax.set_title(title)
        for i, n in enumerate(names):
            ax.text(data[n], i, f" {data[n]:.1f}", va="center", fontsize=8)
    ip = result["in_process"]
    fig.suptitle(f"{ip['model']}, one 124k-point scan, {ip['threads']} torch thread(s): "
                 f"forward {ip['stages_ms']['forward (batch 1)']:.1f} ms")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--store", default=str(REPO / "model_store"))
    p.add_argument("--model", default="pointr-terrain")
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--threads", type=int, default=1, help="torch threads in process (the service's default here)")
    p.add_argument("--http-requests", type=int, default=40)
    p.add_argument("--out", default=str(REPO / "bench" / "results" / "profile.json"))
    p.add_argument("--figure", default=str(REPO / "docs" / "figures" / "profile_stages.png"))
    args = p.parse_args()
    store = Path(args.store)
    model_dir = store / args.model / str(latest_version(store / args.model))
    result = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "torch": torch.__version__},
        "load_before": os.getloadavg(),
        "in_process": in_process(model_dir, args.repeats, args.threads),
        "http": over_http(store, args.http_requests) if args.http_requests > 0 else None,
        "load_after": os.getloadavg(),
        "written": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
    }
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    figure(result, Path(args.figure))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
