"""The operating curve of a finished cross-validation on its held-out sequences: every fold model at
every threshold of the sweep, with the served preprocessing, beside the label-free baseline.

    .venv/bin/python scripts/heldout_sweep.py runs/cv-v4-kitti --voxel-m 0.1 [--bucket-height 5]
        [--thresholds 0.05:0.3:0.01] [--out FILE]
    -> runs/cv-v4-kitti/heldout_sweep.json (or FILE) and a markdown table on stdout

On a run's outer folds this is a diagnostic, not a selection: a threshold picked from this table would
be tuned on those folds' test sequences. The folds choose theirs on their training sequences
(crossval.choose_threshold); the table shows what that choice leaves on the table, and where the
model's curve passes the baseline. The curves of inner folds (scripts/train_v9.sh) and of the outer
folds for the final model are what nested cross-validation chooses on (scripts/nested_threshold.py).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from terrain.model.metrics import aggregate, scene_metrics  # noqa: E402
from terrain.train.crossval import THRESHOLDS, threshold_sweep  # noqa: E402
from terrain.train.eval_report import better  # noqa: E402
from terrain.train.nested import JUDGED, judged_mean  # noqa: E402
from terrain_spec import PreprocessSpec  # noqa: E402

METRICS = JUDGED  # the cross-validation table's columns


def baseline_mean(cache_root: str, sequences: list[str], n_points: int) -> dict[str, float]:
    """The label-free baseline's mean metrics on those sequences (as crossval scores it)."""
    from terrain.data.cache import TargetCache
    from terrain.train.evaluate import BaselinePredictor

    cache, bl = TargetCache(cache_root), BaselinePredictor(privileged=False, n_points=n_points)
    rows = []
    for i, entry in enumerate(cache.entries):
        if str(entry.get("sequence")) in sequences:
            sample = cache.load(i)
            rows.append(scene_metrics(bl.predict(sample), sample))
    return aggregate(rows)


def parse_thresholds(text: str) -> tuple[float, ...]:
    """'0.05:0.3:0.01' (both ends included) or '0.1,0.15' -> thresholds rounded to 4 decimals."""
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            n = int(round((stop - start) / step)) + 1
            values = [start + i * step for i in range(n)]
        else:
            values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected START:STOP:STEP or a comma list of numbers, got {text!r}") from exc
    if not values or any(not 0 <= v <= 1 for v in values):
        raise argparse.ArgumentTypeError(f"thresholds must be confidences in [0, 1], got {text!r}")
    return tuple(sorted({round(v, 4) for v in values}))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="a crossval --out folder with crossval.json and foldN/ckpt_last.pt")
    p.add_argument("--voxel-m", type=float, default=0.0, help="PreprocessSpec.voxel_m as served (v5: 0.1)")
    p.add_argument("--bucket-height", type=int, default=None, help="fpsample's kd-tree height as served (v7: 5)")
    p.add_argument(
        "--thresholds",
        type=parse_thresholds,
        default=THRESHOLDS,
        help="START:STOP:STEP (STOP included) or a comma list; default: crossval's",
    )
    p.add_argument("--top-k", default="", help="comma list of k: keep each frame's k most confident points "
                   "instead of a threshold (the curve's keys are then k)")
    p.add_argument("--floor-k", type=int, default=0, help="with thresholds: a scan keeps at least its k most "
                   "confident points (a coverage floor; 0: none)")
    p.add_argument("--out", type=Path, default=None, help="default: RUN/heldout_sweep.json")
    p.add_argument("--n-points", type=int, default=4096)
    p.add_argument("--n-predicted", type=int, default=3072, help="the baseline gets the model's M")
    args = p.parse_args()
    top_k = tuple(int(k) for k in args.top_k.split(",") if k.strip())
    if any(k < 1 for k in top_k):
        p.error(f"--top-k takes positive counts, got {args.top_k!r}")
    cuts = top_k or args.thresholds
    record = json.loads((args.run / "crossval.json").read_text())
    cache = record["args"]["eval_cache"]
    sampler = {} if args.bucket_height is None else {"bucket_height": args.bucket_height}
    spec = PreprocessSpec(n_points=args.n_points, voxel_m=args.voxel_m, **sampler)
    folds = {n: f for n, f in sorted(record["runs"].items()) if n != "final" and "test" in f}
    sweeps, baselines = {}, {}
    for name, fold in folds.items():
        sweeps[name] = threshold_sweep(
            args.run / name / "ckpt_last.pt", cache, fold["test"], spec, thresholds=args.thresholds, top_k=top_k,
            floor_k=args.floor_k,
        )
        baselines[name] = baseline_mean(cache, fold["test"], args.n_predicted)
        print(name, "scored", flush=True)

    base = judged_mean(list(baselines.values()))
    curve = {f"{t:g}": judged_mean([sweeps[n][f"{t:g}"] for n in folds]) for t in cuts}
    chosen_at = {n: f"{float(f['threshold']):g}" for n, f in folds.items()}
    chosen = (
        judged_mean([sweeps[n][t] for n, t in chosen_at.items()])
        if all(t in sweeps[n] for n, t in chosen_at.items())
        else None
    )
    table = ["| threshold | " + " | ".join(METRICS) + " | beats the baseline on |", "|---" * (len(METRICS) + 2) + "|"]

    def line(label: str, m: dict[str, float]) -> str:
        wins = sum(bool(better(k, m[k], base[k])) for k in METRICS)
        return f"| {label} | " + " | ".join(f"{m[k]:.3f}" for k in METRICS) + f" | {wins}/{len(METRICS)} |"

    table += [line(t, m) for t, m in curve.items()]
    if chosen is not None:
        table.append(line("each fold's own (training sequences)", chosen))
    table.append("| label-free baseline | " + " | ".join(f"{base[k]:.3f}" for k in METRICS) + " | |")
    out = args.out or args.run / "heldout_sweep.json"
    out.write_text(
        json.dumps(
            {
                "voxel_m": args.voxel_m,
                "cut": "top_k" if top_k else "threshold",
                "floor_k": args.floor_k,
                **sampler,
                "folds": {
                    n: {"test": f["test"], "threshold": f["threshold"], "sweep": sweeps[n], "baseline": baselines[n]}
                    for n, f in folds.items()
                },
                "mean": curve,
                "mean_chosen": chosen,
                "mean_baseline": base,
            },
            indent=1,
        )
        + "\n"
    )
    print("\n".join(table))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
