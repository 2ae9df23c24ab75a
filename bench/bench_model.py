"""Benchmark of the model path: preprocessing, TorchScript forward at batch 1/4/8, training step.

    .venv/bin/python bench/bench_model.py [--model-dir model_store/pointr-terrain/1] [--repeats 20]

Writes `bench/results/model.json` (medians of repeated runs, in milliseconds) and prints a summary.
Everything runs on the CPU with torch.set_num_threads(2), the service's and trainer's setting here.
Timings on a shared machine are noisy: the JSON records the load average before and after.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import statistics
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "semantic-kitti-mini" / "sequences"
SCAN = DATA / "00" / "velodyne" / "000000.bin"


def timed(fn: Callable[[], object], repeats: int, warmup: int = 2) -> dict[str, float]:
    """Median / min / max wall time of `fn` in ms over `repeats` runs after `warmup` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(1000.0 * (time.perf_counter() - t0))
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "repeats": repeats}


def latest_model_dir(store: Path, name: str) -> Path:
    from terrain_spec.store import latest_version

    try:
        return store / name / str(latest_version(store / name))
    except FileNotFoundError as exc:
        raise SystemExit(str(exc)) from None


def real_scans(n: int) -> list[np.ndarray]:
    """n real scans (sequences 00-07, frames 0..), (N, 4) float32 each."""
    paths = sorted(DATA.glob("*/velodyne/*.bin"), key=lambda p: (p.stem, p.parent.parent.name))[:n]
    return [np.fromfile(p, dtype="<f4").reshape(-1, 4) for p in paths]


def bench_preprocess(spec, repeats: int) -> dict[str, object]:
    from terrain_spec.preprocess import crop_roi, preprocess

    scan = np.fromfile(SCAN, dtype="<f4").reshape(-1, 4)
    xyz = np.ascontiguousarray(scan[:, :3])
    return {
        "scan": str(SCAN.relative_to(REPO.parent)),
        "n_points": int(scan.shape[0]),
        "n_in_roi": int(crop_roi(xyz, spec).shape[0]),
        "sampler": spec.sampler,
        "n_out": spec.n_points,
        "total": timed(lambda: preprocess(scan, spec), repeats),
        "roi_crop_only": timed(lambda: crop_roi(xyz, spec), repeats),
    }


def bench_baseline_and_metrics(repeats: int) -> dict[str, object]:
    """The geometric baseline on the same real scan (same call shape as the model), and the metrics
    of its prediction against that frame's cached targets when the real cache exists."""
    from terrain_spec.baseline import GeometricBaseline

    scan = np.fromfile(SCAN, dtype="<f4").reshape(-1, 4)
    bl = GeometricBaseline()
    out: dict[str, object] = {"baseline_scan_only": timed(lambda: bl.predict(scan), repeats, warmup=1)}
    cache_root = REPO / "cache" / "real"
    if (cache_root / "manifest.json").is_file():
        from terrain.data.cache import TargetCache
        from terrain.model.metrics import scene_metrics

        cache = TargetCache(cache_root)
        i = next((k for k, e in enumerate(cache.entries) if e["path"] == "00/000000.npz"), 0)
        sample = cache.load(i)
        pred = bl.predict(sample.scan_xyzi)
        out["scene_metrics"] = timed(lambda: scene_metrics(pred, sample), repeats, warmup=1)
        out["scene_metrics"]["n_pred"] = int(len(pred))  # type: ignore[index]
        out["scene_metrics"]["n_g"] = int(len(sample.g_xyz))  # type: ignore[index]
    return out


def bench_forward(module, inputs: np.ndarray, batches: tuple[int, ...], repeats: int) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for b in batches:
        x = torch.from_numpy(np.ascontiguousarray(inputs[:b]))

        def fwd(x=x):
            with torch.inference_mode():
                module(x)

        t = timed(fwd, repeats, warmup=3)
        t["ms_per_scan"] = t["median_ms"] / b
        out[str(b)] = t
    return out


