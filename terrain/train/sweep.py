"""`terrain-model sweep`: the seed's metrics of training checkpoints at many confidence thresholds.

One forward pass per frame, then the metrics at every threshold (the service keeps the points with
confidence >= threshold, so this is the precision / coverage trade-off a user picks from). Used to
compare runs and to choose the threshold that goes into the manifest, on a selection cache that is
neither trained on nor the final test set.

    terrain-model sweep --checkpoint runs/a/ckpt_last.pt --checkpoint runs/b/ckpt_last.pt \
        --cache cache/synth-val-balanced --thresholds 0.3,0.4,0.5,0.6,0.7 --out runs/sweep.json
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import torch

from terrain.train.runlog import thr_key

SWEEP_KEYS = ("acc", "cd_pt_m", "within_0.4_pct", "within_1.2_pct", "cd_m", "n_pred")


def f_score(agg: dict[str, float]) -> float:
    """Harmonic mean of precision (acc) and coverage (share of Y within 0.4 m of a prediction), both
    in [0, 1]: high only when a threshold keeps the predictions on the road *and* the road covered."""
    acc, cov = agg.get("acc", math.nan), agg.get("within_0.4_pct", math.nan) / 100.0
    if not (math.isfinite(acc) and math.isfinite(cov)) or acc + cov <= 0:
        return 0.0
    return 2.0 * acc * cov / (acc + cov)


def sweep_checkpoint(checkpoint: str, cache: str, thresholds: list[float], threads: int = 1) -> dict[str, Any]:
    """Metrics means per threshold of one checkpoint on one target cache -> {threshold: {metric: value}}."""
    from terrain.model.loss import LossConfig
    from terrain.train.dataset import TerrainDataset, parse_cache_spec
    from terrain.train.train import TrainConfig, load_model, validate
    from terrain_spec.preprocess import PreprocessSpec

    torch.set_num_threads(threads)
    model, ckpt = load_model(checkpoint)

    root, sequences, _ = parse_cache_spec(cache)
    ds = TerrainDataset(
        root,
        PreprocessSpec(n_points=model.cfg.n_points, intensity=model.cfg.bev_intensity),
        anchor_grid=model.cfg.anchor_grid,
        progress=False,
        sequences=sequences,
    )
    cfg = TrainConfig(val_frames=len(ds), batch_size=8, conf_thresholds=tuple(thresholds))
    out = validate(model, ds, LossConfig.from_dict(ckpt["loss_config"]), cfg, torch.device("cpu"))
    rows: dict[str, Any] = {}
    for thr in thresholds:
        agg = {k: out.get(f"{thr_key(thr)}_{k}", math.nan) for k in SWEEP_KEYS}
        agg["f_score"] = f_score(agg)
        rows[f"{thr:g}"] = agg
    return {"checkpoint": checkpoint, "step": ckpt["state"]["step"], "cache": cache, "n_frames": len(ds), "rows": rows}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", action="append", required=True, help="training checkpoint (repeatable)")
    p.add_argument(
        "--cache",
        required=True,
        metavar="PATH[:seq=SEQ,SEQ]",
        help="target cache to sweep on (not the final test set), optionally some sequences only",
    )
    p.add_argument("--thresholds", default="0,0.3,0.4,0.5,0.6,0.7,0.8", help="comma-separated confidences")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="write the results as JSON here")


def run(args: argparse.Namespace) -> int:
    try:
        thresholds = [float(t) for t in args.thresholds.split(",") if t.strip()]
    except ValueError:
        raise SystemExit(f"--thresholds must be comma-separated numbers in [0, 1], got {args.thresholds!r}") from None
    if not thresholds or any(not 0.0 <= t <= 1.0 for t in thresholds):
        raise SystemExit(f"--thresholds must be comma-separated numbers in [0, 1], got {args.thresholds!r}")
    results = []
    for ck in args.checkpoint:
        res = sweep_checkpoint(ck, args.cache, thresholds, args.threads)
        results.append(res)
        print(f"\n{ck} (step {res['step']}) on {args.cache} ({res['n_frames']} frames)")
        print("| threshold | acc | cd_pt (m) | Y<0.4 m % | Y<1.2 m % | CD (m) | points | F(acc, Y<0.4) |")
        print("|---|---|---|---|---|---|---|---|")
        for thr, r in res["rows"].items():
            print(
                f"| {thr} | {r['acc']:.3f} | {r['cd_pt_m']:.3f} | {r['within_0.4_pct']:.1f} | "
                f"{r['within_1.2_pct']:.1f} | {r['cd_m']:.3f} | {r['n_pred']:.0f} | {r['f_score']:.3f} |"
            )
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(results, indent=1))
    return 0
