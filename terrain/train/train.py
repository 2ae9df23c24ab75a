"""Training loop for TerrainNet: reads top to bottom, resumable, reproducible.

One run = one folder `out_dir/` holding
    ckpt_last.pt  (model, optimiser, step, RNG state, and the model/loss/train configs: a checkpoint
                   rebuilds its own model), ckpt_best.pt (best validation score so far),
    log.csv, log.json (train rows every `log_every` steps, validation rows every `val_every`),
    loss_curve.png, config.json.
Running the same command again resumes from ckpt_last.pt. Steps are the unit of the schedule; the
batch order of step s is a pure function of (seed, s), so a resumed run sees the batches the
uninterrupted run would have seen. `max_minutes` stops early (with a checkpoint) when the wall-clock
budget is spent, so a run fits a session; rerun it to continue.

Data parallel: started with `torchrun --nproc_per_node=K -m terrain.train.cli train ...`, every
rank trains on its share of each global batch (DistributedDataParallel; gloo on CPU, nccl on GPU),
rank 0 logs, validates and saves.
"""

from __future__ import annotations

import functools
import json
import math
import os
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist

from terrain.model import metrics
from terrain.model.config import ModelConfig
from terrain.model.loss import LossConfig, terrain_loss
from terrain.model.network import TerrainNet, count_parameters
from terrain.train.dataset import MixedDataset, TerrainDataset, parse_cache_spec
from terrain.train.runlog import plot_curves, thr_key, write_logs
from terrain_spec.preprocess import PreprocessSpec

TRAIN_KEYS = ("total", "cd_pt", "cd_tp", "dcd", "rep", "conf", "anchor", "in_mask_frac")


