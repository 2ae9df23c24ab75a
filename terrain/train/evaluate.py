"""`terrain-model eval`: the seed's metrics on held-out target caches, the model beside the baseline.

    terrain-model eval --cache cache/synth-val --cache cache/real --out docs/results \
        [--store model_store --model pointr-terrain --version 1] [--checkpoint runs/x/ckpt_best.pt] \
        [--baseline both|scan|privileged|none] [--limit 200] [--figures 4 | --figure-scenes 00/000000]

Predictors, all with one call shape (a cache sample -> (K, 3) predicted points):
- a model version of the model store, run exactly as the service runs it: manifest read and sha256
  checked, `torch.jit.load`, `terrain_spec.preprocess` with the manifest's spec, forward at batch 1,
  points kept where confidence >= the manifest's threshold (a scan the service would refuse with
  422 counts as an empty prediction);
- optionally a training checkpoint (eager TerrainNet, default preprocessing, same threshold rule);
- the non-learned geometric baseline (`terrain_spec.baseline`), label-free ("baseline-scan") and
  with the labelled visible road X ("baseline-privileged"), d_y taken from the cache;
- optionally (`--oracle`) the targets Y subsampled to M points: the ceiling for M outputs.
Writes `metrics.json` (everything, per scene), `metrics.md` (means, histogram, model-vs-baseline),
`per_scene.md` and BEV figures under `figures/`. Metric definitions: `terrain.model.metrics`.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from terrain.model.metrics import scene_metrics
from terrain.train.eval_report import CacheResult, Predictor, fmt, write_outputs
from terrain_spec import FusionSpec, PreprocessError, PreprocessSpec, baseline_evidence, fuse, preprocess
from terrain_spec.baseline import BaselineConfig, GeometricBaseline

DEFAULT_STORE = "model_store"
DEFAULT_MODEL = "pointr-terrain"


class _TorchPredictor:
    """Preprocess -> forward (batch 1) -> confidence filter (-> fusion with the baseline), as
    `service/pipeline.py` does."""

    kind = "model"

    def __init__(self, name: str, module: Any, spec: PreprocessSpec, threshold: float, description: str,
                 fusion: FusionSpec | None = None) -> None:
        self.name, self.module, self.spec, self.threshold, self.description = name, module, spec, threshold, description
        self.fusion = fusion

    def predict_scan(self, scan: np.ndarray) -> np.ndarray:
        import torch

        try:
            points = preprocess(scan, self.spec).network_input  # (n_points, 3 | 4)
        except PreprocessError:
            return np.empty((0, 3), dtype=np.float32)  # the service answers 422: nothing predicted
        with torch.inference_mode():
            pred, conf = self.module(torch.from_numpy(points).unsqueeze(0))  # (1, M, 3), (1, M)
        pred_xyz, conf_m = pred[0].numpy(), conf[0].numpy()
        if self.fusion is not None:
            base_xyz, veto_bev = baseline_evidence(scan, self.fusion)
            return fuse(pred_xyz, conf_m, self.threshold, base_xyz, self.fusion.gap_m, veto_bev)[0]
        return pred_xyz[conf_m >= self.threshold].astype(np.float32)

    def predict(self, sample: Any) -> np.ndarray:
        return self.predict_scan(sample.scan_xyzi)


def store_predictor(store: Path, model: str, version: int | None = None, threshold: float | None = None):
    """The model store version (latest when `version` is None) as the service would load it."""
    from terrain_spec.store import latest_version, load_torchscript, open_version

    model_dir = Path(store) / model
    ver = latest_version(model_dir) if version is None else int(version)
    vdir = model_dir / str(ver)
    manifest, model_file = open_version(vdir)
    module = load_torchscript(model_file)
    thr = manifest.confidence_threshold if threshold is None else float(threshold)
    fused = "" if manifest.fusion is None else f", fused with the baseline within {manifest.fusion.gap_m:g} m"
    desc = f"TorchScript {vdir}, confidence >= {thr:g}{fused}. {manifest.description}".strip()
    pred = _TorchPredictor(f"{model}/{ver}", module, manifest.preprocess, thr, desc, manifest.fusion)
    pred.n_predicted = manifest.n_predicted  # type: ignore[attr-defined]
    return pred


def checkpoint_predictor(path: Path, threshold: float = 0.5):
    """A training checkpoint (eager TerrainNet), with the export's default preprocessing."""
    from terrain.train.train import load_model

    model, _ = load_model(path)
    spec = PreprocessSpec(n_points=model.cfg.n_points, intensity=model.cfg.bev_intensity)
    pred = _TorchPredictor(f"ckpt:{Path(path).name}", model, spec, threshold, f"checkpoint {path}, eager")
    pred.n_predicted = model.cfg.n_predicted  # type: ignore[attr-defined]
    return pred


