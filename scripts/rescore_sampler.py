"""Score a finished cross-validation's fold models again with another preprocessing, paired with the
training one: does a cheaper sampler (PreprocessSpec.voxel_m) keep the real-sequence quality?

    .venv/bin/python scripts/rescore_sampler.py runs/cv-v4-kitti --voxel-m 0.1 [--bucket-height 5] [--summary OUT]
    -> runs/cv-v4-kitti/rescore_voxel_0.1[_h5].json and a markdown table on stdout; --summary writes the
       run's summary.json with the model's fold means as served with the new spec (for an export's
       --metrics: a manifest states the quality of the preprocessing it ships)

Every fold's checkpoint is scored on its own test sequences (never trained on) at the threshold the
fold chose, once per spec, in one process (so the two columns differ only by the preprocessing).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from terrain.train.crossval import threshold_sweep  # noqa: E402
from terrain_spec import PreprocessSpec  # noqa: E402

METRICS = ("acc_obs", "cd_pt_obs_m", "acc", "cd_pt_m", "within_0.4_pct", "within_0.8_pct", "within_1.2_pct", "cd_m")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a crossval --out folder with crossval.json and foldN/ckpt_last.pt")
    p.add_argument("--voxel-m", type=float, required=True)
    p.add_argument("--bucket-height", type=int, default=None, help="fpsample's kd-tree height (default: the spec's, 7)")
    p.add_argument("--n-points", type=int, default=4096)
    p.add_argument("--summary", type=Path, default=None, help="also write summary.json rescored (see above)")
    args = p.parse_args()
    record = json.loads((args.run / "crossval.json").read_text())
    cv_args = record["args"]
    sampler = {} if args.bucket_height is None else {"bucket_height": args.bucket_height}
    label = f"voxel {args.voxel_m:g} m" + ("" if args.bucket_height is None else f", h = {args.bucket_height}")
    tag = f"{args.voxel_m:g}" + ("" if args.bucket_height is None else f"_h{args.bucket_height}")
    specs = {
        "every ROI point": PreprocessSpec(n_points=args.n_points),
        label: PreprocessSpec(n_points=args.n_points, voxel_m=args.voxel_m, **sampler),
    }
    out: dict[str, dict] = {label: {} for label in specs}
    for name, fold in sorted(record["runs"].items()):
        if name == "final" or "test" not in fold:
            continue
        thr = f"{float(fold['threshold']):g}"
        for label, spec in specs.items():
            sweep = threshold_sweep(args.run / name / "ckpt_last.pt", cv_args["eval_cache"], fold["test"], spec)
            out[label][name] = sweep[thr]
            print(name, label, {k: round(sweep[thr][k], 3) for k in METRICS}, flush=True)
    table = ["| preprocessing | " + " | ".join(METRICS) + " |", "|---" * (len(METRICS) + 1) + "|"]
    result = {}
    for label, folds in out.items():
        mean = {k: sum(f[k] for f in folds.values()) / len(folds) for k in METRICS}
        result[label] = {"folds": folds, "mean": mean}
        table.append(f"| {label} | " + " | ".join(f"{mean[k]:.3f}" for k in METRICS) + " |")
    path = args.run / f"rescore_voxel_{tag}.json"
    path.write_text(json.dumps(result, indent=1) + "\n")
    print("\n".join(table))
    print(f"wrote {path}")
    if args.summary is not None:
        summary = json.loads((args.run / "summary.json").read_text())
        means = summary["crossval_real_mean"]
        means["model_every_roi_point"] = means["model"]  # as trained and cross-validated
        means["model"] = result[label]["mean"]  # as served
        rescored = {"voxel_m": args.voxel_m, **sampler, "rescored_by": "scripts/rescore_sampler.py"}
        summary["crossval_preprocess"] = rescored
        args.summary.write_text(json.dumps(summary, indent=1) + "\n")
        print(f"wrote {args.summary}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
