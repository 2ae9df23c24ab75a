"""`terrain-model`: train | export | sweep | eval | crossval.

    terrain-model train --train-cache cache/synth-train --val-cache cache/synth-val --out runs/pointr-terrain \
        --steps 3000 --batch-size 16 [--model dim=96 --loss w_rep=0.5 ...] [--max-minutes 80]
    terrain-model export --checkpoint runs/pointr-terrain/ckpt_best.pt --store model_store [--version 1 --overwrite]
    terrain-model sweep --checkpoint runs/pointr-terrain/ckpt_last.pt --cache cache/synth-val-balanced
    terrain-model eval ...   (see terrain.train.evaluate)
    terrain-model crossval ...   (folds of real sequences; see terrain.train.crossval)

Rerunning `train` with the same --out resumes from its last checkpoint.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from terrain.model.config import ModelConfig
from terrain.model.loss import LossConfig
from terrain.train.overrides import parse_overrides
from terrain_spec.fusion import VETOES


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train (or resume) a TerrainNet run")
    p.add_argument("--train-cache", required=True, help="target cache of the training frames")
    p.add_argument(
        "--extra-train-cache",
        action="append",
        default=[],
        metavar="PATH[:seq=SEQ,SEQ][:repeat=N]",
        help="another training cache (repeatable), optionally some sequences only and oversampled N times",
    )
    p.add_argument("--init-from", default=None, help="start from this checkpoint's weights (fine-tuning)")
    p.add_argument("--val-cache", default=None, help="target cache of held-out frames for periodic validation")
    p.add_argument("--out", required=True, help="run folder (checkpoints, logs, loss curve); rerun to resume")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--warmup-steps", type=int, default=100)
    p.add_argument("--n-targets", type=int, default=1024, help="targets Y sampled per item and step (coverage term)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads per process")
    p.add_argument("--val-every", type=int, default=250)
    p.add_argument("--val-frames", type=int, default=64)
    p.add_argument(
        "--holdout-sequences",
        type=int,
        default=0,
        help="validate on the last N sequences of --train-cache (not trained on) instead of --val-cache",
    )
    p.add_argument("--ckpt-every", type=int, default=50)
    p.add_argument("--log-every", type=int, default=10)
    p.add_argument("--max-minutes", type=float, default=None, help="stop (with a checkpoint) after this wall time")
    p.add_argument("--no-augment", action="store_true")
    p.add_argument("--preprocessed-dir", default=None, help="where the preprocessed inputs are cached")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--model", action="append", default=[], metavar="KEY=VALUE", help="ModelConfig override")
    p.add_argument("--loss", action="append", default=[], metavar="KEY=VALUE", help="LossConfig override")


def _run_train(args: argparse.Namespace) -> int:
    from terrain.train.train import TrainConfig, train

    cfg = TrainConfig(
        train_cache=args.train_cache,
        extra_train_caches=tuple(args.extra_train_cache),
        init_from=args.init_from,
        val_cache=args.val_cache,
        out_dir=args.out,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        warmup_steps=args.warmup_steps,
        n_targets=args.n_targets,
        seed=args.seed,
        threads=args.threads,
        val_every=args.val_every,
        val_frames=args.val_frames,
        holdout_sequences=args.holdout_sequences,
        ckpt_every=args.ckpt_every,
        log_every=args.log_every,
        max_minutes=args.max_minutes,
        augment=not args.no_augment,
        preprocessed_dir=args.preprocessed_dir,
        device=args.device,
        progress=not args.no_progress,
    )
    model_cfg = ModelConfig(**parse_overrides(args.model, ModelConfig))
    loss_cfg = LossConfig(**parse_overrides(args.loss, LossConfig))
    state = train(cfg, model_cfg, loss_cfg)
    print(f"stopped at step {state.step}/{cfg.steps}; best step {state.best_step} score {state.best_score:.4g}")
    return 0


def _add_export(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export a checkpoint as TorchScript + manifest into the model store")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--checkpoint", help="a training checkpoint (ckpt_last.pt)")
    source.add_argument(
        "--network-from",
        metavar="VERSION_DIR",
        help="the network of a store version (e.g. model_store/pointr-terrain/12), its weights bit for bit: "
        "to export it again with other serving settings; its training record is copied",
    )
    p.add_argument("--store", default="model_store")
    p.add_argument("--name", default="pointr-terrain")
    p.add_argument("--version", type=int, default=None, help="default: the next free version number")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --version")
    p.add_argument(
        "--confidence-threshold",
        type=float,
        default=None,
        help="default: the threshold the best validation chose (0.5 without one)",
    )
    p.add_argument("--metrics", default=None, help="JSON file of validation metrics to put in the manifest")
    p.add_argument("--description", default="")
    p.add_argument(
        "--preprocess",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="PreprocessSpec override written to the manifest, e.g. voxel_m=0.1 (a model change: score it first)",
    )
    p.add_argument(
        "--fusion-gap-m",
        type=float,
        default=None,
        help="fuse the answer with the geometric baseline's points that a kept point confirms within this "
        "distance (terrain_spec/fusion.py; the baseline gets the model's M points); default: no fusion",
    )
    p.add_argument(
        "--fusion-baseline",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a setting of the fused baseline (BaselineConfig), e.g. directions=none (with --fusion-gap-m)",
    )
    p.add_argument(
        "--fusion-veto",
        choices=VETOES,
        default="none",
        help="seen-nonroad: no answer point where the scan sees something that is not road "
        "(terrain_spec/fusion.py; with --fusion-gap-m)",
    )
    p.add_argument(
        "--mirror-support-px",
        type=int,
        default=0,
        help="test-time mirroring (terrain/model/mirror.py): the network also runs on the y-mirrored scan, and "
        "each point's confidence is averaged with the other view's best within this many 0.2 m BEV pixels; "
        "the file answers 2 M points and costs two forwards (docs/model.md: measured, not shipped); default 0: none",
    )


def _run_export(args: argparse.Namespace) -> int:
    from terrain.train.export import export_model
    from terrain.train.train import load_model

    if args.network_from:
        return _export_from_store(args)
    model, ckpt = load_model(args.checkpoint)
    # the model's own input columns unless overridden (export_model refuses a spec that disagrees with them)
    spec, fusion = _export_settings(args, model)
    history = ckpt["state"].get("history", [])
    vals = [h for h in history if h.get("kind") == "val" and h.get("step") == ckpt["state"].get("best_step")]
    thr = args.confidence_threshold
    if thr is None:
        thr = float(vals[-1].get("best_threshold", 0.5)) if vals else 0.5
    metrics: dict[str, Any] = json.loads(Path(args.metrics).read_text()) if args.metrics else {}
    if not metrics and vals:
        metrics = {"periodic_validation": vals[-1]}
    tc = ckpt["train_config"]
    training = {
        "train_cache": tc["train_cache"],
        "extra_train_caches": list(tc.get("extra_train_caches", [])),
        "init_from": tc.get("init_from"),
        "val_cache": tc["val_cache"],
        "steps": ckpt["state"]["step"],
        "batch_size": tc["batch_size"],
        "seed": tc["seed"],
        "elapsed_s": ckpt["state"]["elapsed_s"],
        "train_config": tc,
        "loss_config": ckpt["loss_config"],
        "checkpoint": str(args.checkpoint),
    }
    path = export_model(
        model,
        Path(args.store),
        args.name,
        preprocess=spec,
        confidence_threshold=thr,
        training=training,
        metrics=metrics,
        description=args.description,
        version=args.version,
        overwrite=args.overwrite,
        fusion=fusion,
        mirror_support_px=args.mirror_support_px,
    )
    print(path)
    return 0


def _export_settings(args: argparse.Namespace, model: Any) -> tuple[Any, Any]:
    """(PreprocessSpec, FusionSpec | None) of an export: the model's input columns and M unless overridden."""
    from terrain.train.overrides import parse_overrides
    from terrain_spec import FusionSpec, PreprocessSpec
    from terrain_spec.baseline import BaselineConfig

    fusion = None
    if args.fusion_gap_m is not None:
        settings = {"n_points": model.cfg.n_predicted, **parse_overrides(args.fusion_baseline, BaselineConfig)}
        fusion = FusionSpec(gap_m=args.fusion_gap_m, baseline=BaselineConfig(**settings), veto=args.fusion_veto)
    preprocess = {"n_points": model.cfg.n_points, "intensity": model.cfg.bev_intensity}
    return PreprocessSpec(**{**preprocess, **parse_overrides(args.preprocess, PreprocessSpec)}), fusion


