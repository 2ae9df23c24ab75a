"""`terrain-model crossval`: train one recipe on folds of whole real sequences, score it only on the
sequences each fold never trained on, beside the label-free baseline; then (`--final`) the same recipe
on every sequence, which is what gets exported.

    terrain-model crossval --folds 00,01/02,03/04,05/06,07 --train-cache cache/synth-train \
        --extra-train-cache cache/real-pairs --extra-train-cache cache/real:repeat=2 \
        --eval-cache cache/real --init-from model_store/pointr-terrain/2 --steps 600 --out runs/cv --final
    (the full v3 recipe, with its two folds at a time: scripts/train_v3.sh)

Per fold i (run folder OUT/fold{i}, resumable like any training run; rerun the command to continue;
a finished fold is only scored again, when the thresholds or the evaluation cache changed):
1. train on --train-cache (synthetic) plus every --extra-train-cache restricted to the sequences outside
   fold i (a cache with none of them is skipped);
2. choose the confidence threshold on the fold's *training* sequences of --eval-cache (the highest
   F = harmonic mean of the observed-cell acc and Y within 0.4 m, `f_obs`); fold i's sequences play no part;
3. evaluate the last checkpoint at that threshold on fold i's sequences of --eval-cache, beside the
   label-free baseline (`terrain.train.evaluate`), with figures of evenly spread scenes and the worst one.
OUT/crossval.json holds every fold's per-scene metrics; OUT/crossval.md the per-fold table and the
mean over folds (each fold weighted equally); OUT/summary.json the mean and thresholds, for the manifest.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from terrain.model.metrics import aggregate
from terrain.train.eval_report import better, fmt

if TYPE_CHECKING:
    from terrain_spec import PreprocessSpec

THRESHOLDS = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
TABLE = (
    ("acc_obs", "acc obs", 3),
    ("cd_pt_obs_m", "cd_pt obs (m)", 3),
    ("acc", "acc", 3),
    ("cd_pt_m", "cd_pt (m)", 3),
    ("within_0.4_pct", "Y < 0.4 m (%)", 1),
    ("within_0.8_pct", "Y < 0.8 m (%)", 1),
    ("within_1.2_pct", "Y < 1.2 m (%)", 1),
    ("cd_m", "CD (m)", 3),
)


def parse_folds(text: str) -> list[list[str]]:
    """'00,01/02,03' -> [['00', '01'], ['02', '03']]; a sequence may be in one fold only."""
    folds = [[s for s in part.split(",") if s] for part in text.split("/") if part.strip()]
    seen = [s for f in folds for s in f]
    if len(folds) < 2 or any(not f for f in folds) or len(seen) != len(set(seen)):
        raise SystemExit(f"--folds must be >= 2 disjoint comma lists joined by '/', e.g. 00,01/02,03; got {text!r}")
    return folds


def restrict(spec: str, keep: list[str]) -> str | None:
    """A training cache spec limited to the sequences `keep` (None when none of them is left)."""
    from terrain.data.cache import TargetCache
    from terrain.train.dataset import parse_cache_spec

    path, seqs, repeat = parse_cache_spec(spec)
    have = {str(e.get("sequence")) for e in TargetCache(path).entries}
    chosen = [s for s in keep if s in have and (seqs is None or s in seqs)]
    if not chosen:
        return None
    return f"{path}:seq={','.join(chosen)}" + (f":repeat={repeat}" if repeat != 1 else "")


def scoring(args: argparse.Namespace) -> dict[str, Any]:
    """What a fold's scores depend on besides its checkpoint: a finished fold is scored again (not
    retrained) when the thresholds or the evaluation cache changed since."""
    from terrain.data.cache import TargetCache

    created = TargetCache(args.eval_cache).manifest.get("created_utc")
    return {"thresholds": list(THRESHOLDS), "selection": "f_obs", "eval_cache_created": created}


def forward_scan(model: Any, scan: np.ndarray, spec: PreprocessSpec) -> tuple[np.ndarray, np.ndarray]:
    """One (N, 3+) scan through a TerrainNet as the service runs it (batch 1): ((M, 3) float32 points, (M,)
    confidences); none where the service would refuse the scan (PreprocessError). `spec` gets the model's
    own input columns (its intensity setting)."""
    import torch

    from terrain_spec import PreprocessError, preprocess

    try:
        x = preprocess(scan, replace(spec, intensity=model.cfg.bev_intensity)).network_input
    except PreprocessError:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.float32)
    with torch.inference_mode():
        p, c = model(torch.from_numpy(x).unsqueeze(0))
    return p[0].numpy(), c[0].numpy()


def threshold_sweep(
    checkpoint: Path, cache_root: str, sequences: list[str], spec: PreprocessSpec | None = None,
    overrides: dict[str, Any] | None = None, thresholds: tuple[float, ...] = THRESHOLDS,
    top_k: tuple[int, ...] = (), floor_k: int = 0,
) -> dict[str, dict[str, float]]:
    """Mean metrics of a checkpoint at every threshold of `thresholds` on some sequences of a real
    cache: one forward pass per frame (run as the service runs it), then the confidence cut.
    `spec`: the PreprocessSpec to feed it with (default: the training one, every ROI point into FPS).
    `overrides`: ModelConfig fields that leave the weights' shapes alone (n_points, k_group, ...), to
    score the same weights computed another way (`with_overrides`).
    `top_k` (instead of thresholds): keep each frame's k most confident points, keyed "k"; a cut with
    the same number of points on every scan, as the baseline's.
    `floor_k` (with thresholds): a scan where fewer than floor_k points pass the threshold keeps its
    floor_k most confident instead (a coverage floor)."""
    from terrain.data.cache import TargetCache
    from terrain.model.metrics import scene_metrics
    from terrain.train.train import load_model
    from terrain_spec import PreprocessSpec

    model, _ = load_model(checkpoint)
    if overrides:
        model = with_overrides(model, overrides)
    spec = spec or PreprocessSpec(n_points=model.cfg.n_points)
    cache = TargetCache(cache_root)
    cuts: tuple[float, ...] = tuple(float(k) for k in top_k) if top_k else thresholds
    rows: dict[float, list[dict[str, float]]] = {t: [] for t in cuts}
    for i, entry in enumerate(cache.entries):
        if str(entry.get("sequence")) not in sequences:
            continue
        sample = cache.load(i)
        pred, conf = forward_scan(model, sample.scan_xyzi, spec)
        pred = pred.astype(np.float64)
        order = np.argsort(-conf, kind="stable")  # most confident first (M points: cheap)
        for t in cuts:
            kept = order[: int(t)] if top_k else np.flatnonzero(conf >= t)
            if not top_k and len(kept) < floor_k:
                kept = order[:floor_k]
            rows[t].append(scene_metrics(pred[kept], sample))
    return {f"{t:g}": {**(m := aggregate(r)), "f_score": f_obs(m)} for t, r in rows.items()}


def with_overrides(model: Any, overrides: dict[str, Any]) -> Any:
    """The same weights in a TerrainNet whose config differs by `overrides` (eval mode); ValueError
    naming the fields when a weight's shape would change (that is a new model, to be trained)."""
    from dataclasses import replace

    from terrain.model.network import TerrainNet

    twin = TerrainNet(replace(model.cfg, **overrides))
    ours, theirs = model.state_dict(), twin.state_dict()
    bad = sorted(k for k in theirs if k not in ours or ours[k].shape != theirs[k].shape)
    if bad or set(ours) - set(theirs):
        raise ValueError(f"overrides {overrides} change the weights ({bad[:4] or sorted(set(ours) - set(theirs))[:4]})")
    twin.load_state_dict(ours)
    return twin.eval()


