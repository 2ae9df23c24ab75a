"""Benchmark of the data path: synthetic frame generation (HDL-64E ray casting + voxel files) and
target building (X, G, Y, masks) on real and synthetic frames.

    .venv/bin/python bench/bench_data.py [--repeats 3] [--frames 4]

Writes `bench/results/data.json` (medians of repeated runs) and prints frames/s and the ratio to
the 2 s-per-frame generation budget. Timings on a shared machine are noisy: the JSON records the
load average before and after.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from terrain.data.cache import iter_samples, save_sample
from terrain.data.synth.groundtruth import occluded_from, voxel_labels
from terrain.data.synth.layout import random_world
from terrain.data.synth.lidar import LidarConfig
from terrain.data.synth.raycast import scan_world
from terrain.data.synth.writer import SynthConfig, generate_sequence

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "data" / "semantic-kitti-mini"
BUDGET_S_PER_FRAME = 2.0


def median_s(fn: Callable[[], object], repeats: int) -> dict[str, float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(times), "min_s": min(times), "max_s": max(times), "repeats": repeats}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--frames", type=int, default=4, help="frames per generated sequence")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "data.json")
    args = ap.parse_args()
    load_before = os.getloadavg()
    lidar = LidarConfig()
    results: dict[str, object] = {}

    # stages of one frame, on one world
    rng = np.random.default_rng(0)
    world = random_world(rng, travel_m=10.0)
    pose = world.ego_pose(80.0, lidar.mount_height_m)
    scan = scan_world(world, pose, lidar, rng)
    results["stages"] = {
        "world_layout": median_s(lambda: random_world(np.random.default_rng(1), travel_m=10.0), args.repeats),
        "ray_cast_hdl64e": median_s(lambda: scan_world(world, pose, lidar, np.random.default_rng(2)), args.repeats),
        "voxel_labels": median_s(lambda: voxel_labels(world, pose), args.repeats),
        "occluded": median_s(lambda: occluded_from(scan.range_image_m, lidar), args.repeats),
        "points_per_scan": int(len(scan.xyzi)),
    }

    # whole sequences written to disk (world + scans + all voxel files + text files)
    with tempfile.TemporaryDirectory() as tmp:
        config = SynthConfig(n_frames=args.frames)
        runs = iter(range(1000))
        gen = median_s(lambda: generate_sequence(tmp, next(runs), 0, config), args.repeats)
        gen["s_per_frame"] = gen["median_s"] / args.frames
        gen["frames_per_s"] = 1.0 / gen["s_per_frame"]
        gen["ratio_to_budget"] = gen["s_per_frame"] / BUDGET_S_PER_FRAME
        results["generator"] = gen
        (Path(tmp) / "synth.json").write_text(json.dumps({"n_sequences": 1}))
        synth_root = Path(tmp)
        seqs = [p.name for p in sorted((synth_root / "sequences").iterdir())][:1]

        def targets_of(root: Path, sequences: list[str], save: bool) -> int:
            n = 0
            for s in iter_samples(root, sequences=sequences):
                if save:
                    save_sample(Path(tmp) / "cache" / f"{n}.npz", s)
                n += 1
            return n

        for name, root, sequences in (("synthetic", synth_root, seqs), ("real", REAL, ["00"])):
            if name == "real" and not (REAL / "sequences").is_dir():
                continue
            n = targets_of(root, sequences, save=False)
            for save in (False, True):
                r = median_s(
                    lambda root=root, sequences=sequences, save=save: targets_of(root, sequences, save), args.repeats
                )
                r["frames"] = n
                r["frames_per_s"] = n / r["median_s"]
                results[f"targets_{name}{'_and_save' if save else ''}"] = r
    results["machine"] = {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "load_before": load_before,
        "load_after": os.getloadavg(),
        "date_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))
    g = results["generator"]
    print(
        f"generator: {g['s_per_frame']:.2f} s/frame ({g['frames_per_s']:.2f} frames/s), "
        f"{g['ratio_to_budget']:.2f}x the {BUDGET_S_PER_FRAME} s budget; "
        f"{results['stages']['points_per_scan']} points/scan"
    )
    for k, v in results.items():
        if k.startswith("targets_"):
            print(f"{k}: {v['frames_per_s']:.2f} frames/s ({v['frames']} frames)")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
