"""Score a finished cross-validation's fold models again, the same weights computed other ways: a cheaper
preprocessing or a cheaper network setting that leaves every weight's shape alone. Quality on each fold's
held-out sequences and the time of the served path, paired, in one process.

    .venv/bin/python scripts/rescore_variants.py runs/cv-v4-kitti \
        --variant v5=voxel_m:0.1 --variant k8=voxel_m:0.1,k_group:8 --variant p2048=voxel_m:0.1,n_points:2048
    -> runs/cv-v4-kitti/rescore_variants.json and a markdown table on stdout

A variant is NAME=KEY:VALUE,...: `voxel_m` and `bucket_height` go to the PreprocessSpec, `n_points` to both the spec and
the network, any other key to the network's ModelConfig (k_group, n_mid, k_geo, ...). Every fold is scored
at the threshold it chose on its training sequences. The times are medians over interleaved rounds of
the real scans the folds are scored on (1 torch thread, batch 1, TorchScript as the store ships it).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from statistics import median
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from terrain.train.crossval import threshold_sweep, with_overrides  # noqa: E402
from terrain_spec import PreprocessSpec  # noqa: E402

METRICS = ("acc_obs", "cd_pt_obs_m", "acc", "cd_pt_m", "within_0.4_pct", "within_0.8_pct", "within_1.2_pct", "cd_m")
SPEC_KEYS = ("voxel_m", "bucket_height")


def parse_variant(text: str) -> tuple[str, dict[str, float], dict[str, Any]]:
    """NAME=KEY:VALUE,... -> (name, PreprocessSpec fields, ModelConfig overrides)."""
    name, _, body = text.partition("=")
    if not name or not body:
        raise SystemExit(f"--variant {text!r}: expected NAME=KEY:VALUE[,KEY:VALUE...]")
    spec: dict[str, float] = {}
    model: dict[str, Any] = {}
    for item in body.split(","):
        key, _, value = item.partition(":")
        number = float(value) if "." in value else int(value)
        if key in SPEC_KEYS:
            spec[key] = number
        else:
            model[key] = number
            if key == "n_points":
                spec[key] = number
    return name, spec, model


def timings(run: Path, variants: list[tuple[str, dict[str, float], dict[str, Any]]], scans: list[Any],
            rounds: int) -> dict[str, dict[str, float]]:
    """Median preprocessing and TorchScript forward ms of each variant on `scans`, interleaved."""
    import torch

    from terrain.train.train import load_model
    from terrain_spec import preprocess

    torch.set_num_threads(1)
    base, _ = load_model(run / "final" / "ckpt_last.pt")
    nets, specs = {}, {}
    for name, spec_kw, model_kw in variants:
        nets[name] = torch.jit.script(with_overrides(base, model_kw) if model_kw else base)
        specs[name] = PreprocessSpec(**{"n_points": base.cfg.n_points, **spec_kw})
    pre: dict[str, list[float]] = {n: [] for n in nets}
    fwd: dict[str, list[float]] = {n: [] for n in nets}
    with torch.inference_mode():
        for _ in range(rounds):
            for name, net in nets.items():
                for scan in scans:
                    t0 = time.perf_counter()
                    x = preprocess(scan, specs[name]).points_xyz
                    t1 = time.perf_counter()
                    net(torch.from_numpy(x).unsqueeze(0))
                    t2 = time.perf_counter()
                    pre[name].append(1000 * (t1 - t0))
                    fwd[name].append(1000 * (t2 - t1))
    return {n: {"preprocess_ms": round(median(pre[n]), 2), "forward_ms": round(median(fwd[n]), 2),
                "total_ms": round(median(a + b for a, b in zip(pre[n], fwd[n], strict=True)), 2)} for n in nets}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a crossval --out folder with crossval.json and foldN/ckpt_last.pt")
    p.add_argument("--variant", action="append", required=True, help="NAME=KEY:VALUE,... (repeat)")
    p.add_argument("--time-scans", type=int, default=8, help="real scans the timing runs on (0: no timing)")
    p.add_argument("--time-rounds", type=int, default=3)
    p.add_argument("--out", type=Path, default=None, help="default: RUN/rescore_variants.json")
    args = p.parse_args()
    variants = [parse_variant(v) for v in args.variant]
    record = json.loads((args.run / "crossval.json").read_text())
    cache = record["args"]["eval_cache"]
    folds = {n: f for n, f in sorted(record["runs"].items()) if n != "final" and "test" in f}
    scores: dict[str, dict[str, dict[str, float]]] = {name: {} for name, _, _ in variants}
    for fold, info in folds.items():
        thr = f"{float(info['threshold']):g}"
        for name, spec_kw, model_kw in variants:
            spec = PreprocessSpec(**{"n_points": 4096, **spec_kw})
            sweep = threshold_sweep(args.run / fold / "ckpt_last.pt", cache, info["test"], spec, model_kw or None)
            scores[name][fold] = sweep[thr]
            print(fold, name, {k: round(float(sweep[thr][k]), 3) for k in METRICS}, flush=True)
    time_ms: dict[str, dict[str, float]] = {}
    if args.time_scans > 0:
        from terrain.data.cache import TargetCache

        tc = TargetCache(cache)
        scans = [tc.load(i).scan_xyzi for i in range(min(args.time_scans, len(tc)))]
        time_ms = timings(args.run, variants, scans, args.time_rounds)
    result: dict[str, Any] = {}
    header = "| variant | " + " | ".join(METRICS) + " | preprocess ms | forward ms |"
    table = [header, "|---" * (len(METRICS) + 3) + "|"]
    for name, spec_kw, model_kw in variants:
        mean = {k: sum(float(f[k]) for f in scores[name].values()) / len(folds) for k in METRICS}
        t = time_ms.get(name, {})
        result[name] = {"preprocess": spec_kw, "model": model_kw, "folds": scores[name], "mean": mean, "time": t}
        table.append(f"| {name} | " + " | ".join(f"{mean[k]:.3f}" for k in METRICS)
                     + f" | {t.get('preprocess_ms', '–')} | {t.get('forward_ms', '–')} |")
    out = args.out or args.run / "rescore_variants.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    print("\n".join(table))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