def bench_train_step(manifest, inputs: np.ndarray, scans: list[np.ndarray], batch: int, repeats: int) -> dict:
    """forward + loss + backward + clip + AdamW step of an eager TerrainNet with the shipped config.

    The ML side's training loop has no importable one-step function, so this mirrors its loop body
    (terrain/train/train.py) with the shipped model's loss config (from its manifest), the anchor
    targets, the per-pixel target table, weight decay and gradient clip."""
    from terrain.model.config import manifest_model_config
    from terrain.model.loss import LossConfig, terrain_loss
    from terrain.model.network import TerrainNet
    from terrain.train.dataset import nearest_target_table, target_cells
    from terrain.train.train import TrainConfig

    model = TerrainNet(manifest_model_config(manifest.model_config)).train()
    tcfg = TrainConfig(train_cache="", out_dir="")
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=tcfg.weight_decay)
    loss_cfg = LossConfig.from_dict(manifest.training.get("loss_config", {}))
    reps = (batch + len(inputs) - 1) // len(inputs)
    points = torch.from_numpy(np.concatenate([inputs] * reps)[:batch])  # (B, n_points, 3)
    # targets: 2048 points per sample on the ground ahead (content does not change the cost)
    rng = np.random.default_rng(0)
    y = np.stack([np.column_stack([rng.uniform(20, 50, 2048), rng.uniform(-4, 4, 2048), np.full(2048, -1.7)])] * batch)
    y_xyz = torch.from_numpy(y.astype(np.float32))
    y_valid = torch.ones(batch, dtype=torch.bool)
    mask = torch.zeros(batch, 256, 256, dtype=torch.int32)
    mask[:, 100:250, 108:148] = 1
    table = torch.from_numpy(np.stack([nearest_target_table(yi) for yi in y]).astype(np.float32))
    cells = torch.from_numpy(np.stack([target_cells(yi, model.cfg.anchor_grid) for yi in y])).reshape(batch, -1)

    def step() -> None:
        pred, conf, logits = model.forward_train(points)
        terms = terrain_loss(pred, conf, y_xyz, y_valid, mask, model.n_queries, loss_cfg, table, logits, cells)
        opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip)
        opt.step()

    t = timed(step, repeats, warmup=1)
    t["batch"] = batch
    t["ms_per_sample"] = t["median_ms"] / batch
    return t