def f_obs(agg: dict[str, float]) -> float:
    """Harmonic mean of observed-cell precision (acc_obs) and coverage (Y within 0.4 m), both in [0, 1]."""
    acc, cov = _num(agg.get("acc_obs")), _num(agg.get("within_0.4_pct")) / 100.0
    if not (math.isfinite(acc) and math.isfinite(cov)) or acc + cov <= 0:
        return 0.0
    return 2.0 * acc * cov / (acc + cov)


def choose_threshold(checkpoint: Path, cache_root: str, sequences: list[str]) -> tuple[float, dict[str, Any]]:
    """The threshold of the best `f_obs` on these (training) sequences, and the whole sweep."""
    rows = threshold_sweep(checkpoint, cache_root, sequences)
    best = max(rows.items(), key=lambda kv: kv[1]["f_score"])
    return float(best[0]), rows


def run_fold(args: argparse.Namespace, i: int, test: list[str], train_seqs: list[str]) -> dict[str, Any]:
    from terrain.data.cache import TargetCache
    from terrain.model.config import ModelConfig
    from terrain.model.loss import LossConfig
    from terrain.train.evaluate import evaluate_cache
    from terrain.train.train import TrainConfig, train

    name = "final" if not test else f"fold{i}"
    out = Path(args.out) / name
    extras = [s for s in (restrict(e, train_seqs) for e in args.extra_train_cache) if s is not None]
    cfg = TrainConfig(
        train_cache=args.train_cache,
        extra_train_caches=tuple(extras),
        init_from=args.init_from,
        val_cache=args.val_cache,
        val_frames=args.val_frames,
        val_every=args.val_every,
        out_dir=str(out),
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        warmup_steps=args.warmup_steps,
        seed=args.seed,
        threads=args.threads,
        max_minutes=args.max_minutes,
        preprocessed_dir=args.preprocessed_dir,
        progress=False,
        intensity_dropout=args.intensity_dropout,
    )
    from terrain.train.overrides import parse_overrides

    model_cfg = ModelConfig(**parse_overrides(args.model, ModelConfig))
    state = train(cfg, model_cfg, LossConfig())
    ckpt = out / "ckpt_last.pt"
    record: dict[str, Any] = {"name": name, "test": test, "train_sequences": train_seqs, "extras": extras}
    record["step"] = state.step
    if state.step < args.steps:
        record["incomplete"] = True
        return record
    record["scored_with"] = scoring(args)
    record["threshold"], record["threshold_sweep"] = choose_threshold(ckpt, args.eval_cache, train_seqs)
    if not test:
        return record
    res = evaluate_cache(
        TargetCache(args.eval_cache),
        _fold_predictors(args, name, record["threshold"]),
        f"{name}",
        n_figures=args.figures,
        fig_dir=Path(args.out) / "figures",
        sequences=test,
    )
    record["per_scene"] = res.per_scene
    record["mean"] = {k: aggregate(v) for k, v in res.per_scene.items()}
    record["worst_scene"] = fold_worst_figure(args, name, record)
    return record


