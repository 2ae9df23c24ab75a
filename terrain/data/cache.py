"""The training sample cache: one compressed `.npz` per frame plus `manifest.json` (docs/contracts.md).

`CACHE/manifest.json` holds the generation parameters and the list of entries; `CACHE/<seq>/<frame>.npz`
holds the arrays of one `TargetSample`. Building is resumable: frames whose `.npz` exists are skipped
(files are written to a temporary name and renamed, so a killed run leaves no half-written sample).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from terrain.data import ground_truth
from terrain.data.kitti import SemanticKittiDataset, SemanticKittiSequence
from terrain.data.masks import Segmenter
from terrain.data.targets import TargetConfig, build_targets
from terrain_spec import grid

CACHE_FORMAT_VERSION = 1
ARRAY_KEYS: tuple[str, ...] = ("scan_xyzi", "scan_label", "x_xyz", "g_xyz", "y_xyz", "mask_bev", "g_bev")
# Optional arrays: samples written before they existed (or by sources without them) load them as None.
OPTIONAL_KEYS: tuple[str, ...] = ("observed_bev",)
_DTYPES = {
    "scan_xyzi": np.float32,
    "scan_label": np.uint16,
    "x_xyz": np.float32,
    "g_xyz": np.float32,
    "y_xyz": np.float32,
    "mask_bev": np.int32,
    "g_bev": np.bool_,
    "observed_bev": np.bool_,
}


class CacheFormatError(ValueError):
    """A cache file lacks a key, has the wrong dtype/shape, or the manifest is not a target cache."""


@dataclass
class TargetSample:
    """One frame's training sample. Shapes: scan (N, 4), scan_label (N,), x/g/y (n, 3), BEV (256, 256).

    `observed_bev` (256, 256) bool, where known: the columns some frame's returns reached (real frames,
    whose G is partial); the evaluation judges predictions there only in its observed-cell metrics."""

    scan_xyzi: np.ndarray
    scan_label: np.ndarray
    x_xyz: np.ndarray
    g_xyz: np.ndarray
    y_xyz: np.ndarray
    mask_bev: np.ndarray
    g_bev: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    observed_bev: np.ndarray | None = None


def save_sample(path: str | Path, sample: TargetSample) -> None:
    """Write `sample` as a compressed npz atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, Any] = {k: np.asarray(getattr(sample, k), dtype=_DTYPES[k]) for k in ARRAY_KEYS}
    for k in OPTIONAL_KEYS:
        if getattr(sample, k) is not None:
            arrays[k] = np.asarray(getattr(sample, k), dtype=_DTYPES[k])
    arrays["meta_json"] = np.array(json.dumps(sample.meta))
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, path)


def load_sample(path: str | Path) -> TargetSample:
    path = Path(path)
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in (*ARRAY_KEYS, "meta_json") if k not in z.files]
        if missing:
            raise CacheFormatError(f"{path} lacks keys {missing}; has {sorted(z.files)}")
        arrays = {k: z[k] for k in ARRAY_KEYS}
        arrays.update({k: z[k] for k in OPTIONAL_KEYS if k in z.files})
        meta = json.loads(str(z["meta_json"]))
    for k, a in arrays.items():
        if a.dtype != _DTYPES[k]:
            raise CacheFormatError(f"{path}: {k} has dtype {a.dtype}, expected {np.dtype(_DTYPES[k])}")
    return TargetSample(**arrays, meta=meta)


def read_meta(path: str | Path) -> dict[str, Any]:
    """Only the meta of a sample (npz members load lazily, so this skips the arrays)."""
    with np.load(path, allow_pickle=False) as z:
        return json.loads(str(z["meta_json"]))


