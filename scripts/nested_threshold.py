"""Nested cross-validation of the confidence threshold (scripts/train_v9.sh): each outer fold's threshold
chosen on its inner folds' held-out curves, the fold model scored at it on its own test pair; the final
model's threshold chosen on the outer folds' held-out curves. The rule: terrain.train.nested.

    .venv/bin/python scripts/nested_threshold.py runs/cv-v6-k8 --sweep heldout_sweep_fine.json \
        --summary runs/cv-v6-k8/summary_nested.json
    reads RUN/SWEEP (the outer folds' curves) and RUN/inner{i}/SWEEP (outer fold i's inner curves), both
    written by scripts/heldout_sweep.py with the same preprocessing and thresholds; writes a markdown
    table on stdout and, with --summary, the manifest metrics of an export (`terrain-model export --metrics`)

No outer fold's test pair plays a part in choosing its own threshold: its inner models never trained on
it (their crossval names only the fold's 6 training sequences) and are scored only on those 6.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from terrain.train.eval_report import better  # noqa: E402
from terrain.train.nested import JUDGED, judged_mean, maximin_threshold  # noqa: E402


def nested(run: Path, sweep_name: str) -> dict[str, Any]:
    """Every outer fold's inner-chosen threshold and its scores, their mean, and the final threshold."""
    outer = json.loads((run / sweep_name).read_text())
    folds: dict[str, Any] = {}
    for name, fold in sorted(outer["folds"].items()):
        inner_path = run / f"inner{name.removeprefix('fold')}" / sweep_name
        if not inner_path.is_file():
            raise SystemExit(f"{inner_path} is missing: run scripts/train_v9.sh (inner trainings and sweeps) first")
        inner = json.loads(inner_path.read_text())
        inner_seqs = sorted(s for f in inner["folds"].values() for s in f["test"])
        if set(inner_seqs) & set(fold["test"]):
            raise SystemExit(f"{inner_path} scores sequences {fold['test']} that outer {name} is tested on")
        t, m = maximin_threshold(inner["mean"], inner["mean_baseline"])
        key = f"{t:g}"
        if key not in fold["sweep"]:
            raise SystemExit(f"{run / sweep_name} has no threshold {key} for {name}: sweep both with the same grid")
        folds[name] = {
            "test": fold["test"],
            "threshold": t,
            "inner_sequences": inner_seqs,
            "inner_worst_margin": min(m.values()),
            "model": fold["sweep"][key],
            "baseline-scan": fold["baseline"],
        }
    t_final, m_final = maximin_threshold(outer["mean"], outer["mean_baseline"])
    return {
        "folds": folds,
        "mean": {
            "model": judged_mean([f["model"] for f in folds.values()]),
            "baseline-scan": judged_mean([f["baseline-scan"] for f in folds.values()]),
        },
        "final_threshold": t_final,
        "final_margins": m_final,
        "outer_curve_at_final": {k: outer["mean"][f"{t_final:g}"][k] for k in JUDGED},
        "preprocess": {k: outer[k] for k in ("voxel_m", "bucket_height") if k in outer},
    }


def markdown(res: dict[str, Any]) -> str:
    head = ["fold (test)", "predictor", "threshold", *JUDGED]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    rows = [(f"{n} ({','.join(f['test'])})", f) for n, f in res["folds"].items()]
    rows.append((f"**mean of {len(res['folds'])} folds**", {**res["mean"], "threshold": None}))
    for label, f in rows:
        for pred in ("model", "baseline-scan"):
            thr = f"{f['threshold']:g}" if pred == "model" and f["threshold"] is not None else "–"
            lines.append("| " + " | ".join([label, pred, thr, *(f"{f[pred][k]:.3f}" for k in JUDGED)]) + " |")
    wins = [k for k in JUDGED if better(k, res["mean"]["model"][k], res["mean"]["baseline-scan"][k])]
    lines += [
        "",
        f"Nested: the model beats the label-free baseline on {len(wins)}/{len(JUDGED)} means ({', '.join(wins)}).",
        f"Final model's threshold (maximin on the outer folds' curves): {res['final_threshold']:g}, "
        f"worst margin {min(res['final_margins'].values()):+.1%}.",
    ]
    return "\n".join(lines) + "\n"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a crossval --out folder with inner{i}/ folders (scripts/train_v9.sh)")
    p.add_argument("--sweep", default="heldout_sweep_fine.json", help="the file name heldout_sweep.py wrote")
    p.add_argument("--summary", type=Path, default=None, help="write the manifest metrics here")
    args = p.parse_args()
    res = nested(args.run, args.sweep)
    print(markdown(res))
    if args.summary is not None:
        summary = {
            "crossval_real_folds": {
                n: {k: f[k] for k in ("test", "threshold", "inner_sequences", "inner_worst_margin")}
                for n, f in res["folds"].items()
            },
            "crossval_real_mean": res["mean"],
            "final_threshold": res["final_threshold"],
            # what the final threshold was chosen on (not an estimate for unseen sequences: the nested mean is)
            "crossval_real_outer_curve_at_final": res["outer_curve_at_final"],
            "threshold_rule": "nested cross-validation, maximin relative margin over the label-free baseline "
            "on the eight judged means (terrain/train/nested.py)",
            "crossval_preprocess": {**res["preprocess"], "rescored_by": "scripts/heldout_sweep.py"},
        }
        args.summary.write_text(json.dumps(summary, indent=1) + "\n")
        print(f"wrote {args.summary}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