def _fold_predictors(args: argparse.Namespace, name: str, threshold: float) -> list[Any]:
    from terrain.train.evaluate import BaselinePredictor, checkpoint_predictor

    model = checkpoint_predictor(Path(args.out) / name / "ckpt_last.pt", threshold)
    model.name = "model"
    return [model, BaselinePredictor(privileged=False, n_points=model.n_predicted)]


def fold_worst_figure(args: argparse.Namespace, name: str, record: dict[str, Any]) -> str:
    from terrain.data.cache import TargetCache

    preds = _fold_predictors(args, name, float(record["threshold"]))
    fig_dir = Path(args.out) / "figures"
    return worst_scene_figure(TargetCache(args.eval_cache), record["per_scene"], preds, fig_dir, name)


def worst_scene_figure(cache: Any, per_scene: dict[str, list], predictors: list, fig_dir: Path, label: str) -> str:
    """Draw the fold's worst scene for the model: of the scenes with targets, the lowest harmonic mean of
    observed acc and Y within 0.8 m."""
    from terrain.train.evaluate import _fig_subtitle, scene_id
    from terrain.train.figures import bev_figure

    def score(r: dict[str, float]) -> float:
        a, c = _num(r.get("acc_obs")), _num(r.get("within_0.8_pct")) / 100.0
        a, c = (0.0 if math.isnan(a) else a), (1.0 if math.isnan(c) else c)
        return 2 * a * c / (a + c) if a + c > 0 else 0.0

    judged = [r for r in per_scene["model"] if _num(r.get("n_target")) > 0] or per_scene["model"]
    worst = min(judged, key=score)["scene"]  # among scenes with hidden road: an empty Y judges little
    i = next(k for k, e in enumerate(cache.entries) if scene_id(e) == worst)
    sample = cache.load(i)
    preds = {p.name: np.asarray(p.predict(sample), dtype=np.float64).reshape(-1, 3) for p in predictors}
    rows = {n: next(r for r in per_scene[n] if r["scene"] == worst) for n in preds}
    bev_figure(
        fig_dir / f"{label}_worst_{worst.replace('/', '_')}.png",
        sample.scan_xyzi,
        sample.y_xyz,
        preds,
        title=f"{label} worst scene {worst}: input blue, prediction green, ground truth Y teal",
        subtitles={n: _fig_subtitle(r) for n, r in rows.items()},
    )
    return worst