class OraclePredictor:
    """The targets Y themselves, farthest-point subsampled to M points: the ceiling of the metrics for
    a predictor with M outputs (a reference row, compared with nothing; it reads the answer)."""

    kind = "reference"

    def __init__(self, n_points: int = 2048) -> None:
        self.name, self.n_points = "oracle-Y", n_points
        self.description = f"the targets Y, farthest-point subsampled to {n_points} points (an upper bound)"

    def predict(self, sample: Any) -> np.ndarray:
        y = np.ascontiguousarray(sample.y_xyz, dtype=np.float32).reshape(-1, 3)
        if len(y) <= self.n_points:
            return y
        import fpsample

        return y[np.asarray(fpsample.bucket_fps_kdline_sampling(y, self.n_points, 7, start_idx=0), dtype=np.int64)]


class BaselinePredictor:
    """`GeometricBaseline` with d_y from each sample's meta (the buffer its targets were built with)."""

    kind = "baseline"

    def __init__(self, privileged: bool, n_points: int = 2048) -> None:
        self.privileged = privileged
        self.name = "baseline-privileged" if privileged else "baseline-scan"
        self.description = (
            "geometric extension of the labelled visible road X (privileged: uses labels)"
            if privileged
            else "geometric extension of the ground-segmented scan (label-free, like the model)"
        )
        self.config = BaselineConfig(n_points=n_points)
        self._by_dy: dict[float, GeometricBaseline] = {}

    def predict(self, sample: Any) -> np.ndarray:
        d_y = float(sample.meta.get("d_y_m", self.config.d_y_m))
        bl = self._by_dy.setdefault(d_y, GeometricBaseline(replace(self.config, d_y_m=d_y)))
        if self.privileged:
            return bl.predict_from_road(sample.scan_xyzi, sample.x_xyz)
        return bl.predict(sample.scan_xyzi)


def scene_id(entry: dict[str, Any]) -> str:
    return str(entry["path"]).removesuffix(".npz")


def select_indices(n: int, limit: int | None) -> list[int]:
    """All indices, or `limit` evenly spread ones (deterministic), so a short run still spans the cache."""
    if limit is None or limit >= n:
        return list(range(n))
    return sorted(set(np.linspace(0, n - 1, max(1, limit)).round().astype(int).tolist()))


def evaluate_cache(
    cache: Any,
    predictors: list[Predictor],
    label: str,
    limit: int | None = None,
    figure_scenes: set[str] | None = None,
    n_figures: int = 0,
    fig_dir: Path | None = None,
    progress: bool = False,
    sequences: list[str] | None = None,
) -> CacheResult:
    """Run every predictor on the chosen frames of a `TargetCache` (only `sequences`, if given);
    figures for the chosen scenes."""
    from tqdm import tqdm

    from terrain.train.figures import bev_figure

    pool = [i for i in range(len(cache)) if sequences is None or str(cache.entries[i].get("sequence")) in sequences]
    if not pool:
        raise SystemExit(f"{getattr(cache, 'root', 'cache')}: no frame of the sequences {sequences}")
    idx = [pool[k] for k in select_indices(len(pool), limit)]
    fig_idx = {idx[k] for k in select_indices(len(idx), n_figures)} if n_figures > 0 else set()
    per_scene: dict[str, list[dict[str, float]]] = {p.name: [] for p in predictors}
    scenes = []
    for i in tqdm(idx, desc=f"eval {label}", unit="frame", disable=not progress):
        sample = cache.load(i)
        sid = scene_id(cache.entries[i])
        scenes.append(sid)
        preds = {}
        for p in predictors:
            t0 = time.perf_counter()
            pred = np.asarray(p.predict(sample), dtype=np.float64).reshape(-1, 3)
            dt_ms = 1000.0 * (time.perf_counter() - t0)
            preds[p.name] = pred
            per_scene[p.name].append({"scene": sid, **scene_metrics(pred, sample), "time_ms": dt_ms})  # type: ignore[dict-item]
        if fig_dir is not None and (i in fig_idx or sid in (figure_scenes or set())):
            subs = {n: _fig_subtitle(per_scene[n][-1]) for n in preds}
            bev_figure(
                fig_dir / f"{label}_{sid.replace('/', '_')}.png",
                sample.scan_xyzi,
                sample.y_xyz,
                preds,
                title=f"{label} {sid}: input blue, prediction green, ground truth Y teal",
                subtitles=subs,
            )
    source = str(cache.manifest.get("source", "")) if hasattr(cache, "manifest") else ""
    return CacheResult(label, str(getattr(cache, "root", "")), source, scenes, per_scene)


