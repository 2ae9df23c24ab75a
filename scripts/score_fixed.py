"""Score trained outer-fold models at one version's fixed per-fold settings: a trained variant against
another on the same folds, without the nested choice (which needs the inner folds' models too).

    .venv/bin/python scripts/score_fixed.py runs/cv-v6-k8 runs/cv-v13-int [--version 12] [--out FILE.json]

For every RUN (a `terrain-model crossval` folder with fold0..fold3) and each outer fold, the fold's model
runs once per frame of its two held-out sequences, as served (the version's sampler and test-time
mirroring; the model's own input columns), and is scored two ways: fused as the version fuses (its
fusion, at the gap and threshold its nested cross-validation chose for that fold: the manifest's
`metrics.crossval_real_folds`), and the network alone at the network-alone thresholds of
`--alone-thresholds` (v9's nested ones by default). The label-free baseline is scored beside them.
Prints per-fold rows and the means over folds (the tables' numbers, and the pooled observed precision); `--out`
writes them as JSON. Two
runs that differ by less than two training seeds do (docs/model.md, "What is missing") have not been
shown to differ. ~1 min per run of four fold models here.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from terrain.model.metrics import aggregate, scene_metrics  # noqa: E402
from terrain.train.nested import JUDGED  # noqa: E402
from terrain_spec import (  # noqa: E402
    FusionSpec,
    ModelManifest,
    baseline_evidence,
    baseline_points,
    fuse,
)
from terrain_spec.baseline import BaselineConfig  # noqa: E402

V9_ALONE = "0.09,0.14,0.2,0.17"  # v9's nested per-fold thresholds (docs/model.md, v9)
# the observed precision pooled over each fold's judged points, and the fold's scenes with none (the means over
# folds): the check on a scene-mean gain (terrain.model.metrics.pooled_observed, docs/evaluation.md)
POOLED = ("acc_obs_pooled", "cd_pt_obs_pooled_m", "n_scenes_unjudged")


def fold_rows(checkpoint: Path, cache_root: str, sequences: list[str], manifest: ModelManifest, fold: dict[str, Any],
              alone_threshold: float) -> dict[str, list[dict[str, float]]]:
    """Per-frame metrics of one fold model: fused at the fold's setting, alone, and the baseline's."""
    from terrain.data.cache import TargetCache
    from terrain.train.crossval import forward_scan
    from terrain.train.train import load_model

    assert manifest.fusion is not None
    model, _ = load_model(checkpoint)
    fusion = replace(manifest.fusion, baseline=replace(manifest.fusion.baseline, n_points=model.cfg.n_predicted))
    reference = FusionSpec(baseline=BaselineConfig(n_points=model.cfg.n_predicted))
    mirror_px = int(manifest.model_config.get("mirror_support_px", 0))
    if mirror_px:  # the version runs its network with test-time mirroring: so does its fold model here
        from terrain.model.mirror import MirrorAgreement

        model = MirrorAgreement(model, mirror_px).eval()
    cache = TargetCache(cache_root)
    rows: dict[str, list[dict[str, float]]] = {"fused": [], "alone": [], "baseline": []}
    for i, entry in enumerate(cache.entries):
        if str(entry.get("sequence")) not in sequences:
            continue
        sample = cache.load(i)
        pred, conf = forward_scan(model, sample.scan_xyzi, manifest.preprocess)
        base_xyz, veto_bev = baseline_evidence(sample.scan_xyzi, fusion)
        fused = fuse(pred, conf, float(fold["threshold"]), base_xyz, float(fold["gap_m"]), veto_bev)[0]
        rows["fused"].append(scene_metrics(fused.astype(np.float64), sample))
        rows["alone"].append(scene_metrics(pred[conf >= alone_threshold].astype(np.float64), sample))
        rows["baseline"].append(scene_metrics(baseline_points(sample.scan_xyzi, reference).astype(np.float64), sample))
    return rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", type=Path, nargs="+", help="crossval --out folders with fold0..fold3")
    p.add_argument("--version", type=int, default=12, help="the fused version whose per-fold settings apply")
    p.add_argument("--store", type=Path, default=REPO / "model_store" / "pointr-terrain")
    p.add_argument("--alone-thresholds", default=V9_ALONE, help="per-fold thresholds of the network alone")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    manifest = ModelManifest.read(args.store / str(args.version))
    if manifest.fusion is None:
        raise SystemExit(f"version {args.version} has no fusion: nothing to fix the settings from")
    folds = manifest.metrics["crossval_real_folds"]
    alone = [float(t) for t in args.alone_thresholds.split(",")]
    out: dict[str, Any] = {"version": args.version, "alone_thresholds": alone, "runs": {}}
    for run in args.runs:
        record = json.loads((run / "crossval.json").read_text())
        per_fold: dict[str, dict[str, dict[str, float]]] = {}
        for k, (name, fold) in enumerate(sorted(folds.items())):
            test = record["runs"][name]["test"]
            if test != fold["test"]:
                raise SystemExit(f"{run}/{name} tests {test}, version {args.version}'s {name} tested {fold['test']}")
            rows = fold_rows(run / name / "ckpt_last.pt", record["args"]["eval_cache"], test, manifest, fold, alone[k])
            per_fold[name] = {kind: aggregate(r) for kind, r in rows.items()}
            for kind, m in per_fold[name].items():
                print(f"{run.name} {name} {kind:8s} " + "  ".join(f"{j} {m[j]:.3f}" for j in JUDGED), flush=True)
        mean = {kind: {j: float(np.mean([per_fold[f][kind][j] for f in per_fold])) for j in (*JUDGED, *POOLED)}
                for kind in ("fused", "alone", "baseline")}
        out["runs"][str(run)] = {"folds": per_fold, "mean": mean}
    cols = (*JUDGED, *POOLED)
    print("\n| run | scored | " + " | ".join(cols) + " |\n|---|---|" + "---|" * len(cols))
    for run, r in out["runs"].items():
        for kind, m in r["mean"].items():
            print(f"| {Path(run).name} | {kind} | " + " | ".join(f"{m[j]:.3f}" for j in cols) + " |")
    if args.out:
        args.out.write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
