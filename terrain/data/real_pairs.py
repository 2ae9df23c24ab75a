"""Training pairs from real labelled frames: hide road on purpose, keep the complete road as G.

For each real frame and variant k (seeded by (seed, sequence, frame, k), so a build is reproducible):
1. the frame and its later frames (the seed's own method: G from the road the car sees ~1-2.5 s on,
   moved with the poses) are rotated by a random yaw about the sensor;
2. G = their road voxels (majority vote, `ground_truth.from_points`), the same G as the plain real cache;
3. the scan of the frame itself loses road to virtual occluders (`occlusion.apply_occluders`), range
   truncation and side-road (branch) removal, each drawn with its probability;
4. X = the road still visible, Y = G minus X with the d_y buffer, masks: `targets.build_targets`, the
   rule every other cache uses. The road the occluders hid is in G but no longer in X, so it is Y.
Mirroring (y -> -y) is left to the training loader (`TerrainDataset`), which mirrors every cache.

The result is an ordinary target cache (`terrain.data.cache`): `<seq>/<frame>_<k>.npz` entries whose
`sequence` is the real one, so training and cross-validation filter it by sequence like any cache.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from terrain.data import ground_truth, occlusion
from terrain.data.cache import TargetSample, write_samples
from terrain.data.kitti import SemanticKittiDataset, SemanticKittiSequence
from terrain.data.labels import is_traversable
from terrain.data.masks import Segmenter
from terrain.data.targets import TargetConfig, build_targets


@dataclass(frozen=True)
class PairConfig:
    """How real frames are turned into training pairs; saved into the cache manifest."""

    variants: int = 6  # pairs per real frame
    seed: int = 0
    max_yaw_deg: float = 12.0  # random rotation about the sensor's z axis
    p_occluders: float = 0.85
    n_occluders: tuple[int, int] = (1, 4)  # inclusive range
    p_truncate: float = 0.35
    truncate_m: tuple[float, float] = (15.0, 40.0)  # horizontal range the sensor then sees to
    p_branch: float = 0.4
    branch_from_frac: tuple[float, float] = (0.45, 0.85)  # start of the hidden sector, share of the road point's range
    branch_half_width_deg: tuple[float, float] = (8.0, 30.0)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _rotation_z(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    t = np.eye(4)
    t[:2, :2] = [[c, -s], [s, c]]
    return t


def _sequence_seed(name: str) -> int:
    """'07' -> 7 (KITTI's numeric names); any other name -> its CRC-32, so every name seeds its pairs."""
    return int(name) if name.isascii() and name.isdigit() else zlib.crc32(name.encode())


def hide_road(
    rng: np.random.Generator,
    scan_xyzi: np.ndarray,
    labels: np.ndarray,
    config: PairConfig,
    traversable: tuple[int, ...],
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """The scan with road hidden by the drawn occluders / truncation / branch removal, its labels,
    and a record of what was drawn (for the sample's meta)."""
    road = is_traversable(labels, traversable)
    record: dict[str, Any] = {"occluders": [], "truncate_m": None, "branch": None}
    if rng.random() < config.p_occluders:
        n = int(rng.integers(config.n_occluders[0], config.n_occluders[1] + 1))
        boxes = occlusion.random_occluders(rng, scan_xyzi, road, n)
        scan_xyzi, labels, _ = occlusion.apply_occluders(scan_xyzi, labels, boxes)
        record["occluders"] = [asdict(b) for b in boxes]
    keep = np.ones(len(scan_xyzi), dtype=bool)
    if rng.random() < config.p_truncate:
        r = float(rng.uniform(*config.truncate_m))
        keep &= occlusion.truncate_range(scan_xyzi, r)
        record["truncate_m"] = r
    road = is_traversable(labels, traversable)
    if rng.random() < config.p_branch and road.any():
        xy = scan_xyzi[road, :2]
        rng_m = np.hypot(xy[:, 0], xy[:, 1])
        pool = np.flatnonzero((rng_m > 8.0) & (rng_m < 40.0))
        if len(pool):
            p = pool[int(rng.integers(len(pool)))]
            az = float(np.arctan2(xy[p, 1], xy[p, 0]))
            start = float(rng.uniform(*config.branch_from_frac)) * float(rng_m[p])
            half = float(np.deg2rad(rng.uniform(*config.branch_half_width_deg)))
            keep &= occlusion.remove_branch(scan_xyzi, az, half, start)
            record["branch"] = {"azimuth_rad": az, "half_width_rad": half, "from_m": start}
    return scan_xyzi[keep], labels[keep], record


def make_pair(
    seq: SemanticKittiSequence,
    frame: int,
    variant: int,
    config: PairConfig,
    target_config: TargetConfig,
    segmenter: Segmenter,
    scan_cache: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
) -> TargetSample:
    """Training pair `variant` of one real frame (see the module docstring)."""
    scan_cache = {} if scan_cache is None else scan_cache
    rng = np.random.default_rng([config.seed, _sequence_seed(seq.sequence), frame, variant])
    yaw = float(np.deg2rad(rng.uniform(-config.max_yaw_deg, config.max_yaw_deg)))
    rot = _rotation_z(yaw)
    pts, labs = ground_truth.frames_points(seq, frame, target_config.max_later_frames, scan_cache, rot)
    g_grid = ground_truth.from_points(pts, labs, target_config.traversable)
    scan, labels = scan_cache[frame]  # frames_points read the frame itself first
    scan = scan.copy()
    scan[:, :3] = ground_truth.transform_points(scan[:, :3], rot)
    seen, seen_labels, record = hide_road(rng, scan, labels, config, target_config.traversable)
    t = build_targets(seen, seen_labels, g_grid, target_config, segmenter)
    meta = {
        "sequence": seq.sequence,
        "frame": frame,
        "variant": variant,
        "source": "real-pairs",
        "g_from": "aggregated_points",
        "d_y_m": target_config.d_y_m,
        "traversable": list(target_config.traversable),
        "segmenter": target_config.segmenter,
        "yaw_rad": yaw,
        "hidden": record,
        "n_points": int(seen.shape[0]),
        "n_x": int(len(t.x_xyz)),
        "n_g": int(len(t.g_xyz)),
        "n_y": int(len(t.y_xyz)),
        "n_masks": int(t.mask_bev.max()),
    }
    observed = ground_truth.observed_columns(pts)
    return TargetSample(seen, seen_labels, t.x_xyz, t.g_xyz, t.y_xyz, t.mask_bev, t.g_bev, meta, observed)


def build_pairs_cache(
    dataset_root: str | Path,
    out: str | Path,
    config: PairConfig | None = None,
    target_config: TargetConfig | None = None,
    sequences: list[str] | None = None,
    skip_existing: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Build (or resume) the pairs cache of every frame under a real `dataset_root`; returns the manifest."""
    config = config or PairConfig()
    target_config = target_config or TargetConfig()
    dataset_root, out = Path(dataset_root).resolve(), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ds = SemanticKittiDataset(dataset_root, sequences)
    segmenter = target_config.make_segmenter()
    params = {"targets": target_config.to_dict(), "pairs": config.to_dict()}
    jobs = [(f"{s}/{f:06d}_{k}.npz", s, (f, k)) for s, f in ds.frames() for k in range(config.variants)]

    def make(seq: SemanticKittiSequence, key: tuple[int, int], scan_cache: dict) -> TargetSample:
        return make_pair(seq, key[0], key[1], config, target_config, segmenter, scan_cache)

    bar = f"pairs {dataset_root.name}" if progress else None
    return write_samples(out, ds, jobs, make, "real-pairs", params, skip_existing, bar)
