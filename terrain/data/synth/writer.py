"""Write synthetic sequences to disk in the SemanticKITTI layout that `terrain.data.kitti` reads.

Each sequence is a new random world (seeded by (seed, sequence index), so any sequence can be
regenerated alone); the car advances a few metres along the main road per frame. Besides the
standard files we write `DATASET/synth.json` (generation parameters; also marks the root as
synthetic) and `sequences/XX/world.json` (layout summary, written last: its presence means the
sequence is complete, which makes generation resumable).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from terrain.data import kitti
from terrain.data.synth.groundtruth import occluded_from, voxel_labels
from terrain.data.synth.layout import KINDS, LEAD_IN_M, random_world
from terrain.data.synth.layout_kitti import random_world_kitti
from terrain.data.synth.lidar import LidarConfig
from terrain.data.synth.raycast import Scan, scan_world
from terrain.data.voxels import occupancy_from_points, write_voxel_bits, write_voxel_labels

SYNTH_FORMAT_VERSION = 1
PROFILES = ("default", "kitti")  # world generators: the original one, and the KITTI-like one (layout_kitti.py)
# KITTI odometry calibration of sequences 04-10 (velodyne -> left camera), so poses.txt is realistic.
KITTI_TR = np.array(
    [
        [-1.857739385241e-03, -9.999659513510e-01, -8.039975204516e-03, -4.784029760483e-03],
        [-6.481465826011e-03, 8.051860151134e-03, -9.999466081774e-01, -7.337429464231e-02],
        [9.999773098287e-01, -1.805528627661e-03, -6.496203536139e-03, -3.339968064433e-01],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
KITTI_P0 = np.array(
    [
        [7.070912e02, 0.0, 6.018873e02, 0.0],
        [0.0, 7.070912e02, 1.831104e02, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


@dataclass(frozen=True)
class SynthConfig:
    n_frames: int = 6
    step_m: tuple[float, float] = (1.5, 3.5)  # metres the car advances per frame, drawn per sequence
    speed_mps: tuple[float, float] = (6.0, 14.0)  # for times.txt
    lidar: LidarConfig = field(default_factory=LidarConfig)
    kinds: tuple[str, ...] | None = None  # restrict layouts (None: all)
    balanced: bool = False  # sequence i gets layout kinds[i % len(kinds)] instead of a random draw
    profile: str = "default"  # one of PROFILES

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(f"synthetic profile must be one of {PROFILES}, got {self.profile!r}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_frames": self.n_frames,
            "step_m": list(self.step_m),
            "speed_mps": list(self.speed_mps),
            "lidar": self.lidar.to_dict(),
            "kinds": list(self.kinds) if self.kinds else None,
            "balanced": self.balanced,
            "profile": self.profile,
        }


def write_frame_files(
    seq_dir: Path,
    frame: int,
    scan: Scan,
    labels: np.ndarray,
    occupied: np.ndarray,
    occluded: np.ndarray,
    invalid: np.ndarray,
) -> None:
    name = f"{frame:06d}"
    kitti.write_scan(seq_dir / "velodyne" / f"{name}.bin", scan.xyzi)
    kitti.write_label_file(seq_dir / "labels" / f"{name}.label", scan.label)
    write_voxel_bits(seq_dir / "voxels" / f"{name}.bin", occupied)
    write_voxel_bits(seq_dir / "voxels" / f"{name}.occluded", occluded)
    write_voxel_bits(seq_dir / "voxels" / f"{name}.invalid", invalid)
    write_voxel_labels(seq_dir / "voxels" / f"{name}.label", labels)


def generate_sequence(
    out: str | Path, index: int, seed: int, config: SynthConfig | None = None, world=None
) -> dict[str, Any]:
    """Generate sequence `index` of dataset `seed` under `out/sequences/`; returns its world summary."""
    config = config or SynthConfig()
    rng = np.random.default_rng([seed, index])
    step = float(rng.uniform(*config.step_m))
    travel = step * (config.n_frames - 1)
    if world is None:
        if config.balanced:
            kinds = config.kinds or KINDS
            kind: str | None = kinds[index % len(kinds)]
        else:
            kind = str(rng.choice(config.kinds)) if config.kinds else None
        make_world = random_world_kitti if config.profile == "kitti" else random_world
        world = make_world(rng, travel_m=travel, kind=kind)
    lidar = config.lidar
    seq_dir = Path(out) / "sequences" / f"{index:02d}"
    for sub in ("velodyne", "labels", "voxels"):
        (seq_dir / sub).mkdir(parents=True, exist_ok=True)
    poses = [world.ego_pose(LEAD_IN_M + f * step, lidar.mount_height_m) for f in range(config.n_frames)]
    scans = [scan_world(world, p, lidar, rng) for p in poses]
    for f, (pose, scan) in enumerate(zip(poses, scans, strict=True)):
        occupied = occupancy_from_points(scan.xyzi[:, :3])
        occ = occluded_from(scan.range_image_m, lidar) & ~occupied  # a voxel with a return was seen
        invalid = occ.copy()
        for g in {0, config.n_frames - 1} - {f}:  # also hidden from the first and last sensor positions
            invalid &= occluded_from(scans[g].range_image_m, lidar, np.linalg.inv(poses[g]) @ pose, invalid)
        write_frame_files(seq_dir, f, scan, voxel_labels(world, pose, lidar.mount_height_m), occupied, occ, invalid)
    w0_inv = np.linalg.inv(poses[0])
    tr_inv = np.linalg.inv(KITTI_TR)
    cam = np.stack([KITTI_TR @ w0_inv @ p @ tr_inv for p in poses])
    kitti.write_poses(seq_dir / "poses.txt", cam)
    calib = {f"P{k}": KITTI_P0 for k in range(4)}
    calib["Tr"] = KITTI_TR
    kitti.write_calib(seq_dir / "calib.txt", calib)
    speed = float(rng.uniform(*config.speed_mps))
    kitti.write_times(seq_dir / "times.txt", np.arange(config.n_frames) * step / speed)
    summary = {
        "index": index,
        "seed": seed,
        "layout": world.layout,
        "step_m": step,
        "n_points": [int(len(s.xyzi)) for s in scans],
        **world.info,
    }
    (seq_dir / "world.json").write_text(json.dumps(summary, indent=1, default=float))
    return summary


def generate_dataset(
    out: str | Path,
    n_sequences: int,
    seed: int,
    config: SynthConfig | None = None,
    skip_existing: bool = True,
    progress: bool = True,
    start: int = 0,
) -> list[dict[str, Any]]:
    """Generate sequences start .. start + n_sequences - 1; complete ones (world.json present) are skipped."""
    from tqdm import tqdm

    config = config or SynthConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "synth.json").write_text(
        json.dumps(
            {
                "kind": "terrain-synthetic-semantickitti",
                "format_version": SYNTH_FORMAT_VERSION,
                "seed": seed,
                "n_sequences": n_sequences,
                "start": start,
                "config": config.to_dict(),
                "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            },
            indent=1,
        )
    )
    summaries = []
    for index in tqdm(range(start, start + n_sequences), desc=f"synth {out.name}", unit="seq", disable=not progress):
        done = out / "sequences" / f"{index:02d}" / "world.json"
        if skip_existing and done.is_file():
            summaries.append(json.loads(done.read_text()))
            continue
        summaries.append(generate_sequence(out, index, seed, config))
    return summaries