class TargetCache:
    """Read side of the cache: `len(cache)`, `cache.entries` (list of dicts), `cache.load(i)`."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        path = self.root / "manifest.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist (build it with `terrain-data targets`)")
        self.manifest: dict[str, Any] = json.loads(path.read_text())
        if self.manifest.get("kind") != "terrain-target-cache":
            raise CacheFormatError(f"{path} is not a target cache manifest (kind={self.manifest.get('kind')!r})")
        self.entries: list[dict[str, Any]] = list(self.manifest["entries"])

    def __len__(self) -> int:
        return len(self.entries)

    def __iter__(self) -> Iterator[TargetSample]:
        for i in range(len(self)):
            yield self.load(i)

    @property
    def params(self) -> dict[str, Any]:
        return dict(self.manifest.get("params", {}))

    def path(self, i: int) -> Path:
        return self.root / self.entries[i]["path"]

    def load(self, i: int) -> TargetSample:
        if not -len(self) <= i < len(self):
            raise IndexError(f"cache index {i} out of range for {len(self)} entries")
        return load_sample(self.path(i))


def manifest_entry(rel_path: str, meta: dict[str, Any]) -> dict[str, Any]:
    keys = ("sequence", "frame", "source", "n_points", "n_x", "n_g", "n_y", "n_masks")
    return {"path": rel_path, **{k: meta[k] for k in keys if k in meta}}


def write_manifest(
    out: Path, dataset_root: Path, source: str, params: dict[str, Any], entries: list, complete: bool
) -> dict[str, Any]:
    """Write `out/manifest.json`; an identical existing manifest is left untouched (its created_utc too),
    so readers that key derived files on the manifest do not see a change when nothing changed."""
    manifest = {
        "kind": "terrain-target-cache",
        "format_version": CACHE_FORMAT_VERSION,
        "complete": complete,
        "source": source,
        "dataset_root": str(dataset_root),
        "params": params,
        "grid": grid.describe(),
        "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "n_entries": len(entries),
        "entries": entries,
    }
    path = out / "manifest.json"
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except ValueError:
            old = None
        if old is not None and {**old, "created_utc": None} == {**manifest, "created_utc": None}:
            return old
    tmp = out / f"manifest.json.{os.getpid()}.tmp"
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, path)
    return manifest


def dataset_source(root: Path) -> str:
    """'synthetic' when the generator's marker file `synth.json` is in the root, else 'real'."""
    return "synthetic" if (Path(root) / "synth.json").is_file() else "real"


def make_sample(
    seq: SemanticKittiSequence,
    frame: int,
    config: TargetConfig,
    segmenter: Segmenter,
    source: str,
    scan_cache: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
) -> TargetSample:
    """The training sample of one frame: G from voxel labels when present, else aggregated later frames."""
    if scan_cache is not None and frame in scan_cache:
        scan, labels = scan_cache[frame]
    else:
        scan = seq.scan(frame)
        labels = seq.labels(frame, scan.shape[0])
    voxels = seq.voxels(frame) if seq.has_voxel_labels(frame) else None  # every voxel file, read once
    if voxels is not None and voxels.label is not None:
        g_grid, g_from = ground_truth.from_voxel_labels(voxels.label, config.traversable), "voxel_labels"
        # G from the full sequence's voxels: observed = the columns holding a valid voxel, from the same source
        observed = ground_truth.observed_columns([], voxels.invalid)
    else:
        # G from these frames' returns only: observed = the columns their returns reached. Never the
        # `.invalid` bits here: they come from SemanticKITTI's whole-sequence aggregation, which sees
        # (valid, non-road in our G) much more than the few frames G is built from
        pts, labs = ground_truth.frames_points(seq, frame, config.max_later_frames, scan_cache)
        g_grid, g_from = ground_truth.from_points(pts, labs, config.traversable), "aggregated_points"
        observed = ground_truth.observed_columns(pts)
    t = build_targets(scan, labels, g_grid, config, segmenter)
    meta = {
        "sequence": seq.sequence,
        "frame": frame,
        "source": source,
        "g_from": g_from,
        "d_y_m": config.d_y_m,
        "traversable": list(config.traversable),
        "segmenter": config.segmenter,
        "n_points": int(scan.shape[0]),
        "n_x": int(len(t.x_xyz)),
        "n_g": int(len(t.g_xyz)),
        "n_y": int(len(t.y_xyz)),
        "n_masks": int(t.mask_bev.max()),
    }
    return TargetSample(scan, labels, t.x_xyz, t.g_xyz, t.y_xyz, t.mask_bev, t.g_bev, meta, observed)