def _export_from_store(args: argparse.Namespace) -> int:
    """`export --network-from VERSION_DIR`: a store version's network with this command's serving settings."""
    from terrain.train.export import export_model, network_from_store

    if args.confidence_threshold is None:
        raise SystemExit("export --network-from needs --confidence-threshold (there is no validation to take it from)")
    model, source = network_from_store(Path(args.network_from))
    spec, fusion = _export_settings(args, model)
    training = {**source.training, "network_from": f"{source.name}/{source.version}", "network_sha256": source.sha256}
    metrics: dict[str, Any] = json.loads(Path(args.metrics).read_text()) if args.metrics else {}
    path = export_model(
        model, Path(args.store), args.name, preprocess=spec, confidence_threshold=args.confidence_threshold,
        training=training, metrics=metrics, description=args.description, version=args.version,
        overwrite=args.overwrite, fusion=fusion, mirror_support_px=args.mirror_support_px,
    )
    print(path)
    return 0


def _add_eval(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a model (and the baseline) on target caches")
    from terrain.train import evaluate

    evaluate.add_arguments(p)


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    from terrain.train import sweep

    sweep.add_arguments(sub.add_parser("sweep", help="metrics of checkpoints at many confidence thresholds"))


def _add_crossval(sub: argparse._SubParsersAction) -> None:
    from terrain.train import crossval

    crossval.add_arguments(sub.add_parser("crossval", help="train and score a recipe on folds of real sequences"))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="terrain-model", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    _add_train(sub)
    _add_export(sub)
    _add_sweep(sub)
    _add_crossval(sub)
    try:
        _add_eval(sub)
    except ImportError:  # evaluate not written yet / optional deps missing: train and export still work
        pass
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "train":
        return _run_train(args)
    if args.command == "export":
        return _run_export(args)
    if args.command == "sweep":
        from terrain.train import sweep

        return sweep.run(args)
    if args.command == "crossval":
        from terrain.train import crossval

        return crossval.run(args)
    from terrain.train import evaluate

    return int(evaluate.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