def forward_variants(vdir: Path, repeats: int) -> list[dict]:
    """The forward benchmark again in fresh processes: 2 threads with OMP_WAIT_POLICY=PASSIVE, and 1
    thread. On a loaded machine OpenMP's default spin-waiting makes 2 threads much slower than 1."""
    import subprocess

    out = []
    for threads, env_extra in ((2, {"OMP_WAIT_POLICY": "PASSIVE"}), (1, {})):
        cmd = [sys.executable, __file__, "--model-dir", str(vdir), "--repeats", str(repeats)]
        cmd += ["--threads", str(threads), "--forward-only", "--no-variants"]
        env = {**os.environ, **env_extra}
        if not env_extra:
            env.pop("OMP_WAIT_POLICY", None)
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
        out.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--store", default=str(REPO / "model_store"))
    ap.add_argument("--model", default="pointr-terrain")
    ap.add_argument("--model-dir", default=None, help="version folder (default: the latest of --model)")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--train-repeats", type=int, default=5)
    ap.add_argument("--train-batch", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--forward-only", action="store_true", help="(internal) print the forward timings as JSON")
    ap.add_argument("--no-variants", action="store_true", help="skip the 1-thread / OMP_WAIT_POLICY runs")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "model.json"))
    args = ap.parse_args(argv)

    from terrain_spec import ModelManifest, preprocess

    torch.set_num_threads(args.threads)
    vdir = Path(args.model_dir) if args.model_dir else latest_model_dir(Path(args.store), args.model)
    manifest = ModelManifest.read(vdir)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"`torch\.jit\.load` is deprecated", category=DeprecationWarning)
        module = torch.jit.load(str(manifest.verify_file(vdir)), map_location="cpu").eval()
    load0 = os.getloadavg()
    result: dict[str, object] = {
        "created_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(), "python": sys.version.split()[0]},
        "torch": torch.__version__,
        "threads": args.threads,
        "model": {
            "dir": str(vdir.resolve().relative_to(REPO)) if vdir.resolve().is_relative_to(REPO) else str(vdir),
            "sha256": manifest.sha256,
            "n_parameters": manifest.model_config.get("n_parameters"),
            "n_points": manifest.n_points,
            "n_predicted": manifest.n_predicted,
            "description": manifest.description,
        },
    }
    print(f"model {vdir} ({manifest.description[:60]})")
    result["preprocess"] = bench_preprocess(manifest.preprocess, args.repeats)
    pre = result["preprocess"]["total"]["median_ms"]  # type: ignore[index]
    print(f"preprocess 124k-point scan: {pre:.1f} ms (median of {args.repeats})")
    scans = real_scans(8)
    inputs = np.stack([preprocess(s, manifest.preprocess).network_input for s in scans])  # (8, n_points, 3 | 4)
    result["forward"] = fwd = bench_forward(module, inputs, (1, 4, 8), args.repeats)
    result["omp_wait_policy"] = os.environ.get("OMP_WAIT_POLICY", "default")
    if args.forward_only:
        print(json.dumps({"forward": fwd, "threads": args.threads, "omp_wait_policy": result["omp_wait_policy"]}))
        return 0
    for b, t in fwd.items():
        print(f"TorchScript forward batch {b}: {t['median_ms']:.1f} ms/batch, {t['ms_per_scan']:.1f} ms/scan")
    b1, b8 = fwd["1"]["ms_per_scan"], fwd["8"]["ms_per_scan"]  # type: ignore[index]
    result["ratios"] = {
        "batch8_vs_batch1_per_scan_speedup": b1 / b8,
        "aim_30ms_batch1_met": bool(b1 <= 30.0),
        "preprocess_plus_forward_ms": pre + b1,
        "aim_45ms_preprocess_plus_forward_met": bool(pre + b1 <= 45.0),
    }
    print(
        f"batch 8 vs 1 per-scan speedup: {b1 / b8:.2f}x; batch-1 aim <= 30 ms: {'met' if b1 <= 30 else 'missed'}; "
        f"preprocess + forward {pre + b1:.1f} ms, aim <= 45 ms: {'met' if pre + b1 <= 45 else 'missed'}"
    )
    if manifest.fusion is not None:  # a fused version also runs the baseline for every answer
        from terrain_spec import baseline_points

        scan = np.fromfile(SCAN, dtype="<f4").reshape(-1, 4)
        result["fusion_baseline"] = fb = timed(lambda: baseline_points(scan, manifest.fusion), args.repeats, warmup=1)
        result["ratios"]["answer_cpu_ms"] = pre + b1 + fb["median_ms"]  # type: ignore[index]
        print(
            f"the fusion's baseline on the same scan: {fb['median_ms']:.1f} ms; preprocess + forward + baseline "
            f"{pre + b1 + fb['median_ms']:.1f} ms of CPU (the service runs the baseline beside the other two)"
        )
    if not args.no_variants:
        result["forward_variants"] = variants = forward_variants(vdir, args.repeats)
        for v in variants:
            per_scan = ", ".join(f"batch {b}: {t['ms_per_scan']:.1f}" for b, t in v["forward"].items())
            print(f"  threads={v['threads']} OMP_WAIT_POLICY={v['omp_wait_policy']}: ms/scan {per_scan}")
    result["baseline_and_metrics"] = bm = bench_baseline_and_metrics(max(3, args.repeats // 2))
    print(f"geometric baseline on the same scan: {bm['baseline_scan_only']['median_ms']:.1f} ms")  # type: ignore[index]
    if "scene_metrics" in bm:
        print(f"scene metrics (real 00/000000): {bm['scene_metrics']['median_ms']:.1f} ms")  # type: ignore[index]
    if not args.skip_train:
        result["train_step"] = ts = bench_train_step(manifest, inputs, scans, args.train_batch, args.train_repeats)
        print(
            f"training step, batch {args.train_batch}: {ts['median_ms'] / 1000:.2f} s (median of {args.train_repeats})"
        )
    result["loadavg"] = {"before": load0, "after": os.getloadavg()}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