def iter_samples(
    dataset_root: str | Path, config: TargetConfig | None = None, sequences: list[str] | None = None
) -> Iterator[TargetSample]:
    """Samples of every frame under `dataset_root`, in order, without writing anything."""
    config = config or TargetConfig()
    ds = SemanticKittiDataset(dataset_root, sequences)
    source, segmenter = dataset_source(Path(dataset_root)), config.make_segmenter()
    for name in ds.sequences:
        seq = ds.sequence(name)
        scan_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for frame in seq.frames:
            yield make_sample(seq, frame, config, segmenter, source, scan_cache)


def build_cache(
    dataset_root: str | Path,
    out: str | Path,
    config: TargetConfig | None = None,
    sequences: list[str] | None = None,
    skip_existing: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Build (or resume) the cache of every frame under `dataset_root`; returns the manifest."""
    config = config or TargetConfig()
    dataset_root, out = Path(dataset_root).resolve(), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ds = SemanticKittiDataset(dataset_root, sequences)
    source = dataset_source(dataset_root)
    incomplete = []
    if source == "synthetic":  # a sequence still being generated has no world.json yet: leave it for later
        incomplete = [s for s in ds.sequences if not (dataset_root / "sequences" / s / "world.json").is_file()]
        ds.sequences = [s for s in ds.sequences if s not in incomplete]
        planned = json.loads((dataset_root / "synth.json").read_text()).get("n_sequences", 0)
        if sequences is None and len(ds.sequences) < planned:
            incomplete.append(f"{planned - len(ds.sequences)} not yet generated")
    segmenter = config.make_segmenter()
    jobs = [(f"{s}/{f:06d}.npz", s, f) for s, f in ds.frames()]

    def make(seq: SemanticKittiSequence, frame: int, scan_cache: dict) -> TargetSample:
        return make_sample(seq, frame, config, segmenter, source, scan_cache)

    bar = f"targets {dataset_root.name}" if progress else None
    return write_samples(out, ds, jobs, make, source, config.to_dict(), skip_existing, bar, complete=not incomplete)


def write_samples(
    out: Path,
    ds: SemanticKittiDataset,
    jobs: list[tuple[str, str, Any]],
    make: Callable[[SemanticKittiSequence, Any, dict], TargetSample],
    source: str,
    params: dict[str, Any],
    skip_existing: bool = True,
    progress: str | None = None,
    complete: bool = True,
) -> dict[str, Any]:
    """The resumable loop of every cache builder: for each job (relative path, sequence, key), reuse the
    sample on disk or `make(sequence, key, scan_cache)` it and save it; the manifest is rewritten as it
    goes (a killed build resumes) and at the end. `progress`: the progress bar's label, None for none."""
    from tqdm import tqdm

    entries: list[dict[str, Any]] = []
    scan_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    seq: SemanticKittiSequence | None = None
    for n_done, (rel, seq_name, key) in enumerate(tqdm(jobs, desc=progress, disable=progress is None)):
        path = out / rel
        if skip_existing and path.is_file():
            entries.append(manifest_entry(rel, read_meta(path)))
            continue
        if seq is None or seq.sequence != seq_name:
            seq, scan_cache = ds.sequence(seq_name), {}
        sample = make(seq, key, scan_cache)
        save_sample(path, sample)
        entries.append(manifest_entry(rel, sample.meta))
        if n_done % 25 == 0:
            write_manifest(out, ds.root.resolve(), source, params, entries, complete=False)
    return write_manifest(out, ds.root.resolve(), source, params, entries, complete=complete)