def _fig_subtitle(m: dict[str, float]) -> str:
    return (
        f"acc {fmt(m['acc'], 3)}  cd_pt {fmt(m['cd_pt_m'], 3)} m  "
        f"<0.4 m {fmt(m['within_0.4_pct'], 1)}%  <1.2 m {fmt(m['within_1.2_pct'], 1)}%"
    )


# ---------------------------------------------------------------------------------------------- CLI


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The `terrain-model eval` options (the CLI of terrain.train.cli calls this)."""
    parser.add_argument(
        "--cache",
        action="append",
        required=True,
        metavar="PATH[:seq=SEQ,SEQ]",
        help="target cache folder (repeatable), optionally some sequences only",
    )
    parser.add_argument("--out", default="eval", help="output folder for metrics.json/.md and figures/")
    parser.add_argument("--store", default=DEFAULT_STORE, help="model store root")
    parser.add_argument("--model", default=DEFAULT_MODEL, help="model name in the store")
    parser.add_argument(
        "--version", type=int, action="append", default=None, help="model version (repeatable; default: the latest)"
    )
    parser.add_argument("--no-model", action="store_true", help="skip the model store (e.g. baseline only)")
    parser.add_argument("--checkpoint", default=None, help="also evaluate this training checkpoint (eager)")
    parser.add_argument("--threshold", type=float, default=None, help="override the confidence threshold")
    parser.add_argument("--baseline", choices=("both", "scan", "privileged", "none"), default="both")
    parser.add_argument("--oracle", action="store_true", help="add the reference row oracle-Y (Y itself, M points)")
    parser.add_argument("--limit", type=int, default=None, help="at most this many scenes per cache (evenly spread)")
    parser.add_argument("--figures", type=int, default=3, help="BEV figures per cache (evenly spread scenes)")
    parser.add_argument("--figure-scenes", default="", help="comma-separated scene ids (e.g. 00/000000) to draw")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads (timings: see bench/)")
    parser.add_argument("--no-progress", action="store_true")


def build_predictors(args: argparse.Namespace) -> list[Predictor]:
    preds: list[Any] = []
    if not args.no_model:
        for version in args.version or [None]:  # None: the latest
            preds.append(store_predictor(Path(args.store), args.model, version, args.threshold))
    if args.checkpoint:
        preds.append(checkpoint_predictor(Path(args.checkpoint), 0.5 if args.threshold is None else args.threshold))
    n_points = int(getattr(preds[0], "n_predicted", 2048)) if preds else 2048  # the baseline gets the model's M
    if args.baseline in ("both", "scan"):
        preds.append(BaselinePredictor(privileged=False, n_points=n_points))
    if args.baseline in ("both", "privileged"):
        preds.append(BaselinePredictor(privileged=True, n_points=n_points))
    if args.oracle:
        preds.append(OraclePredictor(n_points))
    return preds


def run(args: argparse.Namespace) -> int:
    """Evaluate every predictor on every cache and write the tables and figures; 0 on success."""
    import torch

    from terrain.data.cache import TargetCache
    from terrain.train.dataset import parse_cache_spec

    torch.set_num_threads(max(1, int(args.threads)))
    predictors = build_predictors(args)
    if not predictors:
        print("nothing to evaluate: --no-model and --baseline none, and no --checkpoint")
        return 2
    out = Path(args.out)
    wanted = {s.strip() for s in str(args.figure_scenes).split(",") if s.strip()}
    results, labels = [], set()
    for spec in args.cache:
        try:
            root, sequences, repeat = parse_cache_spec(spec)
        except ValueError as e:
            raise SystemExit(str(e)) from None
        if repeat != 1:
            raise SystemExit(f"--cache {spec!r}: repeat= is for training; evaluation counts every frame once")
        cache = TargetCache(root)
        label = Path(root).resolve().name + ("-" + "-".join(sequences) if sequences else "")
        while label in labels:
            label += "_"
        labels.add(label)
        results.append(
            evaluate_cache(
                cache,
                predictors,
                label,
                args.limit,
                wanted,
                args.figures,
                out / "figures",
                not args.no_progress,
                sequences,
            )
        )
    paths = write_outputs(out, results, predictors)
    print(paths["md"].read_text())
    print(f"wrote {', '.join(str(p) for p in paths.values())} and {out / 'figures'}/")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="terrain-model eval", description=__doc__.split("\n")[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
