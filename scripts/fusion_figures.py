"""Figures of the fusion on real frames never trained on (docs/model.md, v10 and v12): for each outer fold of
a cross-validation, one held-out frame in the seed's Fig. 1 style, three panels: by default the fold's network
alone at its nested threshold, the network fused with the baseline at its nested (gap, threshold) (v10), and
the baseline; with --versions A,B, the fold's answer by store version A's rule and by B's (each at the
fold's own nested setting from the version's manifest, mirrored where the version is), and the baseline.

    .venv/bin/python scripts/fusion_figures.py runs/cv-v6-k8 --frame 000005 --out docs/figures
    -> docs/figures/v10_cv_fold{i}_{seq}_{frame}.png (the folds' settings from RUN/summary_fusion.json)
    .venv/bin/python scripts/fusion_figures.py runs/cv-v6-k8 --versions 11,12 --frame 000004
    -> docs/figures/v11_v12_cv_fold{i}_{seq}_{frame}.png
    .venv/bin/python scripts/fusion_figures.py runs/cv-v6-k8 --versions 12,13 --run-for 13=runs/cv-v13-int
    -> v13's rule on its own fold models (another recipe, with the intensity input)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from terrain.data.cache import TargetCache  # noqa: E402
from terrain.model.metrics import scene_metrics  # noqa: E402
from terrain.train.figures import bev_figure  # noqa: E402
from terrain_spec import (  # noqa: E402
    FusionSpec,
    ModelManifest,
    PreprocessSpec,
    baseline_evidence,
    baseline_points,
    fuse,
)
from terrain_spec.baseline import BaselineConfig  # noqa: E402


def subtitle(m: dict[str, float]) -> str:
    return (f"acc obs {m['acc_obs']:.2f}  cd_pt {m['cd_pt_m']:.2f} m  "
            f"<0.4 m {m['within_0.4_pct']:.0f}%  <1.2 m {m['within_1.2_pct']:.0f}%")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path)
    p.add_argument("--frame", default="000005", help="frame of each fold's first test sequence")
    p.add_argument("--out", type=Path, default=REPO / "docs" / "figures")
    p.add_argument("--versions", default=None, help="A,B: two fused store versions' rules side by side")
    p.add_argument("--run-for", action="append", default=[], metavar="VERSION=RUN",
                   help="with --versions: that version's fold models come from RUN (another recipe's folds)")
    args = p.parse_args()
    run_for = dict(kv.split("=", 1) for kv in args.run_for)
    from terrain.model.mirror import MirrorAgreement
    from terrain.train.crossval import forward_scan
    from terrain.train.train import load_model

    versions = [v.strip() for v in args.versions.split(",")] if args.versions else []
    manifests = {v: ModelManifest.read(REPO / "model_store" / "pointr-terrain" / v) for v in versions}
    if versions:  # each fold at each version's own nested setting
        folds = manifests[versions[0]].metrics["crossval_real_folds"]
    else:  # v10's figures: the run's own nested summaries (scripts/train_v9.sh, train_v10.sh)
        folds = json.loads((args.run / "summary_fusion.json").read_text())["crossval_real_folds"]
        v9 = json.loads((args.run / "summary_nested.json").read_text())["crossval_real_folds"]
    record = json.loads((args.run / "crossval.json").read_text())
    cache = TargetCache(record["args"]["eval_cache"])
    spec = PreprocessSpec(n_points=4096, voxel_m=0.2, bucket_height=5)
    for name, fold in sorted(folds.items()):
        seq = fold["test"][0]
        idx = next(i for i, e in enumerate(cache.entries)
                   if str(e.get("sequence")) == seq and str(e["path"]).endswith(f"{args.frame}.npz"))
        sample = cache.load(idx)
        model, _ = load_model(args.run / name / "ckpt_last.pt")
        pred, conf = forward_scan(model, sample.scan_xyzi, spec)
        base = baseline_points(sample.scan_xyzi, FusionSpec(baseline=BaselineConfig(n_points=model.cfg.n_predicted)))
        if versions:
            preds = {}
            for v, m in manifests.items():
                assert m.fusion is not None, f"version {v} has no fusion"
                setting = m.metrics["crossval_real_folds"][name]
                thr, gap = float(setting["threshold"]), float(setting["gap_m"])
                px = int(m.model_config.get("mirror_support_px", 0))
                # another recipe's fold model (forward_scan feeds each its own input columns), mirrored or not
                v_model = load_model(Path(run_for[v]) / name / "ckpt_last.pt")[0] if v in run_for else model
                v_pred, v_conf = pred, conf
                if px or v_model is not model:
                    served = MirrorAgreement(v_model, px).eval() if px else v_model
                    v_pred, v_conf = forward_scan(served, sample.scan_xyzi, spec)
                v_base, veto_bev = baseline_evidence(sample.scan_xyzi, m.fusion)
                label = (f"v{v}'s rule (>= {thr:g}, {gap:g} m{', veto' if veto_bev is not None else ''}"
                         f"{', mirrored' if px else ''})")
                preds[label] = fuse(v_pred, v_conf, thr, v_base, gap, veto_bev)[0]
            preds["label-free baseline"] = base
            tag = "_".join(f"v{v}" for v in versions)
        else:
            t9, t10, gap = float(v9[name]["threshold"]), float(fold["threshold"]), float(fold["gap_m"])
            preds = {
                f"network alone (v9's rule, >= {t9:g})": pred[conf >= t9],
                f"fused (v10's rule, >= {t10:g}, {gap:g} m)": fuse(pred, conf, t10, base, gap)[0],
                "label-free baseline": base,
            }
            tag = "v10"
        preds = {k: np.asarray(v, np.float64) for k, v in preds.items()}
        path = args.out / f"{tag}_cv_{name}_{seq}_{args.frame}.png"
        bev_figure(path, sample.scan_xyzi, sample.y_xyz, preds,
                   title=f"{name}: sequence {seq} frame {args.frame}, never trained on (input blue, prediction "
                   "green, Y teal)", subtitles={k: subtitle(scene_metrics(v, sample)) for k, v in preds.items()})
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