@dataclass
class TrainConfig:
    train_cache: str = "cache/synth-train"
    val_cache: str | None = "cache/synth-val"
    out_dir: str = "runs/pointr-terrain"
    steps: int = 3000
    batch_size: int = 8
    lr: float = 1e-3
    min_lr: float = 5e-5
    warmup_steps: int = 100
    weight_decay: float = 0.05
    grad_clip: float = 1.0
    n_targets: int = 1024  # Y sampled to this many points per item and step (target -> prediction term)
    augment: bool = True
    # with augment, a bev_intensity network's training item loses its intensities (relative intensity 1
    # everywhere, what PreprocessSpec(missing_intensity="ones") feeds a scan of x, y, z) with this probability,
    # so that the network also answers scans without them
    intensity_dropout: float = 0.0
    seed: int = 0
    threads: int = 2
    log_every: int = 10
    val_every: int = 250
    val_frames: int = 64  # validation frames used by the periodic validation (first N)
    holdout_sequences: int = 0  # >0: the last N sequences of train_cache are not trained on and are the
    # periodic validation (checkpoint + threshold selection) set, so val_cache stays untouched for the final test
    ckpt_every: int = 50
    max_minutes: float | None = None  # wall-clock budget of this invocation
    stop_at_step: int | None = None  # end this invocation at that step (as if killed), schedule unchanged
    preprocessed_dir: str | None = None
    device: str = "cpu"
    conf_thresholds: tuple[float, ...] = (0.0, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
    progress: bool = True
    # more training caches beside train_cache, each 'PATH[:seq=SEQ,SEQ...][:repeat=N]'
    # (`terrain.train.dataset.parse_cache_spec`); holdout_sequences applies to train_cache only
    extra_train_caches: tuple[str, ...] = ()
    init_from: str | None = None  # start a new run from these checkpoint weights (fine-tuning); not on resume

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known = set(cls.__dataclass_fields__)
        out = cls(**{k: v for k, v in d.items() if k in known})
        out.conf_thresholds = tuple(out.conf_thresholds)
        out.extra_train_caches = tuple(out.extra_train_caches)
        return out


@dataclass
class RunState:
    step: int = 0
    best_score: float = -math.inf
    best_step: int = -1
    elapsed_s: float = 0.0
    history: list[dict[str, Any]] = field(default_factory=list)


def set_seed(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warmup, then cosine decay from lr to min_lr at cfg.steps."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    t = min(1.0, (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps))
    return cfg.min_lr + 0.5 * (cfg.lr - cfg.min_lr) * (1.0 + math.cos(math.pi * t))


def batch_indices(n_items: int, batch: int, step: int, seed: int, rank: int = 0, world: int = 1) -> list[int]:
    """Items of global batch `step` for `rank`: epoch-wise shuffles, a pure function of its arguments."""
    per_epoch = max(1, n_items // batch)
    epoch, pos = divmod(step, per_epoch)
    perm = torch.randperm(n_items, generator=torch.Generator().manual_seed(seed * 100_003 + epoch)).tolist()
    if n_items < batch:  # tiny data sets (tests): repeat
        perm = (perm * (batch // n_items + 1))[: batch * per_epoch]
    items = perm[pos * batch : (pos + 1) * batch]
    return items[rank::world]


def collate(ds: TerrainDataset, items: list[int], device: torch.device) -> dict[str, torch.Tensor]:
    rows = [ds[i] for i in items]
    return {k: torch.stack([r[k] for r in rows]).to(device) for k in rows[0]}


class TrainForward(torch.nn.Module):
    """`forward` = TerrainNet.forward_train, so DistributedDataParallel (which wraps forward) sees the
    anchor logits too."""

    def __init__(self, net: TerrainNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, points_xyz: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.net.forward_train(points_xyz)


def compute_loss(
    pred: torch.Tensor,
    conf: torch.Tensor,
    logits: torch.Tensor,
    b: dict[str, torch.Tensor],
    n_queries: int,
    loss_cfg: LossConfig,
) -> dict[str, torch.Tensor]:
    return terrain_loss(
        pred,
        conf,
        b["y_xyz"],
        b["y_valid"],
        b["mask_bev"],
        n_queries,
        loss_cfg,
        b["y_near_bev"],
        logits,
        b["y_cells"].reshape(b["y_cells"].shape[0], -1),
    )


def save_checkpoint(
    path: Path,
    model: torch.nn.Module,
    opt: torch.optim.Optimizer,
    state: RunState,
    model_cfg: ModelConfig,
    loss_cfg: LossConfig,
    train_cfg: TrainConfig,
) -> None:
    """Atomic write (temp + rename): a run killed mid-save keeps its previous checkpoint."""
    ckpt = {
        "model": model.state_dict(),
        "optimizer": opt.state_dict(),
        "state": asdict(state),
        "model_config": model_cfg.to_dict(),
        "loss_config": loss_cfg.to_dict(),
        "train_config": asdict(train_cfg),
        "torch_rng": torch.get_rng_state(),
        "torch_version": torch.__version__,
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)


def load_model(path: str | Path) -> tuple[TerrainNet, dict[str, Any]]:
    """Rebuild the model stored in a checkpoint (eval mode) -> (model, checkpoint dict)."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    model = TerrainNet(ModelConfig.from_dict(ckpt["model_config"]))
    model.load_state_dict(ckpt["model"])
    return model.eval(), ckpt


def initial_weights(path: str | Path) -> tuple[ModelConfig, dict[str, torch.Tensor]]:
    """(config, state dict) to fine-tune from: a training checkpoint file, or a model-store version
    folder (its manifest's model config and the TorchScript file's weights, sha256-checked), so a
    shipped model can be fine-tuned on a fresh machine where its training run is not on disk."""
    path = Path(path)
    if not path.is_dir():
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        return ModelConfig.from_dict(ckpt["model_config"]), ckpt["model"]
    from terrain.model.config import manifest_model_config
    from terrain_spec.store import load_torchscript, open_version

    manifest, model_file = open_version(path)
    cfg = manifest_model_config(manifest.model_config)
    weights = load_torchscript(model_file).state_dict()
    if manifest.model_config.get("mirror_support_px"):  # the network inside a MirrorAgreement
        weights = {k.removeprefix("net."): v for k, v in weights.items() if k.startswith("net.")}
    # files exported before `AnchorQueries.local` became nn.Identity (anchor_k = 0) carry its unused Linear
    expected = set(TerrainNet(cfg).state_dict())
    return cfg, {k: v for k, v in weights.items() if k in expected}


# Config keys a fine-tune may switch on over its initial weights: each adds input channels to one layer,
# whose new weights start at zero, so the grown model starts out computing what the initial one did.
GROWABLE_KEYS: dict[str, str] = {
    "bev_free_space": "queries.bev.stem.0.weight",
    "bev_ground_relative": "queries.bev.point.0.weight",
    "bev_intensity": "queries.bev.point.0.weight",
}
# Config keys a fine-tune may change freely over its initial weights: they change how much is computed
# (input points, neighbours per edge convolution or geometric branch), not the shape of any weight.
SHAPE_FREE_KEYS = ("n_points", "k_group", "k_geo")


def grow_weights(
    init_cfg: ModelConfig, weights: dict[str, torch.Tensor], model_cfg: ModelConfig, model: TerrainNet, source: str
) -> dict[str, torch.Tensor]:
    """`weights` (of a model shaped `init_cfg`) for `model`: configs equal up to SHAPE_FREE_KEYS load as
    they are; GROWABLE_KEYS switched on get those layers' extra input channels as zeros."""
    init_d, model_d = init_cfg.to_dict(), model_cfg.to_dict()
    differ = sorted(k for k in model_d if init_d[k] != model_d[k] and k not in SHAPE_FREE_KEYS)
    grown = [k for k in differ if k in GROWABLE_KEYS and model_d[k] and not init_d[k]]
    if differ != grown:
        raise ValueError(
            f"--init-from {source}: its model config differs from this run's in {differ} "
            f"(only {sorted(GROWABLE_KEYS)} may be switched on over it, and {list(SHAPE_FREE_KEYS)} changed); "
            f"pass the same --model overrides (it has: {init_d})"
        )
    out = dict(weights)
    target = model.state_dict()
    for key in grown:
        name = GROWABLE_KEYS[key]
        old, new = weights[name], target[name]
        w = torch.zeros_like(new)
        w[:, : old.shape[1]] = old  # (out, in, ...): the old inputs first, as the forward concatenates
        out[name] = w
    return out


@torch.no_grad()
def validate(
    model: TerrainNet, ds: TerrainDataset, loss_cfg: LossConfig, cfg: TrainConfig, device: torch.device
) -> dict[str, float]:
    """Mean loss terms and the seed's metrics per confidence threshold.

    Targets are subsampled with a fixed seed, no augmentation, so numbers are comparable across
    validations. `score` (higher is better) picks the best checkpoint: within_0.4 + within_1.2 + 100 acc
    - 100 cd_pt at the best threshold.
    """
    model.eval()
    n = min(len(ds), cfg.val_frames)
    sums: dict[str, float] = {}
    preds, confs = [], []
    for start in range(0, n, cfg.batch_size):
        items = list(range(start, min(n, start + cfg.batch_size)))
        b = collate(ds, items, device)
        pred, conf, logits = model.forward_train(b["points"])
        terms = compute_loss(pred, conf, logits, b, model.n_queries, loss_cfg)
        for k in TRAIN_KEYS:
            sums[k] = sums.get(k, 0.0) + float(terms[k]) * len(items)
        preds.append(pred.cpu().numpy())
        confs.append(conf.cpu().numpy())
    out = {f"val_{k}": v / n for k, v in sums.items()}
    # the metrics at every threshold, from one forward pass
    pred_all, conf_all = np.concatenate(preds), np.concatenate(confs)
    best = -math.inf
    for thr in cfg.conf_thresholds:
        per_scene = []
        for i in range(n):
            keep = conf_all[i] >= thr
            per_scene.append(metrics.compute_metrics(pred_all[i][keep], ds.ground_truth(i), ds.targets(i), ds.g_bev(i)))
        agg = metrics.aggregate(per_scene)
        for k in ("acc", "cd_pt_m", "within_0.4_pct", "within_1.2_pct", "cd_m", "n_pred"):
            out[f"{thr_key(thr)}_{k}"] = float(agg[k])
        s = _score(agg)
        if s > best:
            best = s
            out["best_threshold"] = float(thr)
    out["score"] = best
    model.train()
    return out


def _score(agg: dict[str, float]) -> float:
    vals = [agg.get(k, math.nan) for k in ("acc", "cd_pt_m", "within_0.4_pct", "within_1.2_pct")]
    if any(not math.isfinite(v) for v in vals):
        return -math.inf
    acc, cd_pt, w04, w12 = vals
    return w04 + w12 + 100.0 * acc - 100.0 * cd_pt


def _dist_info() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank() if world > 1 else 0), world


def train(cfg: TrainConfig, model_cfg: ModelConfig | None = None, loss_cfg: LossConfig | None = None) -> RunState:
    """Train (or resume) the run in cfg.out_dir; returns the final RunState."""
    rank, world = _dist_info()
    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "ckpt_last.pt"
    resumed = None
    if ckpt_path.is_file():
        resumed = torch.load(ckpt_path, map_location="cpu", weights_only=False)
        model_cfg = ModelConfig.from_dict(resumed["model_config"])  # the checkpoint's config wins
        loss_cfg = LossConfig.from_dict(resumed["loss_config"])
    model_cfg = model_cfg or ModelConfig()
    loss_cfg = loss_cfg or LossConfig()
    set_seed(cfg.seed + rank)
    device = torch.device(cfg.device if cfg.device != "cuda" else f"cuda:{rank % max(1, torch.cuda.device_count())}")

    spec = PreprocessSpec(n_points=model_cfg.n_points, intensity=model_cfg.bev_intensity)
    common = functools.partial(
        TerrainDataset,
        n_targets=cfg.n_targets,
        preprocessed_dir=cfg.preprocessed_dir,
        anchor_grid=model_cfg.anchor_grid,
    )
    holdout: list[str] | None = None
    if cfg.holdout_sequences > 0:
        all_seqs = common(cfg.train_cache, spec, progress=cfg.progress and rank == 0).sequences()
        if len(all_seqs) <= cfg.holdout_sequences:
            raise ValueError(f"holdout_sequences={cfg.holdout_sequences} but {cfg.train_cache} has {len(all_seqs)}")
        holdout = all_seqs[-cfg.holdout_sequences :]
    main_ds = common(
        cfg.train_cache, spec, augment=cfg.augment, seed=cfg.seed, progress=False, exclude_sequences=holdout,
        intensity_dropout=cfg.intensity_dropout,
    )
    train_ds: TerrainDataset | MixedDataset = main_ds
    if cfg.extra_train_caches:
        parts = [(main_ds, 1)]
        for extra in cfg.extra_train_caches:
            path, seqs, repeat = parse_cache_spec(extra)
            ds = common(path, spec, augment=cfg.augment, seed=cfg.seed, progress=cfg.progress, sequences=seqs,
                        intensity_dropout=cfg.intensity_dropout)
            parts.append((ds, repeat))
        train_ds = MixedDataset(parts)
    val_ds = None
    if rank == 0 and holdout:
        val_ds = common(cfg.train_cache, spec, seed=cfg.seed + 1, progress=False, sequences=holdout)
    elif rank == 0 and cfg.val_cache:
        val_ds = common(cfg.val_cache, spec, seed=cfg.seed + 1, progress=cfg.progress)

    model = TerrainNet(model_cfg).to(device)
    # fused: one kernel for all parameters (the per-parameter loop costs ~10 % of a CPU step)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, fused=device.type == "cpu")
    state = RunState()
    if resumed is None and cfg.init_from:
        init_cfg, init_weights = initial_weights(cfg.init_from)
        model.load_state_dict(grow_weights(init_cfg, init_weights, model_cfg, model, cfg.init_from))
    if resumed is not None:
        model.load_state_dict(resumed["model"])
        opt.load_state_dict(resumed["optimizer"])
        state = RunState(**resumed["state"])
        torch.set_rng_state(resumed["torch_rng"])
    ddp_model: torch.nn.Module = TrainForward(model)
    if world > 1:
        ddp_model = torch.nn.parallel.DistributedDataParallel(
            ddp_model, device_ids=[device.index] if device.type == "cuda" else None
        )
    if rank == 0:
        (out / "config.json").write_text(
            json.dumps(
                {
                    "train": asdict(cfg),
                    "model": model_cfg.to_dict(),
                    "loss": loss_cfg.to_dict(),
                    "n_parameters": count_parameters(model),
                    "n_train": len(train_ds),
                    "n_val": len(val_ds) if val_ds else 0,
                    "holdout_sequences": holdout,
                    "world_size": world,
                },
                indent=1,
            )
        )

    def checkpoint() -> None:
        if rank == 0:
            save_checkpoint(ckpt_path, model, opt, state, model_cfg, loss_cfg, cfg)
            write_logs(out, state.history)

    from tqdm import tqdm

    bar = tqdm(total=cfg.steps, initial=state.step, desc="train", unit="step", disable=not (cfg.progress and rank == 0))
    t_start = time.time()
    elapsed0 = state.elapsed_s
    model.train()
    while state.step < cfg.steps:
        if cfg.max_minutes is not None and time.time() - t_start > 60.0 * cfg.max_minutes:
            break
        if cfg.stop_at_step is not None and state.step >= cfg.stop_at_step:
            break
        t0 = time.perf_counter()
        lr = lr_at(state.step, cfg)
        for g in opt.param_groups:
            g["lr"] = lr
        train_ds.set_epoch(state.step)  # per-step target subsample / mirror draws
        b = collate(train_ds, batch_indices(len(train_ds), cfg.batch_size, state.step, cfg.seed, rank, world), device)
        pred, conf, logits = ddp_model(b["points"])
        terms = compute_loss(pred, conf, logits, b, model.n_queries, loss_cfg)
        opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        logged = {k: float(v.detach()) for k, v in terms.items()}
        state.step += 1
        state.elapsed_s = elapsed0 + time.time() - t_start
        step_s = time.perf_counter() - t0
        if rank == 0:
            bar.update(1)
            bar.set_postfix(
                loss=f"{logged['total']:.3f}",
                cd_pt=f"{logged['cd_pt']:.2f}",
                cd_tp=f"{logged['cd_tp']:.2f}",
                s_step=f"{step_s:.2f}",
            )
            if state.step % cfg.log_every == 0 or state.step == 1:
                row = {
                    "kind": "train",
                    "step": state.step,
                    "time_s": round(state.elapsed_s, 1),
                    "lr": lr,
                    "step_s": round(step_s, 3),
                    "grad_norm": float(gnorm),
                }
                row.update({k: round(logged[k], 5) for k in TRAIN_KEYS})
                state.history.append(row)
            if val_ds is not None and (state.step % cfg.val_every == 0 or state.step == cfg.steps):
                v = validate(model, val_ds, loss_cfg, cfg, device)
                state.history.append({"kind": "val", "step": state.step, "time_s": round(state.elapsed_s, 1), **v})
                bar.write(f"step {state.step}: " + ", ".join(f"{k}={v[k]:.4g}" for k in sorted(v)))
                if v["score"] > state.best_score:
                    state.best_score, state.best_step = float(v["score"]), state.step
                    save_checkpoint(out / "ckpt_best.pt", model, opt, state, model_cfg, loss_cfg, cfg)
                plot_curves(state.history, out / "loss_curve.png")
            if state.step % cfg.ckpt_every == 0:
                checkpoint()
    bar.close()
    checkpoint()
    if rank == 0 and state.history:
        plot_curves(state.history, out / "loss_curve.png")
    if world > 1:
        dist.barrier()
    return state