def markdown(folds: list[dict[str, Any]]) -> str:
    head = ["fold (test sequences)", "predictor", "threshold", *[h for _, h, _ in TABLE]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    done = [f for f in folds if "mean" in f]
    for f in done:
        for pred in ("model", "baseline-scan"):
            m = f["mean"][pred]
            thr = f"{f['threshold']:g}" if pred == "model" else "–"
            cells = [_fmt(m.get(k, math.nan), d) for k, _, d in TABLE]
            lines.append("| " + " | ".join([f"{f['name']} ({','.join(f['test'])})", pred, thr, *cells]) + " |")
    if done:
        mean = fold_mean(done)
        for pred in ("model", "baseline-scan"):
            cells = [_fmt(mean[pred][k], d) for k, _, d in TABLE]
            lines.append("| " + " | ".join([f"**mean of {len(done)} folds**", pred, "", *cells]) + " |")
        wins = [h for k, h, _ in TABLE if better(k, mean["model"][k], mean["baseline-scan"][k])]
        lines += ["", f"The model beats the label-free baseline on {len(wins)}/{len(TABLE)} means: {', '.join(wins)}."]
    return "\n".join(lines) + "\n"


def fold_mean(done: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    out: dict[str, dict[str, float]] = {}
    for pred in ("model", "baseline-scan"):
        out[pred] = {}
        for k, _, _ in TABLE:
            vals = [_num(f["mean"][pred].get(k)) for f in done]
            vals = [v for v in vals if not math.isnan(v)]
            out[pred][k] = sum(vals) / len(vals) if vals else math.nan
    return out


def _num(v: Any) -> float:
    """A metric read back from crossval.json (null = undefined, "inf") as a float."""
    if v is None:
        return math.nan
    return float(v)


def _fmt(v: Any, d: int) -> str:
    return fmt(_num(v), d)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--folds", required=True, help="test sequences per fold, e.g. 00,01/02,03/04,05/06,07")
    p.add_argument("--train-cache", required=True, help="synthetic training cache (all of it, every fold)")
    p.add_argument("--extra-train-cache", action="append", default=[], metavar="PATH[:seq=..][:repeat=N]")
    p.add_argument("--eval-cache", required=True, help="real target cache: threshold choice and fold tests")
    p.add_argument("--val-cache", default=None, help="periodic validation during training (e.g. synth-val)")
    p.add_argument("--val-frames", type=int, default=16)
    p.add_argument("--val-every", type=int, default=500)
    p.add_argument("--init-from", default=None, help="checkpoint or model-store version folder to start from")
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--warmup-steps", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--max-minutes", type=float, default=None, help="per training invocation (rerun to resume)")
    p.add_argument("--figures", type=int, default=2, help="BEV figures per fold")
    p.add_argument("--only", default=None, help="comma-separated fold numbers (or 'final') to run now")
    p.add_argument("--final", action="store_true", help="also train the recipe on every sequence (OUT/final)")
    p.add_argument("--model", action="append", default=[], metavar="KEY=VALUE", help="ModelConfig override")
    p.add_argument("--preprocessed-dir", default=None, help="where the preprocessed inputs are cached")
    p.add_argument("--intensity-dropout", type=float, default=0.0,
                   help="probability that a training item loses its intensities (a bev_intensity network)")


def save_record(path: Path, args: dict[str, Any], name: str, record: dict[str, Any]) -> dict[str, Any]:
    """Merge one run's record into crossval.json under a file lock, so folds run by parallel
    invocations (`--only 0` beside `--only 1`) never overwrite each other; returns all records."""
    import fcntl
    import os

    with open(path.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        doc = json.loads(path.read_text()) if path.is_file() else {"runs": {}}
        doc["args"] = {k: v for k, v in args.items() if k != "func"}
        doc["runs"][name] = record
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(doc, indent=1))
        os.replace(tmp, path)
    return dict(doc["runs"])


def run(args: argparse.Namespace) -> int:
    from terrain.train.eval_report import json_safe

    folds = parse_folds(args.folds)
    every = [s for f in folds for s in f]
    only = {s.strip() for s in args.only.split(",")} if args.only else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "crossval.json"
    old = json.loads(path.read_text()) if path.is_file() else {}
    records: dict[str, Any] = dict(old.get("runs", {}))
    jobs = [(i, f, [s for s in every if s not in f]) for i, f in enumerate(folds)]
    if args.final:
        jobs.append((len(folds), [], every))
    for i, test, train_seqs in jobs:
        name = "final" if not test else f"fold{i}"
        if only is not None and name not in only and str(i) not in only:
            continue
        done = records.get(name, {})
        if done.get("step") == args.steps and done.get("scored_with") == scoring(args) and done.get("test") == test:
            if test and "worst_scene" not in done:  # finished by an older version of this command
                done["worst_scene"] = fold_worst_figure(args, name, done)
                save_record(path, vars(args), name, done)
            continue  # finished on an earlier invocation: rerunning only rewrites the tables
        records[name] = run_fold(args, i, test, train_seqs)
        records = save_record(path, vars(args), name, json_safe(records[name]))
    if path.is_file():  # folds other invocations finished meanwhile count too
        records = json.loads(path.read_text())["runs"]
    fold_records = [records[f"fold{i}"] for i in range(len(folds)) if f"fold{i}" in records]
    md = markdown(fold_records)
    (out / "crossval.md").write_text(md)
    done = [f for f in fold_records if "mean" in f]
    if done:  # the numbers an export puts into its manifest (`terrain-model export --metrics`)
        summary = {
            "crossval_real_folds": {f["name"]: {"test": f["test"], "threshold": f["threshold"]} for f in done},
            "crossval_real_mean": fold_mean(done),
        }
        if "final" in records and "threshold" in records["final"]:
            summary["final_threshold"] = records["final"]["threshold"]
        (out / "summary.json").write_text(json.dumps(json_safe(summary), indent=1))
    print(md)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="terrain-model crossval", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
