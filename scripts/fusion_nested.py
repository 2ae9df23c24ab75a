"""Nested cross-validation of a fused answer (terrain_spec/fusion.py): the network's points above a
threshold plus the geometric baseline's points that one of them confirms within a gap.

    .venv/bin/python scripts/fusion_nested.py runs/cv-v6-k8 --gaps 0.4,0.8,1.2,1.6 \
        [--thresholds 0.05:0.3:0.01] [--summary runs/cv-v6-k8/summary_fusion.json]

The procedure is v9's (scripts/nested_threshold.py) with one more setting chosen the same way: every
fold model of RUN (the outer folds) and of RUN/inner{i} (outer fold i's inner folds, from
scripts/train_v9.sh) is run once per held-out frame as served (0.2 m voxels, bucket FPS h = 5 unless
told otherwise), the baseline once per frame, and every (gap, threshold) of the grid is scored from
those outputs. Outer fold i is scored at the pair its inner curves choose (maximin relative margin
over the baseline on the eight judged means, terrain/train/nested.py); the final pair is chosen on the
outer folds' curves. No outer fold's test pair plays a part in choosing its own setting.
`--baseline KEY=VALUE` changes the fusion's baseline (v11: directions=none); the means are always judged
against the default baseline. `--veto seen-nonroad` (v12) keeps every point of the answer off the pixels where
the scan sees something that is not road, at gap 0 too (terrain_spec/fusion.py). `--mirror-support-px 2`
runs every model with test-time mirroring (terrain/model/mirror.py; docs/model.md, "After v12").
`--rule precision` (v14, v15) chooses the setting with the highest observed acc among those whose worst margin
is >= `--margin-floor` (5 %) instead of the widest worst margin; `--from-sweep FILE` chooses again from the
curves an earlier run wrote to RUN/FILE, in seconds, without running a model.
Writes a markdown table on stdout, RUN/fusion_sweep.json (every curve) and,
with --summary, the manifest metrics of an export (`terrain-model export --metrics`). ~1 min per fold model here.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scripts.heldout_sweep import parse_thresholds  # noqa: E402
from terrain.model.metrics import aggregate, scene_metrics  # noqa: E402
from terrain.train.eval_report import better  # noqa: E402
from terrain.train.nested import (  # noqa: E402
    JUDGED,
    PRECISION_FLOOR,
    judged_mean,
    margins,
    maximin,
    precision_first,
)
from terrain_spec import (  # noqa: E402
    FusionSpec,
    PreprocessSpec,
    baseline_evidence,
    baseline_points,
    fuse,
)
from terrain_spec.baseline import BaselineConfig  # noqa: E402
from terrain_spec.fusion import VETOES  # noqa: E402


def key(gap_m: float, threshold: float) -> str:
    return f"{gap_m:g}@{threshold:g}"


def fold_curves(checkpoint: Path, cache_root: str, sequences: list[str], spec: PreprocessSpec,
                gaps: tuple[float, ...], thresholds: tuple[float, ...],
                baseline: dict[str, Any], veto: str = "none",
                mirror_support_px: int = 0) -> tuple[dict[str, Any], dict[str, float]]:
    """({"gap@threshold": mean metrics} of one fold model on its held-out sequences, the baseline's means).
    `baseline`: settings of the fusion's baseline (BaselineConfig fields); the reference baseline that
    the means are judged against is always the default one. `mirror_support_px` > 0: the model runs with
    test-time mirroring (terrain/model/mirror.py), as a version exported with it serves."""
    from terrain.data.cache import TargetCache
    from terrain.train.crossval import forward_scan
    from terrain.train.train import load_model

    model, _ = load_model(checkpoint)
    n_predicted = model.cfg.n_predicted  # the baseline's point budget: M of the network, mirrored or not
    if mirror_support_px > 0:
        from terrain.model.mirror import MirrorAgreement

        model = MirrorAgreement(model, mirror_support_px).eval()
    cache = TargetCache(cache_root)
    reference = FusionSpec(baseline=BaselineConfig(n_points=n_predicted))
    fusion = FusionSpec(baseline=BaselineConfig(**{"n_points": n_predicted, **baseline}), veto=veto)
    rows: dict[str, list[dict[str, float]]] = {key(g, t): [] for g in gaps for t in thresholds}
    base_rows = []
    for i, entry in enumerate(cache.entries):
        if str(entry.get("sequence")) not in sequences:
            continue
        sample = cache.load(i)
        ref_xyz = baseline_points(sample.scan_xyzi, reference)
        base_rows.append(scene_metrics(ref_xyz, sample))
        base_xyz, veto_bev = (ref_xyz, None) if fusion == reference else baseline_evidence(sample.scan_xyzi, fusion)
        pred, conf = forward_scan(model, sample.scan_xyzi, spec)
        for g in gaps:
            for t in thresholds:
                fused = fuse(pred, conf, t, base_xyz, g, veto_bev)[0]  # g = 0: the kept points alone
                rows[key(g, t)].append(scene_metrics(fused.astype(np.float64), sample))
    return {k: aggregate(r) for k, r in rows.items()}, aggregate(base_rows)


RULES = ("maximin", "precision")


def choose(curve: dict[str, dict[str, float]], baseline: dict[str, float], rule: str = "maximin",
           floor: float = PRECISION_FLOOR) -> tuple[str, dict[str, float]]:
    """The grid point of `rule` (terrain/train/nested.py): maximin, the largest worst relative margin over the
    baseline, or precision, the highest observed acc among the points whose worst margin is >= `floor`
    (ties: the smaller gap, then the lower threshold: the one closer to the network alone)."""
    def tiebreak(k: str) -> tuple[float, ...]:
        return tuple(-float(v) for v in k.split("@"))

    if rule == "precision":
        return precision_first(curve, baseline, tiebreak, floor)
    return maximin(curve, baseline, tiebreak)


def run_curves(run: Path, spec: PreprocessSpec, gaps: tuple[float, ...],
               thresholds: tuple[float, ...], baseline: dict[str, Any], veto: str = "none",
               mirror_support_px: int = 0) -> dict[str, Any]:
    record = json.loads((run / "crossval.json").read_text())
    cache = record["args"]["eval_cache"]
    out: dict[str, Any] = {}
    for name, fold in sorted(record["runs"].items()):
        if name == "final" or "test" not in fold:
            continue
        curve, base = fold_curves(run / name / "ckpt_last.pt", cache, fold["test"], spec, gaps, thresholds, baseline,
                                  veto, mirror_support_px)
        out[name] = {"test": fold["test"], "curve": curve, "baseline": base}
        print(f"{run.name}/{name} {fold['test']} scored", flush=True)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a crossval --out folder with inner{i}/ folders (scripts/train_v9.sh)")
    p.add_argument("--gaps", default="0.4,0.8,1.2,1.6", help="comma list of gaps in metres (0: no fusion)")
    p.add_argument("--thresholds", type=parse_thresholds, default=parse_thresholds("0.05:0.3:0.01"))
    p.add_argument("--voxel-m", type=float, default=0.2)
    p.add_argument("--bucket-height", type=int, default=5)
    p.add_argument("--baseline", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the fusion's baseline (BaselineConfig), e.g. directions=none; the "
                   "reference baseline stays the default")
    p.add_argument("--veto", default="none", choices=VETOES,
                   help="no answer point where the scan sees something that is not road (v12: seen-nonroad)")
    p.add_argument("--mirror-support-px", type=int, default=0,
                   help="> 0: every model runs with test-time mirroring, support within this many BEV pixels (e.g. 2)")
    p.add_argument("--rule", default="maximin", choices=RULES,
                   help="maximin (v10-v13): the widest worst margin; precision (v14, v15): the highest observed acc "
                   "whose worst margin is >= --margin-floor")
    p.add_argument("--margin-floor", type=float, default=PRECISION_FLOOR,
                   help="the precision rule's floor on the worst relative margin (0.05 = 5 %%)")
    p.add_argument("--from-sweep", default=None, metavar="FILE",
                   help="choose again from the curves of RUN/FILE (an earlier --sweep-out) without running a model; "
                   "its grid, sampler, baseline, veto and mirroring replace those options")
    p.add_argument("--sweep-out", default="fusion_sweep.json", help="file name of every curve, in RUN")
    p.add_argument("--summary", type=Path, default=None, help="write the manifest metrics here")
    args = p.parse_args()
    from terrain.train.overrides import parse_overrides

    if args.from_sweep:
        sweep = json.loads((args.run / args.from_sweep).read_text())
        outer, inner_of = sweep["outer"], sweep["inner"]
        baseline, veto, mirror_px = sweep["baseline"], sweep["veto"], sweep["mirror_support_px"]
        spec = PreprocessSpec.from_dict(sweep["preprocess"])
    else:
        baseline = parse_overrides(args.baseline, BaselineConfig)
        veto, mirror_px = args.veto, args.mirror_support_px
        gaps = tuple(sorted({float(g) for g in args.gaps.split(",") if g.strip()}))
        spec = PreprocessSpec(n_points=4096, voxel_m=args.voxel_m, bucket_height=args.bucket_height)
        outer = run_curves(args.run, spec, gaps, args.thresholds, baseline, veto, mirror_px)
        inner_of = {name: run_curves(args.run / f"inner{name.removeprefix('fold')}", spec, gaps, args.thresholds,
                                     baseline, veto, mirror_px) for name in outer}
        (args.run / args.sweep_out).write_text(json.dumps(
            {"gaps": gaps, "thresholds": args.thresholds, "preprocess": spec.to_dict(), "baseline": baseline,
             "veto": veto, "mirror_support_px": mirror_px, "outer": outer, "inner": inner_of}, indent=1) + "\n")
    folds: dict[str, Any] = {}
    for name, fold in outer.items():
        inner = inner_of[name]
        inner_seqs = sorted(s for f in inner.values() for s in f["test"])
        if set(inner_seqs) & set(fold["test"]):
            raise SystemExit(f"inner folds of {name} score {fold['test']}, its own test sequences")
        curve = {k: judged_mean([f["curve"][k] for f in inner.values()]) for k in fold["curve"]}
        chosen, m = choose(curve, judged_mean([f["baseline"] for f in inner.values()]), args.rule, args.margin_floor)
        gap_m, thr = (float(v) for v in chosen.split("@"))
        folds[name] = {"test": fold["test"], "gap_m": gap_m, "threshold": thr, "inner_sequences": inner_seqs,
                       "inner_worst_margin": min(m.values()), "model": fold["curve"][chosen],
                       "baseline-scan": fold["baseline"]}
    res_mean = {"model": judged_mean([f["model"] for f in folds.values()]),
                "baseline-scan": judged_mean([f["baseline-scan"] for f in folds.values()])}
    outer_curve = {k: judged_mean([f["curve"][k] for f in outer.values()]) for k in next(iter(outer.values()))["curve"]}
    final, m_final = choose(outer_curve, res_mean["baseline-scan"], args.rule, args.margin_floor)
    gap_final, thr_final = (float(v) for v in final.split("@"))
    rule_text = ("maximin relative margin over the label-free baseline on the eight judged means"
                 if args.rule == "maximin" else
                 f"the highest observed acc among the settings whose worst relative margin over the label-free "
                 f"baseline on the eight judged means is >= {args.margin_floor:g}")

    lines = ["| fold (test) | gap (m) @ threshold | " + " | ".join(JUDGED) + " |", "|---" * (len(JUDGED) + 2) + "|"]
    for name, f in folds.items():
        for pred in ("model", "baseline-scan"):
            setting = f"{f['gap_m']:g} @ {f['threshold']:g}" if pred == "model" else "baseline"
            lines.append(f"| {name} ({','.join(f['test'])}) | {setting} | "
                         + " | ".join(f"{f[pred][k]:.3f}" for k in JUDGED) + " |")
    for pred in ("model", "baseline-scan"):
        lines.append(f"| **mean** | {pred} | " + " | ".join(f"{res_mean[pred][k]:.3f}" for k in JUDGED) + " |")
    wins = [k for k in JUDGED if better(k, res_mean["model"][k], res_mean["baseline-scan"][k])]
    print("\n".join(lines))
    print(f"\nNested: the fused answer beats the label-free baseline on {len(wins)}/{len(JUDGED)} means, worst "
          f"margin {min(margins(res_mean['model'], res_mean['baseline-scan']).values()):+.1%}.")
    print(f"Final setting ({args.rule} on the outer folds' curves): gap {gap_final:g} m, threshold {thr_final:g}, "
          f"worst margin {min(m_final.values()):+.1%}.")
    if args.summary is not None:
        summary = {
            "crossval_real_folds": {n: {k: f[k] for k in ("test", "gap_m", "threshold", "inner_sequences",
                                                         "inner_worst_margin")} for n, f in folds.items()},
            "crossval_real_mean": res_mean,
            "final_threshold": thr_final,
            "final_gap_m": gap_final,
            "fusion_baseline": baseline,  # the fusion's baseline settings beyond the default (n_points = M)
            "fusion_veto": veto,
            "mirror_support_px": mirror_px,  # test-time mirroring (0: none)
            # what the final setting was chosen on (not an estimate for unseen sequences: the nested mean is)
            "crossval_real_outer_curve_at_final": {k: outer_curve[final][k] for k in JUDGED},
            "threshold_rule": f"nested cross-validation over (fusion gap, threshold), {rule_text} "
            "(scripts/fusion_nested.py, terrain/train/nested.py)",
            "crossval_preprocess": {"voxel_m": spec.voxel_m, "bucket_height": spec.bucket_height,
                                    "rescored_by": "scripts/fusion_nested.py"},
        }
        if args.rule != "maximin":  # v10-v13's summaries stay as they were written
            summary["selection_rule"] = {"rule": args.rule, "margin_floor": args.margin_floor}
        args.summary.write_text(json.dumps(summary, indent=1) + "\n")
        print(f"wrote {args.summary}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
